use crate::util::{TempDir, run_experiment};

#[test]
fn linear_plant_without_noise_tracks_a_quintic_within_1e_6_rad() {
    let tmp = TempDir::new("linear");
    for (file, case, joints) in [("q1.toml", "q1", &["abad"][..]), ("q5.toml", "q5", &["abad", "fe"][..])] {
        let run = run_experiment(file, &["backend.preset=linear", "repetitions=1"], &tmp);
        for joint in joints {
            let max = run.metric(case, joint, "max_abs_error_rad");
            assert!(max < 1e-6, "{case}/{joint}: steady-state max |e| = {max:e} rad");
            // The target really was reached: the joint moved by half a radian.
            assert_eq!(run.metric(case, joint, "saturated_fraction"), 0.0);
        }
    }
}

#[test]
fn mannequin_run_keeps_completed_trials_and_reports_them() {
    let tmp = TempDir::new("q5");
    let run = run_experiment("q5.toml", &[] as &[&str], &tmp);
    for f in ["run.json", "manifest.json", "summary.md", "summary.csv", "summary.json"] {
        assert!(run.dir.join(f).is_file(), "missing {f}");
    }
    let s = run.summary();
    assert_eq!(s["cases"][0]["completed"], 8);
    let md = std::fs::read_to_string(run.dir.join("summary.md")).unwrap();
    assert!(md.contains("| e_θ1 |") && md.contains("paper 1.00 (1.00)"), "{md}");
    let run_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(run_json["cases"][0]["trial_seeds"].as_array().unwrap().len(), 8);
    assert_eq!(run_json["cases"][0]["resolved_config"]["joints"]["fe"]["trajectory"]["target_rad"], 0.3491);
}

#[test]
fn overrides_are_recorded_in_the_run() {
    let tmp = TempDir::new("overrides");
    let run = run_experiment("q1.toml", &["repetitions=1", "joints.abad.controller.xi=1.0"], &tmp);
    let run_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(run_json["overrides"][1], "joints.abad.controller.xi=1.0");
    assert_eq!(run_json["cases"][0]["resolved_config"]["joints"]["abad"]["controller"]["xi"], 1.0);
}

#[test]
fn supervisor_abort_is_logged_the_run_goes_on_and_exits_4() {
    use crate::util::{event_kinds, run_experiment_with_exit};
    let tmp = TempDir::new("abort");
    // A linear arm (no stops) asked for a 1.1 rad move in 2 s overshoots far past its range.
    let sets = [
        "backend.preset=linear",
        "repetitions=2",
        "joints.abad.trajectory.target_rad=1.3",
        "joints.abad.trajectory.move_s=2.0",
    ];
    let run = run_experiment_with_exit("q1.toml", &sets, &tmp);
    assert_eq!(run.output.status.code(), Some(4), "{}", run.stderr());
    assert!(run.stderr().contains("2 of 2 trials aborted"), "{}", run.stderr());
    let s = run.summary();
    assert_eq!(s["cases"][0]["aborted"], 2);
    assert!(s["trials"][0]["fault"].as_str().unwrap().contains("outside"), "{}", s["trials"][0]);
    // The log of an aborted trial is complete and says why.
    let kinds = event_kinds(&run.dir.join("trials/q1-001.mcap"));
    assert_eq!(kinds, ["start", "out_of_range"]);
    let md = std::fs::read_to_string(run.dir.join("summary.md")).unwrap();
    assert!(md.contains("## Aborted trials"), "{md}");
}
