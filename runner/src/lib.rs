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
pub mod batch;
pub mod cli;
pub mod commands;
pub mod config;
pub mod control;
pub mod emulate;
pub mod exit;
pub mod finish;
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
pub mod run_json;
pub mod session;
pub mod storage;
pub mod supervisor;
pub mod teach;
pub mod trajectory;
pub mod trial;
