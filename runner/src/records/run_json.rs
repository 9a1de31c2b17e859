//! run.json, what a run is: the experiment file and its overrides, every case's resolved
//! configuration and seeds, the shard, and where and by what it ran. A run writes it before
//! its first trial; `resume` adds an entry to its `resumed` list; `merge` writes the merged
//! folder's. `resume` and `merge` read it to know the plan, `report` to know the cases. This
//! module is its one reader and its one writer.
//!
//! A sweep's cases are most of the file, so neither side holds them parsed: a new run's
//! record is written one case at a time from the plan, and a record read back keeps each case
//! as the text it was written as, parsed one at a time when it is compared.
//!
//! A sweep point's resolved configuration is its sweep's base with the point's keys laid over
//! it, then the command line's `--set`s. So the base is written once, in `sweep_bases`, and the
//! point's entry has `resolved_point` (the base's index and the point's keys with their
//! values) where a case outside a sweep has `resolved_config`: a case's configuration was
//! 2.6 kB of the file, now a point's is the size of its keys. [`RunRecord::resolved_config`]
//! gives either back whole.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::value::RawValue;
use serde_json::{Map, Value, json};

use crate::experiment::config::sweep::Grid;
use crate::experiment::config::{Case, Plan, is_large};
use crate::records::provenance::{Provenance, toml_to_json};
use crate::storage::{Limit, WriteError};
use crate::trial::identity::CaseInfo;
use crate::trial::identity::{Shard, trial_seed};

pub(crate) const FILE_NAME: &str = "run.json";

/// run.json but its cases: what a resume reads, which then compares the cases with its plan
/// one at a time from the file ([`RunHead::case_difference`]) and writes them again from the
/// plan, so that it holds no more of the record than a run does.
#[derive(Clone, Debug)]
pub(crate) struct RunHead {
    pub experiment: String,
    /// The experiment file as the command line named it.
    pub experiment_file: String,
    /// Where that was, so that resume finds it again from any working directory.
    pub experiment_file_absolute: Option<PathBuf>,
    pub overrides: Vec<String>,
    pub shard: Option<Shard>,
    /// Every key as written, `cases` a placeholder where the map puts it.
    keys: Map<String, Value>,
    /// The run folder whose run.json it was read from.
    dir: PathBuf,
}

/// A run folder's run.json whole: its head, and its cases as written.
#[derive(Clone, Debug)]
pub(crate) struct RunRecord {
    pub head: RunHead,
    /// Every case, a sweep's points each one.
    pub cases: Vec<CaseInfo>,
    /// Each entry of `cases` as written, text (a tree of values is several times its size).
    entries: Vec<Box<RawValue>>,
    /// Each entry's first case, and for a sweep's points what they are made from.
    places: Vec<Place>,
}

/// Where an entry's cases are, and a `points` entry's grid.
#[derive(Clone, Debug)]
struct Place {
    start: usize,
    points: Option<RecordedPoints>,
}

#[derive(Clone, Debug)]
struct RecordedPoints {
    base: usize,
    grid: std::sync::Arc<Grid>,
    first: usize,
}

/// A `points` entry's `points`, as read.
#[derive(Deserialize)]
struct PointsRecord {
    base: usize,
    sweep: Value,
    first: usize,
    count: usize,
    name_prefix: String,
}

#[derive(Debug, thiserror::Error)]
pub enum RunJsonError {
    #[error("{dir}: not a run folder ({why})")]
    NotARun { dir: String, why: String },
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// The fields read back besides the cases; the rest is provenance, kept as written.
#[derive(Deserialize)]
struct Parts {
    experiment: String,
    experiment_file: String,
    #[serde(default)]
    experiment_file_absolute: Option<PathBuf>,
    #[serde(default)]
    overrides: Vec<String>,
    #[serde(default)]
    shard: Option<Shard>,
}

/// Everything the record of a new run says but its cases (a placeholder for them).
fn head(provenance: &Provenance, plan: &Plan, shard: Option<Shard>) -> Map<String, Value> {
    let bases = sweep_bases(plan);
    let head = json!({
        "experiment": plan.name,
        "description": plan.description,
        "experiment_file": plan.source.display().to_string(),
        "experiment_file_absolute": std::fs::canonicalize(&plan.source).unwrap_or_else(|_| plan.source.clone()),
        "overrides": plan.overrides,
        "shard": shard,
        "seed": plan.seed,
        "started_utc": provenance.started_utc,
        "command_line": provenance.command_line,
        "build": Provenance::build(),
        "inputs": crate::records::provenance::inputs(&plan.inputs),
        "sweep_bases": bases.iter().map(|b| toml_to_json(b)).collect::<Vec<_>>(),
        "sweep_overrides": sweep_overrides(plan, &bases),
        "cases": null,
    });
    let Value::Object(head) = head else { unreachable!("a json! object") };
    head
}

/// The bases of `plan`'s sweep points, each once, in the order of their first point: the
/// cases of one file case share theirs.
fn sweep_bases(plan: &Plan) -> Vec<&std::sync::Arc<toml::Table>> {
    let mut bases: Vec<&std::sync::Arc<toml::Table>> = Vec::new();
    for case in plan.cases.iter().filter(|c| c.resolved.in_sweep()) {
        let base = case.resolved.base();
        // The points of a base come one after the other: the last is nearly always it.
        if !bases.iter().rev().any(|b| std::sync::Arc::ptr_eq(b, base)) {
            bases.push(base);
        }
    }
    bases
}

/// For each of [`sweep_bases`], the tables laid over its points' keys
/// ([`Resolved::overrides`](crate::experiment::config::Resolved::overrides)): the command
/// line's `--set`s, and in a protocol its `seed` and the entry's `set` before them, which
/// run.json's `overrides` (the command line's alone) does not say.
fn sweep_overrides(plan: &Plan, bases: &[&std::sync::Arc<toml::Table>]) -> Value {
    let first = |b: &std::sync::Arc<toml::Table>| {
        plan.cases.iter().find(|c| c.resolved.in_sweep() && std::sync::Arc::ptr_eq(c.resolved.base(), b))
    };
    let tables = |c: &Case| c.resolved.overrides().iter().map(toml_to_json).collect::<Vec<_>>();
    bases.iter().map(|b| first(b).map(tables).unwrap_or_default()).collect()
}

/// How a case's configuration is recorded: whole, or (a sweep point) as its base's index in
/// `sweep_bases` and its keys.
fn configuration(c: &Case, bases: &[&std::sync::Arc<toml::Table>]) -> (&'static str, Value) {
    let base = bases.iter().position(|b| std::sync::Arc::ptr_eq(b, c.resolved.base()));
    match base.filter(|_| c.resolved.in_sweep()) {
        Some(base) => {
            let keys: Map<String, Value> = c
                .resolved
                .point()
                .iter()
                .map(|(parts, value)| (parts.join("."), serde_json::to_value(value).unwrap_or(Value::Null)))
                .collect();
            ("resolved_point", json!({ "base": base, "keys": keys }))
        }
        _ => ("resolved_config", toml_to_json(&c.resolved.table())),
    }
}

/// What a case's entry says that the points of a sweep can share: all but its name, its
/// point, its configuration and its trials' seeds.
fn shared_fields(c: &Case) -> Map<String, Value> {
    let Value::Object(fields) = json!({
        "description": c.description,
        "joints": c.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>(),
        "repetitions": c.repetitions,
        "steps": c.steps,
        "period_s": c.period_s,
        "log": c.log,
        "seed": c.seed,
        // A reference from a topic is what another node sent while the trial ran:
        // the seed does not make such a trial again.
        "deterministic": c.reference_topics().next().is_none(),
        "reference_topics": c.reference_topics().map(|(_, t)| t.topic.as_str()).collect::<Vec<_>>(),
    }) else {
        unreachable!("a json! object")
    };
    fields
}

/// One case's entry in `cases`.
fn case_record(c: &Case, bases: &[&std::sync::Arc<toml::Table>]) -> Value {
    let (key, configuration) = configuration(c, bases);
    let mut record = shared_fields(c);
    record.insert("name".into(), json!(c.name));
    record.insert("sweep".into(), json!(c.sweep()));
    record.insert("trial_seeds".into(), json!(trial_seeds(c.seed, &c.name, c.repetitions)));
    record.insert(key.into(), configuration);
    Value::Object(record)
}

fn trial_seeds(seed: u64, name: &str, repetitions: u32) -> Vec<u64> {
    (0..repetitions).map(|r| trial_seed(seed, name, r)).collect()
}

/// An entry of `cases`, in the plan: one case, or (in a large run,
/// [`is_large`](crate::experiment::config::is_large)) the points of a sweep that differ only in
/// what their point gives them, which is then written as one entry: at 10⁵ points their
/// entries were 100 MB.
struct Entry<'p> {
    /// Where its first case is in the plan.
    start: usize,
    cases: &'p [Case],
    points: Option<Points<'p>>,
}

