//! What a run leaves behind, each format read and written in one module: a trial's log
//! (`messages` the types and encodings, `record` the writer, `mcap_writer` the MCAP
//! container it writes in, `logs` the reader), the same messages served live to Foxglove (`live`) and to the ROS 2 graph (`ros2`, which also
//! receives references from it), `journal.jsonl` (`journal`), `run.json` (`run_json`), where
//! and by what a run ran (`provenance`), `heartbeat.json` (`heartbeat`), and the robot as URDF
//! (`urdf`).
//!
//! May use: `trial`, `experiment` and `storage`. Nothing here computes a table or decides
//! what runs next.

pub mod heartbeat;
pub mod journal;
pub mod live;
pub mod logs;
pub(crate) mod mcap_writer;
pub mod messages;
pub mod provenance;
pub mod record;
pub mod ros2;
pub(crate) mod run_json;
pub mod urdf;
