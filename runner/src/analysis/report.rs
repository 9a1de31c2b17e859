//! Summary tables: per case and joint, the mean and spread over completed trials of every
//! metric; summary.md laid out like the paper's Tables mse_1 and mse_2 with the paper's value
//! beside each cell.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::io::Write;

use serde::Serialize;

use crate::trial::identity::{CaseInfo, Status, TrialOutcome};
use crate::trial::metrics::Spread;
use crate::trial::supervisor::FaultKind;

/// The table of every case and trial, whatever the run's size (`analysis::parquet`).
pub(crate) const PARQUET_FILE: &str = "summary.parquet";

pub(crate) use crate::experiment::config::{LISTED_CASES, is_large};
/// How many cases, the best, they list when a run has more.
pub(crate) const BEST_CASES: usize = 20;

/// The paper's steady-state MSE (mrad²) and its "SDE" (mrad, which is the RMSE: docs/src/paper.md
/// section 9.4), by case and joint key (docs/src/paper.md section 7).
pub(crate) fn paper_value(case: &str, joint: &str) -> Option<(f64, f64)> {
    let v = match (case, joint) {
        ("q1", "abad") => (0.04, 0.20),
        ("q2", "abad") => (0.08, 0.28),
        ("q3", "fe") => (0.06, 0.24),
        ("q4", "fe") => (1.00, 1.00),
        ("q5" | "q6" | "q7" | "q8", "abad") => (1.00, 1.00),
        ("q5", "fe") => (1.00, 1.00),
        ("q6", "fe") => (4.00, 2.00),
        ("q7", "fe") => (0.70, 0.83),
        ("q8", "fe") => (2.00, 1.41),
        _ => return None,
    };
    Some(v)
}

#[derive(Clone, Debug, Serialize)]
pub struct JointSummary {
    pub joint: String,
    /// Metric name to mean and SD over the case's completed trials.
    pub metrics: Vec<(&'static str, Spread)>,
}

impl JointSummary {
    pub fn get(&self, name: &str) -> Option<Spread> {
        self.metrics.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
    }

