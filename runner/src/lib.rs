//! softtrack: declarative trajectory-tracking experiments on soft pneumatic actuators.
//!
//! One module per idea: `config` (file → plan), `trajectory`, `control` (GPI, PID),
//! `session` (the loop of one trial), `supervisor` (safety), `record` (MCAP), `metrics`,
//! `live` (`--live`), `report` (tables), `run` (a whole plan), `storage` (bounded reads, durable writes), `provenance`, `emulate` and `teach` (the rig
//! without and with hands), `cli`.

pub mod batch;
pub mod cli;
pub mod config;
pub mod control;
pub mod emulate;
pub mod gains;
pub mod heartbeat;
pub mod identify;
pub mod journal;
pub mod live;
pub mod logs;
pub mod messages;
pub mod metrics;
pub mod plots;
pub mod provenance;
pub mod record;
pub mod report;
pub mod run;
pub mod session;
pub mod storage;
pub mod supervisor;
pub mod teach;
pub mod trajectory;
