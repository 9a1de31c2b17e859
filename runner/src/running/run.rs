//! Running a plan: one run folder, every trial through the Backend contract, one MCAP per
//! trial, then the manifest and the summary tables.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use softtrack_api::{Backend, BackendError};

use crate::analysis::report::{self, Summary};
use crate::experiment::config::{BackendPlan, Plan};
use crate::records::provenance::Provenance;
use crate::records::record::{RecordError, TrialWriter};
use crate::running::finish::Manifest;
use crate::storage::WriteError;
use crate::trial::backends::{TrialBackend, for_trial, is_run_wide, open_run_wide};
use crate::trial::identity::{Shard, Status, TrialList, TrialOutcome, TrialSpec};
use crate::trial::metrics::{Tally, Trace};
use crate::trial::session::{Ending, JointCycle, Observer, run_trial};
use crate::trial::supervisor::{Fault, FaultKind};
use softtrack_plant::LANES;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("cannot create the run folder {path}: {source}")]
    RunDir { path: String, source: std::io::Error },
    #[error(transparent)]
    Write(#[from] crate::storage::WriteError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("cannot open the rig")]
    Rig(#[source] BackendError),
    #[error(transparent)]
    Journal(#[from] crate::records::journal::JournalError),
    #[error(transparent)]
    Finish(#[from] crate::running::finish::FinishError),
    /// A file of the run could not be written: the run stopped starting trials.
    #[error(
        "{dir}: the run stopped because a file of it could not be written; no trial started after that. \
         Once the cause is fixed (free space, the disk, permissions), `softtrack resume {dir}` runs the rest"
    )]
    Stopped {
        dir: String,
        #[source]
        source: Box<RunError>,
    },
    /// `rerun` gave another outcome than the run did.
    #[error(
        "{dir}: the rerun did not give the run's outcomes, so this binary or machine does not reproduce \
         that run:\n{differences}"
    )]
    NotReproduced { dir: String, differences: String },
    /// Every trial ran and is in the journal, but the tables or plots could not be written.
    #[error(
        "{dir}: the trials ran, but the tables or plots could not be written. Once the cause is fixed, \
         `softtrack resume {dir}` writes them"
    )]
    Unreported {
        dir: String,
        #[source]
        source: Box<RunError>,
    },
}

/// Where a run goes and how it reports.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// `results/` by default; the run goes to `<results>/<experiment>/<run-id>/`.
    pub results_dir: PathBuf,
    /// Show a progress line on stderr (only when it is a terminal).
    pub progress: bool,
    /// Run only this slice of the trials.
    pub shard: Option<Shard>,
    /// Skip every trial not yet started once one aborts (the default keeps going).
    pub fail_fast: bool,
    /// The run id was given (`--run-id`): its folder is used even if it exists, as long as it
    /// holds no run yet (a run killed before it wrote run.json), rather than a new `-2`.
    pub fixed_id: bool,
    /// `--live`: every trial's messages are served there too, one trial at a time.
    pub live: Option<std::sync::Arc<crate::records::live::LiveView>>,
    /// `--ros2`: the node every trial's messages are published by too, one trial at a time,
    /// and which feeds the references of `topic` trajectories.
    pub ros2: Option<std::sync::Arc<crate::records::ros2::Ros2Node>>,
    /// `--realtime`: simulated trials run one after the other, each held to the wall clock,
    /// so that a person can watch them. The results are the same.
    pub realtime: bool,
}

impl RunOptions {
    pub fn new(results_dir: impl Into<PathBuf>) -> RunOptions {
        RunOptions {
            results_dir: results_dir.into(),
            progress: false,
            shard: None,
            fail_fast: false,
            fixed_id: false,
            live: None,
            ros2: None,
            realtime: false,
        }
    }
}

pub struct RunOutput {
    pub run_dir: PathBuf,
    /// The tables, and every trial's outcome (`summary.trials`) in plan order.
    pub summary: Summary,
    /// Whether the run drove one backend for all its trials (a rig).
    pub on_rig: bool,
}

impl RunOutput {
    /// Every trial's outcome, read back (tests look at them; the run itself never holds them).
    pub fn outcomes(&self) -> Result<Vec<TrialOutcome>, String> {
        self.summary.trials.collect()
    }

    /// Trials that did not complete.
    pub fn aborted(&self) -> usize {
        self.summary.counts.not_completed
    }

    /// Whether Ctrl-C or SIGTERM ended the run early.
    pub fn interrupted(&self) -> bool {
        self.summary.counts.interrupted
    }