    /// A table cell of metric `name`: mean ± SD over trials times `scale`, to `digits`
    /// decimals; a dash where the joint has no such metric.
    fn cell(&self, name: &str, scale: f64, digits: usize) -> String {
        self.get(name)
            .map_or("–".to_string(), |s| format!("{:.d$} ± {:.d$}", s.mean * scale, s.sd * scale, d = digits))
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct CaseSummary {
    /// Its place in the run's cases.
    #[serde(skip)]
    pub index: usize,
    pub case: String,
    pub trials: u32,
    pub completed: u32,
    pub aborted: u32,
    pub joints: Vec<JointSummary>,
}

/// A case's trials, and how many of them completed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CaseCount {
    pub trials: u32,
    pub completed: u32,
}

/// A sweep case's cell in summary.md's grids, for one driven joint: the means of its MSE, its
/// control effort and its share of cycles at a limit; an MSE of NaN without a completed
/// trial (8 bytes a cell less than an `Option`, which a sweep has 10⁵ of per joint).
type SweepCell = [f64; 3];

/// What a run's tables need beyond its trials' outcomes, made in one pass over them. It is
/// bounded by what the tables list one by one, not by the run's size: summary.json and
/// summary.csv make each case's summary again as they write it (`each_case`), so a sweep of
/// 10⁵ cases never holds 10⁵ summaries.
#[derive(Debug)]
pub struct Summary {
    pub experiment: String,
    /// The cases summary.md and the terminal list one by one, as they list them: every case
    /// of a run of up to [`LISTED_CASES`], in the run's order; else the [`BEST_CASES`] with
    /// the lowest MSE (summed over their joints; a case with no completed trial last, ties in
    /// the run's order), best first.
    pub listed: Vec<CaseSummary>,
    /// Every case's counts, in plan order.
    pub by_case: Vec<CaseCount>,
    /// summary.csv's metric columns: the longest list of fields any trial has (a truth column
    /// or not).
    columns: Vec<&'static str>,
    /// For a sweep, every case's cells, joint by joint, in plan order. Empty outside a sweep.
    cells: Vec<SweepCell>,
    pub trials: Trials,
    /// The places in `trials` of the trials that did not complete or have loop timing: what
    /// summary.md and manifest.json list of a run's trials besides the listed cases'.
    notable: Vec<usize>,
    pub counts: Counts,
}

/// What the exit code needs, counted over every trial.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Aborted or skipped.
    pub not_completed: usize,
    /// Some trial was cut off or skipped by Ctrl-C or SIGTERM.
    pub interrupted: bool,
    /// Some trial found the rig not ready.
    pub not_ready: bool,
}

/// Every trial's outcome, in plan order: held in memory (merge, report), or read back from
/// the run's journal one at a time, so that a run of any number of trials holds none of
/// them (`offsets`: the byte offset of each trial's last `finished` line).
#[derive(Debug)]
pub enum Trials {
    Held(Vec<TrialOutcome>),
    Journal { path: std::path::PathBuf, offsets: Vec<u64> },
}

impl Trials {
    pub fn len(&self) -> usize {
        match self {
            Trials::Held(v) => v.len(),
            Trials::Journal { offsets, .. } => offsets.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The trials at `places` (ascending places in these), in that order.
    fn subset(&self, places: &[usize]) -> Trials {
        match self {
            Trials::Held(v) => Trials::Held(places.iter().map(|&i| v[i].clone()).collect()),
            Trials::Journal { path, offsets } => {
                Trials::Journal { path: path.clone(), offsets: places.iter().map(|&i| offsets[i]).collect() }
            }
        }
    }

    /// `f` on each outcome in order. A journal that cannot be read back is an error that
    /// `err` makes from its message.
    pub fn visit<E>(
        &self,
        err: impl Fn(String) -> E,
        mut f: impl FnMut(&TrialOutcome) -> Result<(), E>,
    ) -> Result<(), E> {
        match self {
            Trials::Held(v) => v.iter().try_for_each(f),
            Trials::Journal { path, offsets } => {
                use std::io::BufRead;
                let shown = path.display();
                let (file, _) = crate::storage::open_regular(path).map_err(|e| err(e.to_string()))?;
                let mut reader = std::io::BufReader::new(file);
                let mut line = String::new();
                // Where the reader is. Lines come nearly in file order (parallel trials finish
                // a little out of plan order), so a relative seek mostly stays inside the
                // buffer; a seek to an absolute offset would drop it and read again each line.
                let mut at = 0u64;
                for &offset in offsets {
                    line.clear();
                    reader
                        .seek_relative(offset as i64 - at as i64)
                        .and_then(|_| reader.read_line(&mut line))
                        .map_err(|e| err(format!("{shown}: {e}")))?;
                    at = offset + line.len() as u64;
                    let outcome =
                        crate::records::journal::outcome_of_line(&line).map_err(|e| err(format!("{shown}: {e}")))?;
                    f(&outcome)?;
                }
                Ok(())
            }
        }
    }

    /// Every outcome, in memory.
    pub fn collect(&self) -> Result<Vec<TrialOutcome>, String> {
        let mut out = Vec::with_capacity(self.len());
        self.visit(
            |e| e,
            |t| {
                out.push(t.clone());
                Ok(())
            },
        )?;
        Ok(out)
    }
}

/// One case's completed trials' metric fields per joint, as they are visited.
struct CaseAccumulator {
    trials: u32,
    completed: u32,
    /// Per joint of the case: each completed trial's fields.
    per_trial: Vec<Vec<Vec<(&'static str, f64)>>>,
}

impl CaseAccumulator {
    fn new(joints: usize) -> CaseAccumulator {
        CaseAccumulator { trials: 0, completed: 0, per_trial: vec![Vec::new(); joints] }
    }

    fn finish(self, index: usize, case: &CaseInfo) -> CaseSummary {
        let joints = case
            .joints
            .iter()
            .zip(self.per_trial)
            .map(|(key, per_trial)| {
                let names: Vec<&'static str> =
                    per_trial.first().map(|f| f.iter().map(|(n, _)| *n).collect()).unwrap_or_default();
                let metrics = names
                    .iter()
                    .enumerate()
                    .map(|(i, n)| (*n, Spread::of(&per_trial.iter().map(|f| f[i].1).collect::<Vec<_>>())))
                    .collect();
                JointSummary { joint: key.to_string(), metrics }
            })
            .collect();
        CaseSummary {
            index,
            case: case.name.to_string(),
            trials: self.trials,
            completed: self.completed,
            aborted: self.trials - self.completed,
            joints,
        }
    }
}

/// What [`each_case`] hands on, in order: each trial, and each case once its trials are over.
enum Visit<'a> {
    Trial(&'a TrialOutcome),
    /// A case's place in the run and its summary.
    Case(usize, CaseSummary),
}

/// Each case's summary in plan order, made from `trials` (in plan order, so a case's trials
/// are together) and handed to `f` one case at a time, after its trials; a case with no trial
/// here (another shard's) has an empty one.
fn each_case<E>(
    infos: &[CaseInfo],
    trials: &Trials,
    err: impl Fn(String) -> E,
    mut f: impl FnMut(Visit<'_>) -> Result<(), E>,
) -> Result<(), E> {
    let empty = |c: usize| CaseAccumulator::new(infos[c].joints.len()).finish(c, &infos[c]);
    let mut current: Option<(usize, CaseAccumulator)> = None;
    // The first case neither handed on nor current.
    let mut next = 0;
    trials.visit(&err, |o| {
        // A trial's case is the current one or, the trials being in plan order, one after it:
        // looked for from there on, it is found in one pass over the cases for all the trials
        // (a map of 10⁵ names was 3 MB more at the run's peak).
        let i = match &current {
            Some((c, _)) if *infos[*c].name == *o.case => *c,
            _ => match (next..infos.len()).find(|&c| *infos[c].name == *o.case) {
                Some(i) => i,
                None if infos.iter().any(|c| *c.name == *o.case) => {
                    return Err(err(format!("trial {} of case {} is out of plan order", o.trial, o.case)));
                }
                None => {
                    return Err(err(format!("trial {} is of case {}, which the run does not have", o.trial, o.case)));
                }
            },
        };
        if current.as_ref().is_none_or(|(c, _)| *c != i) {
            if let Some((c, acc)) = current.take() {
                f(Visit::Case(c, acc.finish(c, &infos[c])))?;
            }
            for c in next..i {
                f(Visit::Case(c, empty(c)))?;
            }
            next = i + 1;
            current = Some((i, CaseAccumulator::new(infos[i].joints.len())));
        }
        f(Visit::Trial(o))?;
        let (_, acc) = current.as_mut().expect("set just now");
        acc.trials += 1;
        if o.status == Status::Completed {
            acc.completed += 1;
            for (j, key) in infos[i].joints.iter().enumerate() {
                if let Some(m) = o.metrics.get(key) {
                    acc.per_trial[j].push(m.fields());
                }
            }
        }
        Ok(())
    })?;
    if let Some((c, acc)) = current {
        f(Visit::Case(c, acc.finish(c, &infos[c])))?;
    }
    (next..infos.len()).try_for_each(|c| f(Visit::Case(c, empty(c))))
}

/// The cases a run's tables list one by one, chosen as the cases come (see
/// [`Summary::listed`]).
struct Listing {
    every: bool,
    /// (summed MSE, case index, case); at most [`BEST_CASES`] when not `every`.
    kept: Vec<(f64, usize, CaseSummary)>,
}

impl Listing {
    fn new(cases: usize) -> Listing {
        Listing { every: !is_large(cases), kept: Vec::new() }
    }

    fn offer(&mut self, index: usize, case: CaseSummary) {
        if self.every {
            self.kept.push((0.0, index, case));
            return;
        }
        let sum: f64 = case.joints.iter().map(|j| j.get("mse_rad2").map_or(f64::NAN, |m| m.mean)).sum();
        let mse = if sum.is_finite() { sum } else { f64::INFINITY };
        if self.kept.len() < BEST_CASES {
            self.kept.push((mse, index, case));
            return;
        }
        // The worst kept; a later case ties with it and loses, as it would in the run's order.
        let worst = (0..self.kept.len())
            .max_by(|&a, &b| self.kept[a].0.total_cmp(&self.kept[b].0).then(self.kept[a].1.cmp(&self.kept[b].1)))
            .expect("BEST_CASES kept");
        if mse.total_cmp(&self.kept[worst].0).is_lt() {
            self.kept[worst] = (mse, index, case);
        }
    }

    fn into_listed(mut self) -> Vec<CaseSummary> {
        self.kept.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        self.kept.into_iter().map(|(_, _, c)| c).collect()
    }
}

/// A joint's cell in the Sweep grids.
fn sweep_cell(j: &JointSummary) -> SweepCell {
    match (j.get("mse_rad2"), j.get("effort_pwm2_s"), j.get("saturated_fraction")) {
        (Some(m), Some(e), Some(s)) if m.mean.is_finite() => [m.mean, e.mean, s.mean],
        _ => [f64::NAN; 3],
    }
}

/// What the tables need of `trials`, which are in plan order (by `trial`): one pass, holding
/// one case's metric values at a time and what [`Summary`] keeps.
pub(crate) fn summarise(experiment: &str, infos: &[CaseInfo], trials: Trials) -> Result<Summary, String> {
    let mut counts = Counts::default();
    let mut columns: Vec<&'static str> = Vec::new();
    let mut by_case = Vec::with_capacity(infos.len());
    let swept = infos.iter().any(|c| !c.sweep.is_empty());
    // Made to size: grown by doubling, 10⁵ points' cells held the old and the new room at once.
    let mut cells = Vec::with_capacity(if swept { infos.iter().map(|c| c.joints.len()).sum() } else { 0 });
    let mut listing = Listing::new(infos.len());
    let (mut at, mut notable) = (0, Vec::new());
    each_case(
        infos,
        &trials,
        |e| e,
        |visit| {
            match visit {
                Visit::Trial(o) => {
                    if o.status != Status::Completed {
                        counts.not_completed += 1;
                    }
                    if o.status != Status::Completed || o.loop_timing.is_some() {
                        notable.push(at);
                    }
                    at += 1;
                    match o.fault_kind {
                        Some(FaultKind::Interrupted) => counts.interrupted = true,
                        Some(FaultKind::NotReady) => counts.not_ready = true,
                        _ => {}
                    }
                    for m in o.metrics.values() {
                        let fields = m.fields();
                        if fields.len() > columns.len() {
                            columns = fields.into_iter().map(|(n, _)| n).collect();
                        }
                    }
                }
                Visit::Case(c, case) => {
                    by_case.push(CaseCount { trials: case.trials, completed: case.completed });
                    if swept {
                        cells.extend(case.joints.iter().map(sweep_cell));
                    }
                    listing.offer(c, case);
                }
            }
            Ok(())
        },
    )?;
    Ok(Summary {
        experiment: experiment.to_string(),
        listed: listing.into_listed(),
        by_case,
        columns,
        cells,
        trials,
        notable,
        counts,
    })
}

/// A number in JSON: JSON has no NaN, so a metric with no completed trial is null.
#[derive(Clone, Copy)]
struct Num(f64);

impl Serialize for Num {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() { s.serialize_f64(self.0) } else { s.serialize_none() }
    }
}

/// manifest.json: each trial's outcome, as the journal has it: every trial's, or in a run of
/// more than [`LISTED_CASES`] cases those of the cases summary.md lists and every trial that
/// did not complete.
pub(crate) fn write_manifest<W: Write + ?Sized>(w: &mut W, summary: &Summary) -> std::io::Result<()> {
    struct Shown<'a>(&'a Summary, &'a Trials);
    impl Serialize for Shown<'_> {
        fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            use serde::ser::{Error, SerializeSeq};
            let mut seq = s.serialize_seq(None)?;
            self.1.visit(S::Error::custom, |t| {
                if self.0.shows(&t.case) || t.status != Status::Completed { seq.serialize_element(t) } else { Ok(()) }
            })?;
            seq.end()
        }
    }
    #[derive(Serialize)]
    struct Manifest<'a> {
        #[serde(skip_serializing_if = "Option::is_none")]
        listed: Option<Unlisted>,
        trials: Shown<'a>,
    }
    let shown = summary.shown_trials();
    let trials = Shown(summary, shown.as_ref().unwrap_or(&summary.trials));
    serde_json::to_writer_pretty(&mut *w, &Manifest { listed: summary.unlisted(), trials })?;
    w.write_all(b"\n")
}

#[derive(Serialize)]
struct MeanSd {
    mean: Num,
    sd: Num,
}

#[derive(Serialize)]
struct PaperCell {
    mse_mrad2: f64,
    rmse_mrad: f64,
}

#[derive(Serialize)]
struct JointJson {
    metrics: BTreeMap<&'static str, MeanSd>,
    #[serde(skip_serializing_if = "Option::is_none")]
    paper: Option<PaperCell>,
}

#[derive(Serialize)]
struct CaseJson<'a> {
    case: &'a str,
    trials: u32,
    completed: u32,
    aborted: u32,
    joints: BTreeMap<&'a str, JointJson>,
}

