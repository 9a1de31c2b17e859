//! `softtrack truth`: a rig run's ground truth from a Motive take recorded beside it, after
//! the fact. Each trial is found in the take by the cross-correlation of angular speed (the
//! IMUs' against the bodies', which needs no calibration and no common clock, as hand-eye
//! calibration tools align their streams), then its cycles get the bodies' truth as a
//! streamed run would, and a copy of its log is written with it into `RUN_DIR/truth/`.
//!
//! The search: both speeds on the take's frame grid; a coarse correlation at about 20 Hz over
//! every placement of each trial inside the take; the placements chosen together, in the
//! order the trials ran, so that repetitions of one move land each in its own place (each
//! alone would match every repetition about as well); then each one refined at the take's
//! full rate, to a fraction of a frame by the parabola through the peak. Last, the offset is
//! refined to where the measured angles best match the true ones (least squares over ±2
//! frames): angles are far less noisy than speeds, which are differences of them.
//!
//! Any such alignment by the signals themselves takes a constant delay of the sensors (an
//! IMU's filter, say) for part of the offset: a streamed run's truth sees that delay, a
//! take's cannot.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use softtrack_api::JointSample;
use softtrack_hardware::mocap::{BodyPlan, BodyTruth, Bracket, JointTruth, bracket, poses_between};
use softtrack_hardware::take::{self, Take};

use crate::experiment::config::{BackendPlan, Case};
use crate::records::logs::{LogError, LoggedEvent, TrialLog};
use crate::records::record::{RecordError, TrialWriter};
use crate::records::run_json::{RunJsonError, RunRecord};
use crate::storage::WriteError;
use crate::trial::session::{JointCycle, Observer};

/// Where the copies go, inside the run folder.
pub(crate) const OUT_DIR: &str = "truth";

/// The least correlation of angular speed at which a take holds a trial: the IMUs and the
/// bodies see the same move, so a trial that is in the take correlates above 0.95.
pub(crate) const MIN_CORRELATION: f64 = 0.8;

/// The rate of the coarse search, Hz: fast enough for an arm's moves, slow enough to search
/// an hour's take in a second.
const COARSE_HZ: f64 = 20.0;