    /// Whether the rig was not ready for a trial, which stops a run on a rig.
    pub fn rig_not_ready(&self) -> bool {
        self.on_rig && self.summary.counts.not_ready
    }
}

/// Sends every cycle and event to two observers.
struct Tee<'a>(&'a mut dyn Observer, &'a mut dyn Observer);

impl Observer for Tee<'_> {
    fn cycle(&mut self, time_s: f64, joints: &[JointCycle]) {
        self.0.cycle(time_s, joints);
        self.1.cycle(time_s, joints);
    }
    fn event(&mut self, time_s: f64, kind: &str, message: &str) {
        self.0.event(time_s, kind, message);
        self.1.event(time_s, kind, message);
    }
    fn timing(&mut self, time_s: f64, period_s: f64, compute_s: f64, missed: u32) {
        self.0.timing(time_s, period_s, compute_s, missed);
        self.1.timing(time_s, period_s, compute_s, missed);
    }
    fn poses(&mut self, time_s: f64, frame: u32, bodies: &[String], poses: &[softtrack_api::BodyPose]) {
        self.0.poses(time_s, frame, bodies, poses);
        self.1.poses(time_s, frame, bodies, poses);
    }
    fn failure(&self) -> Option<String> {
        self.0.failure().or_else(|| self.1.failure())
    }
}

/// Run one trial on `backend`, logging to `path` as its case's `trial.log` says; its
/// outcome, and its log closed but not yet synced (none when the case keeps no log). A panic
/// inside the trial is caught here: the backend was already put in the safe state by the
/// session's guard while unwinding.
pub fn run_one<B: Backend + ?Sized>(
    spec: &TrialSpec<'_>,
    backend: &mut B,
    path: &Path,
    provenance: &Provenance,
    bands: &crate::analysis::plots::Collector,
    opts: &RunOptions,
) -> Result<(TrialOutcome, Option<std::fs::File>), RecordError> {
    let case = spec.case;
    let mut writer = match case.log.every() {
        None => None,
        Some(every) => {
            let keys: Vec<&str> = case.joints.iter().map(|j| j.name.as_str()).collect();
            let metadata = provenance.trial_metadata(spec);
            let mut writer =
                TrialWriter::create(path, &keys, case.period_s, (case.log_encoding, case.log_compression), metadata)?;
            writer.log_every(every);
            if let Some(stream) = opts.live.as_ref().and_then(|l| l.show()) {
                writer.show(stream);
            }
            if let Some(stream) = opts.ros2.as_ref().and_then(|n| n.show()) {
                writer.publish(stream);
            }
            Some(writer)
        }
    };
    // The metrics are summed as the trial runs; its cycles are kept only for a plotted case.
    let mut tally = Tally::new(case.joints.len(), case.window, case.period_s);
    let mut trace = bands.plots(&case.name).then(|| Trace::with_capacity(case.steps, case.joints.len()));
    let ending = crate::trial::supervisor::guarded(|| match (writer.as_mut(), trace.as_mut()) {
        (None, None) => run_trial(case, backend, spec.seed, &mut tally),
        (Some(log), None) => run_trial(case, backend, spec.seed, &mut Tee(log, &mut tally)),
        (None, Some(trace)) => run_trial(case, backend, spec.seed, &mut Tee(trace, &mut tally)),
        (Some(log), Some(trace)) => run_trial(case, backend, spec.seed, &mut Tee(log, &mut Tee(trace, &mut tally))),
    });
    let ending = ending.unwrap_or_else(|(msg, backtrace)| {
        // The safe state is already out: the guard sent it while unwinding.
        eprintln!("trial {} panicked: {msg}", spec.file_name());
        if backtrace.status() == std::backtrace::BacktraceStatus::Captured {
            eprintln!("{backtrace}");
        }
        let fault = Fault::Panic(msg);
        let time_s = tally.last_time_s().unwrap_or(0.0);
        if let Some(w) = writer.as_mut() {
            w.event(time_s, fault.kind().as_str(), &fault.to_string());
        }
        Ending::Aborted { time_s, fault }
    });
    let log = writer.map(TrialWriter::finish).transpose()?;
    let file = if log.is_some() { format!("trials/{}", spec.file_name()) } else { String::new() };
    if let (Some(trace), Ending::Completed) = (&trace, &ending) {
        bands.add(&case.name, trace);
    }
    Ok((outcome(spec, &tally, ending, file), log))
}