impl CaseJson<'_> {
    fn of(c: &CaseSummary) -> CaseJson<'_> {
        let joints = c
            .joints
            .iter()
            .map(|j| {
                let metrics =
                    j.metrics.iter().map(|(n, s)| (*n, MeanSd { mean: Num(s.mean), sd: Num(s.sd) })).collect();
                let paper =
                    paper_value(&c.case, &j.joint).map(|(mse_mrad2, rmse_mrad)| PaperCell { mse_mrad2, rmse_mrad });
                (j.joint.as_str(), JointJson { metrics, paper })
            })
            .collect();
        CaseJson { case: &c.case, trials: c.trials, completed: c.completed, aborted: c.aborted, joints }
    }
}

#[derive(Serialize)]
struct TrialJson<'a> {
    case: &'a str,
    repetition: u32,
    seed: u64,
    status: Status,
    fault: Option<&'a str>,
    metrics: BTreeMap<&'a str, BTreeMap<&'static str, Num>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    loop_timing: Option<&'a crate::trial::metrics::LoopTiming>,
}

/// What a row of summary.csv and summary.parquet is of.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum RowOf {
    /// A trial: its repetition (from 1), how it ended, its seed.
    Trial { repetition: u32, status: Status, seed: u64 },
    /// The mean over the case's completed trials.
    Mean,
    /// Their SD.
    Sd,
}

/// One row of summary.csv and summary.parquet: a trial's joint (a trial with no metrics has
/// one row, with no joint), or the mean or the SD of a case's joint.
pub(crate) struct Row<'a> {
    pub case: &'a str,
    pub joint: Option<&'a str>,
    pub of: RowOf,
    /// The values of the metric columns ([`Summary::columns`]): NaN where the row has no such
    /// metric or it is not finite.
    pub values: &'a [f64],
}

/// `values` from `fields` by the columns' `names`: without a lookup when the fields are the
/// columns in order, as nearly every row's are; else by name (a truth column in some trials
/// only). NaN where a field is missing or not finite.
fn fill<T>(values: &mut [f64], names: &[&str], fields: &[(&str, T)], value: impl Fn(&T) -> f64) {
    let in_order = fields.len() == names.len() && fields.iter().zip(names).all(|((k, _), n)| k == n);
    for (i, (n, v)) in names.iter().zip(values.iter_mut()).enumerate() {
        let field = if in_order { fields.get(i) } else { fields.iter().find(|(k, _)| k == n) };
        *v = field.map(|(_, x)| value(x)).filter(|x| x.is_finite()).unwrap_or(f64::NAN);
    }
}

/// In summary.json and manifest.json of a run of more than [`LISTED_CASES`]: what they hold
/// of it.
#[derive(Serialize)]
struct Unlisted {
    cases_in_run: usize,
    cases_listed: usize,
    chosen_by: &'static str,
    every_case_in: &'static str,
}

