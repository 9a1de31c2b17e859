//! The end of every run folder, whoever made it: its tables from the trials' outcomes, then
//! its plots and report page. A run finishes its folder from the journal once its trials have
//! run, `merge` from the shards' journals, `report` from the logs alone; all three come here,
//! so the same outcomes give the same files.

use std::path::{Path, PathBuf};

use crate::analysis::plots::{Collector, PlotError};
use crate::analysis::report::{self, Summary, Trials};
use crate::records::logs::LogError;
use crate::records::run_json::{RunJsonError, RunRecord};
use crate::storage::{WriteError, write_atomic_with};
use crate::trial::identity::CaseInfo;

pub(crate) const MANIFEST: &str = "manifest.json";
pub(crate) const SUMMARIES: [&str; 4] = ["summary.json", "summary.csv", "summary.md", report::PARQUET_FILE];

#[derive(Debug, thiserror::Error)]
pub enum FinishError {
    #[error("{dir}: cannot make the tables: {what}")]
    Tables { dir: String, what: String },
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error(transparent)]
    Plot(#[from] Box<PlotError>),
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    RunJson(#[from] RunJsonError),
    /// `report` of a run whose trials do not all keep full logs.
    #[error(
        "{dir}: case {case} logs {log}, so its tables cannot be rebuilt from its logs; they are the run's own \
         summary.*, written from its journal"
    )]
    NotFullLogs { dir: String, case: String, log: String },
}

/// Whether the manifest is written too. It is the run's own record of its trials, so a run
/// and a merge write it, and `report`, which recomputes the tables from the logs, leaves it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Manifest {
    Write,
    Keep,
}

/// What was written: the tables, and the files written, in the order a person reads them.
pub(crate) struct Finished {
    pub summary: Summary,
    pub files: Vec<PathBuf>,
}

/// Write the tables of `trials` (every trial of `cases`, in plan order) into `run_dir`, then
/// the plots: `bands` holds the traces of the trials that ran in this process, `read_back`
/// the logs (relative to `run_dir`) of the other completed trials, read here.
pub(crate) fn finish(
    run_dir: &Path,
    experiment: &str,
    cases: &[CaseInfo],
    trials: Trials,
    bands: Collector,
    read_back: &[String],
    manifest: Manifest,
) -> Result<Finished, FinishError> {
    let summary = report::summarise(experiment, cases, trials)
        .map_err(|what| FinishError::Tables { dir: run_dir.display().to_string(), what })?;
    write_tables(run_dir, cases, &summary, manifest)?;
    let plot_err = |e: PlotError| FinishError::Plot(Box::new(e));
    for file in read_back {
        let log = crate::records::logs::read(&run_dir.join(file)).map_err(|e| plot_err(e.into()))?;
        bands.add(&log.case, &log.trace);
    }
    let mut files: Vec<PathBuf> = match manifest {
        Manifest::Write => std::iter::once(MANIFEST).chain(SUMMARIES).map(|f| run_dir.join(f)).collect(),
        Manifest::Keep => SUMMARIES.iter().map(|f| run_dir.join(f)).collect(),
    };
    files.extend(crate::analysis::plots::draw(run_dir, cases, &bands.into_bands(), &summary).map_err(plot_err)?);
    Ok(Finished { summary, files })
}

/// `softtrack report`: a folder's tables from its MCAP logs alone (summary.*; the manifest
/// stays the run's own record unless `manifest` says write it), then its plots and report
/// page.
pub(crate) fn rebuild(run_dir: &Path, manifest: Manifest) -> Result<Finished, FinishError> {
    let record = RunRecord::read(run_dir)?;
    if let Some(case) = record.cases.iter().find(|c| c.log != crate::experiment::config::Logging::Full) {
        let log = match case.log {
            crate::experiment::config::Logging::Every(n) => format!("one cycle in {n}"),
            _ => "nothing".to_string(),
        };
        return Err(FinishError::NotFullLogs { dir: run_dir.display().to_string(), case: case.name.to_string(), log });
    }
    let bands = Collector::new(&record.cases);
    let outcomes = crate::records::logs::outcomes(run_dir, &record.cases, |log, outcome| {
        if outcome.status == crate::trial::identity::Status::Completed {
            bands.add(&log.case, &log.trace);
        }
    })?;
    finish(run_dir, &record.head.experiment, &record.cases, Trials::Held(outcomes), bands, &[], manifest)
}

/// The summary files, and the manifest if asked, each written atomically. The files are
/// independent, each reading the trials on its own: written side by side, a sweep of
/// thousands of short trials waits half as long for its tables.
fn write_tables(run_dir: &Path, cases: &[CaseInfo], summary: &Summary, manifest: Manifest) -> Result<(), WriteError> {
    let [json, csv, md, parquet] = SUMMARIES.map(|f| run_dir.join(f));
    let markdown = || write_atomic_with(&md, |w| summary.write_markdown(cases, w));
    let summaries = || {
        let (json, (csv, md)) = rayon::join(
            || write_atomic_with(&json, |w| summary.write_json(w)),
            || rayon::join(|| write_atomic_with(&csv, |w| summary.write_csv(cases, w)), markdown),
        );
        json.and(csv).and(md)
    };
    let text = match manifest {
        Manifest::Keep => summaries(),
        Manifest::Write => {
            let path = run_dir.join(MANIFEST);
            let (manifest, summaries) =
                rayon::join(|| write_atomic_with(&path, |w| report::write_manifest(w, summary)), summaries);
            manifest.and(summaries)
        }
    };
    // After the others, not beside them: it is the one that reads every trial, and what the
    // others hold (summary.md's Sweep grids) is gone by then. At 10⁵ cases the peak was
    // 63.1 MiB so and 64.4 MiB beside them, one run each.
    text.and_then(|()| write_atomic_with(&parquet, |w| crate::analysis::parquet::write(summary, cases, w)))
}
