//! The real rig: WitMotion IMUs and the serial pneumatic board.
//!
//! So far this crate holds the wire protocols, each a plain codec with no I/O: the
//! WitMotion standard protocol (`witmotion`) and Firmata (`firmata`). The serial backend, the board protocols and the
//! emulator build on them (issue 3).

pub mod firmata;
pub mod witmotion;
