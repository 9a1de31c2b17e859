//! What is made from the records: the summary tables and their renderers (`report`, and
//! `parquet` for summary.parquet), the plots and the report page (`plots`), CSV for MATLAB and
//! pandas (`export`), a joint's model
//! fitted from a log (`identify`), gains and poles for a model (`gains`), and a rig run's
//! truth from a recorded motion-capture take (`truth`).
//!
//! May use: `records`, `trial`, `experiment` and `storage`. Nothing here runs a trial.

pub(crate) mod export;
pub(crate) mod gains;
pub mod identify;
pub(crate) mod parquet;
pub(crate) mod plots;
pub(crate) mod report;
pub(crate) mod truth;
