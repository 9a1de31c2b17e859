//! Motion capture as the rig's ground truth: OptiTrack Motive's rigid bodies over NatNet,
//! turned into each joint's true angle by the same kinematics as the IMUs.
//!
//! A thread reads the stream ([`crate::natnet::Session`]) and keeps the last seconds of
//! frames, each placed on the host's clock: NatNet stamps a frame's mid-exposure and its
//! transmission on the server's high-resolution clock, and the host stamps its arrival. The
//! smallest arrival-minus-transmission over each second is the clock offset plus the
//! network's shortest delay; a line through the last half minute of those minima gives the
//! offset and its drift. A frame's exposure is then an instant on the host's clock, and so
//! is each control cycle's sample: the truth of a cycle is the bodies' orientations at its
//! instant, interpolated (slerp) between the two frames around it. That truth comes a
//! latency after its cycle, so the runner asks for it later ([`softtrack_api::Backend::late_truth`]);
//! a cycle between frames of which a body was not tracked (occluded), or whose frames have
//! not come within the latency limit, has no truth.

use std::collections::VecDeque;
use std::net::{Ipv4Addr, SocketAddrV4};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use nalgebra::UnitQuaternion;
use softtrack_api::JointSample;

use crate::kinematics::{Calibration, LinkAxis, LinkCalibration, OrientationMapping};
use crate::natnet::{NatNetError, Session};

/// Which way Motive's world is up (its streaming and export settings' Up Axis).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Up {
    Y,
    Z,
}

impl Up {
    /// The turn from Motive's world to the kinematics' (z up, as the IMUs' is).
    pub fn to_z_up(self) -> UnitQuaternion<f64> {
        match self {
            Up::Y => UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
            Up::Z => UnitQuaternion::identity(),
        }
    }
}

/// Where one joint's truth comes from: bodies by their place in [`TruthPlan::bodies`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointTruth {
    /// The shoulder's kinematics of the upper arm's body in the torso's frame: joint 0
    /// (abad) or 1 (fe).
    Shoulder { joint: usize, torso: usize, upper_arm: usize, mapping: OrientationMapping },
    /// The body on the link the joint turns, about the joint's axis in that body's frame,
    /// against gravity or against the body on the inner link.
    Link { body: usize, link: LinkAxis, reference: Option<usize> },
}

/// Everything the rig's motion capture needs, checked: where the frames come from, the
/// bodies by name, and each joint's truth.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthPlan {
    /// Motive's stream while the rig runs; none when the truth comes afterwards from a
    /// recorded take (`softtrack truth`).
    pub stream: Option<StreamPlan>,
    pub bodies: BodyPlan,
}

/// Where the stream comes from, and what losing it means.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamPlan {
    pub server: SocketAddrV4,
    pub local: Ipv4Addr,
    pub required: bool,
    pub silence: Duration,
    pub latency_limit: Duration,
}

/// The bodies and what each joint's truth is made of: all that a take needs too.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyPlan {
    pub up: Up,
    /// The rigid bodies by their names in Motive.
    pub bodies: Vec<String>,
    /// One per joint, in the experiment's order.
    pub joints: Vec<JointTruth>,
}

/// One mocap frame: its exposure's instant (on the host's clock for a stream, on the take's
/// for a take), its Motive frame number, and each body's orientation in the kinematics'
/// world (none where Motive did not track it).
#[derive(Clone, Debug)]
pub struct Frame {
    pub at: f64,
    pub number: i32,
    pub orientations: Vec<Option<UnitQuaternion<f64>>>,
    /// Each body's position in the same world, m.
    pub positions: Vec<Option<nalgebra::Vector3<f64>>>,
}

/// The server's clock against the host's, from arrival − transmission minima.
#[derive(Clone, Debug, Default)]
struct ClockMap {
    /// Per second of server time: (server time, smallest arrival − transmission there).
    minima: VecDeque<(f64, f64)>,
}

/// Seconds of minima the offset and drift are fitted over.
const CLOCK_WINDOW: usize = 30;

impl ClockMap {
    fn observe(&mut self, transmit_s: f64, arrival_s: f64) {
        let d = arrival_s - transmit_s;
        match self.minima.back_mut() {
            Some((s, m)) if s.floor() == transmit_s.floor() => {
                if d < *m {
                    (*s, *m) = (transmit_s, d);
                }
            }
            _ => {
                self.minima.push_back((transmit_s, d));
                if self.minima.len() > CLOCK_WINDOW {
                    self.minima.pop_front();
                }
            }
        }
    }

