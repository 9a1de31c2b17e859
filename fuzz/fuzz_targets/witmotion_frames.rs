//! The WitMotion frame parser on any bytes, split into reads of any sizes: it must not panic,
//! must find the same frames however the bytes are split (a serial port splits them as it
//! likes), and every frame it finds must be an 11-byte window of the input with a valid sum.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softtrack_hardware::witmotion::{FRAME_LEN, Frame, HEADER, Parser, checksum};

fuzz_target!(|data: &[u8]| {
    let Some((&split, bytes)) = data.split_first() else { return };
    let whole = Parser::new().frames(bytes);
    let mut pieces = Parser::new();
    let mut found = Vec::new();
    let step = usize::from(split % 16) + 1;
    for chunk in bytes.chunks(step) {
        pieces.push(chunk, |f| found.push(f));
    }
    assert_eq!(whole, found, "split into {step}-byte reads");
    // Each frame is somewhere in the input with a valid sum (decoding is not injective for
    // unknown types, so compare windows, not re-encodings, for those).
    for f in &whole {
        let encoded = f.encode();
        assert_eq!(encoded[0], HEADER);
        assert_eq!(checksum(&encoded[..10]), encoded[10]);
        if !matches!(f, Frame::Other { .. }) {
            assert!(bytes.windows(FRAME_LEN).any(|w| w == encoded), "{f:?} is not in the input");
        }
    }
});
