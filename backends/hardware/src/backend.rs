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
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use softtrack_api::{Backend, BackendError, Command, JointSample, Sample};

use crate::board::{Board, Outputs};
use crate::imu::{ImuFault, ImuLimits, ImuReader, ImuSample};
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
    second: Option<SecondImu>,
}

/// A second IMU on the arm that cross-checks the first. It is read on its own thread, which
/// keeps only its newest reading (or why there is none), so it never delays the loop, which
/// the first IMU paces. With the elbow fixed at full extension, an IMU on the forearm sees
/// the same arm direction as one on the upper arm, so both give the same joint angles.
struct SecondImu {
    latest: Arc<Mutex<Option<Result<ImuSample, ImuFault>>>>,
    stop: Arc<AtomicBool>,
    calibrated: Option<Calibrated>,
    limits: ImuLimits,
    agreement_rad: f64,
}

impl SecondImu {
    fn start<R: Read + Send + 'static>(link: R, limits: ImuLimits, agreement_rad: f64) -> SecondImu {
        let latest = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let (l, st) = (latest.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut reader = ImuReader::new(link, limits);
            while !st.load(Ordering::Relaxed) {
                let r = reader.next_sample();
                let closed = matches!(r, Err(ImuFault::Closed | ImuFault::Link(_)));
                *l.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(r);
                if closed {
                    break;
                }
            }
        });
        SecondImu { latest, stop, calibrated: None, limits, agreement_rad }
    }

    /// Its first orientation, waiting up to its silence limit for the thread's first read.
    fn first(&self) -> Result<nalgebra::UnitQuaternion<f64>, BackendError> {
        let begin = Instant::now();
        while self.latest.lock().unwrap_or_else(std::sync::PoisonError::into_inner).is_none()
            && begin.elapsed() <= self.limits.silence
        {
            std::thread::sleep(Duration::from_millis(1));
        }
        self.newest()
    }

    /// Its newest orientation, if it is recent enough to compare.
    fn newest(&self) -> Result<nalgebra::UnitQuaternion<f64>, BackendError> {
        let latest = self.latest.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
        match latest {
            Some(Ok(s)) if s.at.elapsed() <= self.limits.silence => Ok(s.orientation),
            Some(Ok(s)) => Err(sensor(format!("second IMU: {}", ImuFault::Silent(s.at.elapsed())))),
            Some(Err(fault)) => Err(sensor(format!("second IMU: {fault}"))),
            None => Err(sensor("second IMU: no frame yet")),
        }
    }
}