    /// The host's time of server time `s`: a least-squares line through the minima once
    /// there are three seconds of them, the smallest so far before.
    fn host(&self, s: f64) -> f64 {
        let n = self.minima.len();
        if n < 3 {
            return s + self.minima.iter().map(|m| m.1).fold(f64::INFINITY, f64::min);
        }
        let (ms, md) = self.minima.iter().fold((0.0, 0.0), |(a, b), (s, d)| (a + s, b + d));
        let (ms, md) = (ms / n as f64, md / n as f64);
        let (sxy, sxx) =
            self.minima.iter().fold((0.0, 0.0), |(xy, xx), (s, d)| (xy + (s - ms) * (d - md), xx + (s - ms).powi(2)));
        let drift = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        s + md + drift * (s - ms)
    }

    /// The fitted drift of the server's clock against the host's, in parts per million.
    fn drift_ppm(&self) -> f64 {
        (self.host(1.0) - self.host(0.0) - 1.0) * 1e6
    }
}

/// What the reading thread shares with the loop.
#[derive(Debug, Default)]
struct Stream {
    frames: VecDeque<Frame>,
    clock: ClockMap,
    /// The frame period from the stamps, s.
    period: Option<f64>,
    /// When the last frame arrived, s since the base.
    last_arrival: Option<f64>,
    /// Exposure to arrival on the host's clock: (sum, count, max) since the last look.
    latency: (f64, u64, f64),
    /// Why the stream ended, if it did.
    ended: Option<String>,
}

/// Seconds of frames kept: more than any latency limit.
const KEPT_S: f64 = 3.0;

/// The rig's motion capture: the stream, and each joint's truth calibrated at the trial's start.
pub struct Mocap {
    plan: StreamPlan,
    truth: BodyTruth,
    base: Instant,
    stream: Arc<Mutex<Stream>>,
    stop: Arc<AtomicBool>,
    /// The server as it described itself, for messages.
    pub describe: String,
    /// Whether the stream was lost at the last look, so that a change is told once.
    lost: bool,
}

/// How far from a trial's start a frame may be and still calibrate it, when a body was
/// occluded at the start itself: the arm rests there.
const REST_S: f64 = 0.2;

/// How long connecting waits for Motive's answers.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);

/// Where a frame's truth stands for one instant.
#[derive(Clone, Copy)]
pub enum Bracket<'a> {
    /// Its frames may still come.
    Pending,
    /// It has none: before the first frame, across missing frames, or too late.
    Unknown,
    /// Between these two frames, a fraction of the way from the first.
    Between(&'a Frame, &'a Frame, f64),
}

/// The frames around instant `t` among `frames` (in time order, `period` apart when none is
/// missing); `late` when the frames after `t` can no longer come.
pub fn bracket(frames: &VecDeque<Frame>, period: Option<f64>, t: f64, late: bool) -> Bracket<'_> {
    let pending = if late { Bracket::Unknown } else { Bracket::Pending };
    let Some(last) = frames.back() else { return pending };
    if t > last.at {
        return pending;
    }
    let b = frames.partition_point(|f| f.at < t);
    if b == 0 {
        return if frames[0].at == t { Bracket::Between(&frames[0], &frames[0], 0.0) } else { Bracket::Unknown };
    }
    let (fa, fb) = (&frames[b - 1], &frames[b]);
    // Frames missing between them: not a cycle's truth.
    if period.is_some_and(|p| fb.at - fa.at > 2.5 * p) {
        return Bracket::Unknown;
    }
    Bracket::Between(fa, fb, (t - fa.at) / (fb.at - fa.at))
}

/// Each joint's truth from the bodies' orientations, calibrated at a trial's start: the same
/// for a stream and for a take.
#[derive(Clone, Debug)]
pub struct BodyTruth {
    pub plan: BodyPlan,
    /// Each joint's calibration at the last trial's start; none where it could not be made.
    shoulder: Option<Calibration>,
    links: Vec<Option<LinkCalibration>>,
}

impl BodyTruth {
    pub fn new(plan: BodyPlan) -> BodyTruth {
        let joints = plan.joints.len();
        BodyTruth { plan, shoulder: None, links: vec![None; joints] }
    }

    /// No calibration: no truth until the next.
    pub fn forget(&mut self) {
        self.shoulder = None;
        self.links.fill(None);
    }