/// A trial's outcome from its sums and how it ended.
fn outcome(spec: &TrialSpec<'_>, tally: &Tally, ending: Ending, file: String) -> TrialOutcome {
    let case = spec.case;
    let base = TrialOutcome::started(spec.index, &case.name, spec.repetition, spec.seed, file);
    let keys: Vec<String> = case.joints.iter().map(|j| j.name.clone()).collect();
    match ending {
        Ending::Completed => base.ended(tally, &keys, None),
        Ending::Aborted { time_s, fault } => {
            base.ended(tally, &keys, Some((fault.kind(), fault.to_string(), Some(time_s))))
        }
    }
}

/// [`run_one`] on the trial's own backend ([`for_trial`]).
fn run_simulated(
    spec: &TrialSpec<'_>,
    realtime: bool,
    path: &Path,
    provenance: &Provenance,
    bands: &crate::analysis::plots::Collector,
    opts: &RunOptions,
) -> Result<(TrialOutcome, Option<std::fs::File>), RecordError> {
    match for_trial(spec.case, realtime) {
        TrialBackend::Plant(mut plant) => run_one(spec, &mut plant, path, provenance, bands, opts),
        TrialBackend::Other(mut other) => run_one(spec, &mut *other, path, provenance, bands, opts),
    }
}

