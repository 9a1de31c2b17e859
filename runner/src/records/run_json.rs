//! run.json, what a run is: the experiment file and its overrides, every case's resolved
//! configuration and seeds, the shard, and where and by what it ran. A run writes it before
//! its first trial; `resume` adds an entry to its `resumed` list; `merge` writes the merged
//! folder's. `resume` and `merge` read it to know the plan, `report` to know the cases. This
//! module is its one reader and its one writer.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::{Value, json};

use crate::experiment::config::Plan;
use crate::records::provenance::{Provenance, toml_to_json};
use crate::storage::{Limit, WriteError};
use crate::trial::identity::CaseInfo;
use crate::trial::identity::{Shard, trial_seed};

pub(crate) const FILE_NAME: &str = "run.json";

/// A run folder's run.json: the parts softtrack reads back, and the whole record as written.
#[derive(Clone, Debug)]
pub(crate) struct RunRecord {
    pub experiment: String,
    /// The experiment file as the command line named it.
    pub experiment_file: String,
    /// Where that was, so that resume finds it again from any working directory.
    pub experiment_file_absolute: Option<PathBuf>,
    pub overrides: Vec<String>,
    pub shard: Option<Shard>,
    pub cases: Vec<CaseInfo>,
    value: Value,
}

#[derive(Debug, thiserror::Error)]
pub enum RunJsonError {
    #[error("{dir}: not a run folder ({why})")]
    NotARun { dir: String, why: String },
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// The fields read back; the rest is provenance, kept as written.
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
    cases: Vec<CaseInfo>,
}

/// Everything the record of a new run says but its cases.
fn head(provenance: &Provenance, plan: &Plan, shard: Option<Shard>) -> Value {
    json!({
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
    })
}

/// One case's entry in `cases`.
fn case_record(c: &crate::experiment::config::Case) -> Value {
    json!({
        "name": c.name,
        "description": c.description,
        "joints": c.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>(),
        "repetitions": c.repetitions,
        "steps": c.steps,
        "period_s": c.period_s,
        "sweep": c.sweep,
        "log": c.log,
        "seed": c.seed,
        "trial_seeds": (0..c.repetitions).map(|r| trial_seed(c.seed, &c.name, r)).collect::<Vec<_>>(),
        // A reference from a topic is what another node sent while the trial ran:
        // the seed does not make such a trial again.
        "deterministic": c.reference_topics().next().is_none(),
        "reference_topics": c.reference_topics().map(|(_, t)| t.topic.as_str()).collect::<Vec<_>>(),
        "resolved_config": toml_to_json(&c.resolved.table()),
    })
}

/// A new run's record: its head's keys, in the head's order, where `cases` (there as a
/// placeholder, so that it falls where the map puts it) stands for the cases, each made as it
/// is written.
struct Streamed<'a> {
    head: &'a serde_json::Map<String, Value>,
    plan: &'a Plan,
}

impl serde::Serialize for Streamed<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = s.serialize_map(Some(self.head.len()))?;
        for (key, value) in self.head {
            match key.as_str() {
                "cases" => map.serialize_entry(key, &Cases(self.plan))?,
                _ => map.serialize_entry(key, value)?,
            }
        }
        map.end()
    }
}

struct Cases<'a>(&'a Plan);

impl serde::Serialize for Cases<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.cases.iter().map(case_record))
    }
}

impl RunRecord {
    /// The record of a run of `plan` (shard `shard`) started as `provenance` says.
    pub(crate) fn new(provenance: &Provenance, plan: &Plan, shard: Option<Shard>) -> RunRecord {
        let mut value = head(provenance, plan, shard);
        value["cases"] = plan.cases.iter().map(case_record).collect();
        RunRecord::from_value(value).expect("the record of a plan reads back")
    }

    /// Write the record of a new run of `plan` to `dir`, atomically, as [`RunRecord::new`]
    /// and [`RunRecord::write`] would, but one case at a time: a sweep's record is most of its
    /// plan's size again, which a run need not hold.
    pub(crate) fn write_new(
        provenance: &Provenance,
        plan: &Plan,
        shard: Option<Shard>,
        dir: &Path,
    ) -> Result<(), WriteError> {
        let mut head = head(provenance, plan, shard);
        head["cases"] = Value::Null;
        let record = Streamed { head: head.as_object().expect("an object"), plan };
        crate::storage::write_atomic_with(&dir.join(FILE_NAME), |w| {
            serde_json::to_writer_pretty(&mut *w, &record)?;
            w.write_all(b"\n")
        })
    }

    fn from_value(value: Value) -> Result<RunRecord, serde_json::Error> {
        let p = Parts::deserialize(&value)?;
        Ok(RunRecord {
            experiment: p.experiment,
            experiment_file: p.experiment_file,
            experiment_file_absolute: p.experiment_file_absolute,
            overrides: p.overrides,
            shard: p.shard,
            cases: p.cases,
            value,
        })
    }

    /// Whether `dir` holds a run: it has a run.json.
    pub(crate) fn exists(dir: &Path) -> bool {
        dir.join(FILE_NAME).exists()
    }

    pub(crate) fn read(dir: &Path) -> Result<RunRecord, RunJsonError> {
        let not_a_run = |why: String| RunJsonError::NotARun { dir: dir.display().to_string(), why };
        let text =
            crate::storage::read_text(&dir.join(FILE_NAME), Limit::RunRecord).map_err(|e| not_a_run(e.to_string()))?;
        let value: Value =
            serde_json::from_str(&text).map_err(|e| not_a_run(format!("{FILE_NAME} does not parse: {e}")))?;
        RunRecord::from_value(value).map_err(|e| not_a_run(format!("{FILE_NAME}: {e}")))
    }

