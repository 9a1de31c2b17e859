//! The real rig: WitMotion IMUs and the serial pneumatic board.
//!
//! - `witmotion`, `firmata`, `line`: the wire protocols, each a plain codec with no I/O
//!   (the line protocol, with its heartbeat, is for custom firmware);
//! - `kinematics`: joint angles from the upper-arm IMU, calibrated at each trial's start;
//! - `imu`: one IMU read over a link, with the sensor-side checks of the supervisor
//!   (silence, frozen values, a closed or failing link, an implausible reading);
//! - `board`: the board trait, its two protocol drivers, and each protocol's board side as a
//!   state machine (with the line protocol's watchdog);
//! - `backend`: the Backend contract over an IMU link and a board; `config`: the file's
//!   `[backend.hardware]` section, and opening the rig from it;
//! - `detect`: listening to a sensor to learn what it sends, at which rate and baud (at
//!   every connect, and for `softtrack probe`);
//! - `probe`: what is on a serial port, found by asking without driving anything;
//! - `natnet`: OptiTrack Motive's streaming protocol over UDP, a client session and the
//!   server the emulator plays;
//! - `emulator`: the plant model behind the same bytes, with fault switches, and the parts'
//!   out-of-the-box behaviour (an Uno's reset, a factory WT901).

/// A read that found nothing in its timeout (a serial port's) or without blocking: not an
/// error, only "nothing yet".
pub(crate) fn nothing_yet(e: &std::io::Error) -> bool {
    use std::io::ErrorKind;
    matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted)
}

pub mod backend;
pub mod board;
pub mod config;
pub mod detect;
pub mod emulator;
pub mod firmata;
pub mod imu;
pub mod kinematics;
pub mod line;
pub mod mocap;
pub mod natnet;
pub mod probe;
pub mod take;
pub mod witmotion;
