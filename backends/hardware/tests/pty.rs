//! The transport the emulator will use: a pseudo-terminal pair, opened by path from the
//! host side the way a real serial port is. WitMotion frames written on the master come out
//! of the slave intact, and board bytes go the other way.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};
use softtrack_hardware::board::{FirmataBoardState, Firmware, PinMap, ValvePin};
use softtrack_hardware::firmata::{Message, PinMode};
use softtrack_hardware::witmotion::{Frame, Parser};

fn read_until(port: &mut TTYPort, want: usize, deadline: Duration) -> Vec<u8> {
    let start = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    while got.len() < want && start.elapsed() < deadline {
        match port.read(&mut buf) {
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => panic!("read: {e}"),
        }
    }
    got
}

#[test]
fn imu_frames_and_board_bytes_cross_a_pseudo_terminal() {
    let (mut emulator_side, slave) = TTYPort::pair().expect("a pseudo-terminal pair");
    let path = slave.name().expect("the slave has a path");
    // The host opens the port by its path, as it would /dev/ttyUSB0.
    let mut host =
        serialport::new(&path, 115_200).timeout(Duration::from_millis(20)).open_native().expect("open by path");
    drop(slave);
    emulator_side.set_timeout(Duration::from_millis(20)).unwrap();

    let frames: Vec<Frame> = (0..50).map(|k| Frame::Angle { deg: [k as f64, -(k as f64), 0.5], extra: 0 }).collect();
    let bytes: Vec<u8> = frames.iter().flat_map(Frame::encode).collect();
    emulator_side.write_all(&bytes).unwrap();
    let got = read_until(&mut host, bytes.len(), Duration::from_secs(5));
    let parsed = Parser::new().frames(&got);
    assert_eq!(parsed.len(), frames.len());
    assert_eq!(
        parsed.iter().map(Frame::encode).collect::<Vec<_>>(),
        frames.iter().map(Frame::encode).collect::<Vec<_>>()
    );

    // Board bytes go the other way, as sent.
    let pins = PinMap { pumps: vec![9], valves: vec![ValvePin { pin: 7, vent_high: false }] };
    let mut sent = Message::SetPinMode { pin: 9, mode: PinMode::Pwm as u8 }.to_bytes();
    Message::Analog { pin: 9, value: 0 }.encode(&mut sent);
    host.write_all(&sent).unwrap();
    let got = read_until(&mut emulator_side, sent.len(), Duration::from_secs(5));
    assert_eq!(got, sent);
    let mut state = FirmataBoardState::new(pins).without_reset();
    state.hear(&got, Duration::ZERO);
    assert!(state.outputs().is_safe());
}