/// Whether the trials of `specs` can run together in lanes, as far as their cases say: each
/// [`fits`](crate::trial::lanes::fits), and none is plotted (a plotted case keeps its cycles).
fn lanes_fit(specs: &[TrialSpec<'_>; LANES], realtime: bool, bands: &crate::analysis::plots::Collector) -> bool {
    specs.iter().all(|s| crate::trial::lanes::fits(s.case, realtime) && !bands.plots(&s.case.name))
}

/// The trials of `specs` (as many as there are lanes, each of which [`lanes_fit`]) stepped
/// together, each outcome as [`run_one`] gives it; None, with nothing run, when they cannot
/// share lanes. A trial a lane cannot finish as the scalar loop would is run alone by
/// [`run_one`], as is every trial of lanes that panic.
fn run_in_lanes(
    specs: &[TrialSpec<'_>; LANES],
    path: impl Fn(&TrialSpec<'_>) -> PathBuf,
    provenance: &Provenance,
    bands: &crate::analysis::plots::Collector,
    opts: &RunOptions,
    started: impl Fn(&TrialSpec<'_>) -> Result<(), RunError>,
) -> Option<Result<[TrialOutcome; LANES], RunError>> {
    let plants = specs.each_ref().map(|s| match for_trial(s.case, false) {
        TrialBackend::Plant(plant) => Some(plant),
        TrialBackend::Other(_) => None,
    });
    let plants: [softtrack_plant::Plant; LANES] = plants.into_iter().collect::<Option<Vec<_>>>()?.try_into().ok()?;
    let mut tallies = specs.each_ref().map(|s| Tally::new(s.case.joints.len(), s.case.window, s.case.period_s));
    // Nothing is journalled until the lanes are sure to run.
    let batch = crate::trial::lanes::Batch::new(specs.each_ref().map(|s| s.case), &plants)?;
    let run = || -> Result<[TrialOutcome; LANES], RunError> {
        for spec in specs {
            started(spec)?;
        }
        let seeds = specs.each_ref().map(|s| s.seed);
        let ends = crate::trial::supervisor::guarded(|| batch.run(seeds, &mut tallies)).ok();
        let mut outcomes = Vec::with_capacity(LANES);
        for (l, spec) in specs.iter().enumerate() {
            outcomes.push(match ends.as_ref().map(|e| &e[l]) {
                Some(crate::trial::lanes::LaneEnd::Ended(ending)) => {
                    outcome(spec, &tallies[l], ending.clone(), String::new())
                }
                _ => run_simulated(spec, false, &path(spec), provenance, bands, opts)?.0,
            });
        }
        Ok(outcomes.try_into().unwrap_or_else(|_| unreachable!("one outcome a lane")))
    };
    Some(run())
}

/// Run every trial of the plan and write the run folder. A plan with hardware cases opens
/// the rig once, before anything is written, and its trials run one after the other on it.
pub fn run(plan: Plan, opts: &RunOptions, provenance: &Provenance) -> Result<RunOutput, RunError> {
    let rig = open_run_wide(&plan).transpose().map_err(RunError::Rig)?;
    run_on(plan, rig, opts, provenance)
}

/// [`run`] with the rig already open (tests wrap the hardware backend this way).
pub fn run_on(
    plan: Plan,
    rig: Option<Box<dyn Backend + Send>>,
    opts: &RunOptions,
    provenance: &Provenance,
) -> Result<RunOutput, RunError> {
    let run_dir = if opts.fixed_id {
        let dir = run_dir_of(&opts.results_dir, &plan.name, &provenance.run_id, opts.shard);
        std::fs::create_dir_all(&dir).map_err(|source| RunError::RunDir { path: dir.display().to_string(), source })?;
        sync_parents(&dir)?;
        dir
    } else {
        create_run_dir(&opts.results_dir.join(&plan.name), &folder_name(&provenance.run_id, opts.shard))?
    };
    let trials_dir = run_dir.join("trials");
    if !trials_dir.is_dir() {
        crate::storage::create_dir(&trials_dir)?;
    }
    crate::records::run_json::RunRecord::new(provenance, &plan, opts.shard).write(&run_dir)?;
    // A trial's index is its place among the plan's trials: no need to make them to count.
    let todo = (0..plan.trials() as usize).filter(|&i| opts.shard.is_none_or(|s| s.holds(i))).collect();
    execute(plan, rig, &run_dir, todo, (0, Vec::new()), opts, provenance)
}

/// Run the trials `todo` of `plan` (indices into its trials, every case's repetitions in
/// order) into the existing `run_dir`, journalling each, then write the manifest and the
/// tables over those and the trials that finished before (a resumed run's `kept`: how many,
/// and the logs of those that completed).
/// The plan is used up: its cases become the tables' records of them once their trials are
/// run, so that a sweep of 10⁵ points does not hold both.
pub fn execute(
    plan: Plan,
    mut rig: Option<Box<dyn Backend + Send>>,
    run_dir: &Path,
    todo: Vec<usize>,
    (kept, kept_logs): (usize, Vec<String>),
    opts: &RunOptions,
    provenance: &Provenance,
) -> Result<RunOutput, RunError> {
    let trials_dir = run_dir.join("trials");
    let all = TrialList::of(&plan);
    let (journal, _) = crate::records::journal::Journal::open(run_dir)?;
    let heartbeat = crate::records::heartbeat::Heartbeat::start(run_dir, kept + todo.len(), kept);
    let progress = progress_bar(&plan.name, todo.len() as u64, opts.progress);
    // Trials that finished before a resume are in their logs, not in memory.
    let bands = crate::analysis::plots::Collector::of_plan(&plan);
    // A trial following a topic follows another node in real time.
    let realtime = opts.realtime || plan.cases.iter().any(|c| c.reference_topics().next().is_some());
    let status = |spec: &TrialSpec<'_>, state: &'static str, level: u8, detail: String| {
        if let Some(node) = &opts.ros2 {
            node.status(crate::records::ros2::RunState {
                state,
                case: spec.case.name.to_string(),
                repetition: spec.repetition,
                trial: spec.index + 1,
                trials: all.len(),
                run_dir: run_dir.display().to_string(),
                level,
                detail,
            });
        }
    };
    // Set by the first aborted trial under --fail-fast: the trials not yet started are skipped.
    let failed = std::sync::Mutex::new(None::<String>);
    // The first file that could not be written (a log, the journal). From then on no trial
    // starts and nothing more is journalled: resume runs whatever has no `finished` line.
    let first_error = std::sync::Mutex::new(None::<RunError>);
    let stopped = || first_error.lock().unwrap_or_else(std::sync::PoisonError::into_inner).is_some();
    let stop = |e: RunError| {
        first_error.lock().unwrap_or_else(std::sync::PoisonError::into_inner).get_or_insert(e);
    };
    // A trial that does not start is journalled as skipped, so the tables list it too.
    let skip = |spec: &TrialSpec<'_>, kind: FaultKind, why: String| -> Result<TrialOutcome, RunError> {
        let out = TrialOutcome::skipped(spec, kind, why);
        journal.finished(spec.index, &out, None)?;
        Ok(out)
    };
    // A trial that has run: its status, its journal line, and the run's progress.
    let done = |spec: &TrialSpec<'_>,
                out: TrialOutcome,
                logged: Option<PathBuf>|
     -> Result<Option<TrialOutcome>, RunError> {
        match &out.fault {
            None => status(spec, "completed", 0, String::new()),
            Some(why) => status(spec, "aborted", 1, why.clone()),
        }
        journal.finished(spec.index, &out, logged)?;
        if opts.fail_fast && out.status == Status::Aborted {
            failed.lock().unwrap_or_else(std::sync::PoisonError::into_inner).get_or_insert_with(|| out.file.clone());
        }
        heartbeat.trial_done();
        progress.set_message(spec.case.name.to_string());
        progress.inc(1);
        Ok(Some(out))
    };
    let one =
        |spec: &TrialSpec<'_>, rig: Option<&mut (dyn Backend + Send)>| -> Result<Option<TrialOutcome>, RunError> {
            if stopped() {
                return Ok(None);
            }
            if crate::trial::supervisor::interrupted() {
                return skip(spec, FaultKind::Interrupted, "the run was interrupted".into()).map(Some);
            }
            if let Some(first) = failed.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone() {
                return skip(spec, FaultKind::FailFast, format!("--fail-fast, and {first} aborted")).map(Some);
            }
            let name = spec.file_name();
            journal.started(spec.index, &name)?;
            let path = trials_dir.join(&name);
            let case = spec.case;
            status(spec, "running", 0, String::new());
            let ran = match rig {
                Some(rig) if is_run_wide(&case.backend) => run_one(spec, rig, &path, provenance, &bands, opts),
                _ => run_simulated(spec, realtime, &path, provenance, &bands, opts),
            };
            let (out, log) = match ran {
                Ok(done) => done,
                Err(e) => {
                    // A log that could not be written whole is no trial: it goes where resume
                    // keeps partial logs. (A rename needs no free space.)
                    let _ = set_aside(&trials_dir, &name);
                    return Err(e.into());
                }
            };
            let logged = log.is_some().then_some(path);
            drop(log);
            done(spec, out, logged)
        };
    // Trials in lanes: started together, each finished as `one` finishes it. When they
    // cannot share lanes, or the run is stopping, each goes through `one` instead.
    let in_lanes = |specs: &[TrialSpec<'_>; LANES]| -> Result<(), RunError> {
        let stopping = stopped()
            || crate::trial::supervisor::interrupted()
            || failed.lock().unwrap_or_else(std::sync::PoisonError::into_inner).is_some();
        let started = |spec: &TrialSpec<'_>| -> Result<(), RunError> {
            journal.started(spec.index, &spec.file_name())?;
            status(spec, "running", 0, String::new());
            Ok(())
        };
        let ran = if stopping {
            None
        } else {
            let path = |spec: &TrialSpec<'_>| trials_dir.join(spec.file_name());
            run_in_lanes(specs, path, provenance, &bands, opts, started)
        };
        match ran {
            None => specs.iter().try_for_each(|spec| one(spec, None).map(drop)),
            Some(outcomes) => specs.iter().zip(outcomes?).try_for_each(|(spec, out)| done(spec, out, None).map(drop)),
        }
    };
    // A rig is one arm: its trials run one after the other, and a trial it was not ready for
    // stops the run, since the rig needs someone to look at it. Simulated trials are
    // independent and seeded by (seed, case, repetition), so running them in parallel gives
    // the same results as running them one after the other.
    let on_rig = rig.is_some();
    let serial =
        plan.cases.iter().any(|c| matches!(&c.backend, BackendPlan::Plugin { library, .. } if library.is_serial()));
    // Outcomes are not collected: each is in the journal, and the tables are written from
    // there, so a run of any number of trials holds none of them.
    let kept_going = |&i: &usize| {
        if let Err(e) = one(&all.get(i), None) {
            stop(e);
        }
    };
    match rig.as_deref_mut() {
        // Paced trials are watched: one at a time, in order.
        None if serial || realtime => todo.iter().for_each(kept_going),
        Some(rig) => {
            let mut not_ready: Option<String> = None;
            for spec in todo.iter().map(|&i| all.get(i)) {
                let outcome = match &not_ready {
                    Some(why) => skip(&spec, FaultKind::NotReady, why.clone()).map(Some),
                    None => one(&spec, Some(&mut *rig)),
                };
                match outcome {
                    Err(e) => {
                        stop(e);
                        break;
                    }
                    Ok(Some(o))
                        if not_ready.is_none()
                            && o.status == Status::Aborted
                            && o.fault_kind == Some(FaultKind::NotReady) =>
                    {
                        not_ready = Some(format!("the rig was not ready for {}", o.file));
                    }
                    Ok(_) => {}
                }
            }
        }
        // Simulated trials run side by side on every core, as many at once on each as there
        // are lanes where they fit.
        None => todo.par_chunks(LANES).for_each(|chunk| {
            let specs: Vec<TrialSpec<'_>> = chunk.iter().map(|&i| all.get(i)).collect();
            let ran = match <&[TrialSpec<'_>; LANES]>::try_from(&specs[..]) {
                Ok(lanes) if lanes_fit(lanes, realtime, &bands) => in_lanes(lanes),
                _ => specs.iter().try_for_each(|spec| one(spec, None).map(drop)),
            };
            if let Err(e) = ran {
                stop(e);
            }
        }),
    }
    progress.finish_and_clear();
    if let Some(node) = &opts.ros2 {
        node.status(crate::records::ros2::RunState {
            state: "finished",
            case: String::new(),
            repetition: 0,
            trial: 0,
            trials: all.len(),
            run_dir: run_dir.display().to_string(),
            level: 0,
            detail: String::new(),
        });
    }
    // The last group of finished trials goes to disk before the tables are read from it.
    let closed = journal.close();
    let first_error = first_error.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(e) = first_error.or(closed.err().map(RunError::from)) {
        // Trials whose `finished` line did not reach the journal run again on resume; their
        // logs must not look like results meanwhile.
        let _ = set_aside_unjournalled(run_dir);
        return Err(RunError::Stopped { dir: run_dir.display().to_string(), source: Box::new(e) });
    }
    let offsets = crate::records::journal::finished_offsets(run_dir, all.len())?;
    // What the trials needed goes before the tables are made: a number per trial and case.
    drop((all, todo));
    let trials = report::Trials::Journal {
        path: run_dir.join(crate::records::journal::FILE_NAME),
        offsets: offsets.into_iter().flatten().collect(),
    };
    let Plan { name, cases, .. } = plan;
    let infos = crate::trial::identity::CaseInfo::of_cases(cases);
    // A sweep's journal is most of its folder, and nothing appends to it now: it is
    // compressed beside the tables, which read it meanwhile, and its plain text goes after.
    let large = crate::experiment::config::is_large(infos.len());
    let (finished, compressed) = rayon::join(
        || crate::running::finish::finish(run_dir, &name, &infos, trials, bands, &kept_logs, Manifest::Write),
        || large.then(|| crate::records::journal::compress(run_dir)),
    );
    let finished = finished
        .map_err(|e| RunError::Unreported { dir: run_dir.display().to_string(), source: Box::new(e.into()) })?;
    if let Some(compressed) = compressed {
        compressed?;
        crate::records::journal::remove_plain(run_dir)?;
    }
    heartbeat.finish(if crate::trial::supervisor::interrupted() { "interrupted" } else { "finished" });
    Ok(RunOutput { run_dir: run_dir.to_path_buf(), summary: finished.summary, on_rig })
}

/// Move `trials/<name>` to `trials/partial/<stem>.<n>.mcap`, the first `n` free, if it
/// exists: where the logs of trials that did not finish are kept, never overwritten.
pub fn set_aside(trials_dir: &Path, name: &str) -> Result<Option<PathBuf>, crate::storage::WriteError> {
    let log = trials_dir.join(name);
    if !log.exists() {
        return Ok(None);
    }
    let partial = trials_dir.join("partial");
    if !partial.is_dir() {
        crate::storage::create_dir(&partial)?;
    }
    let stem = name.trim_end_matches(".mcap");
    let to = (1..).map(|n| partial.join(format!("{stem}.{n}.mcap"))).find(|p| !p.exists()).expect("a free name");
    crate::storage::rename(&log, &to)?;
    Ok(Some(to))
}

/// Set aside every log in `trials/` that no `finished` line of the journal vouches for.
fn set_aside_unjournalled(run_dir: &Path) -> Result<(), RunError> {
    let replay = crate::records::journal::read(run_dir)?;
    let vouched: std::collections::BTreeSet<&str> =
        replay.finished.values().map(|o| o.file.trim_start_matches("trials/")).collect();
    let trials_dir = run_dir.join("trials");
    let names: Vec<String> = std::fs::read_dir(&trials_dir)
        .map_err(|e| WriteError::new(&trials_dir, e))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".mcap") && !vouched.contains(n.as_str()))
        .collect();
    for name in names {
        set_aside(&trials_dir, &name)?;
    }
    Ok(())
}

