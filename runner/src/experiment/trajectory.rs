//! Desired joint trajectories: each gives θd, θ̇d and θ̈d at any time, but a reference from
//! a topic, which gives it cycle by cycle as messages come (`Follower`).

use std::path::Path;
use std::sync::{Arc, Mutex};

use crate::experiment::control::Reference;

/// Quintic time scaling from `start_rad` to `target_rad` over `move_s`, beginning at
/// `delay_s`, with zero velocity and acceleration at both ends, then holding the target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quintic {
    pub start_rad: f64,
    pub target_rad: f64,
    pub delay_s: f64,
    pub move_s: f64,
}

impl Quintic {
    #[inline(always)]
    pub fn at(&self, t: f64) -> Reference {
        let d = self.target_rad - self.start_rad;
        let inv = 1.0 / self.move_s;
        let tau = ((t - self.delay_s) * inv).clamp(0.0, 1.0);
        // s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ is the unique quintic with s(0)=0, s(1)=1 and zero first
        // and second derivatives at both ends, so the holds before and after the move need no
        // branch of their own: at τ = 0 and τ = 1 both derivatives come out exactly 0. Only
        // the held target is selected, so that it is exactly `target_rad`.
        let (t2, t3) = (tau * tau, tau * tau * tau);
        let s = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
        let ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2);
        let dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2);
        Reference {
            angle: if tau >= 1.0 { self.target_rad } else { self.start_rad + d * s },
            velocity: d * ds * inv,
            acceleration: d * dds * inv * inv,
        }
    }
}

/// What a trajectory does where its formula leaves the joint range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutOfRange {
    /// The file is rejected at validation.
    Reject,
    /// The desired angle is held at the limit, with zero velocity and acceleration there.
    Clamp,
}

/// `θd(t) = A/2 · sin(f t + h) + A/2` (docs/src/paper.md section 5), with f in rad/s.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Harmonic {
    pub amplitude_rad: f64,
    pub frequency_rad_per_s: f64,
    pub phase_rad: f64,
}

impl Harmonic {
    pub fn at(&self, t: f64) -> Reference {
        let (a, f) = (self.amplitude_rad / 2.0, self.frequency_rad_per_s);
        let arg = f * t + self.phase_rad;
        // libm's sin and cos, as the plant's: the same bits on every machine.
        let (sin, cos) = (libm::sin(arg), libm::cos(arg));
        Reference { angle: a * sin + a, velocity: a * f * cos, acceleration: -a * f * f * sin }
    }
}

/// A recorded demonstration replayed as the desired trajectory: samples of angle, velocity
/// and acceleration at increasing times, linearly interpolated; before the first sample and
/// after the last it holds the end angle at rest.
#[derive(Clone, Debug, PartialEq)]
pub struct Recorded {
    /// The CSV, as read.
    pub source: crate::storage::Input,
    time_s: Vec<f64>,
    angle: Vec<f64>,
    velocity: Vec<f64>,
    acceleration: Vec<f64>,
}

/// Why a demonstration file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error(transparent)]
    Read(#[from] crate::storage::ReadError),
    #[error("{path}:{line}: {message}")]
    Format { path: String, line: usize, message: String },
}

