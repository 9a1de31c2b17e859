//! What sweeps cost as they grow (`cargo bench --bench memory`): each runs in a child process
//! of its own (this binary again), so each peak is that run's alone: the kernel's high-water
//! mark of resident memory (VmHWM), Linux only. Each prints its trials, the time to plan them
//! (load and validate every case), the time to run them (journal, tables, plots and report
//! included), the peak, and the size of the run folder.
//!
//! - `short`: q1 over a 10 × 10 grid of ωn × ξ, 2 s trials, 1 or 100 repetitions: the same 100
//!   cases, 100 times the trials, MCAP logs, journal, tables and plots as any run.
//! - `wide`: q5 (both joints, 30 s at 100 Hz, the paper's length) over 100 × 10 × 10 gains
//!   of AB/AD's ωn and ξ and F/E's ωn, one trial each, `trial.log = "none"`: 10⁴ cases, the
//!   gain sweep a user runs before touching the rig, on every core.

use std::path::Path;
use std::process::Command;

const CHILD: &str = "SOFTTRACK_MEMORY_BENCH";

fn values(n: usize, from: f64, to: f64) -> String {
    let step = (to - from) / (n - 1) as f64;
    (0..n).map(|i| format!("{:.4}", from + step * i as f64)).collect::<Vec<_>>().join(", ")
}

fn sweep_file(dir: &Path, kind: &str) -> std::path::PathBuf {
    let experiments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let text = match kind {
        "short" => format!(
            r#"extends = "{}"
name = "memory-sweep"
[trial]
duration_s = 2.0
steady_state_window = {{ start_s = 1.5 }}
[joints.abad.trajectory]
move_s = 1.0
[sweep.grid]
"joints.abad.controller.wn_rad_per_s" = [{}]
"joints.abad.controller.xi" = [{}]
"#,
            experiments.join("q1.toml").display(),
            values(10, 4.0, 8.5),
            values(10, 0.6, 1.05),
        ),
        _ => format!(
            r#"extends = "{}"
name = "wide-sweep"
repetitions = 1
[trial]
log = "none"
[sweep.grid]
"joints.abad.controller.wn_rad_per_s" = [{}]
"joints.abad.controller.xi" = [{}]
"joints.fe.controller.wn_rad_per_s" = [{}]
"#,
            experiments.join("q5.toml").display(),
            values(100, 4.0, 8.0),
            values(10, 0.6, 1.1),
            values(10, 8.0, 12.0),
        ),
    };
    let path = dir.join(format!("{kind}-sweep.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn peak_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn bytes_under(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() { bytes_under(&e.path()) } else { e.metadata().unwrap().len() }
        })
        .sum()
}

fn child(which: &str) {
    let (kind, repetitions) = which.split_once(':').unwrap();
    let dir = std::env::temp_dir().join(format!("softtrack-memory-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sets: Vec<String> = repetitions.parse::<u32>().ok().map(|r| format!("repetitions={r}")).into_iter().collect();
    let start = std::time::Instant::now();
    let plan = softtrack::experiment::config::load(&sweep_file(&dir, kind), &sets).unwrap();
    let planned = start.elapsed();
    let opts = softtrack::running::run::RunOptions::new(dir.join("results"));
    let start = std::time::Instant::now();
    let out = softtrack::running::run::run(&plan, &opts, &softtrack::records::provenance::Provenance::now()).unwrap();
    let ran = start.elapsed();
    assert_eq!(out.aborted(), 0);
    let peak =
        peak_kib().map_or("unknown (no /proc/self/status)".to_string(), |k| format!("{:.1} MiB", k as f64 / 1024.0));
    println!(
        "{kind:>5} sweep of {:>6} trials ({} cases): planned in {:.2} s, ran in {:.2} s, peak resident memory {peak}, \
         run folder {:.1} MB",
        plan.trials(),
        plan.cases.len(),
        planned.as_secs_f64(),
        ran.as_secs_f64(),
        bytes_under(&out.run_dir) as f64 / 1e6,
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

fn main() {
    if let Ok(which) = std::env::var(CHILD) {
        return child(&which);
    }
    // `cargo test --benches` runs this with no `--bench`: nothing to measure then.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    for which in ["short:1", "short:100", "wide:-"] {
        let status = Command::new(std::env::current_exe().unwrap()).env(CHILD, which).status().unwrap();
        assert!(status.success());
    }
}
