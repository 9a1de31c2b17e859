//! The hardware backend: the Backend contract over an IMU, analog angle sensors and boards,
//! for any joints, each with its pump, its valve and its angle source ([`Wiring`]).
//!
//! The loop is paced by the IMU stream: `read` blocks until the next quaternion frame; a rig
//! without an IMU (every angle from an analog sensor) is paced by the host's clock. One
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

use softtrack_api::{Backend, BackendError, Command, JointSample, LateTruth, Sample};

use crate::board::{Board, Outputs};
use crate::imu::{ImuFault, ImuLimits, ImuReader, ImuSample};
use crate::kinematics::{AxisMap, Calibration, LinkAxis, LinkCalibration, OrientationMapping};
use crate::mocap::Mocap;

/// Where a joint's angle comes from on the rig.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointAngle {
    /// The shoulder's kinematics of the IMU: joint 0 (abad) or 1 (fe) of the arm's direction.
    Shoulder(usize),
    /// One Euler angle of the IMU; the offset is calibrated at each trial's start.
    Axis(AxisMap),
    /// An IMU on the link the joint turns; calibrated at each trial's start.
    Imu(ImuLink),
    /// An analog sensor on a board's channel.
    Analog(AnalogSensor),
}

/// One of the rig's IMUs: the one that paces the loop, or one of the others, numbered in
/// the order of their names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImuId {
    Pacing,
    Named(usize),
}

/// A joint measured by the IMU on the link it turns, about the joint's axis in that IMU's
/// frame, against gravity (`reference` none) or against the IMU on the inner link.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuLink {
    pub imu: ImuId,
    pub link: LinkAxis,
    pub reference: Option<ImuId>,
}

/// An analog angle sensor with its two-point calibration: `raw[k]` read at `rad[k]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnalogSensor {
    /// The board, numbered as the boards are (the first board 0).
    pub board: usize,
    /// Its analog channel on that board.
    pub channel: usize,
    pub raw: [f64; 2],
    pub rad: [f64; 2],
}

impl AnalogSensor {
    /// The angle of a raw reading, on the line through the two calibration points; a
    /// reading at a rail (0 or 1023) is a broken wire or a short, not an angle.
    pub fn angle(&self, reading: u16) -> Result<f64, String> {
        if reading == 0 || reading >= crate::line::ADC_MAX {
            return Err(format!(
                "analog channel {} of board {} reads {reading}, a rail: the sensor's wire is broken or shorted",
                self.channel, self.board
            ));
        }
        let slope = (self.rad[1] - self.rad[0]) / (self.raw[1] - self.raw[0]);
        Ok(self.rad[0] + (f64::from(reading) - self.raw[0]) * slope)
    }

    /// The raw reading of an angle, as the sensor gives it (rounded, at the rails at most).
    pub fn reading(&self, angle: f64) -> u16 {
        let raw = self.raw[0] + (angle - self.rad[0]) * (self.raw[1] - self.raw[0]) / (self.rad[1] - self.rad[0]);
        raw.round().clamp(0.0, f64::from(crate::line::ADC_MAX)) as u16
    }
}

/// A joint on the rig: its pump and valve, numbered across the boards, and its angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wiring {
    pub pump: usize,
    pub valve: usize,
    pub angle: JointAngle,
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
    /// The IMU, which paces the loop; none on a rig of analog sensors only.
    imu: Option<ImuReader<R>>,
    board: B,
    mapping: OrientationMapping,
    wiring: Vec<Wiring>,
    /// The shoulder's kinematics as calibrated at the last trial's start.
    calibration: Option<Calibration>,
    /// Each joint's Euler-angle map with the offset calibrated at the last trial's start.
    axes: Vec<Option<AxisMap>>,
    start_check: StartCheck,
    trial_start: Instant,
    second: Option<SecondImu>,
    /// The IMUs of `imus`, on the links whose joints they measure (or as references), in
    /// the order of their names.
    named: Vec<ImuOnThread>,
    /// Their newest orientations, as of the last reading.
    named_now: Vec<Option<nalgebra::UnitQuaternion<f64>>>,
    /// Each joint's link calibration, for joints measured by an IMU on their link.
    links: Vec<Option<LinkCalibration>>,
    /// Motion capture, the joints' truth, and the trial's start in its seconds.
    truth: Option<(Mocap, f64)>,
    /// Events for the trial's log, oldest first.
    events: std::collections::VecDeque<(&'static str, String)>,
    /// Whether this trial has logged the motion capture's timing.
    truth_timed: bool,
    /// Without an IMU: the loop's period and when the next cycle is due.
    period: Duration,
    next_tick: Option<Instant>,
    /// The outputs of the last write, kept so that a cycle does not allocate.
    outputs: Outputs,
    /// Every pump at 0 and every valve vented, for every board: what a beat between trials sends.
    safe: Outputs,
}

