//! The Firmata parser on any bytes, and the emulated StandardFirmata board on any host
//! bytes: no panic, the same messages however the bytes are split, every message encodes to
//! bytes that parse back to it, and the board's outputs stay within their ranges.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softtrack_hardware::board::{FirmataBoardState, Firmware, PinMap, ValvePin};
use softtrack_hardware::firmata::Parser;

fuzz_target!(|data: &[u8]| {
    let Some((&split, bytes)) = data.split_first() else { return };
    let whole = Parser::new().messages(bytes);
    let mut pieces = Parser::new();
    let mut found = Vec::new();
    let step = usize::from(split % 16) + 1;
    for chunk in bytes.chunks(step) {
        pieces.push(chunk, |m| found.push(m));
    }
    assert_eq!(whole, found, "split into {step}-byte reads");
    for m in &whole {
        assert_eq!(Parser::new().messages(&m.to_bytes()), [m.clone()], "round trip of {m:?}");
    }
    let pins = PinMap { pumps: vec![9, 10], valves: vec![ValvePin { pin: 7, vent_high: false }, ValvePin { pin: 8, vent_high: true }] };
    let mut board = FirmataBoardState::new(pins).without_reset();
    for chunk in bytes.chunks(step) {
        board.hear(chunk, std::time::Duration::ZERO);
        let out = board.outputs();
        assert!(out.pwm_percent.iter().all(|u| (0.0..=100.0).contains(u)), "{out:?}");
    }
});