/// Points `first..` of `grid`, one after the other, laid over the sweep base `base`; each
/// named `name_prefix` and its suffix ([`Grid::suffix`]).
struct Points<'p> {
    grid: &'p std::sync::Arc<Grid>,
    first: usize,
    base: usize,
    name_prefix: &'p str,
}

/// `plan`'s cases as their entries, in order.
fn entries<'p>(plan: &'p Plan, bases: &[&std::sync::Arc<toml::Table>]) -> Vec<Entry<'p>> {
    let one = |start: usize| Entry { start, cases: &plan.cases[start..=start], points: None };
    if !is_large(plan.cases.len()) {
        return (0..plan.cases.len()).map(one).collect();
    }
    // Whether run.json's record of a grid makes the same grid again, by grid.
    let mut recordable: Vec<(*const Grid, bool)> = Vec::new();
    let mut out = Vec::new();
    let mut start = 0;
    while start < plan.cases.len() {
        let first = &plan.cases[start];
        let points = first.resolved.grid_point().and_then(|(grid, at)| {
            let known = recordable.iter().find(|(g, _)| std::ptr::eq(*g, &**grid)).map(|&(_, ok)| ok);
            let ok = known.unwrap_or_else(|| {
                let ok = grid_of_record(&sweep_record(grid.table())).is_ok_and(|again| again == **grid);
                recordable.push((&**grid, ok));
                ok
            });
            let name_prefix = first.name.strip_suffix(&grid.suffix(at)).filter(|_| ok)?;
            let base = bases.iter().position(|b| std::sync::Arc::ptr_eq(b, first.resolved.base()))?;
            Some(Points { grid, first: at, base, name_prefix })
        });
        let len = match &points {
            Some(p) => plan.cases[start..].iter().enumerate().take_while(|&(k, c)| p.holds(first, c, k)).count(),
            None => 1,
        };
        match points {
            Some(p) if len > 1 => out.push(Entry { start, cases: &plan.cases[start..start + len], points: Some(p) }),
            _ => out.push(one(start)),
        }
        start += len.max(1);
    }
    out
}

impl Points<'_> {
    /// Whether `case` is point `k` of these (the first being `first`): the grid's next point,
    /// named by it, and otherwise the same as the first.
    fn holds(&self, first: &Case, case: &Case, k: usize) -> bool {
        let at = self.first + k;
        case.resolved.grid_point().is_some_and(|(grid, i)| std::sync::Arc::ptr_eq(grid, self.grid) && i == at)
            && std::sync::Arc::ptr_eq(case.resolved.base(), first.resolved.base())
            && case.name.strip_prefix(self.name_prefix).is_some_and(|suffix| suffix == self.grid.suffix(at))
            && case.description == first.description
            && case.joints.iter().map(|j| &j.name).eq(first.joints.iter().map(|j| &j.name))
            && case.repetitions == first.repetitions
            && case.steps == first.steps
            && case.period_s.to_bits() == first.period_s.to_bits()
            && case.log == first.log
            && case.seed == first.seed
            && case.reference_topics().map(|(_, t)| &t.topic).eq(first.reference_topics().map(|(_, t)| &t.topic))
    }
}

