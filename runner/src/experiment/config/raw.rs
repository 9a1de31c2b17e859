//! The experiment file as written: a close mirror of the TOML, checked only for shape (known
//! keys, types). Meaning and ranges are checked in `validate`, which turns this into a plan.

use serde::{Deserialize, Serialize};
use softtrack_plant::Preset;

pub use crate::experiment::trajectory::TopicMessage;

#[derive(schemars::JsonSchema, Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawExperiment {
    /// Names the results folder `results/<name>/`.
    pub name: String,
    /// What the experiment is, for the tables and report.
    #[serde(default)]
    pub description: String,
    /// Every random draw of every trial derives from (seed, case, repetition).
    pub seed: u64,
    /// Trials of each case.
    #[schemars(range(min = 1))]
    pub repetitions: u32,
    /// The driven joints, by name; the others are simulated (or held vented) but not
    /// controlled. Default: every declared joint.
    pub actuators: Option<Vec<String>>,
    pub trial: RawTrial,
    pub backend: RawBackend,
    /// The robot: one table per joint, `[joints.<name>]`, in the order the log, the tables
    /// and the plots show them. A name is a letter, then letters, digits or `_`, at most 63
    /// characters.
    #[schemars(with = "Option<JointTables>")]
    pub joints: Option<toml::Table>,
    /// The ROS 2 node that `--ros2` (or a trajectory of kind `topic`) starts.
    pub ros2: Option<RawRos2>,
}

/// `[ros2]`: how softtrack appears in the ROS 2 graph.
#[derive(schemars::JsonSchema, Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRos2 {
    /// The DDS domain, 0 to 232; default `ROS_DOMAIN_ID`, else 0.
    #[schemars(range(min = 0, max = 232))]
    pub domain_id: Option<u32>,
    /// The node's name; default `softtrack`.
    pub node: Option<String>,
    /// The node's namespace, which its topics are under too; default `/`.
    pub namespace: Option<String>,
}

/// Joint tables by name (the loader reads them as a table, to keep the file's order, then
/// each as a [`RawJoint`]; this is the shape the schema shows).
#[derive(schemars::JsonSchema)]
#[schemars(extend("minProperties" = 1, "propertyNames" = { "pattern": "^[A-Za-z][A-Za-z0-9_]{0,62}$" }))]
#[allow(dead_code)]
struct JointTables(std::collections::BTreeMap<String, RawJoint>);

#[derive(schemars::JsonSchema, Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTrial {
    /// How long each trial runs, in s: at least two loop periods.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub duration_s: f64,
    /// The control loop's rate, in Hz.
    #[schemars(extend("exclusiveMinimum" = 0), range(max = 10000.0))]
    pub rate_hz: f64,
    /// The part of each trial the metrics are taken over.
    pub steady_state_window: RawWindow,
    /// On a real-time backend: sensor samples the loop may skip (fall behind by) in one
    /// trial before it aborts. Default 5 % of the trial's cycles, at least 10.
    pub max_missed_cycles: Option<u64>,
    /// How the trial logs encode their messages: `cdr` (the ROS 2 profile) or `json`.
    #[serde(default)]
    pub log_encoding: LogEncoding,
    /// How a log's chunks are compressed: `lz4`, `zstd` or `none`. Default for `cdr` logs:
    /// `zstd` on a rig (15 % smaller; the loop waits on the clock anyway), `lz4` on the plant
    /// and plugins (half zstd's CPU: it is most of a simulated run's cost after the loop).
    /// Default for `json` logs: `none`, so they stay greppable.
    pub log_compression: Option<LogCompression>,
    /// What each trial logs: `"full"` (every cycle; the default), `{ every = N }` (every N-th
    /// cycle, and every event) or `"none"` (no log: the metrics, the journal and the tables
    /// only). The metrics are computed from every cycle whichever it is.
    #[serde(default)]
    pub log: Logging,
}

/// What a trial logs (`trial.log`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Logging {
    /// Every cycle and event.
    #[default]
    Full,
    /// Cycles 0, N, 2N, … and every event.
    Every(u32),
    /// Nothing: no log file.
    None,
}

impl Logging {
    /// Every how many cycles one is logged, if any is.
    pub fn every(self) -> Option<u32> {
        match self {
            Logging::Full => Some(1),
            Logging::Every(n) => Some(n),
            Logging::None => None,
        }
    }
}