    /// Every body's orientation at a trial's start `t`, `around` it among `frames`: a body
    /// occluded there is taken from the nearest frame within REST_S that has every body (the
    /// arm is at rest at a trial's start, so that is as good). Empty when there is none.
    pub fn at_start(&self, frames: &VecDeque<Frame>, around: Bracket<'_>, t: f64) -> Vec<Option<UnitQuaternion<f64>>> {
        let bodies = self.plan.bodies.len();
        if let Bracket::Between(a, b, w) = around {
            let q: Vec<_> = (0..bodies).map(|k| slerp(a, b, k, w)).collect();
            if q.iter().all(Option::is_some) {
                return q;
            }
        }
        frames
            .iter()
            .filter(|f| (f.at - t).abs() <= REST_S && f.orientations.iter().all(Option::is_some))
            .min_by(|a, b| (a.at - t).abs().total_cmp(&(b.at - t).abs()))
            .map_or_else(Vec::new, |f| f.orientations.clone())
    }

    /// Calibrate every joint's truth so that it reads `theta` where the bodies are
    /// `orientations` (a trial's start). An error says why there is no truth this trial.
    pub fn calibrate(&mut self, orientations: &[Option<UnitQuaternion<f64>>], theta: &[f64]) -> Result<(), String> {
        self.forget();
        let body = |k: usize| {
            orientations[k]
                .ok_or_else(|| format!("rigid body {:?} is not tracked at the trial's start", self.plan.bodies[k]))
        };
        for (j, truth) in self.plan.joints.iter().enumerate() {
            match *truth {
                JointTruth::Shoulder { torso, upper_arm, mapping, .. } => {
                    if self.shoulder.is_none() {
                        let q = self.plan.up.torso_frame(&body(torso)?, &body(upper_arm)?);
                        let shoulder = self.shoulder_angles(theta);
                        self.shoulder =
                            Some(mapping.calibrate(&q, shoulder).map_err(|e| format!("motion capture: {e}"))?);
                    }
                }
                JointTruth::Link { body: k, link, reference } => {
                    let q = body(k)?;
                    self.links[j] = Some(match reference {
                        None => link.against_gravity(&q, theta[j]).map_err(|e| format!("motion capture: {e}"))?,
                        Some(r) => link.against(&body(r)?, &q, theta[j]),
                    });
                }
            }
        }
        Ok(())
    }

    /// The shoulder's two angles among `theta` (0 for one the plan does not have).
    fn shoulder_angles(&self, theta: &[f64]) -> [f64; 2] {
        [0, 1].map(|i| {
            self.plan
                .joints
                .iter()
                .zip(theta)
                .find(|(t, _)| matches!(t, JointTruth::Shoulder { joint, .. } if *joint == i))
                .map_or(0.0, |(_, &a)| a)
        })
    }

    /// Joint `j`'s angle from the bodies' orientations `q`, with this trial's calibration.
    fn angle(&self, j: usize, q: &dyn Fn(usize) -> Option<UnitQuaternion<f64>>) -> Option<f64> {
        match self.plan.joints[j] {
            JointTruth::Shoulder { joint, torso, upper_arm, .. } => {
                let c = self.shoulder?;
                Some(c.angles(&self.plan.up.torso_frame(&q(torso)?, &q(upper_arm)?))[joint])
            }
            JointTruth::Link { body, reference, .. } => {
                let c = self.links[j]?;
                let reference = match reference {
                    Some(r) => Some(q(r)?),
                    None => None,
                };
                c.angle(&q(body)?, reference.as_ref()).ok()
            }
        }
    }

    /// Each joint's true angle and velocity at an instant `around` frames into `joints` (none
    /// without frames around it, or a body untracked in either).
    pub fn settle(&self, around: Bracket<'_>, joints: &mut [JointSample]) {
        let Bracket::Between(a, b, w) = around else {
            for js in joints.iter_mut() {
                (js.true_angle, js.true_velocity) = (None, None);
            }
            return;
        };
        let dt = b.at - a.at;
        for (j, js) in joints.iter_mut().enumerate() {
            let at = self.angle(j, &|k| slerp(a, b, k, w));
            let ends = self.angle(j, &|k| a.orientations[k]).zip(self.angle(j, &|k| b.orientations[k]));
            (js.true_angle, js.true_velocity) = match (at, ends) {
                // The velocity: the mean over the frame interval around the instant.
                (Some(theta), Some((ta, tb))) => (Some(theta), Some(if dt > 0.0 { (tb - ta) / dt } else { 0.0 })),
                _ => (None, None),
            };
        }
    }

