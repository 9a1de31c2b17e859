//! The Backend contract of softtrack.
//!
//! A backend is whatever sits between the controller and the joints: the built-in plant model,
//! the real rig (serial pneumatic board plus IMUs) or a plugin. The runner drives every backend
//! through [`Backend`] only, so the controller and the session loop never know which one it is.
//!
//! This crate holds the trait and plain data; it has no heavy dependencies so that backend
//! crates (and plugin authors) can depend on it cheaply.

use std::fmt;

/// The two actuated shoulder joints of the rig. The index is the position in every per-joint
/// array of this contract.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Joint {
    /// Shoulder abduction/adduction, θ1.
    Abad = 0,
    /// Shoulder flexion/extension, θ2.
    Fe = 1,
}

impl Joint {
    /// Both joints, in index order.
    pub const ALL: [Joint; 2] = [Joint::Abad, Joint::Fe];

    /// Its place in every per-joint array: 0 for AB/AD, 1 for F/E.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The name used in experiment files, MCAP topics and tables.
    pub fn key(self) -> &'static str {
        match self {
            Joint::Abad => "abad",
            Joint::Fe => "fe",
        }
    }

    /// The joint an experiment file's key names.
    pub fn from_key(key: &str) -> Option<Joint> {
        Joint::ALL.into_iter().find(|j| j.key() == key)
    }

    /// The symbol of the joint angle in the paper.
    pub fn symbol(self) -> &'static str {
        match self {
            Joint::Abad => "θ1",
            Joint::Fe => "θ2",
        }
    }
}

impl fmt::Display for Joint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.key())
    }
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
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// Time in s on the backend's clock since the trial started (virtual time for the plant).
    pub time_s: f64,
    /// Per joint, indexed by [`Joint::index`].
    pub joints: [JointSample; 2],
    /// Sensor samples that arrived since the last read and were skipped for this newer one
    /// (a real-time backend whose host fell behind). Always 0 in virtual time.
    pub missed: u32,
}

/// The command the runner sends each cycle: PWM in percent per actuator, indexed by
/// [`Joint::index`], already limited by the runner to the configured PWM range. An actuator
/// that the experiment does not drive gets 0.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    /// PWM duty per actuator, percent, by [`Joint::index`].
    pub pwm_percent: [f64; 2],
}

impl Command {
    /// Every pump off. Backends also vent every valve in [`Backend::safe_stop`].
    pub const SAFE: Command = Command { pwm_percent: [0.0, 0.0] };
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
/// A trial is: `reset` once, then `read`/`write` alternately, then `safe_stop`. The runner calls
/// `safe_stop` on every way out of a trial (normal end, error, panic) through a guard, so a
/// backend must make it idempotent and must not assume it comes after a `write`.
pub trait Backend {
    /// Prepare a new trial starting from the given joint angles (rad, per joint). The plant
    /// model places its state there; a rig checks that the arm is near them.
    fn reset(&mut self, initial_angle: [f64; 2], seed: u64) -> Result<(), BackendError>;

    /// The next sample. Blocks on real hardware until the next sensor frame; the plant model
    /// returns at once, having advanced virtual time by one loop period since the last write.
    fn read(&mut self) -> Result<Sample, BackendError>;

    /// Apply PWM percent per actuator until the next write.
    fn write(&mut self, command: &Command) -> Result<(), BackendError>;

    /// Every pump to 0 % and every valve vented. Idempotent.
    fn safe_stop(&mut self) -> Result<(), BackendError>;

    /// Whether `read` is paced by a real sensor stream, so that the loop's wall-clock timing
    /// means something and is logged.
    fn is_real_time(&self) -> bool {
        false
    }
}

impl<B: Backend + ?Sized> Backend for Box<B> {
    fn reset(&mut self, initial_angle: [f64; 2], seed: u64) -> Result<(), BackendError> {
        (**self).reset(initial_angle, seed)
    }
    fn read(&mut self) -> Result<Sample, BackendError> {
        (**self).read()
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_keys_round_trip_and_index_the_arrays() {
        for (i, j) in Joint::ALL.into_iter().enumerate() {
            assert_eq!(Joint::from_key(j.key()), Some(j));
            assert_eq!(j.index(), i);
        }
        assert_eq!(Joint::from_key("elbow"), None);
    }

    #[test]
    fn safe_command_is_every_pump_off() {
        assert!(Command::SAFE.pwm_percent.iter().all(|&u| u == 0.0));
    }
}
