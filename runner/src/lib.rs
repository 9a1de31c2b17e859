//! softtrack: declarative trajectory-tracking experiments on soft pneumatic actuators.
//!
//! One module per idea, each importing only modules below it (tests/e2e/layers.rs checks),
//! roughly bottom up: `storage` (bounded reads, durable writes), `config` (file → plan),
//! `trajectory`, `control` (GPI, PID), `supervisor` (safety, fault kinds), `metrics`,
//! `session` (the loop of one trial), `backends` (which Backend a trial runs on: the sim/real
//! swap), `trial` (a trial's identity, seed and outcome),
//! `messages` (the log's message types and encodings), `record` and `logs` (writing and
//! reading the MCAP), `live` (`--live`), `journal`, `heartbeat`, `provenance`, `run_json`,
//! `report` (tables), `plots`, `finish` (a folder's tables and plots), `run` (a whole plan),
//! `batch` (resume, merge), `gains`, `identify`, `emulate` and `teach` (the rig without and
//! with hands), `exit` (the exit codes), `args`, `commands` (one per subcommand) and `cli`
//! (dispatch and the error printer). The modules the tests, benches and fuzz targets do not
//! use are private.

pub mod args;
pub mod backends;
mod batch;
pub mod cli;
mod commands;
pub mod config;
mod control;
mod emulate;
pub mod exit;
mod export;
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
