//! Whole `softtrack` processes, as a user starts them, timed from outside (process start,
//! config, run folder, trials, syncs, tables, plots):
//! - `processes/q8`: `softtrack run experiments/q8.toml`, one small run (8 trials), where the
//!   fixed cost of a run shows;
//! - `processes/q1_to_q8`: q1..q8 as eight `softtrack run` processes one after the other,
//!   with full logs, as a user reproduces the end-point table.

use std::path::{Path, PathBuf};
use std::process::Command;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Run `softtrack run <experiment> --quiet` into `results`.
fn run(experiment: &str, results: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_softtrack"))
        .current_dir(root())
        .args(["run", "--quiet", "--results"])
        .arg(results)
        .arg(format!("experiments/{experiment}"))
        .output()
        .expect("softtrack runs");
    assert!(out.status.success(), "{experiment}: {}", String::from_utf8_lossy(&out.stderr));
}

fn processes(c: &mut Criterion) {
    let results = std::env::temp_dir().join(format!("softtrack-bench-processes-{}", std::process::id()));
    let mut group = c.benchmark_group("processes");
    group.sample_size(20);
    // The results of the iteration before are removed outside the timing.
    let empty = || {
        let _ = std::fs::remove_dir_all(&results);
    };
    group.bench_function("q8", |b| b.iter_batched(empty, |()| run("q8.toml", &results), BatchSize::PerIteration));
    group.sample_size(10);
    group.bench_function("q1_to_q8", |b| {
        b.iter_batched(
            empty,
            |()| {
                for q in 1..=8 {
                    run(&format!("q{q}.toml"), &results);
                }
            },
            BatchSize::PerIteration,
        )
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&results);
}

criterion_group!(benches, processes);
criterion_main!(benches);