/// An IMU read on its own thread, which keeps only its newest reading (or why there is
/// none), so it never delays the loop, which the pacing IMU or the host's clock paces.
struct ImuOnThread {
    /// What messages call it: `second IMU`, `imus.<name>`.
    table: String,
    latest: Arc<Mutex<Option<Result<ImuSample, ImuFault>>>>,
    stop: Arc<AtomicBool>,
    limits: ImuLimits,
}

impl ImuOnThread {
    fn start<R: Read + Send + 'static>(table: String, link: R, limits: ImuLimits) -> ImuOnThread {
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
        ImuOnThread { table, latest, stop, limits }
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

    /// Its newest orientation, if it is recent enough to use.
    fn newest(&self) -> Result<nalgebra::UnitQuaternion<f64>, BackendError> {
        let latest = self.latest.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
        let table = &self.table;
        match latest {
            Some(Ok(s)) if s.at.elapsed() <= self.limits.silence => Ok(s.orientation),
            Some(Ok(s)) => Err(sensor(format!("{table}: {}", ImuFault::Silent(s.at.elapsed())))),
            Some(Err(fault)) => Err(sensor(format!("{table}: {fault}"))),
            None => Err(sensor(format!("{table}: no frame yet"))),
        }
    }
}

impl Drop for ImuOnThread {
    fn drop(&mut self) {
        // The thread sees this within one read timeout and ends; nothing waits for it.
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// A second IMU on the arm that cross-checks the first. With the elbow fixed at full
/// extension, an IMU on the forearm sees the same arm direction as one on the upper arm, so
/// both give the same joint angles.
struct SecondImu {
    imu: ImuOnThread,
    calibrated: Option<Calibration>,
    agreement_rad: f64,
}

fn sensor(e: impl std::fmt::Display) -> BackendError {
    BackendError::Sensor(e.to_string())
}

fn actuator(e: impl std::fmt::Display) -> BackendError {
    BackendError::Actuator(e.to_string())
}

impl<R: Read, B: Board> Hardware<R, B> {
    /// Connect: the board proves what it is (its own `connect`), then hears the safe state.
    /// `outputs` are the boards' pumps and valves; each joint's are in `wiring`.
    pub fn connect(
        imu: Option<(R, ImuLimits)>,
        mut board: B,
        mapping: OrientationMapping,
        wiring: Vec<Wiring>,
        (pumps, valves): (usize, usize),
        period: Duration,
        start_check: StartCheck,
    ) -> Result<Self, BackendError> {
        board.connect().map_err(|e| BackendError::Open(format!("board {e}")))?;
        Ok(Hardware {
            imu: imu.map(|(link, limits)| ImuReader::new(link, limits)),
            board,
            mapping,
            axes: vec![None; wiring.len()],
            links: vec![None; wiring.len()],
            wiring,
            calibration: None,
            start_check,
            trial_start: Instant::now(),
            second: None,
            named: Vec::new(),
            named_now: Vec::new(),
            truth: None,
            events: std::collections::VecDeque::new(),
            truth_timed: false,
            period,
            next_tick: None,
            outputs: Outputs::safe(pumps, valves),
            safe: Outputs::safe(pumps, valves),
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
        let imu = ImuOnThread::start("second IMU".into(), link, limits);
        self.second = Some(SecondImu { imu, calibrated: None, agreement_rad });
        self
    }

    /// Read one more IMU, of `imus` (the next by name: `table` says which), on the link
    /// whose joint it measures or as a reference.
    pub fn with_link_imu<R2: Read + Send + 'static>(mut self, table: String, link: R2, limits: ImuLimits) -> Self {
        self.named.push(ImuOnThread::start(table, link, limits));
        self.named_now.push(None);
        self
    }

    /// Give each joint its true angle from motion capture.
    pub fn with_truth(mut self, mocap: Mocap) -> Self {
        self.truth = Some((mocap, 0.0));
        self
    }

    pub fn board(&self) -> &B {
        &self.board
    }

    /// Whether every joint's angle can be read now: those from an IMU once calibrated.
    fn measures_every_joint(&self) -> bool {
        self.wiring.iter().enumerate().all(|(j, w)| match w.angle {
            JointAngle::Shoulder(_) => self.calibration.is_some(),
            JointAngle::Axis(_) => self.axes[j].is_some(),
            JointAngle::Imu(_) => self.links[j].is_some(),
            JointAngle::Analog(_) => true,
        })
    }

    /// The next reading: the IMU's next frame, or without one the host's next tick, with
    /// the boards' newest analog readings either way. `safe`: between trials, when the
    /// boards hear only the safe state, and each beat asks for their readings.
    fn next_reading(&mut self, safe: bool) -> Result<Reading, BackendError> {
        let reading = match self.imu.as_mut() {
            Some(imu) => {
                let s = imu.next_sample().map_err(sensor)?;
                Reading { at: s.at, orientation: Some(s.orientation), missed: s.missed }
            }
            None => {
                let due = *self.next_tick.get_or_insert_with(Instant::now);
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
                // A host that fell behind counts the cycles it lost and takes up the beat
                // from now, as a sensor that sends at its own rate would have it.
                let now = Instant::now();
                let late = now.saturating_duration_since(due);
                let missed = (late.as_secs_f64() / self.period.as_secs_f64()) as u32;
                self.next_tick = Some(due + self.period * (missed + 1));
                Reading { at: now, orientation: None, missed }
            }
        };
        for (now, imu) in self.named_now.iter_mut().zip(&self.named) {
            *now = Some(imu.newest()?);
        }
        if safe && self.wiring.iter().any(|w| matches!(w.angle, JointAngle::Analog(_))) {
            self.board.apply(&self.safe).map_err(actuator)?;
        }
        self.board.poll().map_err(actuator)?;
        // The first readings come with the answer to the first beat: wait for them, as long
        // as a board may take to answer at all.
        let begin = Instant::now();
        while !self.has_readings() && begin.elapsed() < FIRST_READINGS {
            std::thread::sleep(Duration::from_millis(1));
            self.board.poll().map_err(actuator)?;
        }
        Ok(reading)
    }

    /// Whether every analog sensor's board has sent its channel.
    fn has_readings(&self) -> bool {
        self.wiring.iter().all(|w| match w.angle {
            JointAngle::Analog(a) => self.board.adc(a.board).len() > a.channel,
            _ => true,
        })
    }

    /// What this reading's orientation gives, computed once for all the joints that use it:
    /// the shoulder's two angles and the Euler angles in degrees (NaN where not calibrated or
    /// not needed).
    fn imu_angles(&self, reading: &Reading) -> ImuAngles {
        let Some(q) = reading.orientation.as_ref() else { return ImuAngles::NONE };
        ImuAngles {
            pacing: Some(*q),
            shoulder: self.calibration.map_or([f64::NAN; 2], |c| c.angles(q)),
            euler_deg: if self.axes.iter().any(Option::is_some) { euler_deg(q) } else { [f64::NAN; 3] },
        }
    }

    /// Joint `j`'s angle at this reading, whose IMU gives `imu`.
    fn angle(&self, j: usize, imu: &ImuAngles) -> Result<f64, BackendError> {
        match self.wiring[j].angle {
            JointAngle::Shoulder(i) => Ok(imu.shoulder[i]),
            JointAngle::Axis(_) => Ok(self.axes[j].map_or(f64::NAN, |m| m.angle(imu.euler_deg))),
            JointAngle::Imu(l) => match self.links[j] {
                Some(cal) => {
                    let reference = l.reference.map(|r| self.orientation(r, imu)).transpose()?;
                    cal.angle(&self.orientation(l.imu, imu)?, reference.as_ref()).map_err(sensor)
                }
                None => Ok(f64::NAN),
            },
            JointAngle::Analog(a) => match self.board.adc(a.board).get(a.channel) {
                Some(&raw) => a.angle(raw).map_err(sensor),
                None => Err(sensor(format!(
                    "no reading of analog channel {} of board {} yet: is it a line-protocol board of version 2?",
                    a.channel, a.board
                ))),
            },
        }
    }

    /// The orientation of IMU `id` at the reading whose pacing IMU gives `imu`.
    fn orientation(&self, id: ImuId, imu: &ImuAngles) -> Result<nalgebra::UnitQuaternion<f64>, BackendError> {
        match id {
            ImuId::Pacing => imu.pacing,
            ImuId::Named(i) => self.named_now[i],
        }
        .ok_or_else(|| sensor("an IMU has sent no orientation yet"))
    }

    /// Calibrate the IMUs' angle sources so that this reading is the angles `at`.
    fn calibrate(&mut self, reading: &Reading, at: &[f64]) -> Result<(), BackendError> {
        let imu = self.imu_angles(reading);
        for j in 0..self.wiring.len() {
            if let JointAngle::Imu(l) = self.wiring[j].angle {
                let q = self.orientation(l.imu, &imu)?;
                self.links[j] = Some(match l.reference {
                    None => l.link.against_gravity(&q, at[j]).map_err(sensor)?,
                    Some(r) => l.link.against(&self.orientation(r, &imu)?, &q, at[j]),
                });
            }
        }
        let Some(q) = reading.orientation else { return Ok(()) };
        if self.wiring.iter().any(|w| matches!(w.angle, JointAngle::Shoulder(_))) {
            let shoulder = [0, 1].map(|i| {
                self.wiring.iter().zip(at).find(|(w, _)| w.angle == JointAngle::Shoulder(i)).map_or(0.0, |(_, &a)| a)
            });
            self.calibration = Some(self.mapping.calibrate(&q, shoulder).map_err(sensor)?);
        }
        for (j, w) in self.wiring.iter().enumerate() {
            if let JointAngle::Axis(m) = w.angle {
                self.axes[j] = Some(m.calibrated(euler_deg(&q), at[j]));
            }
        }
        Ok(())
    }

    /// Read the arm until it has been within the tolerance of `start` for the hold time.
    fn wait_for_start(&mut self, start: &[f64]) -> Result<(), BackendError> {
        let StartCheck { tolerance_rad, hold, timeout } = self.start_check;
        let begin = Instant::now();
        let mut held_since = None;
        loop {
            let r = self.next_reading(true)?;
            let imu = self.imu_angles(&r);
            let angles = (0..self.wiring.len()).map(|j| self.angle(j, &imu)).collect::<Result<Vec<f64>, _>>()?;
            // NaN compares false: an unreadable angle is not near the start.
            if angles.iter().zip(start).all(|(a, s)| (a - s).abs() <= tolerance_rad) {
                if r.at - *held_since.get_or_insert(r.at) >= hold {
                    return Ok(());
                }
            } else {
                held_since = None;
            }
            if begin.elapsed() > timeout {
                let list = |v: &[f64]| v.iter().map(|a| format!("{a:.4}")).collect::<Vec<_>>().join(", ");
                return Err(BackendError::NotReady(format!(
                    "the arm did not come back to within {tolerance_rad} rad of the start [{}] for {:?} \
                     in {timeout:?} (it is at [{}]); check the rig before the next trial",
                    list(start),
                    hold,
                    list(&angles)
                )));
            }
        }
    }
}

/// The angles one IMU reading gives its joints.
struct ImuAngles {
    pacing: Option<nalgebra::UnitQuaternion<f64>>,
    shoulder: [f64; 2],
    euler_deg: [f64; 3],
}

impl ImuAngles {
    /// No IMU: nothing is known.
    const NONE: ImuAngles = ImuAngles { pacing: None, shoulder: [f64::NAN; 2], euler_deg: [f64::NAN; 3] };
}

/// How long a line board may take to send its first analog readings after a beat.
const FIRST_READINGS: Duration = Duration::from_secs(1);

/// What one cycle read: when, the IMU's orientation if there is an IMU, and how many
/// readings were skipped since the last.
struct Reading {
    at: Instant,
    orientation: Option<nalgebra::UnitQuaternion<f64>>,
    missed: u32,
}

fn euler_deg(q: &nalgebra::UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = q.euler_angles();
    [r.to_degrees(), p.to_degrees(), y.to_degrees()]
}

impl<R: Read, B: Board> Backend for Hardware<R, B> {
    fn reset(&mut self, initial_angle: &[f64], _seed: u64) -> Result<(), BackendError> {
        self.board.safe_state().map_err(actuator)?;
        if initial_angle.len() != self.wiring.len() {
            return Err(BackendError::Other(format!(
                "{} initial angles for a rig of {} joints",
                initial_angle.len(),
                self.wiring.len()
            )));
        }
        // Frames that queued while the host did something else (the first trial's board
        // handshake takes seconds) are stale.
        if let Some(imu) = self.imu.as_mut() {
            imu.skip_backlog(Duration::from_millis(200)).map_err(sensor)?;
        }
        self.next_tick = None;
        for imu in &self.named {
            imu.first()?;
        }
        if self.measures_every_joint() {
            self.wait_for_start(initial_angle)?;
        }
        let r = self.next_reading(true)?;
        self.calibrate(&r, initial_angle)?;
        if let Some(second) = &self.second {
            let q2 = second.imu.first()?;
            let at = [initial_angle[0], initial_angle[1]];
            let c = self.mapping.calibrate(&q2, at).map_err(sensor)?;
            self.second.as_mut().expect("just seen").calibrated = Some(c);
        }
        if let Some((mocap, _)) = self.truth.as_mut() {
            // The latency is logged over the trial's first second, from now.
            let _ = mocap.timing();
            self.truth_timed = false;
            if let Err(why) = mocap.calibrate(r.at, initial_angle) {
                if mocap.required() {
                    return Err(BackendError::NotReady(format!("{why} (truth.required)")));
                }
                self.events.push_back(("warning", format!("no truth this trial: {why}")));
            }
        }
        // A trial's time starts at the sample its sensors (and their truth) were calibrated at,
        // so that whatever reads its log can take the truth's calibration there too.
        self.trial_start = r.at;
        if let Some((mocap, t0)) = self.truth.as_mut() {
            *t0 = mocap.seconds(self.trial_start);
        }
        Ok(())
    }

    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        let r = self.next_reading(false)?;
        let imu = self.imu_angles(&r);
        for j in 0..self.wiring.len() {
            sample.joints[j] = JointSample { angle: self.angle(j, &imu)?, ..JointSample::default() };
        }
        if let Some(second) = &self.second {
            // The second IMU cross-checks the shoulder's kinematics, which every joint then
            // uses (the config makes sure).
            let b = match second.calibrated {
                Some(c) => c.angles(&second.imu.newest()?),
                None => [f64::NAN; 2],
            };
            let (a1, a2) = (sample.joints[0].angle, sample.joints[1].angle);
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
        sample.time_s = r.at.saturating_duration_since(self.trial_start).as_secs_f64();
        sample.missed = r.missed;
        if let Some((mocap, _)) = self.truth.as_mut() {
            // One look at the stream a cycle: a fault with `required`, else a line on a change.
            let lost = mocap.lost();
            if let Some(why) = lost.as_ref().filter(|_| mocap.required()) {
                return Err(sensor(format!("{why} (truth.required)")));
            }
            if let Some((lost, line)) = mocap.change(lost) {
                self.events.push_back((if lost { "warning" } else { "truth" }, line));
            }
            if !self.truth_timed && sample.time_s >= 1.0 {
                self.truth_timed = true;
                self.events.extend(mocap.timing().map(|line| ("truth", line)));
            }
        }
        Ok(())
    }

    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        // Every valve holds and every pump not driving a joint rests at 0.
        self.outputs.pwm_percent.fill(0.0);
        self.outputs.vented.fill(false);
        for (w, &u) in self.wiring.iter().zip(&command.pwm_percent) {
            self.outputs.pwm_percent[w.pump] = u;
        }
        self.board.apply(&self.outputs).map_err(actuator)
    }

    fn safe_stop(&mut self) -> Result<(), BackendError> {
        self.board.safe_state().map_err(actuator)
    }

    fn is_real_time(&self) -> bool {
        true
    }

    fn late_truth(&mut self, time_s: f64, joints: &mut [JointSample]) -> LateTruth {
        match &self.truth {
            Some((mocap, t0)) if !mocap.settle(t0 + time_s, joints) => LateTruth::Pending,
            _ => LateTruth::Settled,
        }
    }

    fn event(&mut self) -> Option<(&'static str, String)> {
        self.events.pop_front()
    }

    fn bodies(&self) -> Vec<String> {
        self.truth.as_ref().map_or_else(Vec::new, |(mocap, _)| mocap.bodies().to_vec())
    }

    fn poses(&mut self, time_s: f64, poses: &mut Vec<softtrack_api::BodyPose>) -> Option<u32> {
        self.truth.as_ref().and_then(|(mocap, t0)| mocap.poses(t0 + time_s, poses))
    }
}