impl Entry<'_> {
    /// Its record: the case's, or the points' (their shared fields and `points`).
    fn record(&self, bases: &[&std::sync::Arc<toml::Table>]) -> Value {
        let Some(p) = &self.points else { return case_record(&self.cases[0], bases) };
        let mut record = shared_fields(&self.cases[0]);
        record.insert(
            "points".into(),
            json!({
                "base": p.base,
                "sweep": sweep_record(p.grid.table()),
                "first": p.first,
                "count": self.cases.len(),
                "name_prefix": p.name_prefix,
            }),
        );
        Value::Object(record)
    }
}

/// A `[sweep]` table as a `points` entry records it: each of `grid` and `list` as its keys
/// with their values, in order, as `[key, [values]]` pairs (a JSON object's keys come back in
/// any order, and the order of a grid's keys is the order of its points).
fn sweep_record(sweep: &toml::Table) -> Value {
    let kinds = sweep.iter().map(|(kind, keys)| {
        let pairs: Vec<Value> = match keys {
            toml::Value::Table(keys) => keys.iter().map(|(k, v)| json!([k, v])).collect(),
            other => vec![json!(other)],
        };
        (kind.clone(), Value::Array(pairs))
    });
    Value::Object(kinds.collect())
}

/// The grid a `points` entry's `sweep` records ([`sweep_record`]).
fn grid_of_record(sweep: &Value) -> Result<Grid, String> {
    let mut table = toml::Table::new();
    for (kind, pairs) in sweep.as_object().ok_or("is not an object of `grid` and `list`")? {
        let mut keys = toml::Table::new();
        for pair in pairs.as_array().ok_or_else(|| format!("{kind} is not a list of [key, values]"))? {
            let (key, values): (String, toml::Value) =
                serde_json::from_value(pair.clone()).map_err(|e| format!("{kind}: {e}"))?;
            keys.insert(key, values);
        }
        table.insert(kind.clone(), toml::Value::Table(keys));
    }
    crate::experiment::config::sweep::grid(table).map_err(|e| e.to_string())
}

/// A record as written: its head's keys in the head's order, `cases` given by `cases`.
struct Written<'a, C> {
    head: &'a Map<String, Value>,
    cases: C,
}

impl<C: serde::Serialize> serde::Serialize for Written<'_, C> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = s.serialize_map(Some(self.head.len()))?;
        for (key, value) in self.head {
            match key.as_str() {
                "cases" => map.serialize_entry(key, &self.cases)?,
                _ => map.serialize_entry(key, value)?,
            }
        }
        map.end()
    }
}

fn write_record(dir: &Path, record: &impl serde::Serialize) -> Result<(), WriteError> {
    crate::storage::write_atomic_with(&dir.join(FILE_NAME), |w| {
        serde_json::to_writer_pretty(&mut *w, record)?;
        std::io::Write::write_all(w, b"\n")
    })
}

/// A plan's cases, each made into its entry as it is written.
struct Cases<'a>(&'a Plan);

impl serde::Serialize for Cases<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use rayon::prelude::*;
        use serde::ser::SerializeSeq;
        // A few hundred entries at a time are made and printed side by side, then written in
        // order: at 10⁵ cases, one by one they took as long as the plan. A chunk's text is
        // all that is held.
        const CHUNK: usize = 256;
        let bases = sweep_bases(self.0);
        let entries = entries(self.0, &bases);
        let mut seq = s.serialize_seq(Some(entries.len()))?;
        for chunk in entries.chunks(CHUNK) {
            let texts: Vec<Box<RawValue>> = chunk.par_iter().map(|e| entry_text(&e.record(&bases))).collect();
            for text in &texts {
                seq.serialize_element(text)?;
            }
        }
        seq.end()
    }
}

/// An entry as run.json prints it inside `cases`, two levels deep: printed on its own,
/// then every line after its first indented by those two levels (a string's newlines are
/// escapes, never line breaks), which is what printing the record whole gives, byte for byte.
fn entry_text(record: &Value) -> Box<RawValue> {
    let text = serde_json::to_string_pretty(record).expect("a case's record prints");
    RawValue::from_string(text.replace('\n', "\n    ")).expect("a printed record is JSON")
}

/// The record of a new run, written from its plan.
pub(crate) struct NewRecord<'a> {
    head: Map<String, Value>,
    plan: &'a Plan,
}

impl NewRecord<'_> {
    /// This record, saying it reruns cases of the run in `run_dir`.
    pub(crate) fn rerun_of(mut self, run_dir: &Path) -> Self {
        let absolute = std::fs::canonicalize(run_dir).unwrap_or_else(|_| run_dir.to_path_buf());
        self.head.insert("rerun_of".into(), json!(absolute.display().to_string()));
        self
    }

    /// Write it to `dir`, atomically, one case at a time.
    pub(crate) fn write(&self, dir: &Path) -> Result<(), WriteError> {
        write_record(dir, &Written { head: &self.head, cases: Cases(self.plan) })
    }
}

/// A run.json's top level as it is read: `cases` is read by the seed `cases` (held as text,
/// compared with a plan, or read past), and every other key is kept (`keep`) or read past.
/// It gives the keys kept, `cases` among them as a placeholder, and what `cases` read.
struct TopLevel<C> {
    cases: C,
    keep: bool,
}

impl<'de, C: serde::de::DeserializeSeed<'de>> serde::de::DeserializeSeed<'de> for TopLevel<C> {
    type Value = (Map<String, Value>, C::Value);
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de, C: serde::de::DeserializeSeed<'de>> serde::de::Visitor<'de> for TopLevel<C> {
    type Value = (Map<String, Value>, C::Value);
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a run record (an object)")
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let (mut keys, mut seed, mut cases) = (Map::new(), Some(self.cases), None);
        while let Some(key) = map.next_key::<String>()? {
            if key == "cases" {
                let seed = seed.take().ok_or_else(|| serde::de::Error::duplicate_field("cases"))?;
                cases = Some(map.next_value_seed(seed)?);
                if self.keep {
                    keys.insert(key, Value::Null);
                }
            } else if self.keep {
                let value = map.next_value()?;
                keys.insert(key, value);
            } else {
                map.next_value::<serde::de::IgnoredAny>()?;
            }
        }
        let cases = cases.ok_or_else(|| serde::de::Error::missing_field("cases"))?;
        Ok((keys, cases))
    }
}