    /// How fast the bodies turn between frames `a` and `b`, without any calibration: the sum,
    /// over the shoulder and each other joint, of the angular speed of its body against its
    /// reference (the torso's, the inner link's, or the world), rad/s. None where a body is
    /// untracked. The IMUs' counterpart: the shoulder's √(abaḋ² + fė²), each other joint's |θ̇|.
    pub fn speed(&self, a: &Frame, b: &Frame) -> Option<f64> {
        let dt = b.at - a.at;
        if dt <= 0.0 {
            return None;
        }
        let turn = |f: &Frame, body: usize, reference: Option<usize>| -> Option<UnitQuaternion<f64>> {
            let q = f.orientations[body]?;
            Some(match reference {
                Some(r) => f.orientations[r]?.inverse() * q,
                None => q,
            })
        };
        let mut sum = 0.0;
        let mut shoulder = false;
        for truth in &self.plan.joints {
            let (body, reference) = match *truth {
                JointTruth::Shoulder { .. } if shoulder => continue,
                JointTruth::Shoulder { torso, upper_arm, .. } => {
                    shoulder = true;
                    (upper_arm, Some(torso))
                }
                JointTruth::Link { body, reference, .. } => (body, reference),
            };
            let (qa, qb) = (turn(a, body, reference)?, turn(b, body, reference)?);
            sum += qa.angle_to(&qb) / dt;
        }
        Some(sum)
    }
}

