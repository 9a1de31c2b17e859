//! Peak memory of a sweep of 100 trials and of one of 10 000 (`cargo bench --bench memory`).
//! Each size runs in a child process of its own (this binary again), so each peak is that
//! run's alone: the kernel's high-water mark of resident memory (VmHWM), Linux only.
//!
//! The sweep is q1 over a 10 × 10 grid of ωn × ξ, 2 s trials, with 1 or 100 repetitions: the
//! same 100 cases, 100 times the trials, MCAP logs, journal, tables and plots as any run.

use std::path::Path;
use std::process::Command;

const CHILD: &str = "SOFTTRACK_MEMORY_BENCH_REPETITIONS";

fn sweep_file(dir: &Path) -> std::path::PathBuf {
    let q1 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/q1.toml");
    let text = format!(
        r#"extends = "{}"
name = "memory-sweep"
[trial]
duration_s = 2.0
steady_state_window = {{ start_s = 1.5 }}
[joints.abad.trajectory]
move_s = 1.0
[sweep.grid]
"joints.abad.controller.wn_rad_per_s" = [4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 8.5]
"joints.abad.controller.xi" = [0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05]
"#,
        q1.display()
    );
    let path = dir.join("memory-sweep.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn peak_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn child(repetitions: &str) {
    let dir = std::env::temp_dir().join(format!("softtrack-memory-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plan = softtrack::experiment::config::load(&sweep_file(&dir), &[format!("repetitions={repetitions}")]).unwrap();
    let opts = softtrack::running::run::RunOptions::new(dir.join("results"));
    let start = std::time::Instant::now();
    let out = softtrack::running::run::run(&plan, &opts, &softtrack::records::provenance::Provenance::now()).unwrap();
    let elapsed = start.elapsed();
    assert_eq!(out.aborted(), 0);
    let peak =
        peak_kib().map_or("unknown (no /proc/self/status)".to_string(), |k| format!("{:.1} MiB", k as f64 / 1024.0));
    println!("sweep of {:>6} trials: peak resident memory {peak}, {:.2} s", plan.trials(), elapsed.as_secs_f64());
    std::fs::remove_dir_all(&dir).unwrap();
}

fn main() {
    if let Ok(repetitions) = std::env::var(CHILD) {
        return child(&repetitions);
    }
    // `cargo test --benches` runs this with no `--bench`: nothing to measure then.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    for repetitions in ["1", "100"] {
        let status = Command::new(std::env::current_exe().unwrap()).env(CHILD, repetitions).status().unwrap();
        assert!(status.success());
    }
}
