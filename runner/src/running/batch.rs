//! Batches that outlive one process: `softtrack resume` finishes a run folder from its
//! journal, `softtrack merge` joins the folders of a `--shard K/N` run into one, and
//! `softtrack rerun` runs chosen cases of a run again with full logs.
//!
//! Both rest on the same facts: run.json says what the run is (the experiment file, its
//! overrides, every case's resolved configuration and seeds, the shard), and journal.jsonl
//! says which trials finished and with what outcome. The tables are then a function of the
//! outcomes in plan order, so a resumed or merged run gives the tables of one that ran
//! straight through.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use crate::analysis::report::{self, Summary};
use crate::experiment::config::{self, Plan};
use crate::records::journal;
use crate::records::provenance::Provenance;
use crate::records::run_json::{RunHead, RunJsonError, RunRecord};
use crate::running::exit::Exit;
use crate::running::finish::{FinishError, Manifest, finish};
use crate::running::run::{self, RunError, RunOptions, RunOutput};
use crate::trial::identity::{self as trial, Shard, TrialOutcome};

#[derive(Debug, thiserror::Error)]
pub(crate) enum BatchError {
    #[error(transparent)]
    RunJson(#[from] RunJsonError),
    #[error("{dir} is still running (pid {pid}, heartbeat {age_s} s ago); stop it first, or wait")]
    StillRunning { dir: String, pid: u64, age_s: u64 },
    #[error("cannot reload the experiment the run started from")]
    Reload(#[source] config::ConfigError),
    #[error(
        "{file} is not the experiment {dir} started with: {what}. A resume runs the same plan; \
         put the file back as it was, or start a new run"
    )]
    Changed { file: String, dir: String, what: String },
    #[error("{0}")]
    Shards(String),
    /// `rerun` of something that cannot be run again the same.
    #[error("{dir}: {why}")]
    NotRerunnable { dir: String, why: String },
    #[error(transparent)]
    Journal(#[from] journal::JournalError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error(transparent)]
    Finish(#[from] FinishError),
    #[error(transparent)]
    Write(#[from] crate::storage::WriteError),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

impl BatchError {
    /// The exit code `main` gives for it.
    pub(crate) fn exit(&self) -> Exit {
        match self {
            BatchError::Reload(_)
            | BatchError::Changed { .. }
            | BatchError::Shards(_)
            | BatchError::NotRerunnable { .. }
            | BatchError::RunJson(RunJsonError::NotARun { .. }) => Exit::Config,
            _ => Exit::Failure,
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> BatchError + '_ {
    move |source| BatchError::Io { path: path.display().to_string(), source }
}

/// A run folder ready to be resumed: what is kept, what will run.
pub(crate) struct Resumed {
    plan: Plan,
    run_dir: PathBuf,
    /// Indices of the trials to run.
    pub todo: Vec<usize>,
    /// How many trials finished before, and the logs of those that completed with one.
    pub kept: usize,
    kept_logs: Vec<String>,
    /// Partial logs moved to trials/partial/.
    pub set_aside: Vec<PathBuf>,
    /// The torn last line cut off the journal, if there was one.
    pub torn: Option<journal::TornTail>,
    provenance: Provenance,
}

/// Check that `run_dir` can be resumed, reload its plan, and move the logs of trials that
/// will run again to `trials/partial/`.
pub(crate) fn prepare_resume(run_dir: &Path) -> Result<Resumed, BatchError> {
    let mut record = RunHead::read(run_dir)?;
    refuse_if_alive(run_dir)?;
    let (plan, provenance) = reload(run_dir, &record)?;
    // A torn last line is cut off before anything is appended after it.
    let torn = journal::repair(run_dir)?;
    let ended = journal::read_ended(run_dir)?;
    let done: BTreeSet<usize> = ended.iter().filter(|(_, e)| !e.unfinished).map(|(&i, _)| i).collect();
    let kept = done.len();
    let kept_logs: Vec<String> =
        ended.into_values().filter(|e| !e.unfinished && !e.log.is_empty()).map(|e| e.log).collect();
    let all = trial::TrialList::of(&plan);
    let todo: Vec<usize> =
        (0..all.len()).filter(|&i| record.shard.is_none_or(|s| s.holds(i)) && !done.contains(&i)).collect();
    // A trial that runs again starts its log afresh; what it logged before is kept aside.
    let mut set_aside = Vec::new();
    for &i in &todo {
        set_aside.extend(run::set_aside(&run_dir.join("trials"), &all.get(i).file_name())?);
    }
    record.add_resume(&provenance, &plan.inputs, kept, todo.len(), &torn);
    record.write_with_cases_of(run_dir, &plan)?;
    Ok(Resumed { plan, run_dir: run_dir.to_path_buf(), todo, kept, kept_logs, set_aside, torn, provenance })
}

/// The plan of the run in `run_dir` (as `record`, its run.json, says), reloaded from its
/// experiment file with its overrides, and refused if it is not the same plan.
fn reload(run_dir: &Path, record: &RunHead) -> Result<(Plan, Provenance), BatchError> {
    // Where it was, else where the run was started from, relative to here (another machine).
    let file = record
        .experiment_file_absolute
        .clone()
        .filter(|p| p.exists())
        .unwrap_or_else(|| PathBuf::from(&record.experiment_file));
    let plan = config::load(&file, &record.overrides).map_err(BatchError::Reload)?;
    let provenance = Provenance { run_id: dir_name(run_dir), ..Provenance::now() };
    // The same plan: the same cases, resolved configurations and seeds as run.json recorded.
    if let Some(what) = record.case_difference(&plan)? {
        return Err(BatchError::Changed {
            file: record.experiment_file.clone(),
            dir: run_dir.display().to_string(),
            what,
        });
    }
    Ok((plan, provenance))
}

/// `softtrack rerun`: chosen cases of a run, ready to run again with full logs into a new
/// folder `RUN_DIR/reruns/<run-id>/`, and what each of their trials gave the first time.
pub(crate) struct Rerun {
    plan: Plan,
    run_dir: PathBuf,
    /// The run's outcome of each trial that runs again, by (case, repetition).
    original: std::collections::BTreeMap<(String, u32), TrialOutcome>,
    provenance: Provenance,
}

/// Check that `cases` of the run in `run_dir` can be run again the same (simulated, not
/// following a topic, every trial finished), and make their folder.
pub(crate) fn prepare_rerun(run_dir: &Path, cases: &[String]) -> Result<Rerun, BatchError> {
    let record = RunHead::read(run_dir)?;
    let (mut plan, provenance) = reload(run_dir, &record)?;
    let refuse = |why: String| BatchError::NotRerunnable { dir: run_dir.display().to_string(), why };
    for name in cases {
        let Some(case) = plan.cases.iter().find(|c| *c.name == **name) else {
            let known: Vec<&str> = plan.cases.iter().take(5).map(|c| &*c.name).collect();
            let more = if plan.cases.len() > known.len() { ", …" } else { "" };
            return Err(refuse(format!(
                "has no case {name}; its cases are {}{more} ({} in all, as in summary.csv)",
                known.join(", "),
                plan.cases.len()
            )));
        };
        if crate::trial::backends::is_run_wide(&case.backend) {
            return Err(refuse(format!("case {name} ran on a rig, whose trials cannot be run again the same")));
        }
        if case.reference_topics().next().is_some() {
            return Err(refuse(format!("case {name} followed a ROS 2 topic, so it cannot be run again the same")));
        }
    }
    let replay = journal::read(run_dir)?;
    let mut original = std::collections::BTreeMap::new();
    for spec in trial::TrialList::of(&plan).iter().filter(|t| cases.iter().any(|c| *c == *t.case.name)) {
        match replay.finished.get(&spec.index).filter(|o| !o.unfinished()) {
            Some(o) => original.insert((spec.case.name.to_string(), spec.repetition), o.clone()),
            None => {
                return Err(refuse(format!(
                    "trial {} has not finished; `softtrack resume {}` first",
                    spec.file_name(),
                    run_dir.display()
                )));
            }
        };
    }
    plan.cases.retain(|c| cases.iter().any(|n| *n == *c.name));
    for case in &mut plan.cases {
        std::sync::Arc::make_mut(&mut case.common).log = config::Logging::Full;
    }
    let dir = run::create_run_dir(&run_dir.join("reruns"), &provenance.run_id)?;
    crate::storage::create_dir(&dir.join("trials"))?;
    RunRecord::new(&provenance, &plan, None).rerun_of(run_dir).write(&dir)?;
    Ok(Rerun { plan, run_dir: dir, original, provenance })
}

impl Rerun {
    pub(crate) fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Run the cases again, then compare each trial's outcome with the run's: the same
    /// status, fault and metrics, bit for bit.
    pub(crate) fn run(self, opts: &RunOptions) -> Result<RunOutput, RunError> {
        let todo = (0..self.plan.trials() as usize).collect();
        let out = run::execute(self.plan, None, &self.run_dir, todo, (0, Vec::new()), opts, &self.provenance)?;
        let again = out
            .outcomes()
            .map_err(|what| RunError::NotReproduced { dir: self.run_dir.display().to_string(), differences: what })?;
        // Everything but where the trial sits in its plan and where its log is.
        let comparable = |o: &TrialOutcome| {
            let mut v = serde_json::to_value(o).expect("an outcome serialises");
            for field in ["trial", "file"] {
                v.as_object_mut().map(|m| m.remove(field));
            }
            v
        };
        if out.interrupted() {
            // Cut short: there is nothing whole to compare, and the exit code says so.
            return Ok(out);
        }
        let differences: Vec<String> = again
            .iter()
            .filter_map(|o| {
                let first = self.original.get(&(o.case.clone(), o.repetition))?;
                let (path, was, is) = first_difference(&comparable(first), &comparable(o), String::new())?;
                Some(format!("{}: {path}: the run gave {was}, this gives {is}", o.file))
            })
            .collect();
        if !differences.is_empty() {
            return Err(RunError::NotReproduced {
                dir: self.run_dir.display().to_string(),
                differences: differences.join("\n"),
            });
        }
        Ok(out)
    }
}

/// `softtrack run --run-id ID` when the run's folder already holds a run: the same plan goes
/// on where it stopped (a requeued cluster task), another plan is refused.
pub(crate) fn continue_run(run_dir: &Path, plan: &Plan, shard: Option<Shard>) -> Result<Resumed, BatchError> {
    let record = RunHead::read(run_dir)?;
    let other = |what: String| BatchError::Changed {
        file: plan.source.display().to_string(),
        dir: run_dir.display().to_string(),
        what: format!("{what}; give another --run-id for another run"),
    };
    if record.shard != shard {
        return Err(other("it is another shard".into()));
    }
    if let Some(what) = record.case_difference(plan)? {
        return Err(other(what));
    }
    prepare_resume(run_dir)
}

impl Resumed {
    /// Run what is left, opening the rig first if the plan has one.
    /// The plan it resumes.
    pub(crate) fn plan(&self) -> &Plan {
        &self.plan
    }

    pub(crate) fn run(self, opts: &RunOptions) -> Result<RunOutput, RunError> {
        let rig = if self.todo.is_empty() {
            None
        } else {
            crate::trial::backends::open_run_wide(&self.plan).transpose().map_err(RunError::Rig)?
        };
        run::execute(self.plan, rig, &self.run_dir, self.todo, (self.kept, self.kept_logs), opts, &self.provenance)
    }
}

/// Where two JSON values first differ (a dotted path), and what each holds there. Numbers
/// are compared as written, which for f64s read back bit for bit (float_roundtrip) is bits.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, at: String) -> Option<(String, String, String)> {
    use serde_json::Value;
    let join = |k: &str| if at.is_empty() { k.to_string() } else { format!("{at}.{k}") };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(p), Some(q)) => first_difference(p, q, join(k)),
                (p, q) => Some((join(k), show(p), show(q))),
            })
        }
        _ if a.to_string() == b.to_string() => None,
        _ => Some((if at.is_empty() { "outcome".into() } else { at }, a.to_string(), b.to_string())),
    }
}

