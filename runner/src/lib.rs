//! softtrack: declarative trajectory-tracking experiments on soft pneumatic actuators.
//!
//! One folder per layer, each module doc saying what it owns and which layers it may use;
//! a layer uses only the layers below it (tests/e2e/layers.rs checks every import). Bottom up:
//!
//! | layer | owns |
//! |---|---|
//! | `storage` | bounded reads and durable writes of every file |
//! | [`experiment`] | the file into a checked plan, the controllers, the trajectories |
//! | [`trial`] | one trial's loop, its safety checks, its backend, its statistics and outcome |
//! | [`records`] | the run folder's formats (logs, journal, run.json, heartbeat) and `--live` |
//! | [`analysis`] | tables, plots, CSV export, identification, gains |
//! | [`running`] | whole runs: run, resume and merge, the folder's tables and plots, teach, emulate, exit codes |
//! | [`cli`] | the arguments, one module per subcommand, the dispatch |
//!
//! The modules that the tests, benches and fuzz targets do not use are `pub(crate)`.

pub mod analysis;
pub mod cli;
pub mod experiment;
pub mod records;
pub mod running;
pub(crate) mod storage;
pub mod trial;