impl Recorded {
    /// Read a CSV with a header naming `time_s`, `<column>_rad` and optionally
    /// `<column>_rad_per_s`. Velocity, where absent, is the central difference of the angle;
    /// acceleration is always the central difference of the velocity. Both derivatives are
    /// then smoothed by a centred moving average over `smoothing_s` (zero phase, so the
    /// replay is not delayed), because differencing an IMU angle amplifies its quantisation
    /// steps into spikes the feedforward would send straight to the pumps.
    pub fn from_csv(path: &Path, column: &str, smoothing_s: f64) -> Result<Recorded, RecordingError> {
        let shown = path.display().to_string();
        let (text, source) = crate::storage::read_input(path, crate::storage::Limit::Csv)?;
        let fmt = |line: usize, message: String| RecordingError::Format { path: shown.clone(), line, message };
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
        let (hline, header) = lines.next().ok_or_else(|| fmt(1, "empty file, expected a header".into()))?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let find = |name: &str| names.iter().position(|n| *n == name);
        let t_col = find("time_s").ok_or_else(|| fmt(hline + 1, format!("no column `time_s` in header `{header}`")))?;
        let angle_name = format!("{column}_rad");
        let a_col = find(&angle_name)
            .ok_or_else(|| fmt(hline + 1, format!("no column `{angle_name}` in header `{header}`")))?;
        let v_col = find(&format!("{column}_rad_per_s"));

        let (mut time_s, mut angle, mut velocity) = (Vec::new(), Vec::new(), Vec::new());
        for (i, line) in lines {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let num = |col: usize, what: &str| -> Result<f64, RecordingError> {
                let raw = fields.get(col).ok_or_else(|| fmt(i + 1, format!("missing {what}")))?;
                let x: f64 = raw.parse().map_err(|_| fmt(i + 1, format!("{what} `{raw}` is not a number")))?;
                if x.is_finite() { Ok(x) } else { Err(fmt(i + 1, format!("{what} `{raw}` is not finite"))) }
            };
            let t = num(t_col, "time_s")?;
            if let Some(&last) = time_s.last() {
                if t <= last {
                    return Err(fmt(i + 1, format!("time_s {t} does not increase (previous {last})")));
                }
            }
            time_s.push(t);
            angle.push(num(a_col, &angle_name)?);
            if let Some(c) = v_col {
                velocity.push(num(c, "velocity")?);
            }
        }
        if time_s.len() < 3 {
            return Err(fmt(1, format!("{} samples, need at least 3", time_s.len())));
        }
        // A real sensor's sample times are irregular: two frames read together are
        // microseconds apart, and a difference over them turns the angle's last-bit noise into
        // a velocity spike that no moving average hides. So differentiate on a uniform grid
        // at the recording's mean interval.
        let grid = uniform_grid(&time_s);
        angle = resample(&time_s, &angle, &grid);
        if v_col.is_some() {
            velocity = resample(&time_s, &velocity, &grid);
        }
        time_s = grid;
        if v_col.is_none() {
            velocity = central_difference(&time_s, &angle);
        }
        let mut acceleration = central_difference(&time_s, &velocity);
        let mean_dt = (time_s[time_s.len() - 1] - time_s[0]) / (time_s.len() - 1) as f64;
        let half = ((smoothing_s / mean_dt / 2.0).round() as usize).min(time_s.len() / 2);
        if half > 0 {
            velocity = moving_average(&velocity, half);
            acceleration = moving_average(&acceleration, half);
        }
        Ok(Recorded { source, time_s, angle, velocity, acceleration })
    }

    pub fn duration_s(&self) -> f64 {
        self.time_s[self.time_s.len() - 1]
    }

    pub fn at(&self, t: f64) -> Reference {
        let n = self.time_s.len();
        if t <= self.time_s[0] {
            return Reference { angle: self.angle[0], velocity: 0.0, acceleration: 0.0 };
        }
        if t >= self.time_s[n - 1] {
            return Reference { angle: self.angle[n - 1], velocity: 0.0, acceleration: 0.0 };
        }
        let i = self.time_s.partition_point(|&x| x <= t) - 1;
        let w = (t - self.time_s[i]) / (self.time_s[i + 1] - self.time_s[i]);
        let lerp = |v: &[f64]| v[i] + w * (v[i + 1] - v[i]);
        Reference { angle: lerp(&self.angle), velocity: lerp(&self.velocity), acceleration: lerp(&self.acceleration) }
    }
}

/// As many points as `t`, evenly spaced over the same span.
fn uniform_grid(t: &[f64]) -> Vec<f64> {
    let (t0, n) = (t[0], t.len());
    let dt = (t[n - 1] - t0) / (n - 1) as f64;
    (0..n).map(|k| if k == n - 1 { t[n - 1] } else { t0 + k as f64 * dt }).collect()
}

/// `x(t)` linearly interpolated at the times `at`, which lie within `t`.
fn resample(t: &[f64], x: &[f64], at: &[f64]) -> Vec<f64> {
    at.iter()
        .map(|&s| {
            let i = t.partition_point(|&u| u <= s).clamp(1, t.len() - 1) - 1;
            let w = (s - t[i]) / (t[i + 1] - t[i]);
            x[i] + w * (x[i + 1] - x[i])
        })
        .collect()
}

fn central_difference(t: &[f64], x: &[f64]) -> Vec<f64> {
    let n = t.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (x[b] - x[a]) / (t[b] - t[a])
        })
        .collect()
}