impl Summary {
    /// summary.json: the cases it shows ([`Summary::lists_every_case`]) and their trials,
    /// every metric, deterministically (no time, no path, no run id), written as it is
    /// serialised.
    pub fn write_json<W: Write + ?Sized>(&self, w: &mut W) -> std::io::Result<()> {
        #[derive(Serialize)]
        struct SummaryJson<'a, T> {
            experiment: &'a str,
            #[serde(skip_serializing_if = "Option::is_none")]
            listed: Option<Unlisted>,
            cases: Vec<CaseJson<'a>>,
            trials: T,
        }
        /// The trials' rows, read one at a time.
        struct TrialRows<'a>(&'a Summary, &'a Trials);
        impl Serialize for TrialRows<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                use serde::ser::{Error, SerializeSeq};
                let mut seq = s.serialize_seq(None)?;
                self.1.visit(S::Error::custom, |t| {
                    if !self.0.shows(&t.case) {
                        return Ok(());
                    }
                    seq.serialize_element(&TrialJson {
                        case: &t.case,
                        repetition: t.repetition + 1,
                        seed: t.seed,
                        status: t.status,
                        fault: t.fault.as_deref(),
                        metrics: t
                            .metrics
                            .iter()
                            .map(|(k, m)| (k.as_str(), m.fields().into_iter().map(|(n, v)| (n, Num(v))).collect()))
                            .collect(),
                        loop_timing: t.loop_timing.as_ref(),
                    })
                })?;
                seq.end()
            }
        }
        let cases = self.listed_in_order().into_iter().map(CaseJson::of).collect();
        let shown = self.shown_trials();
        let trials = TrialRows(self, shown.as_ref().unwrap_or(&self.trials));
        let json = SummaryJson { experiment: &self.experiment, listed: self.unlisted(), cases, trials };
        serde_json::to_writer_pretty(&mut *w, &json)?;
        w.write_all(b"\n")
    }

    /// Whether a run of this many cases has every case in summary.csv, summary.json and
    /// manifest.json; a larger one has there only the cases summary.md lists.
    pub fn lists_every_case(&self) -> bool {
        !is_large(self.by_case.len())
    }

    /// Whether summary.csv, summary.json and manifest.json show the trials of `case`.
    fn shows(&self, case: &str) -> bool {
        self.lists_every_case() || self.listed.iter().any(|c| c.case == case)
    }

    /// The listed cases in the run's order (the listing is best first).
    fn listed_in_order(&self) -> Vec<&CaseSummary> {
        let mut listed: Vec<&CaseSummary> = self.listed.iter().collect();
        listed.sort_by_key(|c| c.index);
        listed
    }

    /// Where each listed case's trials are in `trials`, in the run's order: a case's trials
    /// are together, in plan order, so its place follows from the counts of the cases before.
    fn listed_places(&self) -> Vec<(&CaseSummary, std::ops::Range<usize>)> {
        let listed = self.listed_in_order();
        let mut out = Vec::with_capacity(listed.len());
        let (mut case, mut at) = (0, 0usize);
        for c in listed {
            at += self.by_case[case..c.index].iter().map(|n| n.trials as usize).sum::<usize>();
            let n = self.by_case[c.index].trials as usize;
            out.push((c, at..at + n));
            (case, at) = (c.index + 1, at + n);
        }
        out
    }

    /// The trials summary.json, summary.md and manifest.json look at: none is `trials`
    /// itself (every case is listed); else those of the listed cases, and every trial that
    /// did not complete or has loop timing, in plan order.
    fn shown_trials(&self) -> Option<Trials> {
        if self.lists_every_case() {
            return None;
        }
        let mut places: Vec<usize> = self.listed_places().into_iter().flat_map(|(_, r)| r).collect();
        places.extend(&self.notable);
        places.sort_unstable();
        places.dedup();
        Some(self.trials.subset(&places))
    }

    /// The rows of summary.csv (`every` false: of the cases it shows) or of summary.parquet
    /// (`every`: of every case), case by case in the run's order: each of the case's trials'
    /// rows, in plan order, then its mean and SD rows. `infos` are the run's cases, in plan
    /// order.
    pub(crate) fn each_row<E>(
        &self,
        infos: &[CaseInfo],
        every: bool,
        err: impl Fn(String) -> E,
        mut f: impl FnMut(&Row<'_>) -> Result<(), E>,
    ) -> Result<(), E> {
        let names = &self.columns;
        let mut values = vec![f64::NAN; names.len()];
        let mut trial_rows = |t: &TrialOutcome, f: &mut dyn FnMut(&Row<'_>) -> Result<(), E>| {
            let of = RowOf::Trial { repetition: t.repetition + 1, status: t.status, seed: t.seed };
            if t.metrics.is_empty() {
                values.fill(f64::NAN);
                f(&Row { case: &t.case, joint: None, of, values: &values })?;
            }
            for (joint, m) in &t.metrics {
                fill(&mut values, names, &m.fields(), |v| *v);
                f(&Row { case: &t.case, joint: Some(joint), of, values: &values })?;
            }
            Ok(())
        };
        let mut values = vec![f64::NAN; names.len()];
        let mut case_rows = |c: &CaseSummary, f: &mut dyn FnMut(&Row<'_>) -> Result<(), E>| {
            for j in &c.joints {
                for (of, pick) in
                    [(RowOf::Mean, (|s: Spread| s.mean) as fn(Spread) -> f64), (RowOf::Sd, |s: Spread| s.sd)]
                {
                    fill(&mut values, names, &j.metrics, |s| pick(*s));
                    f(&Row { case: &c.case, joint: Some(&j.joint), of, values: &values })?;
                }
            }
            Ok(())
        };
        if every || self.lists_every_case() {
            // One pass over the trials, each case's summary made again as its trials end.
            return each_case(infos, &self.trials, &err, |visit| match visit {
                Visit::Trial(t) => trial_rows(t, &mut f),
                Visit::Case(_, c) => case_rows(&c, &mut f),
            });
        }
        // Only the listed cases: each one's trials from where they are, and its summary.
        for (c, places) in self.listed_places() {
            self.trials.subset(&places.collect::<Vec<_>>()).visit(&err, |t| trial_rows(t, &mut f))?;
            case_rows(c, &mut f)?;
        }
        Ok(())
    }

    /// summary.csv's and summary.parquet's metric columns, after `case`, `joint`, `row`,
    /// `status` and `seed`.
    pub(crate) fn columns(&self) -> &[&'static str] {
        &self.columns
    }

    /// summary.csv: one row per trial and joint, then a `mean` and an `sd` row per case and
    /// joint, of the cases it shows ([`Summary::lists_every_case`]). `infos` are the run's
    /// cases, in plan order.
    pub fn write_csv<W: Write + ?Sized>(&self, infos: &[CaseInfo], out: &mut W) -> std::io::Result<()> {
        write!(out, "case,joint,row,status,seed")?;
        for n in &self.columns {
            write!(out, ",{n}")?;
        }
        writeln!(out)?;
        // Each cell the shortest text that reads back to the same bits, empty where the row
        // has no such metric or it is not finite; written in place (10⁵ rows and more).
        self.each_row(infos, false, std::io::Error::other, |r| {
            write!(out, "{},{},", r.case, r.joint.unwrap_or(""))?;
            match r.of {
                RowOf::Trial { repetition, status, seed } => write!(out, "{repetition},{status},{seed}")?,
                RowOf::Mean => out.write_all(b"mean,,")?,
                RowOf::Sd => out.write_all(b"sd,,")?,
            }
            for x in r.values {
                match x.is_finite() {
                    true => write!(out, ",{x}")?,
                    false => out.write_all(b",")?,
                }
            }
            out.write_all(b"\n")
        })
    }

    /// What summary.json and manifest.json say of the cases they leave out, if any.
    fn unlisted(&self) -> Option<Unlisted> {
        (!self.lists_every_case()).then(|| Unlisted {
            cases_in_run: self.by_case.len(),
            cases_listed: self.listed.len(),
            chosen_by: "the lowest MSE summed over the case's joints",
            every_case_in: PARQUET_FILE,
        })
    }

    /// What the tables say of the cases they leave out, if any.
    fn unlisted_note(&self, infos: &[CaseInfo]) -> Option<String> {
        (!self.lists_every_case()).then(|| {
            format!(
                "This run has {} cases, more than {LISTED_CASES}: the tables below list the {BEST_CASES} with \
                 the lowest MSE (summed over their joints), best first, and summary.csv and summary.json \
                 list them too. summary.parquet has the rows of every case and every trial{}.\n\n",
                self.by_case.len(),
                if infos.iter().any(|c| !c.sweep.is_empty()) {
                    ", and the Sweep section shows them all over the grid"
                } else {
                    ""
                }
            )
        })
    }

    /// summary.md, as text.
    #[cfg(test)]
    pub fn to_markdown(&self, infos: &[CaseInfo]) -> std::io::Result<String> {
        let mut out = Vec::new();
        self.write_markdown(infos, &mut out)?;
        String::from_utf8(out).map_err(std::io::Error::other)
    }

    /// Write summary.md. `infos` are the run's cases, in plan order. Streamed: a sweep's
    /// section has a cell for every point, megabytes for 10⁵ of them.
    pub fn write_markdown<W: Write + ?Sized>(&self, infos: &[CaseInfo], w: &mut W) -> std::io::Result<()> {
        let mut out = format!("# {}: steady-state tracking errors\n\n", self.experiment);
        out += "Errors are e = θ − θd of the measured angle over each case's steady-state window, averaged \
                over its completed trials. Cells: MSE in mrad² (RMSE in mrad), then the paper's value \
                where it has one (its \"SDE\" is an RMSE: docs/src/paper.md section 9.4) and our ratio to it.\n\n";
        let listed: Vec<&CaseSummary> = self.listed.iter().collect();
        out += &self.unlisted_note(infos).unwrap_or_default();
        let single: Vec<&CaseSummary> = listed.iter().copied().filter(|c| c.joints.len() == 1).collect();
        let both: Vec<&CaseSummary> = listed.iter().copied().filter(|c| c.joints.len() == 2).collect();
        for (title, group) in
            [("Single actuator (layout of Table mse_1)", single), ("Both actuators (layout of Table mse_2)", both)]
        {
            if group.is_empty() {
                continue;
            }
            let _ = writeln!(out, "## {title}\n");
            out += "| |";
            for c in &group {
                let _ = write!(out, " {} |", c.case);
            }
            out += "\n|---|";
            out += &"---|".repeat(group.len());
            out += "\n";
            for (joint, label) in [("abad", "e_θ1"), ("fe", "e_θ2")] {
                if !group.iter().any(|c| c.joints.iter().any(|j| j.joint == joint)) {
                    continue;
                }
                let _ = write!(out, "| {label} |");
                for c in &group {
                    let cell =
                        c.joints.iter().find(|j| j.joint == joint).map_or(String::new(), |j| mse_cell(&c.case, j));
                    let _ = write!(out, " {cell} |");
                }
                out += "\n";
            }
            out += "\n";
        }
        w.write_all(out.as_bytes())?;
        self.write_sweep(infos, w)?;
        let mut out = String::from("## Every metric (mean ± SD over trials)\n\n");
        out += "| case | joint | trials | MSE mrad² | RMSE mrad | SD mrad | max abs e mrad | IAE mrad·s | effort %²·s | saturated | mean u % |\n";
        out += "|---|---|---|---|---|---|---|---|---|---|---|\n";
        for c in &listed {
            for j in &c.joints {
                let f = |name: &str, scale: f64, digits: usize| j.cell(name, scale, digits);
                let _ = writeln!(
                    out,
                    "| {} | {} | {}/{} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    c.case,
                    j.joint,
                    c.completed,
                    c.trials,
                    f("mse_rad2", 1e6, 3),
                    f("rmse_rad", 1e3, 3),
                    f("sd_rad", 1e3, 3),
                    f("max_abs_error_rad", 1e3, 3),
                    f("iae_rad_s", 1e3, 3),
                    f("effort_pwm2_s", 1.0, 0),
                    f("saturated_fraction", 1.0, 3),
                    f("u_mean_percent", 1.0, 1),
                );
            }
        }
        if listed.iter().any(|c| c.joints.iter().any(|j| j.get("sensor_rmse_rad").is_some())) {
            out += "\n## Sensor error\n\nAgainst the true angle where the backend knows it (the plant's model; \
                    motion capture on a rig), over the steady-state window's cycles whose truth is known: the \
                    sensor's own error (measured − true), and the tracking error of the true angle (true − θd). \
                    Mean ± SD over trials.\n\n";
            out += "| case | joint | sensor RMSE mrad | sensor mean mrad | sensor SD mrad | true tracking RMSE mrad | truth unknown cycles |\n";
            out += "|---|---|---|---|---|---|---|\n";
            for c in &listed {
                for j in c.joints.iter().filter(|j| j.get("sensor_rmse_rad").is_some()) {
                    let f = |name: &str, scale: f64, digits: usize| j.cell(name, scale, digits);
                    let _ = writeln!(
                        out,
                        "| {} | {} | {} | {} | {} | {} | {} |",
                        c.case,
                        j.joint,
                        f("sensor_rmse_rad", 1e3, 3),
                        f("sensor_mean_error_rad", 1e3, 3),
                        f("sensor_sd_rad", 1e3, 3),
                        f("truth_rmse_rad", 1e3, 3),
                        f("truth_unknown_cycles", 1.0, 1),
                    );
                }
            }
        }
        // Only rig trials have loop timing and few trials abort: these lists stay short.
        let mut timed: Vec<(String, u32, crate::trial::metrics::LoopTiming)> = Vec::new();
        let mut aborted: Vec<(String, u32, String)> = Vec::new();
        let shown = self.shown_trials();
        shown.as_ref().unwrap_or(&self.trials).visit(std::io::Error::other, |t| {
            if let Some(l) = t.loop_timing {
                timed.push((t.case.clone(), t.repetition, l));
            }
            if t.status != Status::Completed {
                aborted.push((t.case.clone(), t.repetition, t.fault.clone().unwrap_or_else(|| "?".into())));
            }
            Ok(())
        })?;
        if !timed.is_empty() {
            out += "\n## Loop timing\n\nPeriod jitter is |period − nominal| between consecutive IMU samples as the \
                    host saw them; an overrun is a period over 1.5 nominal periods.\n\n";
            out += "| trial | cycles | jitter p50 ms | jitter p99 ms | jitter max ms | compute p99 ms | compute max ms | overruns | missed |\n";
            out += "|---|---|---|---|---|---|---|---|---|\n";
            for (case, repetition, l) in timed {
                let _ = writeln!(
                    out,
                    "| {} {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} |",
                    case,
                    repetition + 1,
                    l.cycles,
                    l.jitter_p50_ms,
                    l.jitter_p99_ms,
                    l.jitter_max_ms,
                    l.compute_p99_ms,
                    l.compute_max_ms,
                    l.overruns,
                    l.missed
                );
            }
        }
        if !aborted.is_empty() {
            out += "\n## Aborted trials\n\n";
            for (case, repetition, why) in aborted {
                let _ = writeln!(out, "- {case} repetition {}: {why}", repetition + 1);
            }
        }
        w.write_all(out.as_bytes())
    }

    /// For a sweep: per driven joint, MSE and control effort over the grid of the first two
    /// swept keys (one grid per value of any others), to choose gains by.
    fn write_sweep<W: Write + ?Sized>(&self, infos: &[CaseInfo], w: &mut W) -> std::io::Result<()> {
        // The swept cases, looked for again each time rather than listed (10⁵ of them).
        let swept = || (0..infos.len()).filter(|&c| !infos[c].sweep.is_empty());
        let Some(first) = swept().next() else { return Ok(()) };
        let keys: Vec<&str> = infos[first].sweep.pairs().into_iter().map(|(k, _)| k).collect();
        w.write_all(
            "## Sweep\n\nEach cell: steady-state MSE in mrad² (mean over trials), then the control effort ∫u² dt over \
             the window in %²·s, then the share of cycles at a PWM limit. Lower MSE for less effort is better; a \
             high share at the limit means the gains ask for more than the actuator has.\n\n"
                .as_bytes(),
        )?;
        let value = |c: usize, key: &str| infos[c].sweep.value(key);
        // Each key as the case names show it.
        let labels: HashMap<&str, String> =
            keys.iter().copied().zip(crate::experiment::config::sweep::labels(&keys)).collect();
        let leaf = |key: &str| labels.get(key).cloned().unwrap_or_else(|| key.to_string());
        let (rows_key, cols_key) = (keys[0], keys.get(1).copied());
        // The values of a key, and the groups, in the order they first appear, each with its
        // place in that order.
        fn first_seen<T: Clone + Eq + std::hash::Hash>(items: impl Iterator<Item = T>) -> (Vec<T>, HashMap<T, u32>) {
            let mut order = Vec::new();
            let mut at = HashMap::new();
            for x in items {
                at.entry(x.clone()).or_insert_with(|| {
                    order.push(x);
                    order.len() as u32 - 1
                });
            }
            (order, at)
        }
        let col = |c: usize| match cols_key {
            Some(k) => value(c, k),
            None => Some(""),
        };
        // One grid per combination of the remaining keys.
        let rest = |c: usize| {
            let mut pairs = infos[c].sweep.pairs();
            pairs.drain(..pairs.len().min(2));
            pairs
        };
        let (rows, row_at) = first_seen(swept().filter_map(|c| value(c, rows_key)));
        let (cols, col_at) = first_seen(swept().filter_map(col));
        let (groups, group_at) = first_seen(swept().map(rest));
        let (joints, _) = first_seen(swept().flat_map(|c| infos[c].joints.iter().map(String::as_str)));
        // Where each case's cells begin: they are laid out joint by joint, case after case.
        let cells_at: Vec<u32> = infos
            .iter()
            .scan(0, |at, c| {
                let here = *at;
                *at += c.joints.len() as u32;
                Some(here)
            })
            .collect();
        // The first case at each (row, column, group), by their places: the grids take one
        // look-up per cell, and a sweep of 10⁵ points has 10⁵ cells.
        let mut place: HashMap<[u32; 3], u32> = HashMap::with_capacity(infos.len());
        for c in swept() {
            if let (Some(r), Some(k)) = (value(c, rows_key), col(c)) {
                place.entry([row_at[r], col_at[k], group_at[&rest(c)]]).or_insert(c as u32);
            }
        }
        for &joint in &joints {
            for (g, group) in groups.iter().enumerate() {
                let at = if group.is_empty() {
                    String::new()
                } else {
                    format!(
                        ", {}",
                        group.iter().map(|(k, v)| format!("{} = {v}", leaf(k))).collect::<Vec<_>>().join(", ")
                    )
                };
                writeln!(w, "### {joint}{at}\n")?;
                write!(w, "| {} \\ {} |", leaf(rows_key), cols_key.map(leaf).unwrap_or_default())?;
                for col in &cols {
                    write!(w, " {col} |")?;
                }
                writeln!(w, "\n|---|{}", "---|".repeat(cols.len()))?;
                for (r, &row) in rows.iter().enumerate() {
                    write!(w, "| {row} |")?;
                    for k in 0..cols.len() {
                        let cell = place.get(&[r as u32, k as u32, g as u32]).and_then(|&c| {
                            let c = c as usize;
                            let j = infos[c].joints.iter().position(|j| j == joint)?;
                            Some(self.cells[cells_at[c] as usize + j])
                        });
                        match cell {
                            None => write!(w, " – |")?,
                            Some([mse, _, _]) if mse.is_nan() => write!(w, " no completed trial |")?,
                            Some([mse, effort, saturated]) => {
                                write!(w, " {:.3} · {:.0} · {:.2} |", mse * 1e6, effort, saturated)?
                            }
                        }
                    }
                    writeln!(w)?;
                }
                writeln!(w)?;
            }
        }
        Ok(())
    }

    /// The short table printed at the end of a run.
    pub fn to_terminal(&self) -> String {
        let mut out = format!(
            "{:<12} {:<5} {:>7} {:>12} {:>10} {:>10} {:>8}\n",
            "case", "joint", "trials", "MSE mrad²", "RMSE mrad", "paper MSE", "mean u%"
        );
        for c in &self.listed {
            for j in &c.joints {
                let mse = j.get("mse_rad2").map_or(f64::NAN, |s| s.mean * 1e6);
                let rmse = j.get("rmse_rad").map_or(f64::NAN, |s| s.mean * 1e3);
                let u = j.get("u_mean_percent").map_or(f64::NAN, |s| s.mean);
                let paper = paper_value(&c.case, &j.joint).map_or("–".to_string(), |(m, _)| format!("{m:.2}"));
                let _ = writeln!(
                    out,
                    "{:<12} {:<5} {:>7} {:>12.4} {:>10.4} {:>10} {:>8.1}",
                    c.case,
                    j.joint,
                    format!("{}/{}", c.completed, c.trials),
                    mse,
                    rmse,
                    paper,
                    u
                );
            }
        }
        if !self.lists_every_case() {
            let _ = writeln!(
                out,
                "(the {BEST_CASES} of {} cases with the lowest MSE; summary.parquet has every case)",
                self.by_case.len()
            );
        }
        out
    }
}

