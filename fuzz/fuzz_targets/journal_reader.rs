//! The journal reader on any bytes: reading never panics; where it succeeds, the offsets of
//! the finished lines point at lines that read back to the same outcomes; and cutting off a
//! torn last line (what a resume does before it appends) changes nothing that reading saw.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softtrack::records::journal;

fuzz_target!(|data: &[u8]| {
    let Ok(replay) = journal::parse(data, "journal.jsonl") else { return };
    // The same, as a resume repairs it: up to the last newline.
    let whole = data.iter().rposition(|&b| b == b'\n').map_or(&data[..0], |end| &data[..=end]);
    let repaired = journal::parse(whole, "journal.jsonl").expect("the whole lines read as before");
    assert_eq!(replay.started, repaired.started);
    assert_eq!(replay.finished.len(), repaired.finished.len());
    for (trial, outcome) in &replay.finished {
        let line = serde_json::to_string(outcome).unwrap();
        assert_eq!(line, serde_json::to_string(&repaired.finished[trial]).unwrap());
    }
});