#[derive(Debug, thiserror::Error)]
pub(crate) enum TruthError {
    #[error(transparent)]
    RunJson(#[from] RunJsonError),
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    Take(#[from] take::TakeError),
    #[error("{dir}: case {case} {what}")]
    Case { dir: String, case: String, what: String },
    #[error("{dir}: no trial of the run has a log in trials/")]
    NoTrials { dir: String },
    #[error("{take}: the take does not cover {what}")]
    NotCovered { take: String, what: String },
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Where one trial was found in the take.
#[derive(Clone, Debug)]
pub(crate) struct Alignment {
    pub trial: usize,
    /// Its log, relative to the run folder.
    pub file: String,
    /// The take's time at the trial's time 0, s.
    pub offset_s: f64,
    /// The offset's standard error, from the peak's sharpness and the correlation, s.
    pub offset_sd_s: f64,
    /// The correlation of the two angular speeds there.
    pub correlation: f64,
    /// Why the trial has no truth at all, if so (a body not tracked at its start).
    pub no_truth: Option<String>,
}

/// One trial of the run, with what its truth needs.
struct Trial {
    log: TrialLog,
    file: String,
    case: usize,
    /// The angular speed of its measured joints on the take's grid from its time 0.
    speed: Vec<f64>,
}

/// A case's bodies and what its joints' truth is, and where its driven joints are among the
/// robot's.
struct CaseTruth {
    plan: BodyPlan,
    driven: Vec<usize>,
    initial_rad: Vec<f64>,
    /// Which take (by the bodies it was read with) holds its frames.
    take: usize,
}

/// Give every trial of the run in `run_dir` its truth from the take at `take_path`, into copies
/// of their logs in `run_dir/truth/trials/`, with run.json; returns that folder and where each
/// trial was found. The tables are then made from the copies as from any run's logs.
pub(crate) fn apply(run_dir: &Path, take_path: &Path) -> Result<(PathBuf, Vec<Alignment>), TruthError> {
    let record = RunRecord::read(run_dir)?;
    let dir = run_dir.display().to_string();
    let shown_take = take_path.display().to_string();
    let mut takes: Vec<(BodyPlan, Take)> = Vec::new();
    let mut cases: Vec<CaseTruth> = Vec::new();
    for (i, info) in record.cases.iter().enumerate() {
        let bad = |what: String| TruthError::Case { dir: dir.clone(), case: info.name.to_string(), what };
        let case = resolved(&record, i).map_err(&bad)?;
        let BackendPlan::Hardware(hw) = &case.backend else {
            return Err(bad("did not run on a rig: a simulation knows its truth already".into()));
        };
        let plan = hw
            .truth_plan(&case.robot)
            .map_err(|(key, why)| bad(format!("in run.json: backend.hardware.{key} {why}")))?
            .ok_or_else(|| {
                bad("ran without [backend.hardware.truth], which names the rigid bodies: a take's truth needs them \
                     (kind = \"take\")"
                    .into())
            })?
            .bodies;
        let take = match takes.iter().position(|(p, _)| p.bodies == plan.bodies && p.up == plan.up) {
            Some(k) => k,
            None => {
                takes.push((plan.clone(), take::read(take_path, &plan.bodies, plan.up)?));
                takes.len() - 1
            }
        };
        let driven = case
            .joints
            .iter()
            .map(|j| case.robot.iter().position(|r| r.name == j.name).expect("a driven joint is the robot's"))
            .collect();
        cases.push(CaseTruth { plan, driven, initial_rad: case.initial_rad.to_vec(), take });
    }
    let rate_hz = takes[0].1.rate_hz;
    let h = 1.0 / rate_hz;

    // The trials that ran, in plan order, which is the order a rig runs them in.
    let mut trials = Vec::new();
    for (c, info) in record.cases.iter().enumerate() {
        for repetition in 0..info.repetitions {
            let name = crate::trial::identity::trial_file_name(&info.name, repetition);
            let path = run_dir.join("trials").join(&name);
            if !path.exists() {
                continue;
            }
            let log = crate::records::logs::read(&path)?;
            let speed = log_speed(&log, &cases[c].plan, &cases[c].driven, h);
            trials.push(Trial { log, file: format!("trials/{name}"), case: c, speed });
        }
    }
    if trials.is_empty() {
        return Err(TruthError::NoTrials { dir });
    }
    let speeds: Vec<Vec<f64>> =
        takes.iter().map(|(plan, take)| take_speed(&BodyTruth::new(plan.clone()), take, h)).collect();
    let placed = place(&trials, |t| &speeds[cases[t.case].take], rate_hz, &shown_take)?;

    let out = run_dir.join(OUT_DIR);
    if out.exists() {
        // It is made from the run and the take alone: made again, it is the same.
        std::fs::remove_dir_all(&out).map_err(|e| WriteError::new(&out, e))?;
    }
    crate::storage::create_dir(&out)?;
    crate::storage::create_dir(&out.join("trials"))?;
    std::fs::copy(run_dir.join(crate::records::run_json::FILE_NAME), out.join(crate::records::run_json::FILE_NAME))
        .map_err(|e| WriteError::new(&out.join(crate::records::run_json::FILE_NAME), e))?;
    let mut alignments = Vec::with_capacity(trials.len());
    for (trial, &(lag, sd, r)) in trials.iter().zip(&placed) {
        let ct = &cases[trial.case];
        let take = &takes[ct.take].1;
        let first = take.frames[0].at;
        // Speed sample g is at frame g of the grid.
        let coarse = first + lag * h;
        let (offset_s, offset_sd_s) = refine(trial, ct, take, coarse).unwrap_or((coarse, sd * h));
        let no_truth = write_copy(&out.join(&trial.file), trial, ct, take, offset_s, r, take_path)?;
        alignments.push(Alignment {
            trial: trial.log.trial,
            file: trial.file.clone(),
            offset_s,
            offset_sd_s,
            correlation: r,
            no_truth,
        });
    }
    let mut csv = String::from("trial,file,offset_s,offset_sd_s,correlation,no_truth\n");
    for a in &alignments {
        csv += &format!(
            "{},{},{},{},{},{}\n",
            a.trial,
            a.file,
            a.offset_s,
            a.offset_sd_s,
            a.correlation,
            a.no_truth.as_deref().unwrap_or("").replace(',', ";")
        );
    }
    crate::storage::write_atomic(&out.join("alignment.csv"), &csv)?;
    Ok((out, alignments))
}

/// Case `i` as it ran.
fn resolved(record: &RunRecord, i: usize) -> Result<Case, String> {
    let value = record.resolved_config(i)?;
    let table: toml::Table =
        serde_json::from_value(value).map_err(|e| format!("has a resolved_config that is not a table: {e}"))?;
    crate::experiment::config::resolved_case(table)
        .map_err(|e| format!("has a resolved_config that no longer loads: {e}"))
}

/// Half the span speeds are taken over, s: both speeds are the turn over ±50 ms, so that the
/// jitter of a rig's sample stamps (readings that arrive bunched on a loaded host) and the
/// noise of a difference of angles do not hide the move.
const SPEED_HALF_SPAN_S: f64 = 0.05;

/// The samples either side of a speed's instant on a grid of step `h`.
fn half_span(h: f64) -> usize {
    ((SPEED_HALF_SPAN_S / h).round() as usize).max(1)
}

/// The trial's angular speed from its measured angles, on the grid `h` from its time 0 to its
/// last cycle, summed as [`BodyTruth::speed`] sums the bodies': the shoulder's two joints as
/// one. `driven[k]` is driven joint k's place in the robot. NaN at the ends.
fn log_speed(log: &TrialLog, plan: &BodyPlan, driven: &[usize], h: f64) -> Vec<f64> {
    let t = &log.trace.time_s;
    let n = log.trace.joints;
    let Some(&last) = t.last() else { return Vec::new() };
    let steps = (last / h).floor() as usize + 1;
    // Each driven joint's measured angle at each grid instant, interpolated between cycles.
    let mut angles = vec![vec![0.0; steps]; n];
    let mut i = 0;
    for m in 0..steps {
        let s = m as f64 * h;
        while i + 1 < t.len() && t[i + 1] < s {
            i += 1;
        }
        let w = match (t.get(i), t.get(i + 1)) {
            (Some(&ta), Some(&tb)) if tb > ta => ((s - ta) / (tb - ta)).clamp(0.0, 1.0),
            _ => 0.0,
        };
        for (k, a) in angles.iter_mut().enumerate() {
            let at = |c: usize| log.trace.cycles[c.min(t.len() - 1) * n + k].measured;
            a[m] = at(i) + w * (at(i + 1) - at(i));
        }
    }
    let span = half_span(h);
    (0..steps)
        .map(|m| {
            if m < span || m + span >= steps {
                return f64::NAN;
            }
            let dt = (2 * span) as f64 * h;
            let mut shoulder = 0.0;
            let mut sum = 0.0;
            for (k, &j) in driven.iter().enumerate() {
                let rate = (angles[k][m + span] - angles[k][m - span]) / dt;
                match plan.joints[j] {
                    JointTruth::Shoulder { .. } => shoulder += rate * rate,
                    JointTruth::Link { .. } => sum += rate.abs(),
                }
            }
            sum + f64::sqrt(shoulder)
        })
        .collect()
}

/// The bodies' angular speed on the take's frame grid (sample g at frame g's instant), over
/// the same span as [`log_speed`]'s; NaN where a frame is missing or a body untracked.
fn take_speed(truth: &BodyTruth, take: &Take, h: f64) -> Vec<f64> {
    let first = take.frames[0].at;
    let last = take.frames.back().expect("a take has frames").at;
    let mut grid = vec![None; ((last - first) / h).round() as usize + 1];
    for f in &take.frames {
        let g = ((f.at - first) / h).round() as usize;
        if g < grid.len() && ((f.at - first) / h - g as f64).abs() < 0.25 {
            grid[g] = Some(f);
        }
    }
    let span = half_span(h);
    (0..grid.len())
        .map(|g| match (g.checked_sub(span).and_then(|a| grid[a]), grid.get(g + span).copied().flatten()) {
            (Some(a), Some(b)) => truth.speed(a, b).unwrap_or(f64::NAN),
            _ => f64::NAN,
        })
        .collect()
}

/// Pearson's correlation of `a` with `b` from `lag` on, over the samples both have.
fn correlation(a: &[f64], b: &[f64], lag: usize) -> Option<f64> {
    let (mut n, mut sa, mut sb, mut saa, mut sbb, mut sab) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(&b[lag..]) {
        if x.is_finite() && y.is_finite() {
            n += 1.0;
            (sa, sb) = (sa + x, sb + y);
            (saa, sbb, sab) = (saa + x * x, sbb + y * y, sab + x * y);
        }
    }
    // At least half the trial seen, or the match means little.
    if n < (a.len() as f64 / 2.0).max(3.0) {
        return None;
    }
    let cov = sab - sa * sb / n;
    let (va, vb) = (saa - sa * sa / n, sbb - sb * sb / n);
    (va > 0.0 && vb > 0.0).then(|| cov / (va * vb).sqrt())
}

/// The mean of each block of `k` samples, NaN ignored.
fn blocks(x: &[f64], k: usize) -> Vec<f64> {
    x.chunks(k)
        .map(|c| {
            let (s, n) = c.iter().filter(|v| v.is_finite()).fold((0.0, 0.0), |(s, n), v| (s + v, n + 1.0));
            if n > 0.0 { s / n } else { f64::NAN }
        })
        .collect()
}

/// Each trial's place in the take: its lag on the take's speed grid (fractional), the lag's
/// standard error in samples, and the correlation there.
fn place<'a>(
    trials: &'a [Trial],
    take_of: impl Fn(&'a Trial) -> &'a Vec<f64>,
    rate_hz: f64,
    shown_take: &str,
) -> Result<Vec<(f64, f64, f64)>, TruthError> {
    let not_covered = |what: String| TruthError::NotCovered { take: shown_take.to_string(), what };
    let k = ((rate_hz / COARSE_HZ).round() as usize).max(1);
    // The coarse correlation of every trial at every lag that keeps it inside the take.
    let mut curves: Vec<Vec<f64>> = Vec::with_capacity(trials.len());
    let mut lengths: Vec<usize> = Vec::with_capacity(trials.len());
    for t in trials {
        let (a, b) = (blocks(&t.speed, k), blocks(take_of(t), k));
        lengths.push(a.len());
        if a.len() > b.len() {
            return Err(not_covered(format!(
                "{}: the trial lasts {:.1} s, the take {:.1} s",
                t.file,
                t.speed.len() as f64 / rate_hz,
                take_of(t).len() as f64 / rate_hz
            )));
        }
        if !a.iter().any(|v| v.is_finite() && *v > 1e-3) {
            return Err(not_covered(format!("{}: the trial has no motion to find it by", t.file)));
        }
        curves.push((0..=b.len() - a.len()).map(|d| correlation(&a, &b, d).unwrap_or(-1.0)).collect());
    }
    // Together, in order: trial i + 1 starts after trial i ends (to a coarse sample).
    let mut from: Vec<Vec<usize>> = Vec::with_capacity(trials.len());
    let mut best: Vec<f64> = Vec::new();
    for (i, curve) in curves.iter().enumerate() {
        let mut total = vec![f64::NEG_INFINITY; curve.len()];
        let mut back = vec![usize::MAX; curve.len()];
        if i == 0 {
            total.clone_from(curve);
        } else {
            let gap = lengths[i - 1].saturating_sub(1);
            // The best total of the trials before, ending at or before each lag.
            let (mut run, mut arg) = (f64::NEG_INFINITY, usize::MAX);
            let prev = &best;
            for d in 0..curve.len() {
                if d >= gap && d - gap < prev.len() && prev[d - gap] > run {
                    (run, arg) = (prev[d - gap], d - gap);
                }
                if arg != usize::MAX {
                    (total[d], back[d]) = (run + curve[d], arg);
                }
            }
        }
        from.push(back);
        best = total;
    }
    let (mut d, total) = best
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(d, &v)| (d, v))
        .unwrap_or((0, f64::NEG_INFINITY));
    if !total.is_finite() {
        return Err(not_covered(format!(
            "the {} trials one after the other: together they last longer than the take",
            trials.len()
        )));
    }
    let mut coarse = vec![0; trials.len()];
    for i in (0..trials.len()).rev() {
        coarse[i] = d;
        d = from[i][d];
    }
    // Each refined at the full rate around its coarse place.
    let mut placed = Vec::with_capacity(trials.len());
    for ((t, &c), curve) in trials.iter().zip(&coarse).zip(&curves) {
        let (a, b) = (&t.speed, take_of(t));
        let most = b.len() - a.len();
        let around = (c * k).saturating_sub(2 * k)..=(c * k + 2 * k).min(most);
        let r = |d: usize| correlation(a, b, d).unwrap_or(-1.0);
        let d = around.clone().max_by(|&x, &y| r(x).total_cmp(&r(y))).expect("a lag");
        let peak = r(d);
        if peak < MIN_CORRELATION {
            return Err(not_covered(format!(
                "{}: its best place, {:.2} s into the take, correlates {:.3} (at least {MIN_CORRELATION} is needed; \
                 coarsely {:.3})",
                t.file,
                d as f64 / rate_hz,
                peak,
                curve[c]
            )));
        }
        let (lag, sd) = if d > 0 && d < most {
            let (rm, rp) = (r(d - 1), r(d + 1));
            let curvature = rm - 2.0 * peak + rp;
            if curvature < 0.0 {
                let delta = (0.5 * (rm - rp) / curvature).clamp(-0.5, 0.5);
                let n = a.len() as f64;
                (d as f64 + delta, ((1.0 - peak * peak).max(0.0) / (n * -curvature)).sqrt())
            } else {
                (d as f64, 0.5)
            }
        } else {
            (d as f64, 0.5)
        };
        placed.push((lag, sd, peak));
    }
    Ok(placed)
}

/// The offset near `offset_s` at which the measured angles best match the take's true ones
/// (least squares over ±2 frames, to a fraction of a frame by a parabola), and its standard
/// error; none where the trial has no truth there.
fn refine(trial: &Trial, ct: &CaseTruth, take: &Take, offset_s: f64) -> Option<(f64, f64)> {
    let h = 1.0 / take.rate_hz;
    let step = h / 8.0;
    let period = Some(h);
    let log = &trial.log;
    let n = log.trace.joints;
    let mut samples = vec![JointSample::default(); ct.plan.joints.len()];
    // Calibrated once, at the first guess: where the truth's calibration is taken moves its
    // constant part only, which the spread of the error does not see.
    let mut truth = BodyTruth::new(ct.plan.clone());
    let start = truth.at_start(&take.frames, bracket(&take.frames, period, offset_s, true), offset_s);
    if start.is_empty() {
        return None;
    }
    truth.calibrate(&start, &ct.initial_rad).ok()?;
    let residual = |o: f64, samples: &mut Vec<JointSample>| -> Option<(f64, f64)> {
        // Per joint: count, sum and sum of squares of measured − true.
        let mut moments = vec![(0.0, 0.0, 0.0); n];
        for (i, &t) in log.trace.time_s.iter().enumerate() {
            truth.settle(bracket(&take.frames, period, t + o, true), samples);
            for ((c, &j), m) in log.trace.cycles[i * n..(i + 1) * n].iter().zip(&ct.driven).zip(&mut moments) {
                if let Some(theta) = samples[j].true_angle {
                    let e = c.measured - theta;
                    *m = (m.0 + 1.0, m.1 + e, m.2 + e * e);
                }
            }
        }
        let (spread, count) = moments
            .iter()
            .filter(|m| m.0 > 1.0)
            .fold((0.0, 0.0), |(s, c), &(k, sum, sq)| (s + sq - sum * sum / k, c + k));
        (count > 0.0).then_some((spread, count))
    };
    let steps: Vec<(f64, f64, f64)> = (-16..=16)
        .filter_map(|k| {
            let o = offset_s + f64::from(k) * step;
            residual(o, &mut samples).map(|(r, c)| (o, r, c))
        })
        .collect();
    let best = (0..steps.len()).min_by(|&a, &b| steps[a].1.total_cmp(&steps[b].1))?;
    if best == 0 || best + 1 == steps.len() {
        return Some((steps[best].0, step));
    }
    let ((_, rm, _), (o, r0, count), (_, rp, _)) = (steps[best - 1], steps[best], steps[best + 1]);
    let curvature = (rm - 2.0 * r0 + rp) / (step * step);
    if curvature <= 0.0 {
        return Some((o, step));
    }
    let delta = (0.5 * (rm - rp) / (rm - 2.0 * r0 + rp)).clamp(-0.5, 0.5) * step;
    // R(o) ≈ R₀ + ½R''δ², with each residual's variance R₀ / N: var(δ) = 2 R₀ / (N R'').
    Some((o + delta, (2.0 * r0 / (count * curvature)).sqrt()))
}

/// Write the copy of `trial`'s log at `path` with the truth of the take from `offset_s`;
/// returns why the trial has no truth at all, if so.
fn write_copy(
    path: &Path,
    trial: &Trial,
    ct: &CaseTruth,
    take: &Take,
    offset_s: f64,
    correlation: f64,
    take_path: &Path,
) -> Result<Option<String>, TruthError> {
    let log = &trial.log;
    let period = Some(1.0 / take.rate_hz);
    let mut truth = BodyTruth::new(ct.plan.clone());
    let around = bracket(&take.frames, period, offset_s, true);
    let start = truth.at_start(&take.frames, around, offset_s);
    let no_truth = if start.is_empty() {
        Some("the take has no frame at the trial's start".to_string())
    } else {
        truth.calibrate(&start, &ct.initial_rad).err()
    };
    let mut metadata: BTreeMap<String, String> = log.metadata.clone();
    metadata.insert("truth_take".into(), take_path.display().to_string());
    metadata.insert("truth_offset_s".into(), offset_s.to_string());
    metadata.insert("truth_correlation".into(), correlation.to_string());
    let joints: Vec<&str> = log.joints.iter().map(String::as_str).collect();
    let mut w = TrialWriter::create(path, &joints, log.period_s, (log.encoding, log.compression), metadata)?;
    let n = log.trace.joints;
    let mut events = log.events.iter().peekable();
    let mut replay = |w: &mut TrialWriter, before: usize| {
        while let Some(LoggedEvent { time_s, kind, message, .. }) = events.next_if(|e| e.after_cycles <= before) {
            w.event(*time_s, kind, message);
        }
    };
    if let Some(why) = &no_truth {
        replay(&mut w, 0);
        w.event(0.0, "warning", &format!("no truth this trial: {why}"));
    }
    let bodies = &ct.plan.bodies;
    let mut samples = vec![JointSample::default(); ct.plan.joints.len()];
    let mut cycle: Vec<JointCycle> = Vec::with_capacity(n);
    let mut poses = Vec::new();
    for (i, &t) in log.trace.time_s.iter().enumerate() {
        replay(&mut w, i);
        let around = bracket(&take.frames, period, t + offset_s, true);
        if no_truth.is_none() {
            truth.settle(around, &mut samples);
        }
        cycle.clear();
        cycle.extend(log.trace.cycles[i * n..(i + 1) * n].iter().zip(&ct.driven).map(|(c, &j)| JointCycle {
            true_angle: samples[j].true_angle.filter(|_| no_truth.is_none()),
            true_velocity: samples[j].true_velocity.filter(|_| no_truth.is_none()),
            ..c.clone()
        }));
        if let Some(&(period_s, compute_s, missed)) = log.trace.timing.get(i) {
            w.timing(t, period_s, compute_s, missed);
        }
        w.cycle(t, &cycle);
        if let Bracket::Between(a, b, wt) = around {
            poses.clear();
            if let Some(frame) = poses_between(a, b, wt, &mut poses) {
                let frame = u32::try_from(i64::from(frame) + take.start_frame.unwrap_or(0)).unwrap_or(frame);
                w.poses(t, frame, bodies, &poses);
            }
        }
    }
    replay(&mut w, usize::MAX);
    w.finish()?.sync_all().map_err(|e| WriteError::new(path, e))?;
    Ok(no_truth)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_correlation_of_a_signal_with_itself_shifted_peaks_at_the_shift() {
        let signal = |t: f64| (t * 0.7).sin().abs() + (t * 2.3).cos().powi(2);
        let take: Vec<f64> = (0..2000).map(|g| signal(g as f64 * 0.01)).collect();
        let trial: Vec<f64> = (0..500).map(|m| signal((m + 321) as f64 * 0.01)).collect();
        let best = (0..=1500)
            .max_by(|&a, &b| correlation(&trial, &take, a).unwrap().total_cmp(&correlation(&trial, &take, b).unwrap()));
        assert_eq!(best, Some(321));
        assert!((correlation(&trial, &take, 321).unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn blocks_ignore_missing_samples() {
        assert_eq!(blocks(&[1.0, f64::NAN, 3.0, 5.0, 7.0], 2), vec![1.0, 4.0, 7.0]);
        assert!(blocks(&[f64::NAN, f64::NAN], 2)[0].is_nan());
    }
}
