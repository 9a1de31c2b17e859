//! Whole runs: a plan into a new run folder (`run`), runs that outlive one process (`batch`:
//! resume and merge), the tail every folder ends with (`finish`: tables, plots, report page),
//! a demonstration recorded on the rig (`teach`), the rig's bytes from the plant (`emulate`),
//! and the exit code each of these ends with (`exit`).
//!
//! May use: `analysis`, `records`, `trial`, `experiment` and `storage`; never the command
//! line above it.

pub(crate) mod batch;
pub(crate) mod emulate;
pub mod exit;
pub(crate) mod finish;
pub mod run;
pub(crate) mod teach;