fn mse_cell(case: &str, j: &JointSummary) -> String {
    let (Some(mse), Some(rmse)) = (j.get("mse_rad2"), j.get("rmse_rad")) else {
        return "no completed trial".into();
    };
    let (m, r) = (mse.mean * 1e6, rmse.mean * 1e3);
    let mut cell = format!("{m:.3} ({r:.3})");
    if let Some((pm, pr)) = paper_value(case, &j.joint) {
        let _ = write!(cell, " · paper {pm:.2} ({pr:.2}) · ×{:.2}", m / pm);
    }
    cell
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::trial::metrics::{ByJoint, ErrorStats, JointMetrics};

    pub(crate) fn case(name: &str, repetitions: u32) -> CaseInfo {
        CaseInfo {
            name: name.into(),
            description: "".into(),
            joints: vec!["abad".to_string()].into(),
            repetitions,
            steps: 100,
            period_s: 0.01,
            sweep: Default::default(),
            log: Default::default(),
        }
    }

    pub(crate) fn completed(trial: usize, case: &str, repetition: u32, mse_rad2: f64) -> TrialOutcome {
        let m = JointMetrics {
            samples: 50,
            measured: ErrorStats { mse_rad2, rmse_rad: mse_rad2.sqrt(), ..Default::default() },
            ..Default::default()
        };
        TrialOutcome {
            metrics: ByJoint::from_iter([("abad".to_string(), m)]),
            ..TrialOutcome::started(trial, case, repetition, 7, format!("trials/{case}.mcap"))
        }
    }

    pub(crate) fn aborted(trial: usize, case: &str, repetition: u32, kind: FaultKind) -> TrialOutcome {
        TrialOutcome {
            status: Status::Aborted,
            fault_kind: Some(kind),
            fault: Some("it stopped".into()),
            ..TrialOutcome::started(trial, case, repetition, 7, String::new())
        }
    }

    pub(crate) fn mixed_cases() -> [CaseInfo; 2] {
        [case("q1", 3), case("q2", 1)]
    }

    pub(crate) fn summary(trials: Vec<TrialOutcome>) -> Summary {
        summarise("e", &mixed_cases(), Trials::Held(trials)).unwrap()
    }

    /// q1: two trials completed around one aborted; q2: one completed.
    fn mixed() -> Summary {
        summary(vec![
            completed(0, "q1", 0, 1e-6),
            aborted(1, "q1", 1, FaultKind::Sensor),
            completed(2, "q1", 2, 3e-6),
            completed(3, "q2", 0, 5e-6),
        ])
    }

    /// 60 cases (more than the text tables list) whose MSE falls and rises again: c00 did not
    /// complete, c30 and c31 tie; their names, cases and summary.
    pub(crate) fn sixty_cases() -> (Vec<String>, Vec<CaseInfo>, Summary) {
        let names: Vec<String> = (0..60).map(|i| format!("c{i:02}")).collect();
        let infos: Vec<CaseInfo> = names.iter().map(|n| case(n, 1)).collect();
        let trials: Vec<TrialOutcome> = names
            .iter()
            .enumerate()
            .map(|(i, n)| match i {
                0 => aborted(i, n, 0, FaultKind::Sensor),
                _ => completed(i, n, 0, 1e-6 * (1.0 + (i as f64 - 30.5).abs())),
            })
            .collect();
        let s = summarise("e", &infos, Trials::Held(trials)).unwrap();
        (names, infos, s)
    }

    #[test]
    fn a_run_of_many_cases_lists_its_best_in_the_tables() {
        // The one with no completed trial is last.
        let (names, infos, s) = sixty_cases();
        let md = s.to_markdown(&infos).unwrap();
        assert!(md.contains("This run has 60 cases, more than 50: the tables below list the 20"), "{md}");
        let every = md.split("## Every metric").nth(1).unwrap();
        // Each row's case number, in order.
        let numbers = |table: &str| -> Vec<String> {
            table
                .lines()
                .filter_map(|l| l.strip_prefix("| c"))
                .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
                .map(|l| l[..2].to_string())
                .collect()
        };
        let rows = numbers(every);
        // 30 and 31 tie (1.5e-6): the run's order breaks it.
        let best = ["30", "31", "29", "32", "28", "33", "27", "34", "26", "35"];
        assert_eq!(rows[..10], best, "{every}");
        assert_eq!(rows.len(), 20);
        assert!(!md.contains("| c00 |"), "a case with no completed trial ranks last");
        let terminal = s.to_terminal();
        assert_eq!(terminal.lines().skip(1).filter(|l| l.starts_with('c')).count(), 20, "{terminal}");
        assert!(terminal.ends_with("(the 20 of 60 cases with the lowest MSE; summary.parquet has every case)\n"));
        // summary.csv, summary.json and manifest.json: the 20, in the run's order; and in
        // summary.json and the manifest, what they leave out. summary.parquet: every case.
        let mut csv = Vec::new();
        s.write_csv(&infos, &mut csv).unwrap();
        let csv = String::from_utf8(csv).unwrap();
        let cases_of = |rows: &[String]| -> Vec<String> {
            let mut cases: Vec<String> = rows.iter().map(|r| r.split(',').next().unwrap().to_string()).collect();
            cases.dedup();
            cases
        };
        let csv_rows: Vec<String> = csv.lines().skip(1).map(String::from).collect();
        let listed: Vec<String> = (21..=40).map(|i| format!("c{i}")).collect();
        // Case by case: its trial's row, then its mean and SD rows.
        assert_eq!(cases_of(&csv_rows), listed, "{csv}");
        assert_eq!(csv_rows.len(), 20 * 3);
        let mut json = Vec::new();
        s.write_json(&mut json).unwrap();
        let json: serde_json::Value = serde_json::from_slice(&json).unwrap();
        let json_cases: Vec<&str> =
            json["cases"].as_array().unwrap().iter().map(|c| c["case"].as_str().unwrap()).collect();
        assert_eq!(json_cases, listed);
        assert_eq!(json["trials"].as_array().unwrap().len(), 20);
        assert_eq!(json["listed"]["cases_in_run"], 60);
        assert_eq!(json["listed"]["every_case_in"], "summary.parquet");
        let mut manifest = Vec::new();
        write_manifest(&mut manifest, &s).unwrap();
        let manifest: serde_json::Value = serde_json::from_slice(&manifest).unwrap();
        let trials: Vec<&str> =
            manifest["trials"].as_array().unwrap().iter().map(|t| t["case"].as_str().unwrap()).collect();
        // c00 did not complete: the manifest has it too.
        assert_eq!(trials, [&["c00"], &listed.iter().map(String::as_str).collect::<Vec<_>>()[..]].concat());
        // Up to 50 cases, every one is listed in the run's order, with no note.
        let s = summarise("e", &infos[..50], Trials::Held((1..50).map(|i| completed(i, &names[i], 0, 1e-6)).collect()))
            .unwrap();
        let md = s.to_markdown(&infos[..50]).unwrap();
        assert!(!md.contains("This run has"));
        assert_eq!(numbers(md.split("## Every metric").nth(1).unwrap()).len(), 50);
    }

    #[test]
    fn regression_the_tables_held_a_summary_of_every_case() {
        // A sweep's tables held every case's summary (about 1.9 kB a case, 190 MB at 10⁵):
        // now they keep the listed cases and a few numbers a case, and write every case.
        let infos: Vec<CaseInfo> = (0..2000).map(|i| case(&format!("c{i:04}"), 1)).collect();
        let trials =
            || Trials::Held((0..2000).map(|i| completed(i, &infos[i].name, 0, 1e-6 * (i + 1) as f64)).collect());
        let s = summarise("e", &infos, trials()).unwrap();
        assert_eq!(s.listed.len(), BEST_CASES);
        assert_eq!(s.listed[0].case, "c0000");
        assert_eq!(s.by_case.len(), 2000);
        assert!(s.by_case.iter().all(|c| *c == CaseCount { trials: 1, completed: 1 }));
        let mut json = Vec::new();
        s.write_json(&mut json).unwrap();
        let json: serde_json::Value = serde_json::from_slice(&json).unwrap();
        let cases = json["cases"].as_array().unwrap();
        assert_eq!(cases.len(), BEST_CASES);
        assert_eq!(cases[19]["case"], "c0019");
        assert_eq!(cases[19]["joints"]["abad"]["metrics"]["mse_rad2"]["mean"], 1e-6 * 20.0);
        let mut csv = Vec::new();
        s.write_csv(&infos, &mut csv).unwrap();
        let means = String::from_utf8(csv).unwrap().lines().filter(|l| l.contains(",mean,")).count();
        assert_eq!(means, BEST_CASES);
    }

    #[test]
    fn a_shards_tables_have_every_case_and_trials_out_of_order_are_refused() {
        // A shard ran q2 only: q1 is in the tables, with no trial.
        let s = summary(vec![completed(3, "q2", 0, 5e-6)]);
        assert_eq!(s.by_case, [CaseCount { trials: 0, completed: 0 }, CaseCount { trials: 1, completed: 1 }]);
        let mut json = Vec::new();
        s.write_json(&mut json).unwrap();
        let json: serde_json::Value = serde_json::from_slice(&json).unwrap();
        assert_eq!(json["cases"][0]["case"], "q1");
        assert_eq!(json["cases"][0]["trials"], 0);
        // A case's trials after a later case's are not in plan order.
        let err = summarise(
            "e",
            &mixed_cases(),
            Trials::Held(vec![completed(0, "q1", 0, 1e-6), completed(3, "q2", 0, 1e-6), completed(1, "q1", 1, 1e-6)]),
        )
        .unwrap_err();
        assert!(err.contains("out of plan order"), "{err}");
    }

    #[test]
    fn a_case_averages_its_completed_trials_only() {
        let s = mixed();
        let q1 = &s.listed[0];
        assert_eq!((q1.trials, q1.completed, q1.aborted), (3, 2, 1));
        let mse = q1.joints[0].get("mse_rad2").unwrap();
        assert_eq!(mse, Spread::of(&[1e-6, 3e-6]));
        assert_eq!(s.listed[1].joints[0].get("mse_rad2").unwrap().mean, 5e-6);
        assert_eq!(s.counts, Counts { not_completed: 1, interrupted: false, not_ready: false });
    }

    #[test]
    fn the_counts_say_what_the_exit_code_needs() {
        let s = summary(vec![
            completed(0, "q1", 0, 1e-6),
            aborted(1, "q1", 1, FaultKind::NotReady),
            aborted(2, "q1", 2, FaultKind::Interrupted),
            completed(3, "q2", 0, 1e-6),
        ]);
        assert_eq!(s.counts, Counts { not_completed: 2, interrupted: true, not_ready: true });
    }

    #[test]
    fn a_trial_of_a_case_the_run_lacks_is_an_error() {
        let err = summarise("e", &[case("q1", 1)], Trials::Held(vec![completed(0, "q9", 0, 1e-6)])).unwrap_err();
        assert!(err.contains("q9"), "{err}");
    }

    #[test]
    fn the_renderers_number_repetitions_from_one_and_name_every_case() {
        let s = mixed();
        let mut csv = Vec::new();
        s.write_csv(&mixed_cases(), &mut csv).unwrap();
        let csv = String::from_utf8(csv).unwrap();
        let rows: Vec<&str> = csv.lines().collect();
        // `row` is the repetition, then `mean` and `sd` over the case, case by case.
        assert!(rows[0].starts_with("case,joint,row,status,seed,"), "{}", rows[0]);
        assert_eq!(rows.len(), 1 + 4 + 2 * 2, "{csv}");
        assert!(rows[4].starts_with("q1,abad,mean,,"), "{}", rows[4]);
        assert!(rows[5].starts_with("q1,abad,sd,,"), "{}", rows[5]);
        assert!(rows[6].starts_with("q2,abad,1,completed,7,"), "{}", rows[6]);
        assert!(rows[1].starts_with("q1,abad,1,completed,7,"), "{}", rows[1]);
        assert!(rows[2].starts_with("q1,,2,aborted,7"), "{}", rows[2]);
        let mut json = Vec::new();
        s.write_json(&mut json).unwrap();
        let json: serde_json::Value = serde_json::from_slice(&json).unwrap();
        let reps: Vec<u64> =
            json["trials"].as_array().unwrap().iter().map(|t| t["repetition"].as_u64().unwrap()).collect();
        assert_eq!(reps, [1, 2, 3, 1]);
        let md = s.to_markdown(&mixed_cases()).unwrap();
        assert!(md.contains("q1 repetition 2: it stopped"), "{md}");
        let terminal = s.to_terminal();
        assert!(terminal.contains("q1") && terminal.contains("2/3") && terminal.contains("q2"), "{terminal}");
    }

    #[test]
    fn the_paper_values_are_the_papers_tables() {
        assert_eq!(paper_value("q5", "fe"), Some((1.00, 1.00)));
        assert_eq!(paper_value("q5", "wrist"), None);
        assert_eq!(paper_value("nothing", "abad"), None);
    }
}
