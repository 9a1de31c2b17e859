//! The hardware backend: the Backend contract over one upper-arm IMU and one board.
//!
//! The loop is paced by the IMU stream: `read` blocks until the next quaternion frame. One
//! backend serves every trial of a run. Each trial starts by sending the safe state; from the
//! second trial on it then waits until the arm, measured with the previous trial's
//! calibration, has come back to the start pose and stayed there (so a fault in one trial
//! latches until the rig is safe and at rest again); then it calibrates the joint mapping
//! with the arm at the trial's initial angles. During a trial every valve holds pressure and
//! each driven joint's pump gets the controller's PWM; `safe_stop` sets every pump to 0 and
//! vents every valve.

use std::io::Read;
use std::time::{Duration, Instant};

use softtrack_api::{Backend, BackendError, Command, JointSample, Sample};

use crate::board::{Board, Outputs};
use crate::imu::{ImuLimits, ImuReader};
use crate::kinematics::{AxisMapping, Calibration, OrientationMapping};

/// How joint angles come from the IMU.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mapping {
    Orientation(OrientationMapping),
    Axis(AxisMapping),
}

#[derive(Clone, Copy, Debug)]
enum Calibrated {
    Orientation(Calibration),
    Axis(AxisMapping),
}

/// Which pump drives each joint, and how many pumps and valves the board has.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Actuators {
    pub pump_of_joint: [usize; 2],
    pub pumps: usize,
    pub valves: usize,
}

/// When `reset` counts the arm as back at the start.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StartCheck {
    /// Both angles within this of the trial's initial angles (rad).
    pub tolerance_rad: f64,
    /// Without a break for this long: an arm swinging through the start is not at rest.
    pub hold: Duration,
    /// The trial does not start if the arm is not back by then.
    pub timeout: Duration,
}

pub struct Hardware<R: Read, B: Board> {
    imu: ImuReader<R>,
    board: B,
    mapping: Mapping,
    calibrated: Option<Calibrated>,
    actuators: Actuators,
    start_check: StartCheck,
    trial_start: Instant,
}

fn sensor(e: impl std::fmt::Display) -> BackendError {
    BackendError::Sensor(e.to_string())
}

fn actuator(e: impl std::fmt::Display) -> BackendError {
    BackendError::Actuator(e.to_string())
}

impl<R: Read, B: Board> Hardware<R, B> {
    /// Connect: the first thing the board hears is the safe state.
    pub fn connect(
        imu: R,
        limits: ImuLimits,
        mut board: B,
        mapping: Mapping,
        actuators: Actuators,
        start_check: StartCheck,
    ) -> Result<Self, BackendError> {
        board.connect().map_err(|e| BackendError::Open(format!("board: {e}")))?;
        Ok(Hardware {
            imu: ImuReader::new(imu, limits),
            board,
            mapping,
            calibrated: None,
            actuators,
            start_check,
            trial_start: Instant::now(),
        })
    }

    pub fn board(&self) -> &B {
        &self.board
    }

    fn angles(&self, q: &nalgebra::UnitQuaternion<f64>) -> [f64; 2] {
        match self.calibrated {
            Some(Calibrated::Orientation(c)) => c.angles(q),
            Some(Calibrated::Axis(m)) => m.angles(euler_deg(q)),
            None => [f64::NAN; 2],
        }
    }
}

impl<R: Read, B: Board> Hardware<R, B> {
    /// Read the arm until it has been within the tolerance of `start` for the hold time.
    fn wait_for_start(&mut self, start: [f64; 2]) -> Result<(), BackendError> {
        let StartCheck { tolerance_rad, hold, timeout } = self.start_check;
        let begin = Instant::now();
        let mut held_since = None;
        loop {
            let s = self.imu.next_sample().map_err(sensor)?;
            let angles = self.angles(&s.orientation);
            // NaN compares false: an unreadable angle is not near the start.
            if angles.iter().zip(start).all(|(a, s)| (a - s).abs() <= tolerance_rad) {
                if s.at - *held_since.get_or_insert(s.at) >= hold {
                    return Ok(());
                }
            } else {
                held_since = None;
            }
            if begin.elapsed() > timeout {
                return Err(BackendError::NotReady(format!(
                    "the arm did not come back to within {tolerance_rad} rad of the start [{:.4}, {:.4}] for {:?} \
                     in {timeout:?} (it is at [{:.4}, {:.4}]); check the rig before the next trial",
                    start[0], start[1], hold, angles[0], angles[1]
                )));
            }
        }
    }
}

fn euler_deg(q: &nalgebra::UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = q.euler_angles();
    [r.to_degrees(), p.to_degrees(), y.to_degrees()]
}

impl<R: Read, B: Board> Backend for Hardware<R, B> {
    fn reset(&mut self, initial_angle: [f64; 2], _seed: u64) -> Result<(), BackendError> {
        self.board.safe_state().map_err(actuator)?;
        if self.calibrated.is_some() {
            self.wait_for_start(initial_angle)?;
        }
        let q = self.imu.next_sample().map_err(sensor)?.orientation;
        self.calibrated = Some(match self.mapping {
            Mapping::Orientation(m) => Calibrated::Orientation(m.calibrate(&q, initial_angle).map_err(sensor)?),
            Mapping::Axis(m) => Calibrated::Axis(m.calibrated(euler_deg(&q), initial_angle)),
        });
        self.trial_start = Instant::now();
        Ok(())
    }

    fn read(&mut self) -> Result<Sample, BackendError> {
        let s = self.imu.next_sample().map_err(sensor)?;
        let [a1, a2] = self.angles(&s.orientation);
        let joint = |angle| JointSample { angle, ..JointSample::default() };
        Ok(Sample {
            time_s: s.at.saturating_duration_since(self.trial_start).as_secs_f64(),
            joints: [joint(a1), joint(a2)],
            missed: s.missed,
        })
    }

    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        let a = self.actuators;
        let mut outputs = Outputs { pwm_percent: vec![0.0; a.pumps], vented: vec![false; a.valves] };
        for (joint, &pump) in a.pump_of_joint.iter().enumerate() {
            if let Some(u) = outputs.pwm_percent.get_mut(pump) {
                *u = command.pwm_percent[joint];
            }
        }
        self.board.apply(&outputs).map_err(actuator)
    }

    fn safe_stop(&mut self) -> Result<(), BackendError> {
        self.board.safe_state().map_err(actuator)
    }

    fn is_real_time(&self) -> bool {
        true
    }
}
