//! `softtrack identify` end to end: from a run's MCAP, and from a CSV.

use crate::util::{TempDir, run_experiment, softtrack};

/// γ0, γ1, γ2 from the TOML snippet `identify` prints.
fn gammas(stdout: &str) -> [f64; 3] {
    let get = |key: &str| -> f64 {
        let line = stdout.lines().find(|l| l.starts_with(&format!("{key} = "))).unwrap_or_else(|| panic!("{stdout}"));
        line[key.len() + 3..].parse().unwrap()
    };
    [get("gamma0"), get("gamma1"), get("gamma2")]
}

#[test]
fn round_trip_simulate_with_the_runner_then_identify_from_its_mcap() {
    let tmp = TempDir::new("identify-mcap");
    // The linear plant (docs/src/paper.md's G1, no stops, no noise), driven by q1's GPI loop.
    let run = run_experiment("q1.toml", &["repetitions=1", "backend.preset=linear"], &tmp);
    let out = softtrack().arg("identify").arg(run.dir.join("trials/q1-001.mcap")).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("(joint abad): 3000 samples at 0.010000 s"), "{stdout}");
    assert!(stdout.contains("[joints.abad]"), "{stdout}");
    let g = gammas(&stdout);
    for (got, truth) in g.iter().zip([0.0005725, 0.05725, 0.044]) {
        assert!((got - truth).abs() <= 1e-5 * truth, "{g:?}\n{stdout}");
    }
    // q5 drives two joints: identify asks which.
    let both = run_experiment("q5.toml", &["repetitions=1", "backend.preset=linear"], &tmp);
    let log = both.dir.join("trials/q5-001.mcap");
    let out = softtrack().arg("identify").arg(&log).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("the log drives abad and fe: say which with --joint"));
    let out = softtrack().arg("identify").arg(&log).args(["--joint", "fe"]).output().unwrap();
    let g = gammas(&String::from_utf8_lossy(&out.stdout));
    for (got, truth) in g.iter().zip([0.0003665, 0.213, 0.04079]) {
        assert!((got - truth).abs() <= 1e-5 * truth, "{g:?}");
    }
}

#[test]
fn identify_from_a_csv_of_the_paper_s_sampling() {
    use softtrack::analysis::identify::{Model, prbs};
    let tmp = TempDir::new("identify-csv");
    // 700 samples at 0.065 s, as the paper's tfest; a PRBS of 20..60 % and a start at 0.2 rad.
    let g2 = Model::Second { gamma0: 0.0003665, gamma1: 0.213, gamma2: 0.04079 };
    let u = prbs(700, 20, 20.0, 60.0);
    let y = g2.simulate(&u, 0.065, [0.2, 0.0]);
    let mut csv = String::from("# synthetic: docs/src/paper.md's G2\ntime_s,u_percent,angle_rad\n");
    for (k, (u, y)) in u.iter().zip(&y).enumerate() {
        csv += &format!("{},{u},{y}\n", k as f64 * 0.065);
    }
    let path = tmp.path().join("fe.csv");
    std::fs::write(&path, csv).unwrap();
    let out = softtrack().arg("identify").arg(&path).args(["--joint", "fe"]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("700 samples at 0.065000 s") && stdout.contains("fit 100.00 %"), "{stdout}");
    let g = gammas(&stdout);
    for (got, truth) in g.iter().zip([0.0003665, 0.213, 0.04079]) {
        assert!((got - truth).abs() <= 1e-5 * truth, "{g:?}");
    }
    // A CSV names its joint by its file name when that is a joint name, else --joint must.
    let thumb = tmp.path().join("thumb.csv");
    std::fs::copy(&path, &thumb).unwrap();
    let out = softtrack().arg("identify").arg(&thumb).output().unwrap();
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("[joints.thumb]\n"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let unnamed = tmp.path().join("2026-12-18 record.csv");
    std::fs::copy(&path, &unnamed).unwrap();
    let out = softtrack().arg("identify").arg(&unnamed).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("Name it with --joint NAME"));
    let out = softtrack().arg("identify").arg(&unnamed).args(["--joint", "2nd"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--joint \"2nd\": a joint name must start with a letter"));
    // Samples that are not evenly spaced are refused with where.
    std::fs::write(&path, "time_s,u_percent,angle_rad\n0,10,0.2\n0.065,10,0.2\n0.2,10,0.2\n0.265,20,0.2\n").unwrap();
    let out = softtrack().arg("identify").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("samples are not evenly spaced"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// identify-abad.toml on the mannequin plant (noise, quantisation, stops, a load) and
/// identify-fe.toml on the linear plant: an open-loop PRBS record identified back.
#[test]
fn round_trip_from_the_open_loop_identification_experiments() {
    let tmp = TempDir::new("identify-open-loop");
    let abad = run_experiment("identify-abad.toml", &[] as &[&str], &tmp);
    let out = softtrack().arg("identify").arg(abad.dir.join("trials/identify-abad-001.mcap")).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("700 samples at 0.065000 s"), "{stdout}");
    // Within 0.5 % of G1 despite the IMU's noise and quantisation, and the mannequin's
    // constant disturbance (-2 % PWM) comes out as the load.
    for (got, truth) in gammas(&stdout).iter().zip([0.0005725, 0.05725, 0.044]) {
        assert!((got - truth).abs() <= 5e-3 * truth, "{stdout}");
    }
    assert!(stdout.contains("a constant load of 2.0"), "{stdout}");
    // Without the forearm's weight, 75..100 % would lift F/E past its range: half of that.
    let sets = ["backend.preset=linear", "joints.fe.controller.low_percent=25", "joints.fe.controller.high_percent=50"];
    let fe = run_experiment("identify-fe.toml", &sets, &tmp);
    let out = softtrack().arg("identify").arg(fe.dir.join("trials/identify-fe-001.mcap")).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    for (got, truth) in gammas(&stdout).iter().zip([0.0003665, 0.213, 0.04079]) {
        assert!((got - truth).abs() <= 1e-5 * truth, "{stdout}");
    }
}
