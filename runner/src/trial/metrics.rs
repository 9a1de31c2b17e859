//! Tracking metrics per trial and joint over the steady-state window, and their mean and
//! spread over the trials of a case.
//!
//! The error is `e = θ − θd` with θ the measured angle (what the controller and the paper's
//! tables use); the same statistics of the true angle are kept where the backend knows it.
//! Everything is in SI units here (rad, rad², %²·s); the tables convert to mrad.

use serde::{Deserialize, Serialize};

use crate::experiment::config::Window;
use crate::trial::session::{JointCycle, Observer};

/// Every cycle of one trial, kept for the metrics.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    pub time_s: Vec<f64>,
    /// Driven joints per cycle.
    pub joints: usize,
    /// Cycle-major: cycle k, driven joint j is at `k * joints + j`. One flat allocation per
    /// trial rather than one per cycle.
    pub cycles: Vec<JointCycle>,
    /// On a real-time backend: each cycle's period and compute time in s, and the samples
    /// it skipped. Empty in simulation.
    pub timing: Vec<(f64, f64, u32)>,
}

impl Trace {
    /// Room for `steps` cycles, up to a million: a very long trial grows as it goes rather
    /// than reserving gigabytes it may never fill.
    pub fn with_capacity(steps: u64, joints: usize) -> Trace {
        let n = steps.min(1 << 20) as usize;
        Trace { time_s: Vec::with_capacity(n), joints, cycles: Vec::with_capacity(n * joints), timing: Vec::new() }
    }
}

impl Observer for Trace {
    fn cycle(&mut self, time_s: f64, joints: &[JointCycle]) {
        self.joints = joints.len();
        self.time_s.push(time_s);
        self.cycles.extend_from_slice(joints);
    }
    fn event(&mut self, _: f64, _: &str, _: &str) {}
    fn timing(&mut self, _: f64, period_s: f64, compute_s: f64, missed: u32) {
        self.timing.push((period_s, compute_s, missed));
    }
}

/// How well a real-time loop kept its period, in milliseconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoopTiming {
    pub cycles: usize,
    /// |period − nominal period| over every cycle after the first.
    pub jitter_p50_ms: f64,
    pub jitter_p99_ms: f64,
    pub jitter_max_ms: f64,
    /// From a sample's arrival to its command on the wire.
    pub compute_p99_ms: f64,
    pub compute_max_ms: f64,
    /// Cycles whose period exceeded 1.5 nominal periods (as `/loop` flags them).
    pub overruns: usize,
    /// Sensor samples skipped because the loop was late.
    pub missed: u64,
}

/// The loop timing of a trial's real-time cycles (period, compute time, samples skipped), if
/// it has any.
fn loop_timing(timing: &[(f64, f64, u32)], period_s: f64) -> Option<LoopTiming> {
    // The first cycle has no previous sample to measure a period from.
    let cycles = timing.get(1..).filter(|t| !t.is_empty())?;
    let mut jitter: Vec<f64> = cycles.iter().map(|(p, _, _)| (p - period_s).abs() * 1e3).collect();
    let mut compute: Vec<f64> = timing.iter().map(|(_, c, _)| c * 1e3).collect();
    jitter.sort_by(f64::total_cmp);
    compute.sort_by(f64::total_cmp);
    // Nearest rank: the smallest value with at least q of the samples at or below it.
    let pct = |v: &[f64], q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Some(LoopTiming {
        cycles: timing.len(),
        jitter_p50_ms: pct(&jitter, 0.5),
        jitter_p99_ms: pct(&jitter, 0.99),
        jitter_max_ms: jitter[jitter.len() - 1],
        compute_p99_ms: pct(&compute, 0.99),
        compute_max_ms: compute[compute.len() - 1],
        overruns: cycles.iter().filter(|(p, _, _)| *p > 1.5 * period_s).count(),
        missed: timing.iter().map(|(_, _, m)| u64::from(*m)).sum(),
    })
}

/// Statistics of an error signal over the window.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    pub mse_rad2: f64,
    pub rmse_rad: f64,
    pub mean_rad: f64,
    /// Standard deviation about the mean (population).
    pub sd_rad: f64,
    pub max_abs_rad: f64,
    /// ∫|e| dt.
    pub iae_rad_s: f64,
}

/// The running sums an [`ErrorStats`] is made of, one error at a time.
#[derive(Clone, Copy, Debug, Default)]
struct ErrorSums {
    n: u64,
    sum: f64,
    sq: f64,
    max: f64,
    abs: f64,
}

impl ErrorSums {
    #[inline]
    fn add(&mut self, e: f64) {
        self.n += 1;
        self.sum += e;
        self.sq += e * e;
        self.max = self.max.max(e.abs());
        self.abs += e.abs();
    }

