//! The experiment file as written: a close mirror of the TOML, checked only for shape (known
//! keys, types). Meaning and ranges are checked in `validate`, which turns this into a plan.

use serde::{Deserialize, Serialize};
use softtrack_plant::Preset;

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawExperiment {
    /// Names the results folder `results/<name>/`.
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub seed: u64,
    pub repetitions: u32,
    /// The driven actuators: `["abad"]`, `["fe"]` or `["abad", "fe"]`.
    pub actuators: Vec<String>,
    pub trial: RawTrial,
    pub backend: RawBackend,
    pub joints: RawJoints,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTrial {
    pub duration_s: f64,
    pub rate_hz: f64,
    pub steady_state_window: RawWindow,
    /// On a real-time backend: sensor samples the loop may skip (fall behind by) in one
    /// trial before it aborts. Default 5 % of the trial's cycles, at least 10.
    pub max_missed_cycles: Option<u64>,
    /// How the trial logs encode their messages: `cdr` (the ROS 2 profile) or `json`.
    #[serde(default)]
    pub log_encoding: LogEncoding,
}

/// A trial log's message encoding; one per file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LogEncoding {
    /// The MCAP ROS 2 profile: CDR messages, ros2msg schemas.
    #[default]
    Cdr,
    /// JSON messages with JSON Schemas, for reading a log as text.
    Json,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawWindow {
    pub start_s: f64,
    /// Defaults to the end of the trial.
    pub end_s: Option<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    Plant,
    Hardware,
    Plugin,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawBackend {
    pub kind: BackendKind,
    /// For `plant`: which defaults the model starts from.
    pub preset: Option<Preset>,
    /// For `plant`: overrides of any model parameter, checked against the preset's fields.
    pub plant: Option<toml::Table>,
    /// For `hardware`: ports, board protocol and pins, IMU mapping.
    pub hardware: Option<toml::Table>,
    /// For `plugin`: the shared library, relative to the file that names it.
    pub path: Option<String>,
    /// For `plugin`: handed to the plugin's create as TOML text, unread by softtrack.
    pub config: Option<toml::Table>,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawJoints {
    pub abad: Option<RawJoint>,
    pub fe: Option<RawJoint>,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawJoint {
    /// The identified model `γ0 / (s² + γ1 s + γ2)`, PWM percent to rad.
    pub gamma0: f64,
    pub gamma1: f64,
    pub gamma2: f64,
    /// The joint range in rad.
    pub min_rad: f64,
    pub max_rad: f64,
    pub pwm_min: f64,
    pub pwm_max: f64,
    /// Where the joint is when a trial starts.
    pub initial_rad: f64,
    /// The supervisor aborts a trial when the measured angle leaves the range by more.
    pub abort_margin_rad: f64,
    pub controller: RawController,
    pub trajectory: Option<RawTrajectory>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    Gpi,
    Pid,
    /// No feedback: a pseudo-random binary PWM sequence, for identifying the plant.
    #[serde(rename = "open_loop")]
    OpenLoop,
}

/// Every controller's keys in one table; `validate` checks that only those of `kind` are set.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawController {
    pub kind: ControllerKind,
    // gpi
    pub xi: Option<f64>,
    pub wn_rad_per_s: Option<f64>,
    /// Explicit `[k0, k1, k2, k3]` instead of (xi, wn_rad_per_s).
    pub k: Option<Vec<f64>>,
    // pid
    pub kp: Option<f64>,
    pub ki: Option<f64>,
    pub kd: Option<f64>,
    pub derivative_filter_rad_per_s: Option<f64>,
    /// Whether the PID adds the model feedforward u_d too (default false: a plain PID).
    pub feedforward: Option<bool>,
    // both
    /// The anti-windup observer pole in rad/s; 0 turns anti-windup off.
    pub anti_windup_rad_per_s: Option<f64>,
    // open_loop
    pub low_percent: Option<f64>,
    pub high_percent: Option<f64>,
    pub bit_s: Option<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryKind {
    Quintic,
    Harmonic,
    Recorded,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RawOutOfRange {
    Reject,
    Clamp,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTrajectory {
    pub kind: TrajectoryKind,
    pub out_of_range: Option<RawOutOfRange>,
    // quintic
    /// Defaults to the joint's `initial_rad`.
    pub start_rad: Option<f64>,
    pub target_rad: Option<f64>,
    pub delay_s: Option<f64>,
    pub move_s: Option<f64>,
    // harmonic
    pub amplitude_rad: Option<f64>,
    pub frequency_rad_per_s: Option<f64>,
    pub phase_rad: Option<f64>,
    // recorded
    /// CSV relative to the experiment file.
    pub file: Option<String>,
    /// The column prefix in the CSV; defaults to the joint's key.
    pub column: Option<String>,
    pub smoothing_s: Option<f64>,
}
