//! The line protocol on any bytes: the line splitter must find the same lines however the
//! bytes are split; every line either fails to parse or parses to a message that encodes and
//! encodes to a line that parses and encodes to itself, in both directions; and the emulated board, fed any host bytes at
//! any times, never panics and keeps its outputs within range.
#![no_main]

use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use softtrack_hardware::board::LineBoardState;
use softtrack_hardware::line::{BoardLine, HostLine, LineSplitter};

fuzz_target!(|data: &[u8]| {
    let Some((&split, bytes)) = data.split_first() else { return };
    let step = usize::from(split % 16) + 1;
    let mut whole = Vec::new();
    LineSplitter::default().push(bytes, |l| whole.push(l.to_string()));
    let mut pieces = LineSplitter::default();
    let mut found = Vec::new();
    for chunk in bytes.chunks(step) {
        pieces.push(chunk, |l| found.push(l.to_string()));
    }
    assert_eq!(whole, found, "split into {step}-byte reads");
    for line in &whole {
        // Encoding rounds (PWM to one decimal), so the check is that an encoded line parses
        // and encodes to itself.
        if let Ok(m) = HostLine::parse(line) {
            let encoded = m.encode();
            let again = HostLine::parse(encoded.trim_end()).unwrap_or_else(|e| panic!("{line:?} -> {encoded:?}: {e}"));
            assert_eq!(again.encode(), encoded, "host line {line:?}");
        }
        if let Ok(m) = BoardLine::parse(line) {
            let encoded = m.encode();
            let again = BoardLine::parse(encoded.trim_end()).unwrap_or_else(|e| panic!("{line:?} -> {encoded:?}: {e}"));
            assert_eq!(again.encode(), encoded, "board line {line:?}");
        }
    }
    let mut board = LineBoardState::new(2, 2).without_reset();
    for (k, chunk) in bytes.chunks(step).enumerate() {
        let now = Duration::from_millis(7 * k as u64);
        board.receive(chunk, now);
        board.tick(now);
        assert!(board.outputs().pwm_percent.iter().all(|u| (0.0..=100.0).contains(u)), "{:?}", board.outputs());
    }
});