const LOGGING_EXPECTED: &str = "\"full\", \"none\" or { every = N } with N a whole number of cycles from 1";

impl<'de> Deserialize<'de> for Logging {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Logging, D::Error> {
        use serde::de::{self, Unexpected};
        struct Expected;
        impl<'de> de::Visitor<'de> for Expected {
            type Value = Logging;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(LOGGING_EXPECTED)
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<Logging, E> {
                match s {
                    "full" => Ok(Logging::Full),
                    "none" => Ok(Logging::None),
                    _ => Err(E::invalid_value(Unexpected::Str(s), &self)),
                }
            }
            fn visit_map<A: de::MapAccess<'de>>(self, mut map: A) -> Result<Logging, A::Error> {
                let mut every = None;
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "every" => every = Some(map.next_value::<i64>()?),
                        other => return Err(de::Error::unknown_field(other, &["every"])),
                    }
                }
                match every {
                    None => Err(de::Error::missing_field("every")),
                    Some(n) => match u32::try_from(n) {
                        Ok(n) if n >= 1 => Ok(Logging::Every(n)),
                        _ => Err(de::Error::invalid_value(Unexpected::Signed(n), &self)),
                    },
                }
            }
        }
        d.deserialize_any(Expected)
    }
}

impl Serialize for Logging {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        match self {
            Logging::Full => s.serialize_str("full"),
            Logging::None => s.serialize_str("none"),
            Logging::Every(n) => {
                let mut map = s.serialize_map(Some(1))?;
                map.serialize_entry("every", n)?;
                map.end()
            }
        }
    }
}

impl schemars::JsonSchema for Logging {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Logging".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "description": "What a trial logs.",
            "oneOf": [
                { "description": "Every cycle and event (\"full\"), or no log at all (\"none\").",
                  "enum": ["full", "none"] },
                { "description": "Every N-th cycle, and every event.",
                  "type": "object",
                  "properties": { "every": { "type": "integer", "minimum": 1, "maximum": 4294967295u32 } },
                  "required": ["every"],
                  "additionalProperties": false }
            ]
        })
    }
}

/// A trial log's message encoding; one per file.
#[derive(schemars::JsonSchema, Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LogEncoding {
    /// The MCAP ROS 2 profile: CDR messages, ros2msg schemas.
    #[default]
    Cdr,
    /// JSON messages with JSON Schemas, for reading a log as text.
    Json,
}

/// How a trial log's chunks are compressed, each on its own (MCAP's chunk compression).
#[derive(schemars::JsonSchema, Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LogCompression {
    /// Zstandard at level 1.
    Zstd,
    /// LZ4 frames.
    Lz4,
    /// Uncompressed.
    None,
}

#[derive(schemars::JsonSchema, Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawWindow {
    /// From this time into the trial, in s, before the trial's end.
    #[schemars(range(min = 0.0))]
    pub start_s: f64,
    /// Defaults to the end of the trial.
    pub end_s: Option<f64>,
}

#[derive(schemars::JsonSchema, Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    Plant,
    Hardware,
    Plugin,
}

#[derive(schemars::JsonSchema, Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawBackend {
    pub kind: BackendKind,
    /// For `plant`: which defaults the model starts from.
    pub preset: Option<Preset>,
    /// For `plant`: overrides of any model parameter, checked against the preset's fields.
    #[schemars(with = "Option<softtrack_plant::PlantParams>")]
    pub plant: Option<toml::Table>,
    /// For `hardware`: ports, board protocol and pins, IMU mapping.
    #[schemars(with = "Option<softtrack_hardware::config::HardwareConfig>")]
    pub hardware: Option<toml::Table>,
    /// For `plugin`: the shared library, relative to the file that names it.
    pub path: Option<String>,
    /// For `plugin`: handed to the plugin's create as TOML text, unread by softtrack.
    #[schemars(with = "Option<std::collections::BTreeMap<String, serde_json::Value>>")]
    pub config: Option<toml::Table>,
}