/// A bar over the run's trials with the time left, on stderr when it is a terminal and
/// `wanted`; hidden otherwise, so logs and CI output stay clean.
fn progress_bar(name: &str, trials: u64, wanted: bool) -> indicatif::ProgressBar {
    if !(wanted && std::io::stderr().is_terminal()) {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(trials).with_prefix(name.to_string());
    let style = indicatif::ProgressStyle::with_template(
        "{prefix} [{bar:30}] {pos}/{len} trials, {elapsed} elapsed, about {eta} left ({msg})",
    )
    .expect("a valid template")
    .progress_chars("=> ");
    bar.set_style(style);
    bar
}

/// Sync the folders that name a new run folder: `<experiment>/` and `<results>/`, either of
/// which `create_dir_all` may just have made.
fn sync_parents(run_dir: &Path) -> Result<(), RunError> {
    for dir in run_dir.ancestors().skip(1).take(2).filter(|d| !d.as_os_str().is_empty()) {
        crate::storage::sync_dir(dir)?;
    }
    Ok(())
}

/// The name of a run's folder: its id, and which shard it is.
fn folder_name(run_id: &str, shard: Option<Shard>) -> String {
    match shard {
        Some(s) => format!("{run_id}-shard-{}-of-{}", s.k, s.n),
        None => run_id.to_string(),
    }
}

/// The folder of run `run_id` (shard `shard`) of experiment `experiment` under `results`.
pub fn run_dir_of(results: &Path, experiment: &str, run_id: &str, shard: Option<Shard>) -> PathBuf {
    results.join(experiment).join(folder_name(run_id, shard))
}

/// Whether `id` can name a run folder: letters, digits, `.`, `_` and `-`, not starting with
/// `.`, at most 100 characters (a Slurm job id, a date, a name).
pub fn check_run_id(id: &str) -> Result<(), String> {
    let ok = !id.is_empty()
        && id.len() <= 100
        && !id.starts_with('.')
        && id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(format!("expected letters, digits, `.`, `_` and `-` (not first `.`), e.g. 4242; got {id:?}"))
    }
}

