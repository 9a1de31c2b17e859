//! Reading a trial log back (what `report` and `identify` do) on any bytes, and on a real
//! log with bytes flipped or cut off: an error or a log, never a panic.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

/// A real trial log of q1, 50 ms of it (five cycles: the header, schemas, channels,
/// metadata, chunks, indexes and summary of a full log, small enough to mutate fast).
fn real_log() -> &'static [u8] {
    static LOG: OnceLock<Vec<u8>> = OnceLock::new();
    LOG.get_or_init(|| {
        let q1 = concat!(env!("CARGO_MANIFEST_DIR"), "/../experiments/q1.toml");
        let sets: Vec<String> =
            ["repetitions=1", "trial.duration_s=0.05", "trial.steady_state_window.start_s=0.02"].map(String::from).to_vec();
        let plan = softtrack::experiment::config::load(std::path::Path::new(q1), &sets).unwrap();
        let out = std::env::temp_dir().join(format!("softtrack-fuzz-mcap-{}", std::process::id()));
        let run = softtrack::running::run::run(plan, &softtrack::running::run::RunOptions::new(&out), &softtrack::records::provenance::Provenance::now())
            .unwrap();
        let bytes = std::fs::read(run.run_dir.join("trials/q1-001.mcap")).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        bytes
    })
}

fuzz_target!(|data: &[u8]| {
    let _ = softtrack::records::logs::parse(data, "fuzz.mcap");
    // The real log, mutated where the input says: flip the bytes it names, cut where it ends.
    let mut log = real_log().to_vec();
    for pair in data.chunks_exact(4) {
        let at = u32::from_le_bytes([pair[0], pair[1], pair[2], 0]) as usize % log.len();
        log[at] ^= pair[3] | 1;
    }
    if let Some(&last) = data.last() {
        if last & 1 == 1 {
            log.truncate(log.len() * usize::from(last) / 256);
        }
    }
    let _ = softtrack::records::logs::parse(&log, "fuzz.mcap");
});
