//! End-to-end tests of the softtrack binary.

mod util;

mod book;
mod cli;
mod determinism;
mod export;
mod findings;
mod firmware;
mod hardware;
mod identify;
mod interrupt;
mod layers;
mod live;
mod logging;
mod mcap_logs;
mod mocap;
mod plugin;
mod protocol;
mod provenance;
mod reference;
mod report;
mod resume;
mod rig_faults;
mod robots;
mod schema;
mod storage;
mod teach;
mod tracking;
