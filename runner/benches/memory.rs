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
//! - `killed`: the wide sweep through the binary, once whole, then SIGKILLed at a random
//!   instant, resumed, SIGKILLed again and resumed to the end; its tables must be the whole
//!   run's, byte for byte (the bench fails if not).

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
    let (trials, cases) = (plan.trials(), plan.cases.len());
    let start = std::time::Instant::now();
    let out = softtrack::running::run::run(plan, &opts, &softtrack::records::provenance::Provenance::now()).unwrap();
    let ran = start.elapsed();
    assert_eq!(out.aborted(), 0);
    let peak =
        peak_kib().map_or("unknown (no /proc/self/status)".to_string(), |k| format!("{:.1} MiB", k as f64 / 1024.0));
    println!(
        "{kind:>5} sweep of {:>6} trials ({} cases): planned in {:.2} s, ran in {:.2} s, peak resident memory {peak}, \
         run folder {:.1} MB",
        trials,
        cases,
        planned.as_secs_f64(),
        ran.as_secs_f64(),
        bytes_under(&out.run_dir) as f64 / 1e6,
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A random fraction in [from, to): from the clock, which is what "at random" needs here.
fn fraction(from: f64, to: f64) -> f64 {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
    from + (to - from) * f64::from(nanos % 1_000_000) / 1e6
}

fn finished(run_dir: &Path) -> usize {
    let journal = std::fs::read_to_string(run_dir.join("journal.jsonl")).unwrap_or_default();
    journal.lines().filter(|l| l.contains(r#""state":"finished""#)).count()
}

/// The one run folder under `results`, once there is one.
fn only_run(results: &Path) -> Option<std::path::PathBuf> {
    let experiment = std::fs::read_dir(results).ok()?.next()?.ok()?.path();
    Some(std::fs::read_dir(experiment).ok()?.next()?.ok()?.path())
}

/// Start `args` of the binary, wait until the run folder under `results` has more than
/// `before` trials finished, then `extra` more, and SIGKILL it: a kill while it runs trials.
fn killed_while_running(args: &[&std::ffi::OsStr], results: &Path, before: usize, extra: std::time::Duration) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_softtrack")).args(args).spawn().unwrap();
    while only_run(results).is_none_or(|d| finished(&d) <= before) {
        assert!(child.try_wait().unwrap().is_none(), "softtrack {args:?} ended before it finished a trial");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::thread::sleep(extra);
    assert!(child.try_wait().unwrap().is_none(), "softtrack {args:?} ended before its kill");
    child.kill().unwrap();
    child.wait().unwrap();
}

fn run_args<'a>(results: &'a Path, file: &'a Path) -> [&'a std::ffi::OsStr; 5] {
    ["run".as_ref(), "--quiet".as_ref(), "--results".as_ref(), results.as_os_str(), file.as_os_str()]
}

fn killed_twice() {
    let dir = std::env::temp_dir().join(format!("softtrack-memory-bench-killed-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = sweep_file(&dir, "wide");
    let (whole_results, results) = (dir.join("whole"), dir.join("killed"));
    let start = std::time::Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_softtrack")).args(run_args(&whole_results, &file)).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let whole = start.elapsed();
    let (first, second) = (whole.mul_f64(fraction(0.1, 0.4)), whole.mul_f64(fraction(0.02, 0.1)));
    killed_while_running(&run_args(&results, &file), &results, 0, first);
    let run_dir = only_run(&results).unwrap();
    let after_first = finished(&run_dir);
    let resume = ["resume".as_ref(), "--quiet".as_ref(), run_dir.as_os_str()];
    killed_while_running(&resume, &results, after_first, second);
    let after_second = finished(&run_dir);
    let status =
        Command::new(env!("CARGO_BIN_EXE_softtrack")).args(resume).stdout(std::process::Stdio::null()).status();
    assert!(status.unwrap().success());
    let whole_dir = only_run(&whole_results).unwrap();
    for table in ["summary.csv", "summary.json", "summary.md", "manifest.json", "report.md"] {
        let read = |d: &Path| std::fs::read(d.join(table)).unwrap();
        assert!(read(&run_dir) == read(&whole_dir), "{table} of the run killed twice differs from the whole run's");
    }
    println!(
        "wide sweep run whole in {:.2} s; killed {:.2} s after its first trial ({after_first} finished), resumed and \
         killed {:.2} s after the resume's first trial ({after_second}), resumed: summary.csv, summary.json, \
         summary.md, manifest.json and report.md are the whole run's, byte for byte",
        whole.as_secs_f64(),
        first.as_secs_f64(),
        second.as_secs_f64(),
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
    killed_twice();
}