fn show(v: Option<&serde_json::Value>) -> String {
    v.map_or_else(|| "nothing".to_string(), serde_json::Value::to_string)
}

fn dir_name(dir: &Path) -> String {
    dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// Two processes must not write one run folder.
fn refuse_if_alive(run_dir: &Path) -> Result<(), BatchError> {
    match crate::records::heartbeat::last_beat(run_dir) {
        Some(beat) if beat.alive() => {
            Err(BatchError::StillRunning { dir: run_dir.display().to_string(), pid: beat.pid, age_s: beat.age_s })
        }
        _ => Ok(()),
    }
}

/// Join the shard folders `dirs` into a new run folder `out`: their logs (hard-linked where
/// the file system allows, else copied), one journal, and the tables over every trial.
pub(crate) fn merge(dirs: &[PathBuf], out: &Path) -> Result<Summary, BatchError> {
    let shards_err = |m: String| BatchError::Shards(m);
    let mut shards = Vec::new();
    for dir in dirs {
        let record = RunRecord::read(dir)?;
        let shard = record
            .head
            .shard
            .ok_or_else(|| shards_err(format!("{} is not a shard: it was not run with --shard K/N", dir.display())))?;
        shards.push((dir, record, shard));
    }
    let (first_dir, first, first_shard) = &shards[0];
    for (dir, record, shard) in &shards[1..] {
        if !record.same_run(first) {
            return Err(shards_err(format!(
                "{} and {} are shards of different runs (their experiments or resolved configurations differ)",
                first_dir.display(),
                dir.display()
            )));
        }
        if shard.n != first_shard.n {
            return Err(shards_err(format!(
                "{} is shard {shard} but {} is shard {first_shard}: all must split the run the same way",
                dir.display(),
                first_dir.display()
            )));
        }
    }
    let n = first_shard.n;
    for k in 1..=n {
        match shards.iter().filter(|s| s.2.k == k).count() {
            0 => return Err(shards_err(format!("shard {k}/{n} is missing: merge needs every shard"))),
            1 => {}
            _ => {
                let given: Vec<String> =
                    shards.iter().filter(|s| s.2.k == k).map(|s| s.0.display().to_string()).collect();
                return Err(shards_err(format!(
                    "shard {k}/{n} is given more than once: {}. Give one folder per shard (a shard run twice \
                     is finished with `softtrack resume`, or run with a fixed --run-id)",
                    given.join(" and ")
                )));
            }
        }
    }
    // Every trial of every shard must have finished; a shard cut short is resumed first.
    let mut outcomes = Vec::new();
    for (dir, _, shard) in &shards {
        let replay = journal::read(dir)?;
        let expected = first.cases.iter().map(|c| c.repetitions as usize).sum::<usize>();
        let mine: Vec<usize> = (0..expected).filter(|&i| shard.holds(i)).collect();
        let missing = mine.iter().filter(|i| replay.finished.get(i).is_none_or(TrialOutcome::unfinished)).count();
        if missing > 0 {
            return Err(shards_err(format!(
                "shard {shard} ({}) has {missing} trial(s) that did not finish; run `softtrack resume {}` first",
                dir.display(),
                dir.display()
            )));
        }
        outcomes.extend(mine.iter().map(|i| (dir.to_path_buf(), replay.finished[i].clone())));
    }
    outcomes.sort_by_key(|(_, o)| o.trial);

    if out.exists() {
        return Err(shards_err(format!("{} exists; merge writes a new run folder", out.display())));
    }
    let trials_dir = out.join("trials");
    std::fs::create_dir_all(&trials_dir).map_err(io(&trials_dir))?;
    let (journal, _) = journal::Journal::open(out)?;
    for (dir, o) in &outcomes {
        if !o.file.is_empty() {
            let (from, to) = (dir.join(&o.file), out.join(&o.file));
            if std::fs::hard_link(&from, &to).is_err() {
                std::fs::copy(&from, &to).map_err(io(&from))?;
            }
        }
        journal.started(o.trial, o.file.trim_start_matches("trials/"))?;
        journal.finished(o.trial, o, None)?;
    }
    // The links are synced by the folder; the lines by the journal.
    crate::storage::sync_dir(&trials_dir)?;
    journal.close()?;
    first.merged(dirs).write(out)?;
    // No trial ran here: every trace for the plots is read back from its log, of the cases
    // plotted only (a trial that logs nothing has no log to read).
    let bands = crate::analysis::plots::Collector::new(&first.cases);
    let completed: Vec<String> = outcomes
        .iter()
        .filter(|(_, o)| o.status == trial::Status::Completed && bands.plots(&o.case))
        .map(|(_, o)| o.file.clone())
        .collect();
    let held = report::Trials::Held(outcomes.into_iter().map(|(_, o)| o).collect());
    let finished = finish(out, &first.head.experiment, &first.cases, held, bands, &completed, Manifest::Write)?;
    if !finished.summary.lists_every_case() {
        journal::compact(out)?;
    }
    Ok(finished.summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Folders holding only the run.json of q1 split `n` ways, shards `ks`.
    fn shard_folders(name: &str, n: u32, ks: &[u32]) -> (PathBuf, Vec<PathBuf>) {
        let plan = config::load(Path::new("../experiments/q1.toml"), &[]).unwrap();
        let root = std::env::temp_dir().join(format!("softtrack-batch-{name}-{}", std::process::id()));
        let dirs: Vec<PathBuf> = ks
            .iter()
            .enumerate()
            .map(|(i, &k)| {
                let dir = root.join(format!("{i}-shard-{k}-of-{n}"));
                std::fs::create_dir_all(&dir).unwrap();
                let shard = (n > 0).then_some(Shard { k, n });
                RunRecord::new(&Provenance::now(), &plan, shard).write(&dir).unwrap();
                dir
            })
            .collect();
        (root, dirs)
    }

    fn merge_error(name: &str, n: u32, ks: &[u32]) -> String {
        let (root, dirs) = shard_folders(name, n, ks);
        let err = merge(&dirs, &root.join("merged")).err().expect("merge refuses");
        assert_eq!(err.exit(), Exit::Config, "{err}");
        assert!(!root.join("merged").exists(), "a refused merge wrote its folder");
        std::fs::remove_dir_all(&root).unwrap();
        err.to_string()
    }

    #[test]
    fn merge_needs_every_shard_once() {
        assert!(merge_error("missing", 3, &[1, 3]).contains("shard 2/3 is missing"));
        assert!(merge_error("twice", 2, &[1, 2, 2]).contains("shard 2/2 is given more than once"));
        assert!(merge_error("split", 2, &[1]).contains("shard 2/2 is missing"));
    }

    #[test]
    fn merge_refuses_a_folder_that_is_no_shard() {
        assert!(merge_error("unsharded", 0, &[0]).contains("is not a shard"));
    }

    #[test]
    fn merge_of_unfinished_shards_says_to_resume_them() {
        // The run.json of each shard, and journals with no trial finished.
        let (root, dirs) = shard_folders("unfinished", 2, &[1, 2]);
        for d in &dirs {
            let (journal, _) = journal::Journal::open(d).unwrap();
            journal.close().unwrap();
        }
        let err = merge(&dirs, &root.join("merged")).err().unwrap().to_string();
        assert!(err.contains("did not finish; run `softtrack resume"), "{err}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
