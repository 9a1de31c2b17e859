//! A trial's identity and outcome, below every stage that handles trials: the run makes
//! them, the journal and the logs store them, the report sums them up, provenance records
//! their seeds. Nothing here imports from those stages.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::experiment::config::{Case, Plan};
use crate::trial::metrics::{LoopTiming, Tally};
use crate::trial::supervisor::FaultKind;

/// One trial to run: a case and a repetition, with its seed.
#[derive(Clone, Debug)]
pub struct TrialSpec<'a> {
    /// Its place among all the plan's trials (every case's repetitions, in order): what the
    /// journal, shards and merge know it by.
    pub index: usize,
    /// The plan's name.
    pub experiment: &'a str,
    pub case: &'a Case,
    pub repetition: u32,
    pub seed: u64,
}

impl TrialSpec<'_> {
    /// The MCAP's file name inside `trials/`.
    pub fn file_name(&self) -> String {
        trial_file_name(&self.case.name, self.repetition)
    }
}

/// How a trial ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// It ran to its end: its metrics count.
    Completed,
    /// The supervisor or the backend stopped it; its log is kept.
    Aborted,
    /// It never started (Ctrl-C, the rig not ready, `--fail-fast`).
    Skipped,
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Completed => "completed",
            Status::Aborted => "aborted",
            Status::Skipped => "skipped",
        }
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What one trial produced: a line of the manifest and of the journal.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrialOutcome {
    /// The trial's index in the plan ([`TrialSpec::index`]).
    pub trial: usize,
    pub case: String,
    /// From 0 here; written numbered from 1, as in the log's file name, its metadata and
    /// the tables, so every file a person reads counts repetitions the same way.
    #[serde(with = "numbered_from_one")]
    pub repetition: u32,
    pub seed: u64,
    pub file: String,
    pub status: Status,
    /// What kind of fault ended or skipped it, when one did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault_kind: Option<FaultKind>,
    /// Why it aborted, when it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault_time_s: Option<f64>,
    /// Per driven joint key. Empty for an aborted trial: it has no steady state to measure.
    pub metrics: crate::trial::metrics::ByJoint,
    /// How the real-time loop kept its period, on a rig (completed or not).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loop_timing: Option<LoopTiming>,
}

impl TrialOutcome {
    /// Whether `softtrack resume` must run this trial again: it never started, or it ended
    /// so that it is no result ([`FaultKind::runs_again`]).
    pub fn unfinished(&self) -> bool {
        self.status == Status::Skipped || self.fault_kind.is_some_and(FaultKind::runs_again)
    }
}

/// A repetition as the files number it: the first is 1.
mod numbered_from_one {
    use serde::{Deserialize, Deserializer, Serializer};

    pub(super) fn serialize<S: Serializer>(repetition: &u32, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(u64::from(*repetition) + 1)
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
        u32::deserialize(d)?.checked_sub(1).ok_or_else(|| serde::de::Error::custom("repetitions are numbered from 1"))
    }
}

/// The MCAP's file name inside `trials/` of repetition `repetition` (0-based) of `case`.
pub(crate) fn trial_file_name(case: &str, repetition: u32) -> String {
    format!("{case}-{:03}.mcap", repetition + 1)
}

/// The seed of one trial from the experiment seed, the case name and the repetition: the same
/// on every machine and independent of the order trials run in.
pub(crate) fn trial_seed(seed: u64, case: &str, repetition: u32) -> u64 {
    // FNV-1a over the case name, then SplitMix64 to spread the bits.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in case.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    let mut z = seed ^ h ^ u64::from(repetition).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A plan's trials in order, every case's repetitions, each made from its index when asked:
/// a sweep of 10⁵ points holds a number per case, not a spec per trial.
pub(crate) struct TrialList<'a> {
    plan: &'a Plan,
    /// The index of each case's first trial, and after the last case the number of trials.
    starts: Vec<usize>,
}

impl<'a> TrialList<'a> {
    pub(crate) fn of(plan: &'a Plan) -> TrialList<'a> {
        let mut starts = Vec::with_capacity(plan.cases.len() + 1);
        starts.push(0);
        for case in &plan.cases {
            starts.push(starts[starts.len() - 1] + case.repetitions as usize);
        }
        TrialList { plan, starts }
    }

    pub(crate) fn len(&self) -> usize {
        self.starts[self.starts.len() - 1]
    }

    /// Trial `index`, which is less than [`len`](Self::len).
    pub(crate) fn get(&self, index: usize) -> TrialSpec<'a> {
        assert!(index < self.len(), "trial {index} of a plan of {}", self.len());
        // The last case that starts at or before it (a case of no repetitions starts where
        // the next does).
        let c = self.starts.partition_point(|&s| s <= index) - 1;
        let case = &self.plan.cases[c];
        let repetition = (index - self.starts[c]) as u32;
        TrialSpec {
            index,
            experiment: &self.plan.name,
            case,
            repetition,
            seed: trial_seed(case.seed, &case.name, repetition),
        }
    }

