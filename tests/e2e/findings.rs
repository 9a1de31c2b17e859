//! The `mannequin` preset against docs/src/paper.md section 8, findings 1 to 3, on q1..q8.

use crate::util::{Run, TempDir, run_experiment};

struct Cell {
    case: &'static str,
    joint: &'static str,
    mse: f64,
    u_mean: f64,
    mean_error: f64,
}

fn cells(tmp: &TempDir) -> Vec<Cell> {
    let plan = [
        ("q1", &["abad"][..]),
        ("q2", &["abad"]),
        ("q3", &["fe"]),
        ("q4", &["fe"]),
        ("q5", &["abad", "fe"]),
        ("q6", &["abad", "fe"]),
        ("q7", &["abad", "fe"]),
        ("q8", &["abad", "fe"]),
    ];
    let mut out = Vec::new();
    for (case, joints) in plan {
        let run: Run = run_experiment(&format!("{case}.toml"), &[] as &[&str], tmp);
        for joint in joints {
            out.push(Cell {
                case,
                joint,
                mse: run.metric(case, joint, "mse_rad2"),
                u_mean: run.metric(case, joint, "u_mean_percent"),
                mean_error: run.metric(case, joint, "truth_mean_error_rad"),
            });
        }
    }
    out
}

#[test]
fn mannequin_reproduces_findings_1_to_3() {
    let tmp = TempDir::new("findings");
    let cells = cells(&tmp);
    let get = |case: &str, joint: &str| cells.iter().find(|c| c.case == case && c.joint == joint).unwrap();
    let single = ["q1", "q2", "q3"].map(|c| get(c, if c == "q3" { "fe" } else { "abad" }));
    let q4 = get("q4", "fe");

    // 1. Single-actuator cases track with small steady-state error (under 1 mrad², the
    //    paper's largest single-actuator value), except q4 which has the largest.
    for c in &single {
        assert!(c.mse < 1e-6, "{} {}: MSE {} mrad²", c.case, c.joint, c.mse * 1e6);
        assert!(c.mse < q4.mse / 10.0, "{} is not clearly below q4", c.case);
    }

    // 2. q4: F/E alone to its limit saturates at 100 % and stops short of the end point.
    assert!(q4.u_mean > 98.0, "q4 mean input {} %", q4.u_mean);
    assert!(q4.mean_error < -5e-4, "q4 should end short of 0.5585 rad, mean error {} rad", q4.mean_error);

    // 3. Both actuators: no joint is pinned at full drive, even with θ2 at its limit, but the
    //    errors are larger than in single-actuator operation.
    let both: Vec<&Cell> = cells.iter().filter(|c| ["q5", "q6", "q7", "q8"].contains(&c.case)).collect();
    for c in &both {
        assert!(c.u_mean < 95.0, "{} {} is pinned: mean input {} %", c.case, c.joint, c.u_mean);
    }
    let mean = |cs: &[&Cell]| cs.iter().map(|c| c.mse).sum::<f64>() / cs.len() as f64;
    let single_mean = mean(&single);
    let both_mean = mean(&both);
    assert!(both_mean > 2.0 * single_mean, "both {both_mean:e} vs single {single_mean:e} rad²");
}