/// A case entry as written, parsed.
fn parsed(case: &RawValue) -> Value {
    serde_json::from_str(case.get()).expect("a case entry read back is JSON")
}

impl RunHead {
    /// The head of the run.json in `dir`, read from the file with its cases read past.
    pub(crate) fn read(dir: &Path) -> Result<RunHead, RunJsonError> {
        let cases = std::marker::PhantomData::<serde::de::IgnoredAny>;
        let (keys, _) = stream(dir, TopLevel { cases, keep: true })?;
        RunHead::of(keys, dir.to_path_buf()).map_err(|e| not_a_run(dir, format!("{FILE_NAME} does not parse: {e}")))
    }

    fn of(keys: Map<String, Value>, dir: PathBuf) -> Result<RunHead, serde_json::Error> {
        let p = Parts::deserialize(&keys)?;
        Ok(RunHead {
            experiment: p.experiment,
            experiment_file: p.experiment_file,
            experiment_file_absolute: p.experiment_file_absolute,
            overrides: p.overrides,
            shard: p.shard,
            keys,
            dir,
        })
    }

    /// How `plan`'s cases differ from the run's, if they do: a resume must run the same
    /// cases, with the same resolved configurations and seeds. The cases are read from the
    /// file again, one at a time, each compared and let go.
    pub(crate) fn case_difference(&self, plan: &Plan) -> Result<Option<String>, RunJsonError> {
        let bases = sweep_bases(plan);
        let (_, (count, by_case)) = stream(&self.dir, TopLevel { cases: EachCase(plan, &bases), keep: false })?;
        if count != plan.cases.len() {
            return Ok(Some("it has a different number of cases".into()));
        }
        // A base that differs is told by its first point, as the field that holds it. The
        // `--set`s are laid over every point, so other ones change them all.
        let recorded = self.keys.get("sweep_bases").and_then(Value::as_array);
        // A run recorded before `sweep_overrides` had only the command line's, in `overrides`.
        let laid_over = self.keys.get("sweep_overrides");
        Ok(by_case.or_else(|| {
            let recorded = recorded?;
            let overrides_differ =
                self.overrides != plan.overrides || laid_over.is_some_and(|o| *o != sweep_overrides(plan, &bases));
            let k = (0..recorded.len().max(bases.len()))
                .find(|&k| overrides_differ || recorded.get(k) != bases.get(k).map(|b| toml_to_json(b)).as_ref())?;
            let first = bases.get(k).and_then(|b| {
                plan.cases.iter().find(|c| std::sync::Arc::ptr_eq(c.resolved.base(), b) && c.resolved.in_sweep())
            });
            Some(match first {
                Some(c) => format!("case {:?} differs in resolved_config", c.name),
                None => format!("its sweep {k} is gone"),
            })
        }))
    }

    /// Say when and by what the run was resumed (one entry per resume, in order).
    pub(crate) fn add_resume(
        &mut self,
        provenance: &Provenance,
        inputs: &[crate::storage::Input],
        trials_kept: usize,
        trials_to_run: usize,
        repaired: &impl serde::Serialize,
    ) {
        let entry = json!({
            "started_utc": provenance.started_utc,
            "command_line": provenance.command_line,
            "build": Provenance::build(),
            "inputs": crate::records::provenance::inputs(inputs),
            "trials_kept": trials_kept,
            "trials_to_run": trials_to_run,
            "journal_repaired": repaired,
        });
        match self.keys.get_mut("resumed").and_then(Value::as_array_mut) {
            Some(list) => list.push(entry),
            None => {
                self.keys.insert("resumed".into(), json!([entry]));
            }
        }
    }

    /// Write this head to `dir`, atomically, with its cases made again from `plan`, which
    /// [`case_difference`](Self::case_difference) found to be the run's. They are written as
    /// a new run writes them, so a record of an older softtrack comes out in today's form.
    pub(crate) fn write_with_cases_of(&self, dir: &Path, plan: &Plan) -> Result<(), WriteError> {
        let mut keys = self.keys.clone();
        let bases = sweep_bases(plan);
        keys.insert("sweep_bases".into(), bases.iter().map(|b| toml_to_json(b)).collect());
        keys.insert("sweep_overrides".into(), sweep_overrides(plan, &bases));
        write_record(dir, &Written { head: &keys, cases: Cases(plan) })
    }
}

fn not_a_run(dir: &Path, why: String) -> RunJsonError {
    RunJsonError::NotARun { dir: dir.display().to_string(), why }
}

/// What `seed` reads from the run.json in `dir`, read as a stream: the file is never held,
/// only what `seed` keeps of it.
fn stream<'de, S: serde::de::DeserializeSeed<'de>>(dir: &Path, seed: S) -> Result<S::Value, RunJsonError> {
    let (file, _) = crate::storage::open_regular(&dir.join(FILE_NAME)).map_err(|e| not_a_run(dir, e.to_string()))?;
    let mut de = serde_json::Deserializer::from_reader(std::io::BufReader::new(file));
    let value = seed.deserialize(&mut de).and_then(|v| de.end().map(|()| v));
    value.map_err(|e| not_a_run(dir, format!("{FILE_NAME} does not parse: {e}")))
}

/// A run.json's `cases`, each entry compared with the plan's cases in its place as it is
/// read: how many cases there are, and the first that differs.
struct EachCase<'p>(&'p Plan, &'p [&'p std::sync::Arc<toml::Table>]);

impl<'de> serde::de::DeserializeSeed<'de> for EachCase<'_> {
    type Value = (usize, Option<String>);
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
}

/// Of an entry read past: how many cases it stands for.
#[derive(Deserialize)]
struct Counted {
    #[serde(default)]
    points: Option<CountOf>,
}

#[derive(Deserialize)]
struct CountOf {
    count: usize,
}