#[derive(schemars::JsonSchema, Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawJoint {
    /// The identified model `γ0 / (s² + γ1 s + γ2)`, PWM percent to rad: its gain γ0, in
    /// rad/(s²·%).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub gamma0: f64,
    /// The model's γ1, in 1/s.
    pub gamma1: f64,
    /// The model's γ2, in 1/s².
    pub gamma2: f64,
    /// The joint range's lower end, in rad.
    pub min_rad: f64,
    /// The joint range's upper end, in rad, above `min_rad`.
    pub max_rad: f64,
    /// The lowest PWM duty the controller may send, in percent.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub pwm_min: f64,
    /// The highest PWM duty the controller may send, in percent, above `pwm_min`.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub pwm_max: f64,
    /// Where the joint is when a trial starts.
    pub initial_rad: f64,
    /// The supervisor aborts a trial when the measured angle leaves the range by more, in rad.
    #[schemars(range(min = 0.0))]
    pub abort_margin_rad: f64,
    pub controller: RawController,
    pub trajectory: Option<RawTrajectory>,
}

#[derive(schemars::JsonSchema, Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    Gpi,
    Pid,
    /// No feedback: a pseudo-random binary PWM sequence, for identifying the plant.
    #[serde(rename = "open_loop")]
    OpenLoop,
}

impl ControllerKind {
    pub(crate) const ALL: [ControllerKind; 3] = [ControllerKind::Gpi, ControllerKind::Pid, ControllerKind::OpenLoop];

    /// The keys a controller of this kind takes: `validate` refuses the others, and the
    /// schema gives each kind its own branch of them.
    pub(crate) fn keys(self) -> &'static [&'static str] {
        match self {
            ControllerKind::Gpi => &["kind", "xi", "wn_rad_per_s", "k", "anti_windup_rad_per_s"],
            ControllerKind::Pid => {
                &["kind", "kp", "ki", "kd", "derivative_filter_rad_per_s", "feedforward", "anti_windup_rad_per_s"]
            }
            ControllerKind::OpenLoop => &["kind", "low_percent", "high_percent", "bit_s"],
        }
    }

    pub(crate) fn name(self) -> &'static str {
        match self {
            ControllerKind::Gpi => "gpi",
            ControllerKind::Pid => "pid",
            ControllerKind::OpenLoop => "open_loop",
        }
    }
}

/// Every controller's keys in one table; `validate` checks that only those of `kind` are set.
#[derive(schemars::JsonSchema, Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawController {
    pub kind: ControllerKind,
    // gpi
    /// GPI: the damping ratio ξ of the double closed-loop pole pair.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub xi: Option<f64>,
    /// GPI: the natural frequency ωn of the double pole pair, in rad/s.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub wn_rad_per_s: Option<f64>,
    /// Explicit `[k0, k1, k2, k3]` instead of (xi, wn_rad_per_s).
    pub k: Option<Vec<f64>>,
    // pid
    /// PID: the proportional gain, in %/rad.
    #[schemars(range(min = 0.0))]
    pub kp: Option<f64>,
    /// PID: the integral gain, in %/(rad·s).
    #[schemars(range(min = 0.0))]
    pub ki: Option<f64>,
    /// PID: the derivative gain, in %·s/rad.
    #[schemars(range(min = 0.0))]
    pub kd: Option<f64>,
    /// PID: the derivative's low-pass filter pole, in rad/s.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub derivative_filter_rad_per_s: Option<f64>,
    /// Whether the PID adds the model feedforward u_d too (default false: a plain PID).
    pub feedforward: Option<bool>,
    // both
    /// The anti-windup observer pole in rad/s; 0 turns anti-windup off.
    #[schemars(range(min = 0.0))]
    pub anti_windup_rad_per_s: Option<f64>,
    // open_loop
    /// Open loop: the PRBS's low PWM level, in percent, within the joint's PWM limits.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub low_percent: Option<f64>,
    /// Open loop: the PRBS's high PWM level, in percent, above `low_percent`.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub high_percent: Option<f64>,
    /// Open loop: how long each bit is held, in s, at least one loop period.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub bit_s: Option<f64>,
}

#[derive(schemars::JsonSchema, Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryKind {
    Quintic,
    Harmonic,
    Recorded,
    Topic,
}

impl TrajectoryKind {
    pub(crate) const ALL: [TrajectoryKind; 4] =
        [TrajectoryKind::Quintic, TrajectoryKind::Harmonic, TrajectoryKind::Recorded, TrajectoryKind::Topic];

