//! The real rig: WitMotion IMUs and the serial pneumatic board.
//!
//! So far this crate holds the wire protocols, each a plain codec with no I/O: the
//! WitMotion standard protocol (`witmotion`), Firmata (`firmata`) and the softtrack line
//! protocol with its heartbeat, for custom firmware (`line`); and the joint angles from the
//! upper-arm IMU (`kinematics`); the board trait with its two protocols, host and board side
//! (`board`); and the emulator's I/O-free parts, the IMU frames for given joint angles and
//! the injected faults (`emulator`); and one IMU read over a link, with the sensor-side
//! checks of the supervisor: silence, frozen values, a closed or failing link (`imu`). The serial backend, the paced loop and the emulator's
//! pseudo-terminal loop build on them (issue 3).

pub mod board;
pub mod emulator;
pub mod firmata;
pub mod imu;
pub mod kinematics;
pub mod line;
pub mod witmotion;