    fn stats(&self, dt: f64) -> ErrorStats {
        if self.n == 0 {
            return ErrorStats::default();
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let mse = self.sq / n;
        ErrorStats {
            mse_rad2: mse,
            rmse_rad: mse.sqrt(),
            mean_rad: mean,
            sd_rad: (mse - mean * mean).max(0.0).sqrt(),
            max_abs_rad: self.max,
            iae_rad_s: self.abs * dt,
        }
    }
}

/// One joint's metrics in one trial.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointMetrics {
    /// Cycles inside the window.
    pub samples: u64,
    pub measured: ErrorStats,
    /// The tracking error against the true angle (true − reference), over the window's
    /// cycles whose truth is known; none when no cycle's is.
    pub truth: Option<ErrorStats>,
    /// The sensor's own error (measured − true) over the same cycles: how much of the
    /// measured tracking error is the sensor's.
    #[serde(default)]
    pub sensor: Option<ErrorStats>,
    /// The window's cycles whose truth is not known (a motion-capture frame occluded, late
    /// or lost); 0 on a backend that always knows it.
    #[serde(default)]
    pub truth_unknown: u64,
    /// ∫u² dt over the window, in %²·s.
    pub effort_pwm2_s: f64,
    /// ∫u² dt over the whole trial, in %²·s.
    pub effort_trial_pwm2_s: f64,
    /// Share of the window's cycles where the input was at a PWM limit.
    pub saturated_fraction: f64,
    /// Mean input over the window, in %: near 100 means the actuator is pinned at full drive.
    pub u_mean_percent: f64,
}

impl JointMetrics {
    /// The scalar metrics by name, in a fixed order: the columns of summary.csv and the keys
    /// that are averaged over trials.
    pub fn fields(&self) -> Vec<(&'static str, f64)> {
        let m = &self.measured;
        let mut out = vec![
            ("mse_rad2", m.mse_rad2),
            ("rmse_rad", m.rmse_rad),
            ("mean_error_rad", m.mean_rad),
            ("sd_rad", m.sd_rad),
            ("max_abs_error_rad", m.max_abs_rad),
            ("iae_rad_s", m.iae_rad_s),
            ("effort_pwm2_s", self.effort_pwm2_s),
            ("effort_trial_pwm2_s", self.effort_trial_pwm2_s),
            ("saturated_fraction", self.saturated_fraction),
            ("u_mean_percent", self.u_mean_percent),
        ];
        if let Some(t) = &self.truth {
            out.extend([
                ("truth_mse_rad2", t.mse_rad2),
                ("truth_rmse_rad", t.rmse_rad),
                ("truth_mean_error_rad", t.mean_rad),
                ("truth_sd_rad", t.sd_rad),
                ("truth_max_abs_error_rad", t.max_abs_rad),
            ]);
        }
        if self.truth.is_some() || self.truth_unknown > 0 {
            out.push(("truth_unknown_cycles", self.truth_unknown as f64));
        }
        if let Some(t) = &self.sensor {
            out.extend([
                ("sensor_mse_rad2", t.mse_rad2),
                ("sensor_rmse_rad", t.rmse_rad),
                ("sensor_mean_error_rad", t.mean_rad),
                ("sensor_sd_rad", t.sd_rad),
                ("sensor_max_abs_error_rad", t.max_abs_rad),
            ]);
        }
        out
    }
}

/// One trial's metrics by driven joint key, in the case's order; a JSON object in the
/// manifest and the journal. A short list rather than a map: a run holds one per trial, and
/// a map's smallest node is several times the size of the one or two entries it holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ByJoint(Vec<(String, JointMetrics)>);

impl ByJoint {
    pub fn get(&self, key: &str) -> Option<&JointMetrics> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, m)| m)
    }
    pub fn iter(&self) -> impl Iterator<Item = (&String, &JointMetrics)> {
        self.0.iter().map(|(k, m)| (k, m))
    }
    pub fn values(&self) -> impl Iterator<Item = &JointMetrics> {
        self.0.iter().map(|(_, m)| m)
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl FromIterator<(String, JointMetrics)> for ByJoint {
    fn from_iter<I: IntoIterator<Item = (String, JointMetrics)>>(iter: I) -> ByJoint {
        ByJoint(iter.into_iter().collect())
    }
}

impl<'a> IntoIterator for &'a ByJoint {
    type Item = (&'a String, &'a JointMetrics);
    type IntoIter =
        std::iter::Map<std::slice::Iter<'a, (String, JointMetrics)>, fn(&'a (String, JointMetrics)) -> Self::Item>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter().map(|(k, m)| (k, m))
    }
}