    /// The keys a trajectory of this kind takes, as for [`ControllerKind::keys`].
    pub(crate) fn keys(self) -> &'static [&'static str] {
        match self {
            TrajectoryKind::Quintic => &["kind", "out_of_range", "start_rad", "target_rad", "delay_s", "move_s"],
            TrajectoryKind::Harmonic => &["kind", "out_of_range", "amplitude_rad", "frequency_rad_per_s", "phase_rad"],
            TrajectoryKind::Recorded => &["kind", "out_of_range", "file", "column", "smoothing_s"],
            TrajectoryKind::Topic => {
                &["kind", "topic", "message", "index", "timeout_s", "max_velocity_rad_per_s", "start_rad"]
            }
        }
    }

    pub(crate) fn name(self) -> &'static str {
        match self {
            TrajectoryKind::Quintic => "quintic",
            TrajectoryKind::Harmonic => "harmonic",
            TrajectoryKind::Recorded => "recorded",
            TrajectoryKind::Topic => "topic",
        }
    }
}

impl BackendKind {
    pub(crate) const ALL: [BackendKind; 3] = [BackendKind::Plant, BackendKind::Hardware, BackendKind::Plugin];

    /// The keys a backend of this kind takes, as for [`ControllerKind::keys`].
    pub(crate) fn keys(self) -> &'static [&'static str] {
        match self {
            BackendKind::Plant => &["kind", "preset", "plant"],
            BackendKind::Hardware => &["kind", "hardware"],
            BackendKind::Plugin => &["kind", "path", "config"],
        }
    }

    pub(crate) fn name(self) -> &'static str {
        match self {
            BackendKind::Plant => "plant",
            BackendKind::Hardware => "hardware",
            BackendKind::Plugin => "plugin",
        }
    }
}

#[derive(schemars::JsonSchema, Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RawOutOfRange {
    Reject,
    Clamp,
}

#[derive(schemars::JsonSchema, Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTrajectory {
    /// `quintic` (an end-point move), `harmonic` (θd = A sin(ωt + φ) + A, between 0 and 2A),
    /// `recorded` (a demonstration's CSV, replayed), or `topic` (θd as another ROS 2 node
    /// publishes it, during the trial).
    pub kind: TrajectoryKind,
    /// What to do where the trajectory leaves the joint's range: `reject` the file, or
    /// `clamp` the reference.
    pub out_of_range: Option<RawOutOfRange>,
    // quintic
    /// Quintic: where the move starts; topic: what θd holds until the first message comes.
    /// In rad; defaults to the joint's `initial_rad`.
    pub start_rad: Option<f64>,
    /// Quintic: the end point, in rad, inside the joint's range.
    pub target_rad: Option<f64>,
    /// Quintic: how long the reference holds its start before moving, in s.
    #[schemars(range(min = 0.0))]
    pub delay_s: Option<f64>,
    /// Quintic: how long the move takes, in s.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub move_s: Option<f64>,
    // harmonic
    /// Harmonic: the amplitude A, in rad.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub amplitude_rad: Option<f64>,
    /// Harmonic: the angular frequency, in rad/s.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub frequency_rad_per_s: Option<f64>,
    /// Harmonic: the phase, in rad.
    pub phase_rad: Option<f64>,
    // recorded
    /// CSV relative to the experiment file.
    pub file: Option<String>,
    /// The column prefix in the CSV; defaults to the joint's name.
    pub column: Option<String>,
    /// Recorded: the smoothing of its velocity and acceleration, in s.
    #[schemars(range(min = 0.0))]
    pub smoothing_s: Option<f64>,
    // topic
    /// Topic: the ROS 2 topic θd comes from, e.g. `/shoulder/abad_target` (a relative name
    /// is under the node's namespace).
    pub topic: Option<String>,
    /// Topic: its message type (default `float64`).
    pub message: Option<TopicMessage>,
    /// Topic: which element of a `joint_trajectory_point`'s arrays is this joint's (default 0).
    pub index: Option<u32>,
    /// Topic: after this long without a message, in s, θd holds its last value with zero
    /// velocity and a `stale` event is logged (default 0.5).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub timeout_s: Option<f64>,
    /// Topic: the fastest θd may move, in rad/s, whatever the topic does (default 1.0), so
    /// that a jump in the topic cannot command a jump in PWM.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_velocity_rad_per_s: Option<f64>,
}
