use crate::util::{TempDir, run_experiment};

#[test]
fn same_seed_gives_a_bit_identical_summary_twice() {
    let tmp = TempDir::new("determinism");
    let a = run_experiment("q5.toml", &[] as &[&str], &tmp);
    let b = run_experiment("q5.toml", &[] as &[&str], &tmp);
    assert_ne!(a.dir, b.dir, "a second run must get its own folder");
    let read = |d: &std::path::Path| std::fs::read(d.join("summary.json")).unwrap();
    assert_eq!(read(&a.dir), read(&b.dir));
    assert_eq!(std::fs::read(a.dir.join("summary.csv")).unwrap(), std::fs::read(b.dir.join("summary.csv")).unwrap());
}

#[test]
fn another_seed_gives_other_numbers() {
    let tmp = TempDir::new("seed");
    let a = run_experiment("q1.toml", &["repetitions=2"], &tmp);
    let b = run_experiment("q1.toml", &["repetitions=2", "seed=7"], &tmp);
    assert_ne!(a.metric("q1", "abad", "mse_rad2"), b.metric("q1", "abad", "mse_rad2"));
}

/// Simulated trials run in parallel; one worker gives the same bytes as all of them.
#[test]
fn a_serial_run_gives_the_parallel_runs_summary_bit_for_bit() {
    let tmp = TempDir::new("serial");
    let parallel = run_experiment("q5.toml", &[] as &[&str], &tmp);
    let mut cmd = crate::util::experiment_command("q5.toml", &[] as &[&str], &tmp);
    let serial = crate::util::finished(cmd.args(["--jobs", "1"]).output().unwrap());
    assert!(serial.output.status.success(), "{}", serial.stderr());
    for file in ["summary.json", "summary.csv", "manifest.json"] {
        let read = |r: &crate::util::Run| std::fs::read(r.dir.join(file)).unwrap();
        assert_eq!(read(&serial), read(&parallel), "{file}");
    }
}
