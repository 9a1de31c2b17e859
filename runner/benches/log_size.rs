//! Bytes of log per trial (`cargo bench --bench log_size`): one 30 s two-joint trial (q5) and
//! the paper protocol's 110 trials, in each log encoding and chunk compression. Sizes, not times, so no criterion:
//! the same inputs give the same bytes on every machine.

use std::path::Path;

fn log_bytes(dir: &Path) -> (u64, usize) {
    let trials = std::fs::read_dir(dir.join("trials")).unwrap();
    let sizes: Vec<u64> = trials
        .map(|e| e.unwrap())
        .filter(|e| e.file_type().unwrap().is_file())
        .map(|e| e.metadata().unwrap().len())
        .collect();
    (sizes.iter().sum(), sizes.len())
}

fn main() {
    // `cargo test --benches` runs this with no `--bench`: nothing to measure then.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let experiments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let out = std::env::temp_dir().join(format!("softtrack-log-size-bench-{}", std::process::id()));
    let provenance = softtrack::records::provenance::Provenance::now();
    for (encoding, compression) in [("cdr", "zstd"), ("cdr", "lz4"), ("cdr", "none"), ("json", "none")] {
        for (file, extra) in [("q5.toml", Some("repetitions=1")), ("paper.toml", None)] {
            let mut sets =
                vec![format!("trial.log_encoding={encoding}"), format!("trial.log_compression={compression}")];
            sets.extend(extra.map(String::from));
            let plan = softtrack::experiment::config::load(&experiments.join(file), &sets).unwrap();
            let _ = std::fs::remove_dir_all(&out);
            let run = softtrack::running::run::run(plan, &softtrack::running::run::RunOptions::new(&out), &provenance)
                .unwrap();
            let (bytes, logs) = log_bytes(&run.run_dir);
            println!(
                "{encoding:>4} {compression:>4} {file:<10} {logs:>3} log(s): {bytes:>11} bytes, {:>9.0} bytes per trial",
                bytes as f64 / logs as f64
            );
        }
    }
    let _ = std::fs::remove_dir_all(&out);
}