impl Mocap {
    /// Connect to Motive, find every body of the plan by name, and start reading frames.
    pub fn connect(plan: StreamPlan, bodies: BodyPlan) -> Result<Mocap, String> {
        let session = Session::connect(plan.server, plan.local, CONNECT_TIMEOUT).map_err(|e| e.to_string())?;
        let mut ids = Vec::with_capacity(bodies.bodies.len());
        for name in &bodies.bodies {
            match session.bodies.iter().find(|b| &b.name == name) {
                Some(b) => ids.push(b.id),
                None => {
                    let known: Vec<&str> = session.bodies.iter().map(|b| b.name.as_str()).collect();
                    return Err(format!(
                        "Motive at {} has no rigid body named {name:?}; its rigid bodies are {known:?} \
                         (names as in Motive's Assets pane, which streams them)",
                        plan.server
                    ));
                }
            }
        }
        let info = &session.info;
        let describe = format!(
            "{} {} at {}, NatNet {}, {}",
            info.application_name,
            info.server_version,
            plan.server,
            info.protocol_version,
            if info.connection.multicast { "multicast" } else { "unicast" }
        );
        let base = Instant::now();
        let stream = Arc::new(Mutex::new(Stream::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let clock_hz = info.high_res_clock_frequency as f64;
        let to_z_up = bodies.up.to_z_up();
        read_frames(session, ids, clock_hz, to_z_up, base, stream.clone(), stop.clone());
        Ok(Mocap { plan, truth: BodyTruth::new(bodies), base, stream, stop, describe, lost: false })
    }

    /// Whether losing the stream stops a trial.
    pub fn required(&self) -> bool {
        self.plan.required
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Stream> {
        self.stream.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The host's instant `at` in the stream's seconds.
    pub fn seconds(&self, at: Instant) -> f64 {
        at.saturating_duration_since(self.base).as_secs_f64() - self.base.saturating_duration_since(at).as_secs_f64()
    }

    /// Whether the stream is lost now (no frame for `silence`, or it ended), and why.
    pub fn lost(&self) -> Option<String> {
        let s = self.lock();
        if let Some(why) = &s.ended {
            return Some(format!("motion capture ({}) ended: {why}", self.describe));
        }
        let now = self.seconds(Instant::now());
        let silent = now - s.last_arrival.unwrap_or(0.0);
        (silent > self.plan.silence.as_secs_f64()).then(|| {
            format!(
                "motion capture ({}) sent no frame for {:.0} ms (limit {} ms, truth.silence_ms)",
                self.describe,
                silent * 1e3,
                self.plan.silence.as_millis()
            )
        })
    }

    /// The stream's state worth a line in the log, once it changes: lost, or back. `lost`
    /// is [`Mocap::lost`] now, which the caller has already asked for.
    pub fn change(&mut self, lost: Option<String>) -> Option<(bool, String)> {
        if lost.is_some() == self.lost {
            return None;
        }
        self.lost = lost.is_some();
        Some(match lost {
            Some(why) => (true, why),
            None => (false, format!("motion capture ({}) is back", self.describe)),
        })
    }

    /// The frames' latency since the last call (exposure to arrival, on the host's clock)
    /// and the clock's drift, as a line for the log.
    pub fn timing(&self) -> Option<String> {
        let mut s = self.lock();
        let (sum, n, max) = std::mem::take(&mut s.latency);
        (n > 0).then(|| {
            format!(
                "motion capture ({}): {n} frames at {:.1} Hz, latency from exposure to the host mean {:.1} ms, max {:.1} ms; \
                 server clock drift {:.1} ppm",
                self.describe,
                s.period.map_or(0.0, |p| 1.0 / p),
                sum / n as f64 * 1e3,
                max * 1e3,
                s.clock.drift_ppm()
            )
        })
    }

    /// Wait (at most the latency limit, and a little more) for the truth of instant `at`,
    /// then calibrate every joint's truth so that it reads `theta` there. Between trials:
    /// the rig is safe, so this may wait. An error says why there is no truth this trial.
    pub fn calibrate(&mut self, at: Instant, theta: &[f64]) -> Result<(), String> {
        self.truth.forget();
        let t = self.seconds(at);
        let deadline = Instant::now() + self.plan.latency_limit + Duration::from_millis(50);
        let orientations = loop {
            {
                let s = self.lock();
                let now = self.seconds(Instant::now());
                match bracket(&s.frames, s.period, t, self.late(t, now)) {
                    Bracket::Pending if Instant::now() <= deadline => {}
                    Bracket::Pending => break Vec::new(),
                    around => break self.truth.at_start(&s.frames, around, t),
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        };
        if orientations.is_empty() {
            return Err(match self.lost() {
                Some(why) => why,
                None => format!("motion capture ({}) has no frame around the trial's start", self.describe),
            });
        }
        self.truth.calibrate(&orientations, theta)
    }

    /// Whether the truth of instant `t` is too late to come, at `now`.
    fn late(&self, t: f64, now: f64) -> bool {
        now - t > self.plan.latency_limit.as_secs_f64()
    }

    /// The truth of the sample at instant `t` (stream seconds) into `joints`, if it has
    /// come; `false` while it may still come.
    pub fn settle(&self, t: f64, joints: &mut [JointSample]) -> bool {
        let s = self.lock();
        let now = self.seconds(Instant::now());
        match bracket(&s.frames, s.period, t, self.late(t, now)) {
            Bracket::Pending => false,
            around => {
                self.truth.settle(around, joints);
                true
            }
        }
    }

    /// The bodies (named by the plan's `bodies`) at instant `t`, each tracked in both frames
    /// around it, interpolated (position linearly, orientation by slerp), into `poses`; and
    /// the Motive frame number nearer to `t`. None without frames around it.
    pub fn poses(&self, t: f64, poses: &mut Vec<softtrack_api::BodyPose>) -> Option<u32> {
        let s = self.lock();
        let Bracket::Between(a, b, w) = bracket(&s.frames, s.period, t, false) else { return None };
        poses_between(a, b, w, poses)
    }

    /// The bodies' names in Motive, as [`Mocap::poses`] numbers them.
    pub fn bodies(&self) -> &[String] {
        &self.truth.plan.bodies
    }
}

/// The bodies tracked in both frames `a` and `b`, a fraction `w` of the way between them, into
/// `poses`; and the Motive frame number nearer.
pub fn poses_between(a: &Frame, b: &Frame, w: f64, poses: &mut Vec<softtrack_api::BodyPose>) -> Option<u32> {
    for k in 0..a.orientations.len() {
        let (Some(q), Some(pa), Some(pb)) = (slerp(a, b, k, w), a.positions[k], b.positions[k]) else { continue };
        let p = pa.lerp(&pb, w);
        poses.push(softtrack_api::BodyPose { body: k, position: [p.x, p.y, p.z], orientation: [q.i, q.j, q.k, q.w] });
    }
    u32::try_from(if w < 0.5 { a.number } else { b.number }).ok()
}

impl Drop for Mocap {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Body `k`'s orientation a fraction `w` of the way from frame `a` to frame `b`, if both
/// tracked it.
fn slerp(a: &Frame, b: &Frame, k: usize, w: f64) -> Option<UnitQuaternion<f64>> {
    let (qa, qb) = (a.orientations[k]?, b.orientations[k]?);
    Some(qa.try_slerp(&qb, w, 1e-12).unwrap_or(if w < 0.5 { qa } else { qb }))
}

impl Up {
    /// The upper arm's orientation (in the z-up world) in the torso body's frame, itself
    /// turned up as the world: Motive makes a body with the world's axes, so the torso's
    /// frame is Motive's world as it was then, with the mannequin upright.
    fn torso_frame(self, torso: &UnitQuaternion<f64>, upper_arm: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        self.to_z_up() * torso.inverse() * upper_arm
    }
}

/// Read frames on a thread until `stop`: each one placed on the host's clock and kept.
fn read_frames(
    mut session: Session,
    ids: Vec<i32>,
    clock_hz: f64,
    to_z_up: UnitQuaternion<f64>,
    base: Instant,
    stream: Arc<Mutex<Stream>>,
    stop: Arc<AtomicBool>,
) {
    std::thread::spawn(move || {
        let mut last: Option<(i32, f64)> = None;
        while !stop.load(Ordering::Relaxed) {
            let frame = match session.next_frame(Duration::from_millis(100)) {
                Ok(Some(frame)) => frame,
                Ok(None) => continue,
                Err(e @ (NatNetError::Decode(..) | NatNetError::Socket(..))) => {
                    stream.lock().unwrap_or_else(PoisonError::into_inner).ended = Some(e.to_string());
                    return;
                }
                Err(_) => continue,
            };
            let arrival = base.elapsed().as_secs_f64();
            let timing = frame.timing;
            let (mid, transmit) = (timing.camera_mid_exposure as f64 / clock_hz, timing.transmit as f64 / clock_hz);
            let mut orientations = Vec::with_capacity(ids.len());
            let mut positions = Vec::with_capacity(ids.len());
            for id in &ids {
                let tracked = frame.rigid_bodies.iter().find(|b| b.id == *id).filter(|b| b.tracking_valid());
                orientations.push(tracked.map(|b| {
                    let [x, y, z, w] = b.orientation.map(f64::from);
                    to_z_up * UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
                }));
                positions.push(tracked.map(|b| to_z_up * nalgebra::Vector3::from(b.position.map(f64::from))));
            }
            let mut s = stream.lock().unwrap_or_else(PoisonError::into_inner);
            s.clock.observe(transmit, arrival);
            let at = s.clock.host(mid);
            if let Some((n, m)) = last
                && frame.frame_number > n
                && mid > m
            {
                let p = (mid - m) / f64::from(frame.frame_number - n);
                // The smallest step seen: frames dropped on the way do not lengthen it.
                s.period = Some(s.period.map_or(p, |q: f64| q.min(p)));
            }
            last = Some((frame.frame_number, mid));
            let latency = arrival - at;
            s.latency = (s.latency.0 + latency, s.latency.1 + 1, s.latency.2.max(latency));
            s.last_arrival = Some(arrival);
            // A frame out of order (or a server that restarted its clock) starts afresh.
            if s.frames.back().is_some_and(|f| f.at >= at) {
                s.frames.clear();
            }
            s.frames.push_back(Frame { at, number: frame.frame_number, orientations, positions });
            while s.frames.front().is_some_and(|f| f.at < at - KEPT_S) {
                s.frames.pop_front();
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_map_finds_offset_and_drift_from_the_fastest_frames() {
        let mut c = ClockMap::default();
        // Server 2.5 s behind, running 100 ppm slow against the host; network delay 0.2 ms
        // and up to 3 ms more on most frames.
        let mut jitter = 0x2545_F491_4F6C_DD1Du64;
        for k in 0..(120 * 40) {
            let s = f64::from(k) / 120.0;
            jitter ^= jitter << 13;
            jitter ^= jitter >> 7;
            jitter ^= jitter << 17;
            let extra = if k % 7 == 0 { 0.0 } else { (jitter % 3000) as f64 * 1e-6 };
            let host = s * (1.0 + 100e-6) + 2.5 + 0.0002 + extra;
            c.observe(s, host);
        }
        let s = 35.0;
        let truth = s * (1.0 + 100e-6) + 2.5 + 0.0002;
        assert!((c.host(s) - truth).abs() < 5e-5, "{} against {truth}", c.host(s));
        assert!((c.drift_ppm() - 100.0).abs() < 5.0, "{}", c.drift_ppm());
    }
}
