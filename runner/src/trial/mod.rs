//! One trial: its loop over any Backend (`session`), the formula references it remembers
//! from the trial before (`references`), the safety checks on every sample and
//! the fault kinds (`supervisor`), which backend it runs on (`backends`, the sim/real swap),
//! the statistics of its trace (`metrics`), a sweep's trials stepped several at once in
//! vector lanes, each to its bits (`lanes`), and what a trial is and how it ended
//! (`identity`: spec, seed, file name, shard, outcome, and what the tables need to know of a
//! case).
//!
//! May use: `experiment` and `storage`. Nothing here writes a file: the loop hands each
//! cycle to its observers, and the records layer above decides what is kept.

pub mod backends;
pub(crate) mod identity;
pub(crate) mod lanes;
pub(crate) mod metrics;
pub(crate) mod references;
pub mod session;
pub(crate) mod supervisor;