impl<'de> serde::de::Visitor<'de> for EachCase<'_> {
    type Value = (usize, Option<String>);
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a list of cases")
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let (plan, bases) = (self.0, self.1);
        let entries = entries(plan, bases);
        // `k` is the next case, `e` the plan's first entry that does not end before it.
        let (mut k, mut e, mut first) = (0, 0, None);
        // Once one differs, the rest are only counted.
        while first.is_none() {
            let Some(old) = seq.next_element::<Value>()? else { return Ok((k, first)) };
            let Some(points) = old.get("points") else {
                first = plan.cases.get(k).and_then(|case| case_differs(&old, case, bases));
                k += 1;
                continue;
            };
            while entries.get(e).is_some_and(|en| en.start + en.cases.len() <= k) {
                e += 1;
            }
            let name = plan.cases.get(k).map_or("", |c| &*c.name);
            first = match entries.get(e).filter(|en| en.start == k && en.points.is_some()) {
                Some(entry) => difference(&old, &entry.record(bases), &json!(name)),
                None => Some(format!("case {name:?} is recorded as a point of a sweep the plan does not have")),
            };
            k += points.get("count").and_then(Value::as_u64).unwrap_or(0) as usize;
        }
        while let Some(entry) = seq.next_element::<Counted>()? {
            k += entry.points.map_or(1, |p| p.count);
        }
        Ok((k, first))
    }
}

/// How the plan's `case` differs from the run's record of it, `old`, if it does.
fn case_differs(old: &Value, case: &Case, bases: &[&std::sync::Arc<toml::Table>]) -> Option<String> {
    let mut new = case_record(case, bases);
    // A run recorded before `sweep_bases` has every case's configuration whole.
    if old.get("resolved_config").is_some() && new.get("resolved_point").is_some() {
        new["resolved_config"] = toml_to_json(&case.resolved.table());
        new.as_object_mut().map(|m| m.remove("resolved_point"));
    }
    difference(old, &new, &old["name"])
}

impl RunRecord {
    /// The record of a new run of `plan` (shard `shard`) started as `provenance` says.
    pub(crate) fn new<'a>(provenance: &Provenance, plan: &'a Plan, shard: Option<Shard>) -> NewRecord<'a> {
        NewRecord { head: head(provenance, plan, shard), plan }
    }

    fn parse(text: &str, dir: PathBuf) -> Result<RunRecord, String> {
        use serde::de::DeserializeSeed;
        let mut de = serde_json::Deserializer::from_str(text);
        let cases = std::marker::PhantomData::<Vec<Box<RawValue>>>;
        let (head, entries) = TopLevel { cases, keep: true }.deserialize(&mut de).map_err(|e| e.to_string())?;
        de.end().map_err(|e| e.to_string())?;
        let (mut cases, mut places) = (Vec::new(), Vec::with_capacity(entries.len()));
        for (k, entry) in entries.iter().enumerate() {
            let start = cases.len();
            let mut value: Value = serde_json::from_str(entry.get()).map_err(|e| e.to_string())?;
            let Some(points) = value.as_object_mut().and_then(|m| m.remove("points")) else {
                cases.push(serde_json::from_value::<CaseInfo>(value).map_err(|e| e.to_string())?);
                places.push(Place { start, points: None });
                continue;
            };
            let bad = |why: String| format!("cases[{k}].points: {why}");
            let points: PointsRecord = serde_json::from_value(points).map_err(|e| bad(e.to_string()))?;
            let grid = std::sync::Arc::new(grid_of_record(&points.sweep).map_err(bad)?);
            if points.first.checked_add(points.count).is_none_or(|end| end > grid.len()) {
                let (from, len) = (points.first, grid.len());
                return Err(bad(format!("{} points from point {from} are more than its sweep's {len}", points.count)));
            }
            // Each point's record is the shared fields with its name and point.
            value["name"] = json!(points.name_prefix);
            let shared: CaseInfo = serde_json::from_value(value).map_err(|e| bad(e.to_string()))?;
            for at in points.first..points.first + points.count {
                let name = format!("{}{}", points.name_prefix, grid.suffix(at));
                let sweep = crate::trial::identity::SweepPoint::Grid(grid.clone(), at as u32);
                cases.push(CaseInfo { name: name.into(), sweep, ..shared.clone() });
            }
            places.push(Place { start, points: Some(RecordedPoints { base: points.base, grid, first: points.first }) });
        }
        let head = RunHead::of(head, dir).map_err(|e| e.to_string())?;
        Ok(RunRecord { head, cases, entries, places })
    }

    /// Whether `dir` holds a run: it has a run.json.
    pub(crate) fn exists(dir: &Path) -> bool {
        dir.join(FILE_NAME).exists()
    }

    pub(crate) fn read(dir: &Path) -> Result<RunRecord, RunJsonError> {
        let text = crate::storage::read_text(&dir.join(FILE_NAME), Limit::RunRecord)
            .map_err(|e| not_a_run(dir, e.to_string()))?;
        RunRecord::parse(&text, dir.to_path_buf())
            .map_err(|e| not_a_run(dir, format!("{FILE_NAME} does not parse: {e}")))
    }

    /// Case `i`'s resolved configuration, as the run recorded it: whole, or a sweep point's
    /// base with its keys and its `sweep_overrides` laid over it. `Err` says what is wrong.
    pub(crate) fn resolved_config(&self, i: usize) -> Result<Value, String> {
        if i >= self.cases.len() {
            return Err("is not in run.json".into());
        }
        let k = self.places.partition_point(|p| p.start <= i) - 1;
        let bad = |e: &dyn std::fmt::Display| format!("has a resolved_point that does not load: {e}");
        // The point's base (its index in `sweep_bases`) and its keys.
        let (base, keys) = match &self.places[k].points {
            Some(p) => {
                let keys = p.grid.keys(p.first + (i - self.places[k].start));
                (p.base, keys.into_iter().map(|(parts, v)| (parts.join("."), v)).collect::<Vec<_>>())
            }
            None => {
                let mut case = parsed(&self.entries[k]);
                if let Some(whole) = case.get_mut("resolved_config") {
                    return Ok(whole.take());
                }
                let point =
                    case.get("resolved_point").ok_or("has neither resolved_config nor resolved_point in run.json")?;
                let keys = point["keys"].as_object().ok_or("has a resolved_point without its keys")?;
                let keys = keys
                    .iter()
                    .map(|(k, v)| Ok((k.clone(), serde_json::from_value::<toml::Value>(v.clone())?)))
                    .collect::<Result<Vec<_>, serde_json::Error>>()
                    .map_err(|e| bad(&e))?;
                (point["base"].as_u64().and_then(|b| usize::try_from(b).ok()).unwrap_or(usize::MAX), keys)
            }
        };
        let table = self.head.keys.get("sweep_bases").and_then(|all| all.get(base));
        let table = table.ok_or("has a resolved_point whose base is not in run.json's sweep_bases")?;
        let table: toml::Table = serde_json::from_value(table.clone()).map_err(|e| bad(&e))?;
        let overrides = match self.head.keys.get("sweep_overrides") {
            Some(all) => {
                let tables = all.get(base).cloned().unwrap_or_default();
                serde_json::from_value::<Vec<toml::Table>>(tables).map_err(|e| bad(&e))?
            }
            // Recorded before `sweep_overrides`: the command line's, which were all but in a
            // protocol.
            None => crate::experiment::config::parse_overrides(&self.head.overrides).map_err(|e| bad(&e))?,
        };
        let keys: Vec<(&str, toml::Value)> = keys.iter().map(|(k, v)| (k.as_str(), v.clone())).collect();
        Ok(toml_to_json(&crate::experiment::config::point_table(table, &keys, &overrides)))
    }

    /// Write it to `dir`, atomically.
    pub(crate) fn write(&self, dir: &Path) -> Result<(), WriteError> {
        write_record(dir, &Written { head: &self.head.keys, cases: &self.entries })
    }

    /// The record of the run joined from the shard folders `from`, of which this is one.
    pub(crate) fn merged(&self, from: &[PathBuf]) -> RunRecord {
        let mut merged = self.clone();
        merged.head.shard = None;
        merged.head.keys.insert("shard".into(), Value::Null);
        merged.head.keys.insert("merged_from".into(), from.iter().map(|d| d.display().to_string()).collect());
        merged
    }

    /// Whether `other` records the same experiment and resolved cases (the shards of one run).
    pub(crate) fn same_run(&self, other: &RunRecord) -> bool {
        self.head.experiment == other.head.experiment
            && self.head.keys.get("sweep_bases") == other.head.keys.get("sweep_bases")
            && self.head.keys.get("sweep_overrides") == other.head.keys.get("sweep_overrides")
            && self.entries.len() == other.entries.len()
            && self.entries.iter().zip(&other.entries).all(|(a, b)| a.get() == b.get() || parsed(a) == parsed(b))
    }
}

