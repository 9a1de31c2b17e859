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
//! - `large`: the wide sweep with ten times the points, 100 × 100 × 10 (10⁵ cases), through
//!   the binary as a user runs it, with `--jobs` the machine's cores: its wall time, its peak
//!   (the kernel's `ru_maxrss` of the process), and its folder, each beside the limit a sweep
//!   of that size is held to (20 s on two cores, 64 MiB, 100 MB), and whether it is met.
//!   Then it is SIGKILLed at a random instant, resumed, SIGKILLed again and resumed to the
//!   end; its tables must be the whole run's, byte for byte (the bench fails if not), and the
//!   last resume's time and peak are printed too. The tables compared are summary.csv,
//!   summary.json, summary.md, summary.parquet, manifest.json and report.md.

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
name = "{kind}-sweep"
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
            values(if kind == "large" { 100 } else { 10 }, 0.6, 1.1),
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

/// The `finished` lines in the run's journal, read a line at a time. This process must stay
/// small: a child spawned from it starts its peak from this process's (Linux counts the
/// memory shared until the child's `exec` in the child's `ru_maxrss`), and at 10⁵ trials the
/// journal is 200 MB.
fn finished(run_dir: &Path) -> usize {
    use std::io::BufRead;
    let Ok(journal) = std::fs::File::open(run_dir.join("journal.jsonl")) else { return 0 };
    std::io::BufReader::new(journal)
        .split(b'\n')
        .map_while(Result::ok)
        .filter(|l| l.windows(18).any(|w| w == br#""state":"finished""#))
        .count()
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

/// Run the binary with `args` to its end: whether it succeeded, its wall time, and its peak
/// resident memory in KiB (its `ru_maxrss`, from `wait4`: the child's own, not this process's).
fn measured(args: &[&std::ffi::OsStr]) -> (bool, std::time::Duration, u64) {
    let start = std::time::Instant::now();
    let child =
        Command::new(env!("CARGO_BIN_EXE_softtrack")).args(args).stdout(std::process::Stdio::null()).spawn().unwrap();
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    let (mut status, mut usage) = (0, unsafe { std::mem::zeroed::<libc::rusage>() });
    // SAFETY: `pid` is this process's unwaited child; `status` and `usage` are ours to write.
    let waited = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(waited, pid, "wait4: {}", std::io::Error::last_os_error());
    let succeeded = libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0;
    (succeeded, start.elapsed(), u64::try_from(usage.ru_maxrss).unwrap_or(0))
}

/// `value` beside `limit`, and whether it is within it.
fn against(value: f64, unit: &str, limit: f64) -> String {
    let met = if value < limit { "met" } else { "not met" };
    format!("{value:.1} {unit} (limit {limit} {unit}: {met})")
}

fn killed_twice() {
    let dir = std::env::temp_dir().join(format!("softtrack-memory-bench-killed-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = sweep_file(&dir, "large");
    let (whole_results, results) = (dir.join("whole"), dir.join("killed"));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()).to_string();
    let mut whole_args = run_args(&whole_results, &file).to_vec();
    whole_args.extend([std::ffi::OsStr::new("--jobs"), std::ffi::OsStr::new(&cores)]);
    let (succeeded, whole, peak) = measured(&whole_args);
    assert!(succeeded, "softtrack {whole_args:?} failed");
    let whole_dir = only_run(&whole_results).unwrap();
    println!(
        "large sweep of 10^5 trials, --jobs {cores}: wall {}, peak resident memory {}, run folder {}",
        against(whole.as_secs_f64(), "s", 20.0),
        against(peak as f64 / 1024.0, "MiB", 64.0),
        against(bytes_under(&whole_dir) as f64 / 1e6, "MB", 100.0),
    );
    let (first, second) = (whole.mul_f64(fraction(0.1, 0.4)), whole.mul_f64(fraction(0.02, 0.1)));
    killed_while_running(&run_args(&results, &file), &results, 0, first);
    let run_dir = only_run(&results).unwrap();
    let after_first = finished(&run_dir);
    let resume = ["resume".as_ref(), "--quiet".as_ref(), run_dir.as_os_str()];
    killed_while_running(&resume, &results, after_first, second);
    let after_second = finished(&run_dir);
    let (succeeded, resumed, resume_peak) = measured(&resume);
    assert!(succeeded, "softtrack {resume:?} failed");
    for table in ["summary.csv", "summary.json", "summary.md", "summary.parquet", "manifest.json", "report.md"] {
        let read = |d: &Path| std::fs::read(d.join(table)).unwrap();
        assert!(read(&run_dir) == read(&whole_dir), "{table} of the run killed twice differs from the whole run's");
    }
    println!(
        "large sweep killed {:.2} s after its first trial ({after_first} finished), resumed and killed {:.2} s after \
         the resume's first trial ({after_second}), resumed ({:.2} s, peak resident memory {:.1} MiB): summary.csv, \
         summary.json, summary.md, summary.parquet, manifest.json and report.md are the whole run's, byte for byte",
        first.as_secs_f64(),
        second.as_secs_f64(),
        resumed.as_secs_f64(),
        resume_peak as f64 / 1024.0,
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
