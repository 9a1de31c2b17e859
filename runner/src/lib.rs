//! softtrack: declarative trajectory-tracking experiments on soft pneumatic actuators.
//!
//! One module per idea, each importing only modules below it (tests/e2e/layers.rs checks):
//! `config` (file → plan), `trajectory`, `control` (GPI, PID), `session` (the loop of one
//! trial), `supervisor` (safety), `metrics`, `trial` (a trial's identity, seed and outcome),
//! `messages` (the log's message types and encodings), `record` and `logs` (writing and
//! reading the MCAP), `live` (`--live`), `journal`, `heartbeat`, `provenance`, `report`
//! (tables), `plots`, `storage` (bounded reads, durable writes), `run` (a whole plan),
//! `batch` (resume, merge), `gains`, `identify`, `emulate` and `teach` (the rig without and
//! with hands), `exit` (the exit codes), `cli`.

pub mod args;
mod batch;
pub mod cli;
mod commands;
pub mod config;
mod control;
mod emulate;
pub mod exit;
mod finish;
mod gains;
pub mod heartbeat;
pub mod identify;
pub mod journal;
pub mod live;
pub mod logs;
pub mod messages;
mod metrics;
mod plots;
pub mod provenance;
pub mod record;
mod report;
pub mod run;
mod run_json;
pub mod session;
mod storage;
mod supervisor;
mod teach;
pub mod trajectory;
mod trial;