    /// Case `i`'s resolved configuration, as the run recorded it.
    pub(crate) fn resolved_config(&self, i: usize) -> Option<&Value> {
        self.value["cases"].get(i).map(|c| &c["resolved_config"])
    }

    /// Write it to `dir`, atomically.
    pub(crate) fn write(&self, dir: &Path) -> Result<(), WriteError> {
        let text = serde_json::to_string_pretty(&self.value).expect("json values serialise") + "\n";
        crate::storage::write_atomic(&dir.join(FILE_NAME), &text)
    }

    /// How `now`'s cases differ from these (the run's), if they do: a resume must run the
    /// same cases, with the same resolved configurations and seeds.
    pub(crate) fn case_difference(&self, now: &RunRecord) -> Option<String> {
        let (old, new) = (self.value["cases"].as_array(), now.value["cases"].as_array());
        if old.map(Vec::len) != new.map(Vec::len) {
            return Some("it has a different number of cases".into());
        }
        let (old, new) = (old.into_iter().flatten(), new.into_iter().flatten());
        // What the old record says: a field added since (a run folder of an older softtrack)
        // is not a difference.
        let differs = |a: &Value, b: &Value| a.as_object().into_iter().flatten().any(|(k, v)| b.get(k) != Some(v));
        let (old, new) = old.zip(new).find(|(a, b)| differs(a, b))?;
        let field = ["name", "repetitions", "seed", "resolved_config", "joints", "description"]
            .into_iter()
            .find(|k| old[k] != new[k])
            .unwrap_or("cases");
        Some(format!("case {} differs in {field}", old["name"]))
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
        match self.value.get_mut("resumed").and_then(Value::as_array_mut) {
            Some(list) => list.push(entry),
            None => self.value["resumed"] = json!([entry]),
        }
    }

    /// This record, saying it reruns cases of the run in `run_dir`.
    pub(crate) fn rerun_of(mut self, run_dir: &Path) -> RunRecord {
        let absolute = std::fs::canonicalize(run_dir).unwrap_or_else(|_| run_dir.to_path_buf());
        self.value["rerun_of"] = json!(absolute.display().to_string());
        self
    }

    /// The record of the run joined from the shard folders `from`, of which this is one.
    pub(crate) fn merged(&self, from: &[PathBuf]) -> RunRecord {
        let mut value = self.value.clone();
        value["shard"] = Value::Null;
        value["merged_from"] = from.iter().map(|d| d.display().to_string()).collect();
        RunRecord { shard: None, value, ..self.clone() }
    }

    /// Whether `other` records the same experiment and resolved cases (the shards of one run).
    pub(crate) fn same_run(&self, other: &RunRecord) -> bool {
        self.experiment == other.experiment && self.value["cases"] == other.value["cases"]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(cases: Value) -> RunRecord {
        RunRecord::from_value(json!({
            "experiment": "e", "experiment_file": "e.toml", "cases": cases,
        }))
        .unwrap()
    }

    fn case(name: &str, seed: u64) -> Value {
        json!({ "name": name, "description": "", "joints": ["abad"], "repetitions": 1, "steps": 10,
                "period_s": 0.01, "seed": seed, "resolved_config": {} })
    }

    #[test]
    fn case_difference_names_the_case_and_the_field() {
        let run = record(json!([case("a", 1), case("b", 2)]));
        assert_eq!(run.case_difference(&run.clone()), None);
        assert_eq!(
            run.case_difference(&record(json!([case("a", 1), case("b", 3)]))).unwrap(),
            "case \"b\" differs in seed"
        );
        assert_eq!(run.case_difference(&record(json!([case("a", 1)]))).unwrap(), "it has a different number of cases");
    }

    #[test]
    fn a_record_reads_back_as_written() {
        let dir = std::env::temp_dir().join(format!("softtrack-run-json-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut run = record(json!([case("a", 1)]));
        run.add_resume(&Provenance::now(), &[], 1, 0, &None::<String>);
        run.add_resume(&Provenance::now(), &[], 1, 0, &None::<String>);
        run.write(&dir).unwrap();
        let back = RunRecord::read(&dir).unwrap();
        assert_eq!(back.value, run.value);
        assert_eq!(back.value["resumed"].as_array().unwrap().len(), 2);
        let merged = back.merged(&[dir.clone()]);
        assert!(merged.same_run(&back) && merged.shard.is_none());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_new_runs_record_streamed_is_the_record_written_whole() {
        let dir = std::env::temp_dir().join(format!("softtrack-run-json-streamed-{}", std::process::id()));
        let (whole, streamed) = (dir.join("whole"), dir.join("streamed"));
        std::fs::create_dir_all(&whole).unwrap();
        std::fs::create_dir_all(&streamed).unwrap();
        let experiments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let plan = crate::experiment::config::load(&experiments.join("sweep-gains.toml"), &["seed=7".into()]).unwrap();
        let (provenance, shard) = (Provenance::now(), Some(Shard { k: 2, n: 3 }));
        RunRecord::new(&provenance, &plan, shard).write(&whole).unwrap();
        RunRecord::write_new(&provenance, &plan, shard, &streamed).unwrap();
        let read = |d: &Path| std::fs::read(d.join(FILE_NAME)).unwrap();
        assert_eq!(read(&streamed), read(&whole));
        assert_eq!(RunRecord::read(&streamed).unwrap().cases.len(), 12);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_folder_without_run_json_is_not_a_run() {
        let err = RunRecord::read(Path::new("/nonexistent/softtrack")).unwrap_err();
        assert!(err.to_string().starts_with("/nonexistent/softtrack: not a run folder ("), "{err}");
    }
}