    pub(crate) fn iter(&self) -> impl Iterator<Item = TrialSpec<'a>> + '_ {
        (0..self.len()).map(|i| self.get(i))
    }
}

/// A deterministic slice of a plan's trials for one job of a cluster array: shard `k` of `n`
/// runs the trials whose index is `k − 1` modulo `n`. Dealt round-robin rather than in
/// blocks, so every shard gets a share of every case and the shards take about as long.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub k: u32,
    pub n: u32,
}

impl Shard {
    pub fn holds(self, trial: usize) -> bool {
        trial % self.n as usize == (self.k - 1) as usize
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Shard, String> {
        let bad = || format!("expected K/N with 1 <= K <= N, e.g. 2/8; got {s:?}");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (k, n) = (k.trim().parse::<u32>().map_err(|_| bad())?, n.trim().parse::<u32>().map_err(|_| bad())?);
        if k == 0 || n == 0 || k > n {
            return Err(bad());
        }
        Ok(Shard { k, n })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.k, self.n)
    }
}

impl TrialOutcome {
    /// A trial not started: the run was interrupted, or the rig was not ready.
    pub(crate) fn skipped(spec: &TrialSpec<'_>, kind: FaultKind, why: String) -> TrialOutcome {
        TrialOutcome {
            trial: spec.index,
            case: spec.case.name.to_string(),
            repetition: spec.repetition,
            seed: spec.seed,
            file: String::new(),
            status: Status::Skipped,
            fault_kind: Some(kind),
            fault: Some(format!("not started: {why}")),
            fault_time_s: None,
            metrics: Default::default(),
            loop_timing: None,
        }
    }
}

impl TrialOutcome {
    /// A trial's identity, before it has an ending.
    pub fn started(trial: usize, case: &str, repetition: u32, seed: u64, file: String) -> TrialOutcome {
        TrialOutcome {
            trial,
            case: case.to_string(),
            repetition,
            seed,
            file,
            status: Status::Completed,
            fault_kind: None,
            fault: None,
            fault_time_s: None,
            metrics: Default::default(),
            loop_timing: None,
        }
    }

    /// The outcome of a trial that ran: the metrics of each of `joints` (keys, in the
    /// tally's order) if it completed, else the fault (kind, message, time) that ended it.
    /// The run sums its cycles as they run, `softtrack report` those of the log.
    pub fn ended(
        self,
        tally: &Tally,
        joints: &[String],
        fault: Option<(FaultKind, String, Option<f64>)>,
    ) -> TrialOutcome {
        let loop_timing = tally.loop_timing();
        match fault {
            None => TrialOutcome {
                metrics: joints.iter().enumerate().map(|(j, key)| (key.clone(), tally.metrics(j))).collect(),
                loop_timing,
                ..self
            },
            Some((kind, message, time_s)) => TrialOutcome {
                status: Status::Aborted,
                fault_kind: Some(kind),
                fault: Some(message),
                fault_time_s: time_s,
                loop_timing,
                ..self
            },
        }
    }
}

/// What the tables need to know about a case besides its trials' outcomes: run.json and
/// each trial's MCAP metadata carry it, so merge and report need no experiment file. A run
/// makes one per case once the trials are run, from the case, and shares with it what the
/// case shares with others: its name and description, its joints' names (with the case
/// before), and a sweep point's keys and values (its grid's).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaseInfo {
    pub name: Arc<str>,
    #[serde(default)]
    pub description: Arc<str>,
    /// Driven joint keys, in the case's order.
    pub joints: Arc<[String]>,
    pub repetitions: u32,
    /// Cycles per trial, and the loop period: the plots' time grid.
    pub steps: u64,
    pub period_s: f64,
    /// The sweep point; empty outside a sweep.
    #[serde(default)]
    pub sweep: SweepPoint,
    /// What its trials log (`trial.log`); a run recorded before it was a choice logged all.
    #[serde(default)]
    pub log: crate::experiment::config::Logging,
}

