//! The Backend contract of softtrack.
//!
//! A backend is whatever sits between the controller and the joints: the built-in plant model,
//! the real rig (serial pneumatic board plus IMUs) or a plugin. The runner drives every backend
//! through [`Backend`] only, so the controller and the session loop never know which one it is.
//!
//! A robot is data: a backend is opened with the experiment's joints ([`JointSpec`]: a name,
//! a model, a range), however many there are, and every per-joint array of this contract
//! ([`Sample::joints`], [`Command::pwm_percent`], the initial angles of [`Backend::reset`]) has
//! one entry per joint, in the order the experiment declares them. Nothing here knows a joint
//! by name; only the backends that model one particular robot do (the shoulder's mannequin
//! preset and its kinematics, which know [`SHOULDER`]).
//!
//! This crate holds the trait and plain data; it has no heavy dependencies so that backend
//! crates (and plugin authors) can depend on it cheaply.

/// The paper's shoulder: abduction/adduction (θ1) and flexion/extension (θ2), in that order.
/// The one robot that some backends model by name (the plant's `mannequin` preset, the
/// shoulder kinematics of one IMU, plugins built for ABI 1).
pub const SHOULDER: [&str; 2] = ["abad", "fe"];

/// The longest joint name: ROS 2 names, TOML bare keys and file names all take it.
pub const MAX_NAME_LEN: usize = 63;

/// Whether `name` can name a joint, and if not, why: a letter, then letters, digits or `_`,
/// at most [`MAX_NAME_LEN`] characters (ASCII). Such a name is a valid ROS 2 name token, a
/// TOML bare key, a CSV column prefix and a file name on every system.
pub fn check_joint_name(name: &str) -> Result<(), String> {
    let mut chars = name.chars();
    match chars.next() {
        None => return Err("must not be empty".into()),
        Some(c) if !c.is_ascii_alphabetic() => return Err(format!("must start with a letter, not `{c}`")),
        Some(_) => {}
    }
    if let Some(c) = chars.find(|c| !(c.is_ascii_alphanumeric() || *c == '_')) {
        return Err(format!("may hold only letters, digits and `_`, not `{c}`"));
    }
    if name.len() > MAX_NAME_LEN {
        return Err(format!("must be at most {MAX_NAME_LEN} characters, not {}", name.len()));
    }
    Ok(())
}

/// One joint's identified model and range, as the experiment file gives them: the transfer
/// function `G(s) = γ0 / (s² + γ1 s + γ2)` from PWM percent to rad. `#[repr(C)]`: the plugin
/// ABI passes it as is (`st_joint_model` of the C header).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointModel {
    /// The gain γ0, rad/(s²·%).
    pub gamma0: f64,
    /// The damping term γ1, 1/s.
    pub gamma1: f64,
    /// The stiffness term γ2, 1/s².
    pub gamma2: f64,
    /// The joint range's lower end, rad.
    pub min_rad: f64,
    /// The joint range's upper end, rad.
    pub max_rad: f64,
}

/// One joint of the robot a backend is opened for.
#[derive(Clone, Debug, PartialEq)]
pub struct JointSpec {
    /// Its name in the experiment file (checked by [`check_joint_name`]).
    pub name: String,
    /// Its identified model and range.
    pub model: JointModel,
}

/// Whether `joints` are the paper's shoulder, [`SHOULDER`], in its order.
pub fn is_shoulder(joints: &[JointSpec]) -> bool {
    joints.len() == SHOULDER.len() && joints.iter().zip(SHOULDER).all(|(j, s)| j.name == s)
}

/// What a backend knows about one joint at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointSample {
    /// The measured angle in rad, as the controller sees it (IMU, with its noise and
    /// quantisation).
    pub angle: f64,
    /// The measured angular velocity in rad/s, where the sensor gives one.
    pub velocity: Option<f64>,
    /// The true angle in rad, where the backend knows it (the plant model does; a rig with
    /// motion capture could).
    pub true_angle: Option<f64>,
    /// The true angular velocity in rad/s, where the backend knows it.
    pub true_velocity: Option<f64>,
}

