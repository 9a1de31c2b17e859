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
    for file in ["summary.json", "summary.csv", "summary.parquet", "manifest.json"] {
        let read = |r: &crate::util::Run| std::fs::read(r.dir.join(file)).unwrap();
        assert_eq!(read(&serial), read(&parallel), "{file}");
    }
}

/// glibc picks its `sin` and `cos` by CPU (an ifunc): on x86-64 its FMA variant where the CPU
/// has FMA, else its SSE2 one, and the two differ in the last bit for some angles. With them,
/// harmonic-a's trials came out other bits on a CPU without FMA (the tunable below makes this
/// one such). The plant and the harmonic references now take libm's (pure Rust). Where the
/// tunable changes nothing (no FMA, or not glibc) the two runs are alike anyway, and this test
/// shows nothing there.
#[test]
fn regression_a_run_gives_the_same_bits_whichever_sin_the_system_libm_picks() {
    let tmp = TempDir::new("libm");
    let fma = run_experiment("harmonic-a.toml", &[] as &[&str], &tmp);
    let mut cmd = crate::util::experiment_command("harmonic-a.toml", &[] as &[&str], &tmp);
    let sse2 = crate::util::finished(cmd.env("GLIBC_TUNABLES", "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX").output().unwrap());
    assert!(sse2.output.status.success(), "{}", sse2.stderr());
    for file in ["summary.json", "summary.csv", "summary.parquet"] {
        let read = |r: &crate::util::Run| std::fs::read(r.dir.join(file)).unwrap();
        assert!(read(&fma) == read(&sse2), "{file} differs between glibc's FMA and SSE2 sin and cos");
    }
}