/// A case's sweep point, as (dotted key, value as the case names show it). Made from the
/// run's plan, it is its grid and its place there, which hold each key and value once for
/// every point (a list of pairs per case was about 110 bytes, 11 MB for 10⁵ points); read
/// back from run.json, the pairs themselves. Written as the pairs either way.
#[derive(Clone, Debug)]
pub enum SweepPoint {
    /// Its grid and its place there (a grid has at most `sweep::MAX_POINTS`).
    Grid(Arc<crate::experiment::config::sweep::Grid>, u32),
    /// Boxed, so that a point is two words and a case's record no larger than its case
    /// ([`CaseInfo::of_cases`]).
    Listed(Box<Vec<(Arc<str>, Arc<str>)>>),
}

impl Default for SweepPoint {
    /// No sweep.
    fn default() -> Self {
        SweepPoint::Listed(Box::default())
    }
}

impl SweepPoint {
    /// Each swept key with its value, in the sweep's order.
    pub fn pairs(&self) -> Vec<(&str, &str)> {
        match self {
            SweepPoint::Grid(grid, i) => grid.cells(*i as usize).map(|(k, v)| (&**k, &**v)).collect(),
            SweepPoint::Listed(pairs) => pairs.iter().map(|(k, v)| (&**k, &**v)).collect(),
        }
    }

    /// The value of `key`, if this point sweeps it.
    pub fn value(&self, key: &str) -> Option<&str> {
        self.pairs().into_iter().find(|(k, _)| *k == key).map(|(_, v)| v)
    }

    pub fn is_empty(&self) -> bool {
        match self {
            SweepPoint::Grid(grid, i) => grid.cells(*i as usize).next().is_none(),
            SweepPoint::Listed(pairs) => pairs.is_empty(),
        }
    }
}

impl PartialEq for SweepPoint {
    fn eq(&self, other: &Self) -> bool {
        self.pairs() == other.pairs()
    }
}

impl Serialize for SweepPoint {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.pairs().serialize(s)
    }
}

impl<'de> Deserialize<'de> for SweepPoint {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Vec::deserialize(d).map(|pairs| SweepPoint::Listed(Box::new(pairs)))
    }
}

impl CaseInfo {
    pub fn of(plan: &Plan) -> Vec<CaseInfo> {
        let mut joints = None;
        plan.cases.iter().map(|c| CaseInfo::made(c, &mut joints)).collect()
    }

    /// [`of`](CaseInfo::of) a plan's cases, each dropped once its record is made, in the
    /// cases' own room: a record is no larger than its case, so the collect reuses their
    /// vector. Made in a new one, both were held at once (20 MB for 10⁵ cases), which
    /// heaptrack showed as the sweep's peak of heap.
    pub fn of_cases(cases: Vec<Case>) -> Vec<CaseInfo> {
        const _: () =
            assert!(size_of::<CaseInfo>() <= size_of::<Case>() && align_of::<CaseInfo>() == align_of::<Case>());
        let mut joints = None;
        cases.into_iter().map(|c| CaseInfo::made(&c, &mut joints)).collect()
    }