/// One sample from a backend.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sample {
    /// Time in s on the backend's clock since the trial started (virtual time for the plant).
    pub time_s: f64,
    /// One per joint, in the order the backend was opened with.
    pub joints: Vec<JointSample>,
    /// Sensor samples that arrived since the last read and were skipped for this newer one
    /// (a real-time backend whose host fell behind). Always 0 in virtual time.
    pub missed: u32,
}

impl Sample {
    /// A sample for `joints` joints, to be filled by [`Backend::read`]. The runner makes one
    /// per trial and hands it to every read, so that the loop does not allocate.
    pub fn new(joints: usize) -> Sample {
        Sample { time_s: 0.0, joints: vec![JointSample::default(); joints], missed: 0 }
    }
}

/// The command the runner sends each cycle: PWM in percent per actuator, one per joint in the
/// order the backend was opened with, already limited by the runner to the configured PWM
/// range. An actuator that the experiment does not drive gets 0.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Command {
    /// PWM duty per actuator, percent, one per joint.
    pub pwm_percent: Vec<f64>,
}

impl Command {
    /// Every pump of `joints` joints off. Backends also vent every valve in
    /// [`Backend::safe_stop`].
    pub fn safe(joints: usize) -> Command {
        Command { pwm_percent: vec![0.0; joints] }
    }
}

/// A rigid body's pose at a sample's instant, as a truth sensor sees it (motion capture), in
/// its world frame with z up, in metres.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BodyPose {
    /// The body, by its place in [`Backend::bodies`].
    pub body: usize,
    /// The position, m.
    pub position: [f64; 3],
    /// The orientation as a unit quaternion, x, y, z, w (ROS's order).
    pub orientation: [f64; 4],
}

/// Whether the truth of an earlier sample is all in ([`Backend::late_truth`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LateTruth {
    /// It may still come: ask again next cycle.
    Pending,
    /// It is what the joints hold now, known or not, and will not change.
    Settled,
}

/// Why a backend call failed.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// The backend could not be opened with the configuration it was given.
    #[error("cannot open backend: {0}")]
    Open(String),
    /// The sensor stream stopped, became implausible, or the link failed during a trial.
    #[error("sensor fault: {0}")]
    Sensor(String),
    /// A command could not be delivered to the actuators.
    #[error("actuator fault: {0}")]
    Actuator(String),
    /// The rig is not in a state to start a trial: after the safe state was sent, the arm did
    /// not come back to the start pose in time.
    #[error("not ready: {0}")]
    NotReady(String),
    /// Any other failure, e.g. inside a plugin, with its message.
    #[error("{0}")]
    Other(String),
    /// Input/output error on the link to the backend.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}

/// The contract every backend fulfils.
///
/// A backend is made for a list of joints ([`JointSpec`]) and keeps that count for its life.
/// A trial is: `reset` once, then `read`/`write` alternately, then `safe_stop`. The runner calls
/// `safe_stop` on every way out of a trial (normal end, error, panic) through a guard, so a
/// backend must make it idempotent and must not assume it comes after a `write`.
pub trait Backend {
    /// Prepare a new trial starting from the given joint angles (rad, one per joint). The
    /// plant model places its state there; a rig checks that the arm is near them.
    fn reset(&mut self, initial_angle: &[f64], seed: u64) -> Result<(), BackendError>;

    /// Fill `sample` (made by [`Sample::new`] for this backend's joint count) with the next
    /// sample. Blocks on real hardware until the next sensor frame; the plant model returns
    /// at once, having advanced virtual time by one loop period since the last write.
    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError>;

    /// Apply PWM percent per actuator until the next write.
    fn write(&mut self, command: &Command) -> Result<(), BackendError>;

    /// Every pump to 0 % and every valve vented. Idempotent.
    fn safe_stop(&mut self) -> Result<(), BackendError>;

    /// Whether `read` is paced by a real sensor stream, so that the loop's wall-clock timing
    /// means something and is logged.
    fn is_real_time(&self) -> bool {
        false
    }

