//! Protocol files: experiments/paper.toml runs its entries as one run, each exactly as alone.

use crate::util::{TempDir, run_experiment};

#[test]
fn the_paper_protocol_runs_each_entry_exactly_as_alone() {
    let tmp = TempDir::new("protocol");
    let paper = run_experiment("paper.toml", &[] as &[&str], &tmp);
    let summary = paper.summary();
    let trials = summary["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 60 + 25 + 25, "the end-point, harmonic and teach-and-repeat trials");
    assert!(trials.iter().all(|t| t["status"] == "completed"));
    // Same cases, same seeds, same trials: the protocol's rows for q5 and harmonic-e are the
    // ones each file gives alone, bit for bit.
    for name in ["q5", "harmonic-e", "teach-m"] {
        let alone = run_experiment(&format!("{name}.toml"), &[] as &[&str], &tmp).summary();
        let case = |s: &serde_json::Value| s["cases"].as_array().unwrap().iter().find(|c| c["case"] == name).cloned();
        assert_eq!(case(&summary), case(&alone), "{name}");
        let rows = |s: &serde_json::Value| -> Vec<serde_json::Value> {
            s["trials"].as_array().unwrap().iter().filter(|t| t["case"] == name).cloned().collect()
        };
        assert_eq!(rows(&summary), rows(&alone), "{name}");
    }
}

#[test]
fn a_gain_sweep_reports_mse_and_effort_over_its_grid() {
    let tmp = TempDir::new("gain-sweep");
    let run = run_experiment("gain-sweep-abad.toml", &["repetitions=1"], &tmp);
    let md = std::fs::read_to_string(run.dir.join("summary.md")).unwrap();
    let grid: Vec<&str> = md.lines().skip_while(|l| !l.starts_with("| wn_rad_per_s \\ xi |")).take(9).collect();
    assert_eq!(grid[0], "| wn_rad_per_s \\ xi | 0.6 | 0.7 | 0.8 | 0.9 | 1.0 |", "{md}");
    let rows: Vec<Vec<&str>> = grid[2..].iter().map(|l| l.split('|').map(str::trim).collect()).collect();
    assert_eq!(rows.iter().map(|r| r[1]).collect::<Vec<_>>(), ["3.0", "4.0", "5.0", "6.1", "7.0", "8.0", "10.0"]);
    // A cell is its case's row of the tables: MSE · effort · share at the limit.
    let s = run.summary();
    let case =
        s["cases"].as_array().unwrap().iter().find(|c| c["case"] == "gain-sweep-abad-wn_rad_per_s=6.1-xi=0.9").unwrap();
    let m = &case["joints"]["abad"]["metrics"];
    let expected = format!(
        "{:.3} · {:.0} · {:.2}",
        m["mse_rad2"]["mean"].as_f64().unwrap() * 1e6,
        m["effort_pwm2_s"]["mean"].as_f64().unwrap(),
        m["saturated_fraction"]["mean"].as_f64().unwrap()
    );
    assert_eq!(rows[3][5], expected);
    // A faster design asks for more: at ξ = 0.9 the effort grows with ωn.
    let effort: Vec<f64> = rows.iter().map(|r| r[5].split(" · ").nth(1).unwrap().parse().unwrap()).collect();
    assert!(effort.windows(2).all(|w| w[0] < w[1]), "{effort:?}");
}