fn moving_average(x: &[f64], half: usize) -> Vec<f64> {
    let n = x.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half).min(n - 1));
            x[a..=b].iter().sum::<f64>() / (b - a + 1) as f64
        })
        .collect()
}

/// The message a `topic` trajectory reads.
#[derive(schemars::JsonSchema, Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TopicMessage {
    /// `std_msgs/msg/Float64`: θd alone (its velocity and acceleration taken as 0).
    #[default]
    Float64,
    /// `trajectory_msgs/msg/JointTrajectoryPoint`: θd with its velocity and acceleration.
    JointTrajectoryPoint,
}

impl TopicMessage {
    /// The ROS 2 type, as `package/msg/Type`.
    pub fn ros_type(self) -> (&'static str, &'static str) {
        match self {
            TopicMessage::Float64 => ("std_msgs", "Float64"),
            TopicMessage::JointTrajectoryPoint => ("trajectory_msgs", "JointTrajectoryPoint"),
        }
    }
}

/// θd from a ROS 2 topic: the latest message, held between messages, moved towards at most
/// `max_velocity_rad_per_s`, and held with zero velocity once no message has come for
/// `timeout_s`. Until the first message it holds `start_rad`.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicReference {
    /// The topic's full name.
    pub topic: String,
    pub message: TopicMessage,
    /// The element of a `JointTrajectoryPoint`'s arrays that is this joint's.
    pub index: usize,
    pub timeout_s: f64,
    pub max_velocity_rad_per_s: f64,
    pub start_rad: f64,
    /// Where the node puts what arrives.
    pub feed: Feed,
}

/// The latest reference received on a topic, shared by the node that receives it and the
/// trial that follows it: the node replaces it, the loop looks without ever waiting.
#[derive(Clone, Debug, Default)]
pub struct Feed(Arc<Mutex<Received>>);

/// What a feed holds: how many messages have come, and the last.
#[derive(Clone, Copy, Debug, Default)]
struct Received {
    count: u64,
    reference: Reference,
}

/// Where a feed is, not what it holds, is all two trajectories share.
impl PartialEq for Feed {
    fn eq(&self, _: &Feed) -> bool {
        true
    }
}

impl Feed {
    /// A message has come (the node's side).
    pub fn put(&self, reference: Reference) {
        let mut r = self.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        r.count += 1;
        r.reference = reference;
    }

    /// The latest message if it is newer than the `seen`-th, with its number. The loop's
    /// side: while the node holds the lock (a copy's time), this is the previous answer.
    fn newer_than(&self, seen: u64) -> Option<(u64, Reference)> {
        let r = self.0.try_lock().ok()?;
        (r.count != seen).then_some((r.count, r.reference))
    }
}

/// A change in whether a topic reference is being fed, logged as an event.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FeedChange {
    /// No message for `timeout_s`: θd holds still.
    Stale,
    /// Messages come again after a stale period.
    Fresh,
}

impl FeedChange {
    /// The event's kind in the log.
    pub fn kind(self) -> &'static str {
        match self {
            FeedChange::Stale => "stale",
            FeedChange::Fresh => "fresh",
        }
    }

    /// The event's message, for `joint` following `t`.
    pub fn describe(self, joint: &str, t: &TopicReference) -> String {
        match self {
            FeedChange::Stale => format!(
                "{joint}: no message on {} for {} s: the reference holds still until one comes",
                t.topic, t.timeout_s
            ),
            FeedChange::Fresh => format!("{joint}: messages on {} again", t.topic),
        }
    }
}

/// One trial's following of a [`TopicReference`], cycle by cycle.
#[derive(Clone, Debug)]
pub struct Follower {
    seen: u64,
    /// The trial time of the cycle the last message was first seen at (0 before any).
    last_message_s: f64,
    /// What the topic asks for now.
    target: Reference,
    /// The reference of the previous cycle.
    held: Reference,
    stale: bool,
}