    /// The truth of the sample `read` gave at `time_s`, for a backend whose truth comes
    /// after its sample (motion capture: a frame reaches the host tens of milliseconds after
    /// the instant it shows). Sets `true_angle` and `true_velocity` of `joints` (that
    /// sample's, as `read` left them) and says whether they are settled. The runner asks for
    /// each sample in order, once per cycle until it is settled, and logs the sample then;
    /// it never waits for one in the loop. A backend settles every sample within a bounded
    /// time (its own limit on the truth's latency), known or not. The default: the truth
    /// `read` gave is all there is.
    fn late_truth(&mut self, _time_s: f64, _joints: &mut [JointSample]) -> LateTruth {
        LateTruth::Settled
    }

    /// The rigid bodies a truth sensor tracks, by its names for them, whose poses
    /// [`Backend::poses`] gives: motion capture's bodies. None by default.
    fn bodies(&self) -> Vec<String> {
        Vec::new()
    }

    /// The bodies' poses at the sample read at `time_s`, once its truth is settled, into
    /// `poses` (empty when called), with the truth sensor's frame number nearest that instant;
    /// none when it has no frame there. Bodies it did not track then are left out.
    fn poses(&mut self, _time_s: f64, _poses: &mut Vec<BodyPose>) -> Option<u32> {
        None
    }

    /// An event for the trial's log, as (kind, message), each once: something the operator
    /// should know that does not stop the trial (kind `warning`: a truth stream that stopped),
    /// or how a sensor is doing (kind `truth`: the motion capture's latency). The runner asks
    /// each cycle, until there is none.
    fn event(&mut self) -> Option<(&'static str, String)> {
        None
    }
}

impl<B: Backend + ?Sized> Backend for Box<B> {
    fn reset(&mut self, initial_angle: &[f64], seed: u64) -> Result<(), BackendError> {
        (**self).reset(initial_angle, seed)
    }
    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        (**self).read(sample)
    }
    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        (**self).write(command)
    }
    fn safe_stop(&mut self) -> Result<(), BackendError> {
        (**self).safe_stop()
    }
    fn is_real_time(&self) -> bool {
        (**self).is_real_time()
    }
    fn late_truth(&mut self, time_s: f64, joints: &mut [JointSample]) -> LateTruth {
        (**self).late_truth(time_s, joints)
    }
    fn event(&mut self) -> Option<(&'static str, String)> {
        (**self).event()
    }
    fn bodies(&self) -> Vec<String> {
        (**self).bodies()
    }
    fn poses(&mut self, time_s: f64, poses: &mut Vec<BodyPose>) -> Option<u32> {
        (**self).poses(time_s, poses)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_names_are_ros_names_toml_keys_and_file_names() {
        for ok in ["abad", "fe", "thumb", "index_2", "J", &"a".repeat(MAX_NAME_LEN)] {
            assert_eq!(check_joint_name(ok), Ok(()), "{ok}");
        }
        for bad in ["", "2nd", "_x", "left-knee", "knee.l", "ø", "a b", &"a".repeat(MAX_NAME_LEN + 1)] {
            assert!(check_joint_name(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_shoulder_is_its_two_names_in_order() {
        let m = JointModel { gamma0: 1.0, gamma1: 1.0, gamma2: 1.0, min_rad: 0.0, max_rad: 1.0 };
        let spec =
            |names: &[&str]| names.iter().map(|n| JointSpec { name: n.to_string(), model: m }).collect::<Vec<_>>();
        assert!(is_shoulder(&spec(&["abad", "fe"])));
        assert!(!is_shoulder(&spec(&["fe", "abad"])));
        assert!(!is_shoulder(&spec(&["abad"])));
        assert!(!is_shoulder(&spec(&["abad", "fe", "elbow"])));
    }

    #[test]
    fn safe_command_is_every_pump_off() {
        assert!(Command::safe(3).pwm_percent.iter().all(|&u| u == 0.0));
        assert_eq!(Command::safe(3).pwm_percent.len(), 3);
    }
}