impl Drop for SecondImu {
    fn drop(&mut self) {
        // The thread sees this within one read timeout and ends; nothing waits for it.
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn sensor(e: impl std::fmt::Display) -> BackendError {
    BackendError::Sensor(e.to_string())
}

fn actuator(e: impl std::fmt::Display) -> BackendError {
    BackendError::Actuator(e.to_string())
}

impl<R: Read, B: Board> Hardware<R, B> {
    /// Connect: the board proves what it is (its own `connect`), then hears the safe state.
    pub fn connect(
        imu: R,
        limits: ImuLimits,
        mut board: B,
        mapping: Mapping,
        actuators: Actuators,
        start_check: StartCheck,
    ) -> Result<Self, BackendError> {
        board.connect().map_err(|e| BackendError::Open(format!("board {e}")))?;
        Ok(Hardware {
            imu: ImuReader::new(imu, limits),
            board,
            mapping,
            calibrated: None,
            actuators,
            start_check,
            trial_start: Instant::now(),
            second: None,
        })
    }

    /// Cross-check every reading against a second IMU: a trial aborts when the two differ
    /// by more than `agreement_rad` on either joint, or the second one stops answering.
    pub fn with_second_imu<R2: Read + Send + 'static>(
        mut self,
        link: R2,
        limits: ImuLimits,
        agreement_rad: f64,
    ) -> Self {
        self.second = Some(SecondImu::start(link, limits, agreement_rad));
        self
    }

    pub fn board(&self) -> &B {
        &self.board
    }

    fn angles(&self, q: &nalgebra::UnitQuaternion<f64>) -> [f64; 2] {
        angles(self.calibrated, q)
    }

    fn calibrate(&self, q: &nalgebra::UnitQuaternion<f64>, at: [f64; 2]) -> Result<Calibrated, BackendError> {
        Ok(match self.mapping {
            Mapping::Orientation(m) => Calibrated::Orientation(m.calibrate(q, at).map_err(sensor)?),
            Mapping::Axis(m) => Calibrated::Axis(m.calibrated(euler_deg(q), at)),
        })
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

fn angles(calibrated: Option<Calibrated>, q: &nalgebra::UnitQuaternion<f64>) -> [f64; 2] {
    match calibrated {
        Some(Calibrated::Orientation(c)) => c.angles(q),
        Some(Calibrated::Axis(m)) => m.angles(euler_deg(q)),
        None => [f64::NAN; 2],
    }
}

fn euler_deg(q: &nalgebra::UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = q.euler_angles();
    [r.to_degrees(), p.to_degrees(), y.to_degrees()]
}

impl<R: Read, B: Board> Backend for Hardware<R, B> {
    fn reset(&mut self, initial_angle: &[f64], _seed: u64) -> Result<(), BackendError> {
        self.board.safe_state().map_err(actuator)?;
        // The shoulder's two joints: the config refuses any other set before the rig opens.
        let &[abad, fe] = initial_angle else {
            return Err(BackendError::Other(format!(
                "{} initial angles for the shoulder's 2 joints",
                initial_angle.len()
            )));
        };
        let initial_angle = [abad, fe];
        // Frames that queued while the host did something else (the first trial's board
        // handshake takes seconds) are stale.
        self.imu.skip_backlog(Duration::from_millis(200)).map_err(sensor)?;
        if self.calibrated.is_some() {
            self.wait_for_start(initial_angle)?;
        }
        let q = self.imu.next_sample().map_err(sensor)?.orientation;
        self.calibrated = Some(self.calibrate(&q, initial_angle)?);
        if let Some(second) = &self.second {
            let q2 = second.first()?;
            let c = self.calibrate(&q2, initial_angle)?;
            self.second.as_mut().expect("just seen").calibrated = Some(c);
        }
        self.trial_start = Instant::now();
        Ok(())
    }

    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        let s = self.imu.next_sample().map_err(sensor)?;
        let [a1, a2] = self.angles(&s.orientation);
        if let Some(second) = &self.second {
            let b = angles(second.calibrated, &second.newest()?);
            let off = (a1 - b[0]).abs().max((a2 - b[1]).abs());
            // NaN compares false: treat it as a disagreement too.
            if !(off <= second.agreement_rad) {
                return Err(sensor(format!(
                    "the two IMUs disagree: [{a1:.4}, {a2:.4}] against [{:.4}, {:.4}] rad, {off:.4} rad apart \
                     (limit {} rad, imu_agreement_rad)",
                    b[0], b[1], second.agreement_rad
                )));
            }
        }
        for (to, angle) in sample.joints.iter_mut().zip([a1, a2]) {
            *to = JointSample { angle, ..JointSample::default() };
        }
        sample.time_s = s.at.saturating_duration_since(self.trial_start).as_secs_f64();
        sample.missed = s.missed;
        Ok(())
    }

    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        let a = self.actuators;
        let mut outputs = Outputs { pwm_percent: vec![0.0; a.pumps], vented: vec![false; a.valves] };
        for (joint, &pump) in a.pump_of_joint.iter().enumerate() {
            if let (Some(u), Some(&c)) = (outputs.pwm_percent.get_mut(pump), command.pwm_percent.get(joint)) {
                *u = c;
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