/// How an entry `new` (a case's, or a sweep's points' whose first case is `name`) differs
/// from the run's record of it, `old`, if it does: by the first field that does, in order of
/// what a reader would look for. A field `old` lacks (a run folder of an older softtrack) is
/// not a difference.
fn difference(old: &Value, new: &Value, name: &Value) -> Option<String> {
    if !old.as_object().into_iter().flatten().any(|(k, v)| new.get(k) != Some(v)) {
        return None;
    }
    let fields =
        ["name", "points", "repetitions", "seed", "resolved_config", "resolved_point", "joints", "description"];
    let field = fields.into_iter().find(|k| old[k] != new[k]).unwrap_or("cases");
    Some(format!("case {name} differs in {field}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(cases: Value) -> RunRecord {
        let text = json!({ "experiment": "e", "experiment_file": "e.toml", "cases": cases }).to_string();
        RunRecord::parse(&text, PathBuf::from(".")).unwrap()
    }

    /// The head of the record in `dir`, and how `plan` differs from its cases.
    fn difference_from(dir: &Path, plan: &Plan) -> Option<String> {
        RunHead::read(dir).unwrap().case_difference(plan).unwrap()
    }

    fn case(name: &str, seed: u64) -> Value {
        json!({ "name": name, "description": "", "joints": ["abad"], "repetitions": 1, "steps": 10,
                "period_s": 0.01, "seed": seed, "resolved_config": {} })
    }

    /// experiments/sweep-gains.toml (12 cases) with `--set`s.
    fn sweep_gains(set: &[&str]) -> Plan {
        let experiments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        crate::experiment::config::load(&experiments.join("sweep-gains.toml"), &set).unwrap()
    }

    /// A new folder for test `name`.
    fn folder(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("softtrack-run-json-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A plan of `experiments/gpi-vs-pid.toml` (two cases) swept over `grid` (TOML lines).
    fn swept_gpi_vs_pid(dir: &Path, grid: &str) -> Plan {
        let experiments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let file = dir.join("swept.toml");
        let text = format!("extends = {:?}\n[sweep.grid]\n{grid}", experiments.join("gpi-vs-pid.toml"));
        std::fs::write(&file, text).unwrap();
        crate::experiment::config::load(&file, &["trial.log=\"none\"".to_string()]).unwrap()
    }

    #[test]
    fn a_large_runs_sweep_is_recorded_as_its_points_and_read_back_as_its_cases() {
        let dir = folder("large");
        // 2 cases × 2 repetitions × 30 targets: each case's points with one repetition, then
        // those with two, are four entries of points.
        let targets: Vec<String> = (0..30).map(|i| format!("{:.2}", 0.3 + 0.01 * f64::from(i))).collect();
        let grid = format!("repetitions = [1, 2]\n\"joints.abad.trajectory.target_rad\" = [{}]\n", targets.join(", "));
        let plan = swept_gpi_vs_pid(&dir, &grid);
        assert_eq!(plan.cases.len(), 120);

        RunRecord::new(&Provenance::now(), &plan, None).write(&dir).unwrap();
        let text = std::fs::read_to_string(dir.join(FILE_NAME)).unwrap();
        let whole: Value = serde_json::from_str(&text).unwrap();
        let entries = whole["cases"].as_array().unwrap();
        let firsts: Vec<_> =
            entries.iter().map(|e| (e["points"]["first"].as_u64(), e["points"]["count"].as_u64())).collect();
        assert_eq!(firsts, [(Some(0), Some(30)), (Some(30), Some(30)), (Some(0), Some(30)), (Some(30), Some(30))]);
        assert_eq!(entries[1]["repetitions"], 2);
        assert_eq!(entries[2]["points"]["name_prefix"], "pid");
        // Read back, each case is the plan's, with its configuration, and the plan is the run's.
        let run = RunRecord::read(&dir).unwrap();
        assert_eq!(run.cases, CaseInfo::of(&plan));
        for (i, case) in plan.cases.iter().enumerate() {
            assert_eq!(run.resolved_config(i).unwrap(), toml_to_json(&case.resolved.table()), "{}", case.name);
        }
        assert_eq!(run.resolved_config(120), Err("is not in run.json".into()));
        assert_eq!(difference_from(&dir, &plan), None);
        // Written again from the record read (as merge writes it), it is the same file.
        run.write(&dir).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join(FILE_NAME)).unwrap(), text);
        // Another target in the middle of the grid is told by the points' first case.
        let moved = grid.replace("0.45", "0.455");
        let other = swept_gpi_vs_pid(&dir, &moved);
        let first = &other.cases[0].name;
        assert_eq!(difference_from(&dir, &other).unwrap(), format!("case \"{first}\" differs in points"));
        // Points that differ in more than their point (here, each its own seed) are recorded
        // one by one.
        let seeds: Vec<String> = (1..=30).map(|s| s.to_string()).collect();
        let plan = swept_gpi_vs_pid(&dir, &format!("seed = [{}]\n", seeds.join(", ")));
        RunRecord::new(&Provenance::now(), &plan, None).write(&dir).unwrap();
        let whole: Value = serde_json::from_str(&std::fs::read_to_string(dir.join(FILE_NAME)).unwrap()).unwrap();
        assert_eq!(whole["cases"].as_array().unwrap().len(), 60);
        assert!(whole["cases"][0].get("resolved_point").is_some());
        assert_eq!(RunRecord::read(&dir).unwrap().cases, CaseInfo::of(&plan));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A protocol whose entry is experiments/sweep-gains.toml with `set`, seeded by the
    /// protocol, written to `dir`.
    fn protocol_of_a_sweep(dir: &Path, target_rad: &str) -> Plan {
        let experiments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let file = dir.join("protocol.toml");
        let text = format!(
            "name = \"p\"\nseed = 11\n[[entries]]\nfile = {:?}\nset = [\"joints.abad.trajectory.target_rad={target_rad}\"]\n",
            experiments.join("sweep-gains.toml")
        );
        std::fs::write(&file, text).unwrap();
        crate::experiment::config::load(&file, &[]).unwrap()
    }

    /// run.json's `overrides` are the command line's; a protocol lays its `seed` and an
    /// entry's `set` over its points' keys too. Read back from `overrides` alone, a point of a
    /// protocol's sweep had neither, and a resume did not see the entry's `set` change.
    #[test]
    fn regression_a_protocols_sweep_point_reads_back_with_its_entrys_set_and_seed() {
        let dir = folder("protocol");
        let plan = protocol_of_a_sweep(&dir, "0.65");
        RunRecord::new(&Provenance::now(), &plan, None).write(&dir).unwrap();
        let run = RunRecord::read(&dir).unwrap();
        for (i, case) in plan.cases.iter().enumerate() {
            assert_eq!(run.resolved_config(i).unwrap(), toml_to_json(&case.resolved.table()), "{}", case.name);
        }
        let first = run.resolved_config(0).unwrap();
        assert_eq!((&first["joints"]["abad"]["trajectory"]["target_rad"], &first["seed"]), (&json!(0.65), &json!(11)));
        assert_eq!(difference_from(&dir, &plan), None);
        let other = protocol_of_a_sweep(&dir, "0.6");
        let name = &other.cases[0].name;
        assert_eq!(difference_from(&dir, &other).unwrap(), format!("case \"{name}\" differs in resolved_config"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_difference_names_the_case_and_the_field() {
        assert_eq!(difference(&case("a", 1), &case("a", 1), &json!("a")), None);
        assert_eq!(difference(&case("b", 2), &case("b", 3), &json!("b")).unwrap(), "case \"b\" differs in seed");
        // A field the run's record lacks (an older softtrack's) is not one.
        let mut newer = case("a", 1);
        newer["trial_seeds"] = json!([5]);
        assert_eq!(difference(&case("a", 1), &newer, &json!("a")), None);
    }

    #[test]
    fn a_changed_plan_is_told_from_the_runs_record_case_by_case() {
        let dir = folder("diff");
        let plan = sweep_gains(&["seed=7"]);
        RunRecord::new(&Provenance::now(), &plan, None).write(&dir).unwrap();
        assert_eq!(difference_from(&dir, &plan), None);
        let other = sweep_gains(&["seed=8"]);
        let first = &other.cases[0].name;
        assert_eq!(difference_from(&dir, &other).unwrap(), format!("case \"{first}\" differs in seed"));
        let mut fewer = sweep_gains(&["seed=7"]);
        fewer.cases.pop();
        assert_eq!(difference_from(&dir, &fewer).unwrap(), "it has a different number of cases");
        // A case changed past the first difference still counts: the number is told first.
        let mut changed_and_fewer = sweep_gains(&["seed=8"]);
        changed_and_fewer.cases.pop();
        assert_eq!(difference_from(&dir, &changed_and_fewer).unwrap(), "it has a different number of cases");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_sweep_points_configuration_is_written_as_its_base_and_keys_and_read_back_whole() {
        let dir = folder("points");
        // One `--set` on a key the sweep does not sweep, one on a key it does: the command
        // line's win over the point's, in the record as in the run.
        let plan = sweep_gains(&["joints.fe.controller.xi=0.95", "joints.abad.controller.xi=1.0"]);
        RunRecord::new(&Provenance::now(), &plan, None).write(&dir).unwrap();
        let text = std::fs::read_to_string(dir.join(FILE_NAME)).unwrap();
        let whole: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(whole["sweep_bases"].as_array().unwrap().len(), 1);
        let run = RunRecord::read(&dir).unwrap();
        for (i, case) in plan.cases.iter().enumerate() {
            assert!(whole["cases"][i].get("resolved_config").is_none(), "{}", case.name);
            assert_eq!(run.resolved_config(i).unwrap(), toml_to_json(&case.resolved.table()), "{}", case.name);
        }
        assert_eq!(run.resolved_config(0).unwrap()["joints"]["abad"]["controller"]["xi"], 1.0);
        assert_eq!(difference_from(&dir, &plan), None);
        // A base that changed is told by its first point.
        let other = sweep_gains(&["joints.fe.controller.xi=0.9", "joints.abad.controller.xi=1.0"]);
        let first = &other.cases[0].name;
        assert_eq!(difference_from(&dir, &other).unwrap(), format!("case \"{first}\" differs in resolved_config"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A run folder written before `sweep_bases` has each point's configuration whole: it
    /// still resumes, and still reads back; resumed, it is written in today's form.
    #[test]
    fn a_sweep_recorded_with_every_configuration_whole_still_compares_equal() {
        let (dir, plan) = (folder("whole"), sweep_gains(&[]));
        let bases = sweep_bases(&plan);
        let cases: Vec<Value> = plan
            .cases
            .iter()
            .map(|c| {
                let mut entry = case_record(c, &bases);
                entry.as_object_mut().unwrap().remove("resolved_point");
                entry["resolved_config"] = toml_to_json(&c.resolved.table());
                entry
            })
            .collect();
        let run = record(Value::Array(cases));
        run.write(&dir).unwrap();
        assert_eq!(difference_from(&dir, &plan), None);
        assert_eq!(run.resolved_config(3).unwrap(), toml_to_json(&plan.cases[3].resolved.table()));
        let mut head = RunHead::read(&dir).unwrap();
        assert!(head.keys.get("sweep_bases").is_none());
        head.add_resume(&Provenance::now(), &[], 1, 11, &None::<String>);
        head.write_with_cases_of(&dir, &plan).unwrap();
        let resumed = RunRecord::read(&dir).unwrap();
        assert_eq!(difference_from(&dir, &plan), None);
        assert_eq!(resumed.head.keys["sweep_bases"].as_array().unwrap().len(), 1);
        assert_eq!(resumed.head.keys["resumed"].as_array().unwrap().len(), 1);
        for (i, case) in plan.cases.iter().enumerate() {
            assert_eq!(resumed.resolved_config(i).unwrap(), toml_to_json(&case.resolved.table()), "{}", case.name);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_record_reads_back_as_written() {
        let dir = folder("read-back");
        let (first, again) = (dir.join("first"), dir.join("again"));
        std::fs::create_dir_all(&first).unwrap();
        std::fs::create_dir_all(&again).unwrap();
        let mut run = record(json!([case("a", 1), case("b", 2)]));
        run.head.add_resume(&Provenance::now(), &[], 1, 0, &None::<String>);
        run.head.add_resume(&Provenance::now(), &[], 1, 0, &None::<String>);
        run.write(&first).unwrap();
        let back = RunRecord::read(&first).unwrap();
        back.write(&again).unwrap();
        let read = |d: &Path| std::fs::read_to_string(d.join(FILE_NAME)).unwrap();
        assert_eq!(read(&again), read(&first));
        let whole: Value = serde_json::from_str(&read(&first)).unwrap();
        assert_eq!(whole["resumed"].as_array().unwrap().len(), 2);
        assert_eq!(whole["cases"][1], case("b", 2));
        assert_eq!(back.cases.iter().map(|c| &*c.name).collect::<Vec<_>>(), ["a", "b"]);
        let merged = back.merged(std::slice::from_ref(&first));
        assert!(merged.same_run(&back) && merged.head.shard.is_none());
        assert!(!merged.same_run(&record(json!([case("a", 1), case("b", 3)]))));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_new_runs_record_is_the_record_of_its_plan_written_whole() {
        let (dir, plan) = (folder("streamed"), sweep_gains(&["seed=7"]));
        let (provenance, shard) = (Provenance::now(), Some(Shard { k: 2, n: 3 }));
        RunRecord::new(&provenance, &plan, shard).write(&dir).unwrap();
        // The same record built whole as one tree of values, and written the usual way.
        let mut whole = Value::Object(head(&provenance, &plan, shard));
        let bases = sweep_bases(&plan);
        whole["cases"] = plan.cases.iter().map(|c| case_record(c, &bases)).collect();
        let text = std::fs::read_to_string(dir.join(FILE_NAME)).unwrap();
        assert_eq!(text, serde_json::to_string_pretty(&whole).unwrap() + "\n");
        assert_eq!(RunRecord::read(&dir).unwrap().cases.len(), 12);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Regression: resume parsed a sweep's run.json into one tree of values and built a second
    /// for the plan to compare with: 4.1 GB at the peak for a 10⁵-case sweep whose run held
    /// 1.5 GB. Then it held each case's text (401 MB at the peak for the same sweep, whose run
    /// held 62 MB). Now it reads the head, then the cases one at a time from the file, each
    /// compared and let go: what it holds does not grow with the number of cases.
    #[test]
    fn resume_compares_a_sweeps_record_one_case_at_a_time_from_the_file() {
        let dir = folder("peak");
        let (one, many) = (dir.join("one"), dir.join("many"));
        let mut first = sweep_gains(&[]);
        first.cases.truncate(1);
        let all = sweep_gains(&[]);
        let mut peaks = Vec::new();
        for (dir, plan) in [(&one, &first), (&many, &all)] {
            std::fs::create_dir_all(dir).unwrap();
            RunRecord::new(&Provenance::now(), plan, None).write(dir).unwrap();
            let (difference, peak) = crate::counting::peak_during(|| difference_from(dir, plan));
            assert_eq!(difference, None);
            peaks.push(peak);
        }
        let size = |d: &Path| std::fs::metadata(d.join(FILE_NAME)).unwrap().len();
        // Twelve cases' record is several times one case's; what comparing it holds is not.
        assert!(size(&many) > 3 * size(&one), "{} B and {} B", size(&many), size(&one));
        assert!(
            peaks[1] * 4 < peaks[0] * 5,
            "comparing one case's record held {} B at the peak, twelve cases' {} B",
            peaks[0],
            peaks[1]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_folder_without_run_json_is_not_a_run() {
        let err = RunRecord::read(Path::new("/nonexistent/softtrack")).unwrap_err();
        assert!(err.to_string().starts_with("/nonexistent/softtrack: not a run folder ("), "{err}");
    }
}