impl std::ops::Index<&str> for ByJoint {
    type Output = JointMetrics;
    fn index(&self, key: &str) -> &JointMetrics {
        self.get(key).unwrap_or_else(|| panic!("no metrics for joint {key}"))
    }
}

impl Serialize for ByJoint {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.0.iter().map(|(k, m)| (k, m)))
    }
}

impl<'de> Deserialize<'de> for ByJoint {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<ByJoint, D::Error> {
        // In the order written: the case's order of joints.
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = ByJoint;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("an object of joint metrics by joint key")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<ByJoint, A::Error> {
                let mut out = Vec::new();
                while let Some(entry) = map.next_entry::<String, JointMetrics>()? {
                    out.push(entry);
                }
                Ok(ByJoint(out))
            }
        }
        d.deserialize_map(Visit)
    }
}

/// One trial's metrics, summed cycle by cycle as it runs, so that a trial keeps no cycles
/// for them: a log-free sweep trial would otherwise copy its 3000 cycles of every joint into
/// memory only to sum them once at the end. A trace read back from a log is summed the same
/// way ([`Tally::of`]), so the run and `softtrack report` compute the same bits.
#[derive(Clone, Debug)]
pub struct Tally {
    /// The window's edges as the cycles' times are compared with them.
    from_s: f64,
    to_s: f64,
    period_s: f64,
    joints: Vec<JointTally>,
    /// On a real-time backend: each cycle's period and compute time in s, and the samples
    /// it skipped. Empty in simulation.
    timing: Vec<(f64, f64, u32)>,
    last_time_s: Option<f64>,
}

/// One driven joint's sums. Sums of `f64` start at −0.0, as `Iterator::sum` does, so that a
/// joint whose every term is zero sums to the same signed zero either way.
#[derive(Clone, Copy, Debug)]
struct JointTally {
    /// The window's cycles (those of them whose truth is known are `truth.n`).
    inside: u64,
    measured: ErrorSums,
    truth: ErrorSums,
    sensor: ErrorSums,
    effort: f64,
    effort_trial: f64,
    saturated: u64,
    u_sum: f64,
}

impl Default for JointTally {
    fn default() -> JointTally {
        JointTally {
            inside: 0,
            measured: ErrorSums::default(),
            truth: ErrorSums::default(),
            sensor: ErrorSums::default(),
            effort: -0.0,
            effort_trial: -0.0,
            saturated: 0,
            u_sum: -0.0,
        }
    }
}

impl Tally {
    /// Sums for `joints` driven joints over `window`, of cycles `period_s` apart.
    pub fn new(joints: usize, window: Window, period_s: f64) -> Tally {
        // A little slack so that a window edge on a sample instant includes it despite rounding.
        let eps = period_s * 1e-6;
        Tally {
            from_s: window.start_s - eps,
            to_s: window.end_s - eps,
            period_s,
            joints: vec![JointTally::default(); joints],
            timing: Vec::new(),
            last_time_s: None,
        }
    }

    /// The sums of a whole trace, cycle by cycle in its order.
    pub fn of(trace: &Trace, window: Window, period_s: f64) -> Tally {
        let mut tally = Tally::new(trace.joints, window, period_s);
        let joints = trace.joints.max(1);
        for (k, &t) in trace.time_s.iter().enumerate() {
            tally.cycle(t, trace.cycles.get(k * joints..(k + 1) * joints).unwrap_or_default());
        }
        tally.timing.clone_from(&trace.timing);
        tally
    }

    /// The time of the last cycle summed, if any was.
    pub fn last_time_s(&self) -> Option<f64> {
        self.last_time_s
    }

    /// The metrics of driven joint `j` (its place in the case's joints).
    pub fn metrics(&self, j: usize) -> JointMetrics {
        let t = self.joints.get(j).copied().unwrap_or_default();
        let n = t.inside;
        let per = |x: f64| if n == 0 { 0.0 } else { x / n as f64 };
        let known = t.truth.n > 0;
        JointMetrics {
            samples: n,
            measured: t.measured.stats(self.period_s),
            truth: known.then(|| t.truth.stats(self.period_s)),
            sensor: known.then(|| t.sensor.stats(self.period_s)),
            truth_unknown: n - t.truth.n,
            effort_pwm2_s: t.effort * self.period_s,
            effort_trial_pwm2_s: t.effort_trial * self.period_s,
            saturated_fraction: per(t.saturated as f64),
            u_mean_percent: per(t.u_sum),
        }
    }

    /// How well a real-time loop kept its period, if the trial ran on one.
    pub fn loop_timing(&self) -> Option<LoopTiming> {
        loop_timing(&self.timing, self.period_s)
    }
}