impl Follower {
    pub fn new(t: &TopicReference) -> Follower {
        let start = Reference { angle: t.start_rad, velocity: 0.0, acceleration: 0.0 };
        // A trial follows what comes during it: a message left from before is not news.
        let seen = t.feed.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner).count;
        Follower { seen, last_message_s: 0.0, target: start, held: start, stale: false }
    }

    /// The reference at the cycle at `time_s`, `period_s` after the previous one, within
    /// `range`; and whether the feed went stale or fresh at it.
    pub fn next(
        &mut self,
        t: &TopicReference,
        time_s: f64,
        period_s: f64,
        range: (f64, f64),
    ) -> (Reference, Option<FeedChange>) {
        let mut change = None;
        if let Some((count, reference)) = t.feed.newer_than(self.seen) {
            self.seen = count;
            self.last_message_s = time_s;
            self.target = reference;
            if self.stale {
                self.stale = false;
                change = Some(FeedChange::Fresh);
            }
        } else if !self.stale && time_s - self.last_message_s > t.timeout_s {
            self.stale = true;
            self.target = Reference { angle: self.held.angle, velocity: 0.0, acceleration: 0.0 };
            change = Some(FeedChange::Stale);
        }
        // Outside the joint range, the reference holds at the limit, as a clamped one does.
        let want = if (range.0..=range.1).contains(&self.target.angle) {
            self.target
        } else {
            Reference { angle: self.target.angle.clamp(range.0, range.1), velocity: 0.0, acceleration: 0.0 }
        };
        let step = t.max_velocity_rad_per_s * period_s;
        let delta = want.angle - self.held.angle;
        let next = if delta.abs() <= step {
            want
        } else {
            // Limited: moving at the limit towards what was asked, with no acceleration.
            let step = step.copysign(delta);
            Reference { angle: self.held.angle + step, velocity: step / period_s, acceleration: 0.0 }
        };
        self.held = next;
        (next, change)
    }
}

/// The kinds of trajectory, with what each does outside the joint range.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    Quintic(Quintic),
    Harmonic(Harmonic),
    Recorded(Recorded),
    Topic(TopicReference),
}

#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    pub shape: Shape,
    pub out_of_range: OutOfRange,
    /// The joint range the desired angle is clamped to when `out_of_range` is `Clamp`.
    pub range: (f64, f64),
}

impl Trajectory {
    /// The raw formula, before any clamping. Inlined into the session loop: called, it
    /// returns its reference through memory, and the loop's next 16-byte load of it stalls on
    /// store forwarding.
    #[inline(always)]
    pub fn formula_at(&self, t: f64) -> Reference {
        match &self.shape {
            Shape::Quintic(q) => q.at(t),
            Shape::Harmonic(h) => h.at(t),
            Shape::Recorded(r) => r.at(t),
            // What it holds before any message: the rest is known only as the trial runs.
            Shape::Topic(r) => Reference { angle: r.start_rad, velocity: 0.0, acceleration: 0.0 },
        }
    }

    /// The follower of a trajectory that comes from a topic.
    pub fn follower(&self) -> Option<Follower> {
        match &self.shape {
            Shape::Topic(t) => Some(Follower::new(t)),
            _ => None,
        }
    }

    /// The reference at `t`, clamped to the range if the trajectory says so. Inlined into the
    /// session loop for the same reason as [`formula_at`](Trajectory::formula_at).
    #[inline(always)]
    pub fn at(&self, t: f64) -> Reference {
        let Reference { angle, velocity, acceleration } = self.formula_at(t);
        let (lo, hi) = self.range;
        // Selects rather than an early return: a reference built on two paths goes through
        // memory, and the controller's next load of it stalls on store forwarding.
        let keep = self.out_of_range == OutOfRange::Reject || (lo..=hi).contains(&angle);
        Reference {
            angle: if keep { angle } else { angle.clamp(lo, hi) },
            velocity: if keep { velocity } else { 0.0 },
            acceleration: if keep { acceleration } else { 0.0 },
        }
    }

    /// The formula (quintic or harmonic) and the range, as bits: equal exactly when the
    /// formula and its range are, with no text to make, for the memos keyed by a trajectory
    /// (a sweep's 10⁵ points spent 7 % of their planning spelling each trajectory out for
    /// one). Each formula is taken apart field by field, so that a field added to one cannot
    /// be left out of its key. `None` for the others: a recording is its samples, and a
    /// topic's reference is known only as the trial runs.
    pub fn formula_key(&self) -> Option<[u64; 7]> {
        let (kind, [a, b, c, d]) = match self.shape {
            Shape::Quintic(Quintic { start_rad, target_rad, delay_s, move_s }) => {
                (0, [start_rad, target_rad, delay_s, move_s])
            }
            Shape::Harmonic(Harmonic { amplitude_rad, frequency_rad_per_s, phase_rad }) => {
                (1, [amplitude_rad, frequency_rad_per_s, phase_rad, 0.0])
            }
            Shape::Recorded(_) | Shape::Topic(_) => return None,
        };
        let (lo, hi) = self.range;
        let bits = [a, b, c, d, lo, hi].map(f64::to_bits);
        Some([kind, bits[0], bits[1], bits[2], bits[3], bits[4], bits[5]])
    }

