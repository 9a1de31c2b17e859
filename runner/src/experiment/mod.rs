//! What an experiment is, before anything runs: the file read into a checked [`config::Plan`]
//! (`config`), the controllers (`control`) and the desired trajectories (`trajectory`).
//!
//! May use: `storage`, and nothing else of the crate. Every layer above reads the plan;
//! nothing here knows that trials, logs or run folders exist.

pub mod config;
pub(crate) mod control;
pub mod trajectory;