/// A new folder under `parent` named `id`, or `id-2`, `id-3`, …: a run never overwrites
/// another.
pub fn create_run_dir(parent: &Path, id: &str) -> Result<PathBuf, RunError> {
    std::fs::create_dir_all(parent)
        .map_err(|source| RunError::RunDir { path: parent.display().to_string(), source })?;
    for n in 1.. {
        let name = if n == 1 { id.to_string() } else { format!("{id}-{n}") };
        let dir = parent.join(name);
        match std::fs::create_dir(&dir) {
            Ok(()) => {
                sync_parents(&dir)?;
                return Ok(dir);
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(source) => return Err(RunError::RunDir { path: dir.display().to_string(), source }),
        }
    }
    unreachable!("some suffix is free")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The allocations of one q5 trial of `seconds` at `rate_hz`, `trial.log` and
    /// `trial.log_compression` as given, run by `run_one` as a run runs it.
    fn trial_allocations(seconds: u32, rate_hz: u32, log: &str, compression: &str) -> u64 {
        trial_cost(seconds, rate_hz, log, compression).0
    }

    /// The allocations of such a trial, and the most bytes it held at once.
    fn trial_cost(seconds: u32, rate_hz: u32, log: &str, compression: &str) -> (u64, u64) {
        let sets = [
            format!("trial.duration_s={seconds}"),
            format!("trial.rate_hz={rate_hz}"),
            "trial.steady_state_window.start_s=1".to_string(),
            format!("trial.log={log}"),
            format!("trial.log_compression={compression}"),
        ];
        let plan = crate::experiment::config::load(Path::new("../experiments/q5.toml"), &sets).unwrap();
        let spec = TrialList::of(&plan).get(0);
        let case = spec.case;
        let BackendPlan::Plant { params, .. } = &case.backend else { panic!("q5 runs on the plant") };
        let mut plant =
            softtrack_plant::Plant::new(softtrack_plant::PlantParams::clone(params), &case.robot, case.period_s);
        let bands = crate::analysis::plots::Collector::new(&crate::trial::identity::CaseInfo::of(&plan));
        let dir = std::env::temp_dir();
        let path =
            dir.join(format!("softtrack-allocations-{}-{seconds}-{rate_hz}-{compression}.mcap", std::process::id()));
        let (opts, provenance) = (RunOptions::new(&dir), Provenance::now());
        let before = crate::counting::allocations();
        let (outcome, peak) = crate::counting::peak_during(|| {
            let (outcome, file) = run_one(&spec, &mut plant, &path, &provenance, &bands, &opts).unwrap();
            drop(file);
            outcome
        });
        let after = crate::counting::allocations();
        assert_eq!(outcome.status, Status::Completed);
        let _ = std::fs::remove_file(&path);
        (after - before, peak)
    }

    #[test]
    fn regression_a_log_free_trial_holds_none_of_its_cycles() {
        // Its metrics were summed over a trace of every cycle, about 100 bytes a cycle and
        // joint: 600 kB more for 30 s more of q5 at 100 Hz. Summed as it runs, it holds the
        // same bytes however long it is.
        let peak = |seconds| trial_cost(seconds, 100, "\"none\"", "lz4").1;
        let (short, long) = (peak(30), peak(60));
        eprintln!("trial.log = \"none\": {short} bytes held at most in 30 s, {long} in 60 s");
        assert!(long <= short + 1024, "{long} bytes held in 60 s against {short} in 30 s: the trial keeps its cycles");
    }

    #[test]
    fn a_trial_allocates_per_chunk_of_its_log_never_per_cycle() {
        // What a trial of 60 s allocates more than one of 30 s is what its loop allocates in
        // 30 s: 30 more chunks of log (one a second of trial time), and 3000 more cycles at
        // 100 Hz or 6000 at 200 Hz. Per cycle, the second would be twice the first.
        let more = |rate_hz, log, compression| {
            trial_allocations(60, rate_hz, log, compression).saturating_sub(trial_allocations(
                30,
                rate_hz,
                log,
                compression,
            ))
        };
        for compression in ["lz4", "zstd", "none"] {
            let (at_100, at_200) = (more(100, "full", compression), more(200, "full", compression));
            eprintln!("{compression}: 30 s more at 100 Hz, {at_100} more allocations; at 200 Hz, {at_200}");
            // A chunk of 200 messages a channel grows its message indexes once more than one
            // of 100: a quarter more, and a few allocations over.
            assert!(
                at_200 * 4 <= at_100 * 5 + 40,
                "{compression}: {at_100} more allocations for 3000 more cycles, {at_200} for 6000: per cycle"
            );
        }
        // Without a log, a longer trial costs a growth or two of what it keeps (2 today).
        let none = more(100, "\"none\"", "lz4");
        assert!(none < 10, "trial.log = \"none\": {none} more allocations for 3000 more cycles");
    }

    #[test]
    fn a_run_id_names_one_folder_and_nothing_above_it() {
        for ok in ["4242", "2026-12-16T10-00-00Z", "sweep_a.1"] {
            assert_eq!(check_run_id(ok), Ok(()), "{ok}");
        }
        for bad in ["", "..", "../x", ".hidden", "a/b", "a b", &"x".repeat(101)] {
            assert!(check_run_id(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_shard_has_its_own_folder() {
        let r = Path::new("results");
        assert_eq!(run_dir_of(r, "q1", "7", None), Path::new("results/q1/7"));
        assert_eq!(run_dir_of(r, "q1", "7", Some(Shard { k: 2, n: 8 })), Path::new("results/q1/7-shard-2-of-8"));
    }

    #[test]
    fn a_new_run_never_takes_an_existing_folder() {
        let parent = std::env::temp_dir().join(format!("softtrack-run-dirs-{}", std::process::id()));
        let made: Vec<PathBuf> = (0..3).map(|_| create_run_dir(&parent, "id").unwrap()).collect();
        let names: Vec<&str> = made.iter().map(|d| d.file_name().unwrap().to_str().unwrap()).collect();
        assert_eq!(names, ["id", "id-2", "id-3"]);
        std::fs::remove_dir_all(&parent).unwrap();
    }

    #[test]
    fn set_aside_keeps_every_partial_log() {
        let trials = std::env::temp_dir().join(format!("softtrack-set-aside-{}", std::process::id()));
        std::fs::create_dir_all(&trials).unwrap();
        assert_eq!(set_aside(&trials, "q1-001.mcap").unwrap(), None);
        for n in 1..=2 {
            std::fs::write(trials.join("q1-001.mcap"), format!("try {n}")).unwrap();
            let to = set_aside(&trials, "q1-001.mcap").unwrap().unwrap();
            assert_eq!(to, trials.join(format!("partial/q1-001.{n}.mcap")));
            assert_eq!(std::fs::read_to_string(&to).unwrap(), format!("try {n}"));
        }
        assert!(!trials.join("q1-001.mcap").exists());
        std::fs::remove_dir_all(&trials).unwrap();
    }
}