    /// `c`'s record; its joints' names shared with the case before's (`joints`) when equal.
    fn made(c: &Case, joints: &mut Option<Arc<[String]>>) -> CaseInfo {
        {
            let names: Vec<String> = c.joints.iter().map(|j| j.name.clone()).collect();
            let joints = match &*joints {
                Some(kept) if **kept == names[..] => kept.clone(),
                _ => joints.insert(names.into()).clone(),
            };
            CaseInfo {
                name: c.name.clone(),
                description: c.description.clone(),
                joints,
                repetitions: c.repetitions,
                steps: c.steps,
                period_s: c.period_s,
                sweep: c
                    .resolved
                    .grid_point()
                    .map_or_else(SweepPoint::default, |(grid, i)| SweepPoint::Grid(grid.clone(), i as u32)),
                log: c.log,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(file: &str, sets: &[&str]) -> Plan {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments").join(file);
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        crate::experiment::config::load(&path, &sets).unwrap()
    }

    /// Every trial of a plan whose cases have different numbers of repetitions, one case
    /// none, is made from its index as the flat list of every case's repetitions has it.
    #[test]
    fn a_trial_made_from_its_index_is_the_one_at_that_place_in_every_cases_repetitions() {
        let mut plan = load("paper.toml", &[]);
        for (case, repetitions) in plan.cases.iter_mut().zip([3, 0, 1, 5, 2]) {
            case.repetitions = repetitions;
        }
        let flat: Vec<(usize, u32)> =
            plan.cases.iter().enumerate().flat_map(|(c, case)| (0..case.repetitions).map(move |r| (c, r))).collect();
        let list = TrialList::of(&plan);
        assert_eq!(list.len(), flat.len());
        assert_eq!(list.len() as u64, plan.trials());
        for (i, (spec, &(c, r))) in list.iter().zip(&flat).enumerate() {
            assert_eq!((spec.index, spec.repetition), (i, r));
            assert!(std::ptr::eq(spec.case, &plan.cases[c]), "trial {i}");
            assert_eq!(spec.seed, trial_seed(plan.cases[c].seed, &plan.cases[c].name, r));
        }
    }

    /// A sweep point's record is its grid and its place, and it is written and read back as
    /// the pairs the case has.
    #[test]
    fn a_sweep_points_record_holds_its_grid_and_reads_back_as_its_pairs() {
        let plan = load("sweep-gains.toml", &[]);
        let infos = CaseInfo::of(&plan);
        for (info, case) in infos.iter().zip(&plan.cases) {
            assert!(matches!(info.sweep, SweepPoint::Grid(..)), "{}", case.name);
            let sweep = case.sweep();
            let pairs: Vec<(&str, &str)> = sweep.iter().map(|(k, v)| (&**k, &**v)).collect();
            assert!(!pairs.is_empty());
            assert_eq!(info.sweep.pairs(), pairs);
            assert_eq!(info.sweep.value(pairs[0].0), Some(pairs[0].1));
            let written = serde_json::to_value(info).unwrap();
            assert_eq!(written["sweep"], serde_json::to_value(&pairs).unwrap());
            let back: CaseInfo = serde_json::from_value(written).unwrap();
            assert!(matches!(back.sweep, SweepPoint::Listed(_)));
            assert_eq!(&back, info);
        }
        assert_eq!(CaseInfo::of_cases(plan.cases.clone()), infos);
        assert!(CaseInfo::of(&load("q1.toml", &[]))[0].sweep.is_empty());
    }

    #[test]
    fn every_trial_is_in_exactly_one_shard() {
        for n in 1..=7 {
            let shards: Vec<Shard> = (1..=n).map(|k| Shard { k, n }).collect();
            for trial in 0..50 {
                assert_eq!(shards.iter().filter(|s| s.holds(trial)).count(), 1, "trial {trial} of {n} shards");
            }
        }
    }

    #[test]
    fn a_shard_reads_as_it_prints_and_bad_ones_are_refused() {
        let s: Shard = " 2/8".parse().unwrap();
        assert_eq!(s, Shard { k: 2, n: 8 });
        assert_eq!(s.to_string().parse::<Shard>().unwrap(), s);
        for bad in ["0/4", "5/4", "1/0", "2", "a/b", "-1/4", ""] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn seeds_depend_on_seed_case_and_repetition_and_nothing_else() {
        let base = trial_seed(2024, "q1", 0);
        assert_eq!(base, trial_seed(2024, "q1", 0));
        let others = [trial_seed(2025, "q1", 0), trial_seed(2024, "q2", 0), trial_seed(2024, "q1", 1)];
        assert!(others.iter().all(|&s| s != base), "{base} {others:?}");
        // Fixed across versions and machines: run.json records it and resume checks it.
        // (The value computed by hand from FNV-1a and SplitMix64.)
        assert_eq!(base, 7_315_998_004_507_934_497);
        let mut seen = std::collections::BTreeSet::new();
        assert!((0..1000).all(|r| seen.insert(trial_seed(7, "case", r))), "a seed repeats within a case");
    }

    #[test]
    fn files_and_records_number_repetitions_from_one() {
        assert_eq!(trial_file_name("q1", 0), "q1-001.mcap");
        assert_eq!(trial_file_name("q1", 41), "q1-042.mcap");
        let outcome = TrialOutcome::started(3, "q1", 0, 9, "trials/q1-001.mcap".into());
        let json = serde_json::to_value(&outcome).unwrap();
        assert_eq!(json["repetition"], 1);
        let back: TrialOutcome = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back.repetition, 0);
        let mut zero = json;
        zero["repetition"] = 0.into();
        assert!(serde_json::from_value::<TrialOutcome>(zero).is_err(), "repetition 0 is no repetition");
    }

    #[test]
    fn every_fault_kind_reads_back_by_its_name() {
        for kind in FaultKind::ALL {
            assert_eq!(FaultKind::parse(kind.as_str()), Some(kind));
            assert_eq!(serde_json::to_value(kind).unwrap(), kind.as_str());
        }
        assert_eq!(FaultKind::parse("start"), None);
        let again: Vec<FaultKind> = FaultKind::ALL.into_iter().filter(|k| k.runs_again()).collect();
        assert_eq!(again, [FaultKind::NotReady, FaultKind::Interrupted, FaultKind::Storage]);
    }
}
