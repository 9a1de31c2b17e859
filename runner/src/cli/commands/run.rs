//! `softtrack run`, `softtrack resume` and `softtrack rerun`: a batch of trials on `--jobs`
//! threads, Ctrl-C caught, its table and folder printed.

use std::path::Path;

use super::{Failed, OrExit, Outcome, catch_interrupts, load};
use crate::cli::args::{BatchArgs, RerunArgs, ResumeArgs, RunArgs};
use crate::experiment::config::Plan;
use crate::records::provenance::Provenance;
use crate::records::ros2::{Ros2Error, Ros2Node};
use crate::records::run_json::RunRecord;
use crate::running::batch::{BatchError, Resumed};
use crate::running::exit::Exit;
use crate::running::run::{self, RunError, RunOptions, RunOutput};

pub(crate) fn run(args: RunArgs) -> Outcome {
    let plan = load(&args.experiment)?;
    let mut provenance = Provenance::now();
    let mut opts = RunOptions { shard: args.shard, ..batch_options(&args.batch, &args.results, &plan)? };
    if let Some(id) = &args.run_id {
        provenance.run_id = id.clone();
        opts.fixed_id = true;
        let dir = run::run_dir_of(&opts.results_dir, &plan.name, id, args.shard);
        if RunRecord::exists(&dir) {
            return resume_dir(&args.batch, Some(opts), &dir, |d| {
                crate::running::batch::continue_run(d, &plan, args.shard)
            });
        }
    }
    run_batch(&args.batch, || run::run(plan, &opts, &provenance))
}

pub(crate) fn resume(args: ResumeArgs) -> Outcome {
    resume_dir(&args.batch, None, &args.run_dir, crate::running::batch::prepare_resume)
}

pub(crate) fn rerun(args: RerunArgs) -> Outcome {
    catch_interrupts()?;
    let rerun = crate::running::batch::prepare_rerun(&args.run_dir, &args.cases)
        .map_err(|e| Failed { exit: e.exit(), error: e.into() })?;
    let opts = batch_options(&args.batch, Path::new("results"), rerun.plan())?;
    run_batch(&args.batch, || rerun.run(&opts))
}

/// Resume the run in `run_dir`, made ready by `prepare`, with `opts` (by default those of
/// `batch`, once the plan is known).
fn resume_dir(
    batch: &BatchArgs,
    opts: Option<RunOptions>,
    run_dir: &Path,
    prepare: impl FnOnce(&Path) -> Result<Resumed, BatchError>,
) -> Outcome {
    // Before anything moves: a Ctrl-C from here on ends the resume cleanly.
    catch_interrupts()?;
    let resumed = prepare(run_dir).map_err(|e| Failed { exit: e.exit(), error: e.into() })?;
    let opts = match opts {
        Some(opts) => opts,
        None => batch_options(batch, Path::new("results"), resumed.plan())?,
    };
    if let Some(torn) = &resumed.torn {
        eprintln!("{}: {torn}", run_dir.display());
    }
    if !batch.quiet {
        eprintln!(
            "resuming {}: {} trial(s) finished, {} to run{}",
            run_dir.display(),
            resumed.kept,
            resumed.todo.len(),
            match resumed.set_aside.len() {
                0 => String::new(),
                n => format!(", {n} partial log(s) moved to trials/partial/"),
            }
        );
    }
    run_batch(batch, || resumed.run(&opts))
}

/// The options of a batch of `plan`, with its `--live` server started and its ROS 2 node
/// joined.
fn batch_options(batch: &BatchArgs, results: &Path, plan: &Plan) -> Result<RunOptions, Failed> {
    let live = match batch.live {
        None => None,
        Some(addr) => {
            let view = crate::records::live::LiveView::serve(addr).or_exit(Exit::Failure)?;
            eprintln!("live: ws://{} (in Foxglove: Open connection, Foxglove WebSocket)", view.addr());
            Some(view)
        }
    };
    let references: Vec<_> =
        plan.cases.iter().flat_map(|c| c.reference_topics()).map(|(j, t)| (j.to_string(), t.clone())).collect();
    let ros2 = if batch.ros2 || !references.is_empty() {
        let settings = &plan.cases[0].ros2;
        let urdf = crate::records::urdf::of_plan(plan).or_exit(Exit::Config)?;
        let node = Ros2Node::join(settings, urdf, &references).map_err(|e| {
            let exit = if matches!(e, Ros2Error::DomainEnv { .. }) { Exit::Config } else { Exit::Failure };
            Failed { exit, error: e.into() }
        })?;
        let info = node.info();
        eprintln!(
            "ros2: node {} in domain {} (joint states on {}, the run on {})",
            info.node, info.domain, info.topics.joint_states, info.topics.status
        );
        Some(node)
    } else {
        None
    };
    Ok(RunOptions {
        progress: !batch.quiet,
        fail_fast: batch.fail_fast,
        live,
        ros2,
        realtime: batch.realtime,
        ..RunOptions::new(results)
    })
}

/// Run a batch (`run` or `resume`) on `--jobs` threads with Ctrl-C caught, print its table
/// and folder, and give its exit code.
fn run_batch(batch: &BatchArgs, go: impl FnOnce() -> Result<RunOutput, RunError> + Send) -> Outcome {
    catch_interrupts()?;
    let result = match batch.jobs {
        None => go(),
        Some(n) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(usize::from(n))
                .build()
                .map_err(|e| Failed::new(Exit::Failure, format!("cannot start {n} worker threads: {e}")))?;
            pool.install(go)
        }
    };
    let out = result.map_err(|e| {
        let exit = if matches!(e, RunError::Rig(_)) { Exit::RigNotReady } else { Exit::Failure };
        Failed { exit, error: e.into() }
    })?;
    if !batch.quiet {
        print!("{}", out.summary.to_terminal());
    }
    println!("{}", out.run_dir.display());
    let exit = Exit::of(&out);
    let dir = out.run_dir.display();
    // The results are written: these say what to do next, whatever the code.
    match exit {
        Exit::Interrupted => {
            eprintln!("interrupted: results so far are in {dir}; `softtrack resume {dir}` runs the rest")
        }
        Exit::RigNotReady => {
            eprintln!("error: the rig was not ready for a trial, so the run stopped; see {dir}/summary.md")
        }
        Exit::TrialsAborted => {
            eprintln!("error: {} of {} trials aborted; see {dir}/summary.md", out.aborted(), out.summary.trials.len())
        }
        _ => {}
    }
    Ok(exit)
}