    /// What [`first_excursion`](Self::first_excursion) over `steps` loop instants of
    /// `period_s` finds from: the [`formula_key`](Self::formula_key) and the loop, equal
    /// exactly when the scan is the same (`out_of_range` is not read by the scan).
    pub fn excursion_key(&self, period_s: f64, steps: u64) -> Option<[u64; 9]> {
        let [kind, a, b, c, d, lo, hi] = self.formula_key()?;
        Some([kind, a, b, c, d, lo, hi, period_s.to_bits(), steps])
    }

    /// The first loop instant `k · period_s` (k < steps) at which the formula leaves the
    /// range, with the angle there.
    pub fn first_excursion(&self, period_s: f64, steps: u64) -> Option<(f64, f64)> {
        let (lo, hi) = self.range;
        (0..steps).map(|k| k as f64 * period_s).find_map(|t| {
            let a = self.formula_at(t).angle;
            (!(lo..=hi).contains(&a)).then_some((t, a))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn the_excursion_key_changes_exactly_with_what_the_scan_reads() {
        let quintic =
            |q: Quintic, range| Trajectory { shape: Shape::Quintic(q), out_of_range: OutOfRange::Reject, range };
        let q = Quintic { start_rad: 0.2, target_rad: 0.6981, delay_s: 1.0, move_s: 5.0 };
        let base = quintic(q, (0.1, 1.4));
        let key = |t: &Trajectory| t.excursion_key(0.01, 3000).unwrap();
        // What the scan does not read leaves the key alone.
        let clamped = Trajectory { out_of_range: OutOfRange::Clamp, ..base.clone() };
        assert_eq!(key(&clamped), key(&base));
        let mut moved = vec![
            quintic(Quintic { start_rad: 0.3, ..q }, base.range),
            quintic(Quintic { target_rad: 0.7, ..q }, base.range),
            quintic(Quintic { delay_s: 2.0, ..q }, base.range),
            quintic(Quintic { move_s: 6.0, ..q }, base.range),
            quintic(q, (0.0, 1.4)),
            quintic(q, (0.1, 1.5)),
        ]
        .iter()
        .map(key)
        .collect::<Vec<_>>();
        moved.push(base.excursion_key(0.02, 3000).unwrap());
        moved.push(base.excursion_key(0.01, 2999).unwrap());
        let h = Harmonic { amplitude_rad: 0.2, frequency_rad_per_s: 1.0, phase_rad: 0.0 };
        let harmonic = |h: Harmonic| Trajectory { shape: Shape::Harmonic(h), ..base.clone() };
        for h in [
            h,
            Harmonic { amplitude_rad: 0.3, ..h },
            Harmonic { frequency_rad_per_s: 2.0, ..h },
            Harmonic { phase_rad: 0.5, ..h },
        ] {
            moved.push(key(&harmonic(h)));
        }
        // A harmonic whose three numbers are a quintic's first three is still another scan.
        let alike = Harmonic { amplitude_rad: q.start_rad, frequency_rad_per_s: q.target_rad, phase_rad: q.delay_s };
        moved.push(key(&harmonic(alike)));
        moved.push(key(&base));
        let mut distinct = moved.clone();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), moved.len(), "every input moves the key");
    }

    #[test]
    fn quintic_meets_its_six_boundary_conditions() {
        let q = Quintic { start_rad: 0.2, target_rad: 0.6981, delay_s: 1.0, move_s: 5.0 };
        // Evaluate just inside the move so the test exercises the polynomial, not the holds.
        let eps = 1e-9;
        let a = q.at(1.0 + eps);
        let b = q.at(6.0 - eps);
        assert_relative_eq!(a.angle, 0.2, epsilon = 1e-9);
        assert_relative_eq!(a.velocity, 0.0, epsilon = 1e-9);
        assert_relative_eq!(a.acceleration, 0.0, epsilon = 1e-6);
        assert_relative_eq!(b.angle, 0.6981, epsilon = 1e-9);
        assert_relative_eq!(b.velocity, 0.0, epsilon = 1e-9);
        assert_relative_eq!(b.acceleration, 0.0, epsilon = 1e-6);
    }

    #[test]
    fn quintic_derivatives_are_consistent_with_its_angle() {
        let q = Quintic { start_rad: 0.2, target_rad: 1.3963, delay_s: 0.0, move_s: 4.0 };
        let h = 1e-5;
        for t in [0.3, 1.1, 2.0, 3.7] {
            let (m, p, c) = (q.at(t - h), q.at(t + h), q.at(t));
            assert_relative_eq!((p.angle - m.angle) / (2.0 * h), c.velocity, max_relative = 1e-6);
            assert_relative_eq!(
                (p.velocity - m.velocity) / (2.0 * h),
                c.acceleration,
                max_relative = 1e-5,
                epsilon = 1e-8
            );
        }
    }

    #[test]
    fn harmonic_derivatives_are_consistent_with_its_angle() {
        let h = Harmonic { amplitude_rad: 1.0, frequency_rad_per_s: 0.16, phase_rad: 300.0 };
        let d = 1e-4;
        for t in [0.0, 3.0, 17.5] {
            let (m, p, c) = (h.at(t - d), h.at(t + d), h.at(t));
            assert_relative_eq!((p.angle - m.angle) / (2.0 * d), c.velocity, max_relative = 1e-6);
            assert_relative_eq!((p.velocity - m.velocity) / (2.0 * d), c.acceleration, max_relative = 1e-5);
        }
    }

    #[test]
    fn clamped_harmonic_stays_in_range_and_rests_at_the_limit() {
        let t = Trajectory {
            shape: Shape::Harmonic(Harmonic { amplitude_rad: 3.0, frequency_rad_per_s: 0.13, phase_rad: 300.0 }),
            out_of_range: OutOfRange::Clamp,
            range: (0.1745, 1.3963),
        };
        assert!(t.first_excursion(0.01, 10_000).is_some());
        for k in 0..10_000 {
            let r = t.at(k as f64 * 0.01);
            assert!((0.1745..=1.3963).contains(&r.angle));
            if r.angle == 0.1745 || r.angle == 1.3963 {
                assert_eq!((r.velocity, r.acceleration), (0.0, 0.0));
            }
        }
    }

    #[test]
    fn recorded_differentiates_a_known_motion() {
        let dir = std::env::temp_dir().join(format!("softtrack-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("demo.csv");
        let mut csv = String::from("time_s,abad_rad\n");
        for k in 0..=500 {
            let t = k as f64 * 0.01;
            csv += &format!("{t},{}\n", 0.5 + 0.1 * t * t);
        }
        std::fs::write(&path, csv).unwrap();
        let r = Recorded::from_csv(&path, "abad", 0.05).unwrap();
        // θ = 0.5 + 0.1 t²: θ̇ = 0.2 t, θ̈ = 0.2, exact for differences of a parabola.
        let mid = r.at(2.5);
        assert_relative_eq!(mid.angle, 0.5 + 0.1 * 6.25, epsilon = 1e-12);
        assert_relative_eq!(mid.velocity, 0.5, epsilon = 1e-9);
        assert_relative_eq!(mid.acceleration, 0.2, epsilon = 1e-6);
        let err = Recorded::from_csv(&path, "fe", 0.05).unwrap_err().to_string();
        assert!(err.contains("no column `fe_rad`"), "{err}");
    }

    /// Found replaying a demonstration from `softtrack teach`: two IMU frames read together
    /// were 6 µs apart, and a difference over them turned one count of angle noise into a
    /// 16 rad/s velocity, whose acceleration saturated the pump for most of the replay.
    #[test]
    fn regression_samples_microseconds_apart_do_not_spike_the_derivatives() {
        let dir = std::env::temp_dir().join(format!("softtrack-rec-close-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("demo.csv");
        let mut csv = String::from("time_s,abad_rad\n");
        for k in 0..=500 {
            // A still arm; every 50th frame arrives 6 µs after the one before, one count
            // (1e-4 rad) apart, and the next is late by as much.
            let t = k as f64 * 0.01 - if k % 50 == 1 { 0.01 - 6e-6 } else { 0.0 };
            let a = 0.3 + if k % 50 == 1 { 1e-4 } else { 0.0 };
            csv += &format!("{t},{a}\n");
        }
        std::fs::write(&path, csv).unwrap();
        let r = Recorded::from_csv(&path, "abad", 0.05).unwrap();
        for k in 0..500 {
            let at = r.at(k as f64 * 0.01);
            // Without the uniform grid: 16 rad/s and thousands of rad/s².
            assert!(at.velocity.abs() < 0.02 && at.acceleration.abs() < 1.0, "{at:?} at {k}");
        }
    }
    fn topic(timeout_s: f64, max_velocity_rad_per_s: f64) -> TopicReference {
        TopicReference {
            topic: "/target".into(),
            message: TopicMessage::Float64,
            index: 0,
            timeout_s,
            max_velocity_rad_per_s,
            start_rad: 0.2,
            feed: Feed::default(),
        }
    }

    #[test]
    fn a_topic_reference_is_what_arrived_from_the_cycle_it_arrived_and_holds_between() {
        let t = topic(0.5, 1.0);
        let mut f = Follower::new(&t);
        let range = (0.0, 1.0);
        assert_eq!(f.next(&t, 0.0, 0.01, range), (Reference { angle: 0.2, velocity: 0.0, acceleration: 0.0 }, None));
        let sent = Reference { angle: 0.205, velocity: 0.1, acceleration: 0.02 };
        t.feed.put(sent);
        assert_eq!(f.next(&t, 0.01, 0.01, range), (sent, None));
        // No new message: the same reference, velocity and all.
        assert_eq!(f.next(&t, 0.02, 0.01, range), (sent, None));
    }

    #[test]
    fn a_message_from_before_the_trial_is_not_followed() {
        let t = topic(0.5, 1.0);
        t.feed.put(Reference { angle: 0.9, velocity: 0.0, acceleration: 0.0 });
        let mut f = Follower::new(&t);
        assert_eq!(f.next(&t, 0.0, 0.01, (0.0, 1.0)).0.angle, 0.2);
    }

    #[test]
    fn a_topic_reference_goes_stale_after_its_timeout_holds_still_and_comes_back() {
        let t = topic(0.05, 1.0);
        let mut f = Follower::new(&t);
        let range = (0.0, 1.0);
        t.feed.put(Reference { angle: 0.21, velocity: 0.3, acceleration: 0.1 });
        f.next(&t, 0.0, 0.01, range);
        let mut changes = Vec::new();
        for k in 1..=10 {
            let (r, change) = f.next(&t, f64::from(k) * 0.01, 0.01, range);
            changes.extend(change.map(|c| (k, c)));
            if k > 5 {
                assert_eq!(r, Reference { angle: 0.21, velocity: 0.0, acceleration: 0.0 }, "cycle {k}");
            }
        }
        // Stale at the first cycle more than 0.05 s after the message: the sixth.
        assert_eq!(changes, [(6, FeedChange::Stale)]);
        t.feed.put(Reference { angle: 0.215, velocity: 0.0, acceleration: 0.0 });
        assert_eq!(f.next(&t, 0.11, 0.01, range).1, Some(FeedChange::Fresh));
    }

    #[test]
    fn a_jump_in_the_topic_moves_the_reference_at_the_limit_and_a_value_outside_the_range_holds_at_it() {
        let t = topic(10.0, 0.5);
        let mut f = Follower::new(&t);
        t.feed.put(Reference { angle: 2.0, velocity: 0.0, acceleration: 0.0 });
        let mut last = 0.2;
        for k in 0..300 {
            let (r, _) = f.next(&t, f64::from(k) * 0.01, 0.01, (0.1, 1.0));
            // Within 1e-12 of 0.5 rad/s · 10 ms a cycle, never beyond the range.
            assert!(r.angle - last <= 0.005 + 1e-12 && r.angle <= 1.0, "cycle {k}: {r:?}");
            if r.angle < 1.0 {
                assert!((r.velocity - 0.5).abs() < 1e-9 && r.acceleration == 0.0, "cycle {k}: {r:?}");
            }
            last = r.angle;
        }
        assert_eq!(last, 1.0);
        assert_eq!(f.next(&t, 3.0, 0.01, (0.1, 1.0)).0, Reference { angle: 1.0, velocity: 0.0, acceleration: 0.0 });
    }
}