impl Observer for Tally {
    #[inline(always)]
    fn cycle(&mut self, time_s: f64, joints: &[JointCycle]) {
        self.last_time_s = Some(time_s);
        let inside = time_s >= self.from_s && time_s < self.to_s;
        for (t, c) in self.joints.iter_mut().zip(joints) {
            let u = c.output.u;
            t.effort_trial += u * u;
            if !inside {
                continue;
            }
            t.inside += 1;
            t.measured.add(c.measured - c.reference.angle);
            if let Some(truth) = c.true_angle {
                t.truth.add(truth - c.reference.angle);
                t.sensor.add(c.measured - truth);
            }
            t.effort += u * u;
            t.saturated += u64::from(c.output.saturated());
            t.u_sum += u;
        }
    }
    fn event(&mut self, _: f64, _: &str, _: &str) {}
    fn timing(&mut self, _: f64, period_s: f64, compute_s: f64, missed: u32) {
        self.timing.push((period_s, compute_s, missed));
    }
}

/// Mean and standard deviation over trials (sample SD, n − 1; 0 for one trial).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Spread {
    pub mean: f64,
    pub sd: f64,
}

impl Spread {
    pub fn of(xs: &[f64]) -> Spread {
        let n = xs.len() as f64;
        if xs.is_empty() {
            return Spread { mean: f64::NAN, sd: f64::NAN };
        }
        let mean = xs.iter().sum::<f64>() / n;
        let sd =
            if xs.len() > 1 { (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() } else { 0.0 };
        Spread { mean, sd }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::control::{Output, Reference};
    use approx::assert_relative_eq;

    fn trace(errors: &[f64]) -> Trace {
        let mut t = Trace::default();
        for (k, e) in errors.iter().enumerate() {
            t.cycle(
                k as f64 * 0.1,
                &[JointCycle {
                    reference: Reference { angle: 1.0, ..Default::default() },
                    measured: 1.0 + e,
                    true_angle: Some(1.0),
                    true_velocity: Some(0.0),
                    output: Output { u: 10.0, u_unsat: if k % 2 == 0 { 10.0 } else { 20.0 }, u_d: 0.0 },
                }],
            );
        }
        t
    }

    #[test]
    fn loop_timing_counts_jitter_from_the_second_cycle_and_flags_overruns() {
        let mut t = Trace::default();
        assert_eq!(loop_timing(&t.timing, 0.01), None);
        // The first period is a placeholder; then 100 cycles, one of them 20 ms late.
        t.timing(0.0, 0.5, 1e-4, 0);
        for k in 0..100 {
            let period = if k == 50 { 0.03 } else { 0.0101 };
            t.timing(0.0, period, 2e-4, u32::from(k == 50) * 2);
        }
        let l = loop_timing(&t.timing, 0.01).unwrap();
        assert_eq!((l.cycles, l.overruns, l.missed), (101, 1, 2));
        assert_relative_eq!(l.jitter_p50_ms, 0.1, max_relative = 1e-9);
        // 99 of the 100 are 0.1 ms off: the 99th percentile is one of them, the max is not.
        assert_relative_eq!(l.jitter_p99_ms, 0.1, max_relative = 1e-9);
        assert_relative_eq!(l.jitter_max_ms, 20.0, max_relative = 1e-9);
        assert_relative_eq!(l.compute_max_ms, 0.2, max_relative = 1e-9);
    }

    #[test]
    fn mse_is_sd_squared_plus_mean_squared() {
        let t = trace(&[0.1, -0.3, 0.2, 0.5, 0.0, 0.4]);
        let m = Tally::of(&t, Window { start_s: 0.0, end_s: 0.6 }, 0.1).metrics(0).measured;
        assert_relative_eq!(m.mse_rad2, m.sd_rad.powi(2) + m.mean_rad.powi(2), max_relative = 1e-12);
        assert_relative_eq!(m.rmse_rad, m.mse_rad2.sqrt(), max_relative = 1e-15);
        assert_relative_eq!(m.max_abs_rad, 0.5);
    }

    #[test]
    fn window_selects_its_samples_only() {
        let t = trace(&[9.0, 9.0, 1.0, 1.0, 9.0]);
        let m = Tally::of(&t, Window { start_s: 0.2, end_s: 0.4 }, 0.1).metrics(0);
        assert_eq!(m.samples, 2);
        assert_relative_eq!(m.measured.mse_rad2, 1.0, max_relative = 1e-12);
        assert_relative_eq!(m.saturated_fraction, 0.5);
        assert_relative_eq!(m.effort_pwm2_s, 2.0 * 100.0 * 0.1, max_relative = 1e-12);
        assert_relative_eq!(m.truth.unwrap().mse_rad2, 0.0);
    }
}
