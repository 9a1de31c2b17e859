//! The command line: arguments, the commands, and their exit codes.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};

use crate::config::{self, ControllerLaw, Plan};
use crate::exit::Exit;
use crate::provenance::Provenance;
use crate::run::{self, RunOptions, RunOutput};

#[derive(Debug, Parser)]
#[command(
    name = "softtrack",
    version,
    about = "Declarative trajectory-tracking experiments on soft pneumatic actuators",
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Cmd>,
    /// `softtrack FILE` is `softtrack run FILE`.
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Debug, Subcommand)]
pub enum Cmd {
    /// Run an experiment and write results/<name>/<run-id>/.
    Run(RunArgs),
    /// Validate an experiment and print its plan; runs nothing.
    Check(CheckArgs),
    /// Emulate the experiment's rig over pseudo-terminals; prints `imu PATH` and `board PATH`.
    Emulate(EmulateArgs),
    /// Record a demonstration from the experiment's rig, pumps off and valves vented, as the
    /// CSV a `kind = "recorded"` trajectory replays.
    Teach(TeachArgs),
    /// Finish a run that was killed or interrupted: run only the trials that did not finish,
    /// in the same run folder, and rewrite its tables over all of them.
    Resume(ResumeArgs),
    /// Join the run folders of every shard of a `--shard K/N` run into one run folder, with
    /// the tables a single run would have given.
    Merge(MergeArgs),
    /// Rebuild a run folder's tables from its MCAP logs alone, and draw its plots and report.
    Report(ReportArgs),
    /// Fit G(s) = γ0 / (s² + γ1 s + γ2) to a record of PWM input and angle output (a trial's
    /// MCAP, or a CSV time_s,u_percent,angle_rad), and print the TOML to paste.
    Identify(IdentifyArgs),
    /// The GPI gains and closed-loop poles for a model and a design; with an experiment file,
    /// those of its joints and the nominal input its trajectories ask for.
    Gains(GainsArgs),
    /// What is on the machine's serial ports (or the PORTs given): a WitMotion sensor (baud,
    /// rate, outputs, registers), a Firmata board (firmware, version, PWM pins) or a
    /// line-protocol board, asked without driving anything; then a [backend.hardware] to paste
    Probe(ProbeArgs),
}

#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// A trial's MCAP log, or a CSV with the columns time_s, u_percent and angle_rad.
    #[arg(value_name = "LOG_OR_CSV")]
    pub record: PathBuf,
    /// Which joint of an MCAP that drives two (abad or fe); the name to print for a CSV.
    #[arg(long, value_name = "JOINT")]
    pub joint: Option<String>,
    /// 2 for γ0 / (s² + γ1 s + γ2), 1 for b0 / (s + a1).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub order: u8,
}

#[derive(Debug, Args)]
#[command(group = clap::ArgGroup::new("source").required(true).args(["experiment", "gamma0"]))]
pub struct GainsArgs {
    /// An experiment file: every GPI joint's gains, poles and nominal input.
    #[arg(value_name = "EXPERIMENT", conflicts_with_all = ["gamma0", "gamma1", "gamma2", "xi", "wn", "poles"])]
    pub experiment: Option<PathBuf>,
    /// Override any key of the file, as for `run`.
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "experiment")]
    pub set: Vec<String>,
    #[arg(long, requires_all = ["gamma1", "gamma2"], allow_negative_numbers = true)]
    pub gamma0: Option<f64>,
    #[arg(long, allow_negative_numbers = true)]
    pub gamma1: Option<f64>,
    #[arg(long, allow_negative_numbers = true)]
    pub gamma2: Option<f64>,
    /// The damping ratio of the double pole pair.
    #[arg(long, requires = "wn", allow_negative_numbers = true)]
    pub xi: Option<f64>,
    /// The natural frequency of the double pole pair, rad/s.
    #[arg(long, requires = "xi", allow_negative_numbers = true)]
    pub wn: Option<f64>,
    /// Four closed-loop poles instead of xi and wn, e.g. "-5.49+2.659j,-5.49+2.659j" (a complex
    /// pole brings its conjugate).
    #[arg(long, conflicts_with_all = ["xi", "wn"], allow_hyphen_values = true)]
    pub poles: Option<String>,
    /// The loop rate for the discrete poles, Hz.
    #[arg(long, value_name = "HZ", default_value_t = 100.0)]
    pub rate_hz: f64,
}

#[derive(Debug, Args)]
pub struct ProbeArgs {
    /// The serial ports to look at (e.g. /dev/ttyUSB0 /dev/ttyACM0); every serial port of
    /// the machine when none is given.
    #[arg(value_name = "PORT")]
    pub ports: Vec<String>,
    /// The loop rate the `[backend.hardware]` it prints is for (the experiment's trial.rate_hz).
    #[arg(long, value_name = "HZ", default_value_t = 100.0)]
    pub rate_hz: f64,
}

#[derive(Debug, Args)]
pub struct ResumeArgs {
    /// The run folder, results/<experiment>/<run-id>.
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    #[command(flatten)]
    pub batch: BatchArgs,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The run folders of the shards, in any order.
    #[arg(value_name = "SHARD_DIR", required = true)]
    pub shards: Vec<PathBuf>,
    /// The run folder to create; it must not exist yet.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The run folder, results/<experiment>/<run-id>.
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
}

/// How a batch of trials runs, for `run` and `resume`.
#[derive(Debug, Args)]
pub struct BatchArgs {
    /// No progress line and no table at the end; only the run folder on stdout.
    #[arg(long, short)]
    pub quiet: bool,
    /// Simulated trials to run at once; all cores by default. The results do not depend on it.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub jobs: Option<u16>,
    /// Once a trial aborts, start no more trials (they are recorded as skipped, and
    /// `resume` runs them).
    #[arg(long, conflicts_with = "keep_going")]
    pub fail_fast: bool,
    /// Run every trial whatever the others do (the default).
    #[arg(long)]
    pub keep_going: bool,
    /// Serve the running trial over the Foxglove WebSocket protocol at ADDR (IP:PORT, or a
    /// port on loopback; 127.0.0.1:8765 when none is given), for Foxglove's "Open
    /// connection". One trial is shown at a time; a client that falls behind loses messages,
    /// never the loop's cycles.
    #[arg(
        long,
        value_name = "ADDR",
        num_args = 0..=1,
        default_missing_value = crate::live::DEFAULT_ADDR,
        value_parser = crate::live::parse_addr
    )]
    pub live: Option<std::net::SocketAddr>,
    /// Hold simulated trials to the wall clock, one after the other, so that a person can
    /// watch them (with --live). The results are the same.
    #[arg(long)]
    pub realtime: bool,
}

#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// The experiment file (TOML).
    #[arg(value_name = "EXPERIMENT", required = true)]
    pub experiment: Option<PathBuf>,
    /// Override any key of the file, e.g. --set repetitions=2 --set joints.abad.controller.xi=1.0
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub experiment: ExperimentArgs,
    /// Where run folders go.
    #[arg(long, value_name = "DIR", default_value = "results")]
    pub results: PathBuf,
    /// Run only shard K of N: the trials whose index is K − 1 modulo N, into
    /// <results>/<experiment>/<run-id>-shard-K-of-N. `softtrack merge` joins the shards.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<crate::trial::Shard>,
    /// Name the run folder ID instead of the start time. If <results>/<experiment>/ID (with
    /// its -shard-K-of-N) already holds this run, it is resumed rather than started again,
    /// so a cluster task that is requeued simply goes on: --run-id "$SLURM_ARRAY_JOB_ID".
    #[arg(long, value_name = "ID", value_parser = parse_run_id)]
    pub run_id: Option<String>,
    #[command(flatten)]
    pub batch: BatchArgs,
}

fn parse_run_id(s: &str) -> Result<String, String> {
    run::check_run_id(s).map(|()| s.to_string())
}

#[derive(Debug, Args)]
pub struct CheckArgs {
    #[command(flatten)]
    pub experiment: ExperimentArgs,
}

#[derive(Debug, Args)]
pub struct EmulateArgs {
    #[command(flatten)]
    pub experiment: ExperimentArgs,
    /// Drop every N-th IMU frame.
    #[arg(long, value_name = "N")]
    pub drop_every: Option<u32>,
    /// Corrupt every N-th IMU frame (its sum fails).
    #[arg(long, value_name = "N")]
    pub corrupt_every: Option<u32>,
    /// Stop sending IMU frames S seconds into the first trial, the port staying open.
    /// (Every S counts from when the board first leaves the safe state.)
    #[arg(long, value_name = "S")]
    pub stall_after: Option<f64>,
    /// Keep sending, but frozen values, S seconds into the first trial.
    #[arg(long, value_name = "S")]
    pub freeze_after: Option<f64>,
    /// Close the IMU's port S seconds into the first trial.
    #[arg(long, value_name = "S")]
    pub disconnect_after: Option<f64>,
    /// Send quaternions of norm 0.5 (valid sums, impossible values) S seconds into the first trial.
    #[arg(long, value_name = "S")]
    pub implausible_after: Option<f64>,
    /// Add 1.5 rad to the AB/AD angle the IMU sees, S seconds into the first trial: a slipped strap.
    #[arg(long, value_name = "S")]
    pub slip_after: Option<f64>,
    /// Close the board's port S seconds into the first trial (the emulated firmware runs on).
    #[arg(long, value_name = "S")]
    pub board_disconnect_after: Option<f64>,
    /// A line-protocol board stops answering (no ACK, no VENTED) S seconds into the first
    /// trial, though it still acts on what it hears.
    #[arg(long, value_name = "S")]
    pub board_mute_after: Option<f64>,
    /// The board resets when its port opens and its bootloader holds the line this long, in
    /// seconds, as an Uno or Mega does (DTR); 0 for a board that does not reset.
    #[arg(long, value_name = "S", default_value_t = 1.6)]
    pub board_boot: f64,
    /// The board answers nothing: no firmware, or another sketch than the config says.
    #[arg(long)]
    pub board_silent: bool,
    /// The IMU as a WT901 comes out of the box: 9600 baud, 10 Hz, acceleration, angular
    /// velocity, angle and magnetic field, no quaternion; its registers answer `imu.configure`.
    #[arg(long)]
    pub imu_factory: bool,
    /// A person moves the arm whenever the board is safe, for `softtrack teach` without a
    /// rig: one out-and-back stroke after another, AB/AD up by ABAD rad and F/E by FE rad
    /// over S seconds, with 1 s at rest on either side. `--hand` alone is 0.3,0.15,5.
    #[arg(long, value_name = "ABAD,FE,S", num_args = 0..=1, default_missing_value = "0.3,0.15,5", value_parser = parse_stroke)]
    pub hand: Option<softtrack_hardware::emulator::Stroke>,
    /// The rig's heading about the vertical, in rad (calibration must not depend on it).
    #[arg(long, value_name = "RAD", default_value_t = 0.4)]
    pub heading: f64,
}

#[derive(Debug, Args)]
pub struct TeachArgs {
    /// An experiment with `backend.kind = "hardware"`: its rig, and its first case's initial
    /// angles, where the arm must be when recording starts.
    #[command(flatten)]
    pub experiment: ExperimentArgs,
    /// How long to record, in seconds.
    #[arg(long, value_name = "S")]
    pub duration: f64,
    /// The CSV to write; it must not exist yet.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

fn parse_stroke(s: &str) -> Result<softtrack_hardware::emulator::Stroke, String> {
    let parts: Vec<f64> =
        s.split(',').map(|p| p.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
    match parts[..] {
        [abad_rad, fe_rad, period_s] if parts.iter().all(|x| x.is_finite()) && period_s > 0.0 => {
            Ok(softtrack_hardware::emulator::Stroke { abad_rad, fe_rad, period_s })
        }
        _ => Err("expected ABAD_RAD,FE_RAD,SECONDS, e.g. 0.3,0.15,5".into()),
    }
}

pub fn main(cli: Cli) -> Exit {
    match cli.command {
        Some(Cmd::Run(args)) => run_cmd(args),
        Some(Cmd::Check(args)) => check_cmd(args),
        Some(Cmd::Emulate(args)) => emulate_cmd(args),
        Some(Cmd::Teach(args)) => teach_cmd(args),
        Some(Cmd::Resume(args)) => resume_cmd(args),
        Some(Cmd::Merge(args)) => merge_cmd(args),
        Some(Cmd::Report(args)) => report_cmd(args),
        Some(Cmd::Identify(args)) => identify_cmd(args),
        Some(Cmd::Gains(args)) => gains_cmd(args),
        Some(Cmd::Probe(args)) => probe_cmd(args),
        None => run_cmd(cli.run),
    }
}

fn load(args: &ExperimentArgs) -> Result<Plan, Exit> {
    let path = args.experiment.as_ref().expect("clap requires it");
    config::load(path, &args.set).map_err(|e| {
        eprintln!("error: {e}");
        Exit::Config
    })
}

fn run_cmd(args: RunArgs) -> Exit {
    let plan = match load(&args.experiment) {
        Ok(p) => p,
        Err(code) => return code,
    };
    let mut provenance = Provenance::now();
    let mut opts = match batch_options(&args.batch, &args.results) {
        Ok(opts) => RunOptions { shard: args.shard, ..opts },
        Err(code) => return code,
    };
    if let Some(id) = &args.run_id {
        provenance.run_id = id.clone();
        opts.fixed_id = true;
        let dir = run::run_dir_of(&opts.results_dir, &plan.name, id, args.shard);
        if dir.join("run.json").exists() {
            return resume_dir(&args.batch, &opts, &dir, |d| crate::batch::continue_run(d, &plan, args.shard));
        }
    }
    run_batch(&args.batch, || run::run(&plan, &opts, &provenance))
}

fn resume_cmd(args: ResumeArgs) -> Exit {
    let opts = match batch_options(&args.batch, Path::new("results")) {
        Ok(opts) => opts,
        Err(code) => return code,
    };
    resume_dir(&args.batch, &opts, &args.run_dir, crate::batch::prepare_resume)
}

/// Resume the run in `run_dir`, made ready by `prepare`.
fn resume_dir(
    batch: &BatchArgs,
    opts: &RunOptions,
    run_dir: &Path,
    prepare: impl FnOnce(&Path) -> Result<crate::batch::Resumed, crate::batch::BatchError>,
) -> Exit {
    // Before anything moves: a Ctrl-C from here on ends the resume cleanly.
    if let Err(e) = crate::supervisor::catch_interrupts() {
        eprintln!("error: cannot catch Ctrl-C: {e}");
        return Exit::Failure;
    }
    let resumed = match prepare(run_dir) {
        Ok(r) => r,
        Err(e) => {
            print_error_chain(&e);
            return e.exit();
        }
    };
    if let Some(torn) = &resumed.torn {
        eprintln!("{}: {torn}", run_dir.display());
    }
    if !batch.quiet {
        eprintln!(
            "resuming {}: {} trial(s) finished, {} to run{}",
            run_dir.display(),
            resumed.kept.len(),
            resumed.todo.len(),
            match resumed.set_aside.len() {
                0 => String::new(),
                n => format!(", {n} partial log(s) moved to trials/partial/"),
            }
        );
    }
    run_batch(batch, || resumed.run(opts))
}

fn merge_cmd(args: MergeArgs) -> Exit {
    match crate::batch::merge(&args.shards, &args.out) {
        Ok(summary) => {
            println!("{}", args.out.display());
            if summary.counts.not_completed > 0 { Exit::TrialsAborted } else { Exit::Success }
        }
        Err(e) => {
            eprintln!("error: {e}");
            e.exit()
        }
    }
}

/// Tables from the logs alone (summary.*; the manifest stays the run's own record), then the
/// plots and the report page.
fn rebuild_report(run_dir: &Path) -> Result<Vec<PathBuf>, Box<dyn std::error::Error + Send + Sync>> {
    let (experiment, cases) = crate::logs::run_cases(run_dir)?;
    let bands = crate::plots::Collector::new(&cases);
    let outcomes = crate::logs::outcomes(run_dir, &cases, |case, trace| bands.add(case, trace))?;
    let summary = crate::report::summarise(&experiment, &cases, crate::report::Trials::Held(outcomes))
        .map_err(|e| crate::logs::LogError::Content { path: run_dir.display().to_string(), what: e })?;
    run::write_summaries(run_dir, &summary)?;
    let mut written: Vec<PathBuf> =
        ["summary.json", "summary.csv", "summary.md"].iter().map(|f| run_dir.join(f)).collect();
    written.extend(crate::plots::draw(run_dir, &cases, &bands.into_bands(), &summary)?);
    Ok(written)
}

fn report_cmd(args: ReportArgs) -> Exit {
    match rebuild_report(&args.run_dir) {
        Ok(written) => {
            for path in written {
                println!("{}", path.display());
            }
            Exit::Success
        }
        Err(e) => {
            print_error_chain(&*e);
            Exit::Failure
        }
    }
}

fn identify_cmd(args: IdentifyArgs) -> Exit {
    use crate::identify::{Record, describe, identify};
    let is_mcap = args.record.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    let record =
        if is_mcap { Record::from_mcap(&args.record, args.joint.as_deref()) } else { Record::from_csv(&args.record) };
    let record = match record {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return Exit::Config;
        }
    };
    match identify(&record.u, &record.y, record.ts, usize::from(args.order)) {
        Ok(fit) => {
            let joint = record.joint.clone().or(args.joint).unwrap_or_else(|| "abad".into());
            print!("{}", describe(&args.record.display().to_string(), &joint, &record, &fit));
            Exit::Success
        }
        Err(e) => {
            eprintln!("error: {}: {e}", args.record.display());
            Exit::Failure
        }
    }
}

fn gains_cmd(args: GainsArgs) -> Exit {
    use crate::gains::{Design, describe, nominal_inputs, parse_poles};
    if let Some(path) = &args.experiment {
        let plan = match config::load(path, &args.set) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("error: {e}");
                return Exit::Config;
            }
        };
        for case in &plan.cases {
            for j in &case.joints {
                let ControllerLaw::Gpi { xi_wn: Some((xi, wn)), .. } = j.law else { continue };
                println!("case {} {}:", case.name, j.joint.key());
                match describe(&j.model, &Design::XiWn { xi, wn }, 1.0 / case.period_s) {
                    Ok(text) => print!("{}", text.lines().map(|l| format!("  {l}\n")).collect::<String>()),
                    Err(e) => {
                        eprintln!("error: case {} {}: {e}", case.name, j.joint.key());
                        return Exit::Config;
                    }
                }
            }
        }
        // A warning, not a failure: such a run is still safe, only saturated.
        print!("{}", nominal_inputs(&plan));
        return Exit::Success;
    }
    let (Some(gamma0), Some(gamma1), Some(gamma2)) = (args.gamma0, args.gamma1, args.gamma2) else {
        unreachable!("clap requires gamma0..2 without an experiment");
    };
    let model = softtrack_plant::JointModel { gamma0, gamma1, gamma2, min_rad: 0.0, max_rad: 0.0 };
    let design = match (&args.poles, args.xi, args.wn) {
        (Some(p), _, _) => match parse_poles(p) {
            Ok(p) => Design::Poles(p),
            Err(e) => {
                eprintln!("error: {e}");
                return Exit::Config;
            }
        },
        (None, Some(xi), Some(wn)) => Design::XiWn { xi, wn },
        _ => {
            eprintln!("error: give --xi and --wn, or --poles");
            return Exit::Config;
        }
    };
    match describe(&model, &design, args.rate_hz) {
        Ok(text) => {
            print!("{text}");
            Exit::Success
        }
        Err(e) => {
            eprintln!("error: {e}");
            Exit::Config
        }
    }
}

/// `error: …` and each cause on its own line, as `main` reports every failure.
fn print_error_chain(e: &dyn std::error::Error) {
    eprintln!("error: {e}");
    let mut source = e.source();
    while let Some(s) = source {
        eprintln!("  caused by: {s}");
        source = s.source();
    }
}

/// The options of a batch, with its `--live` server started.
fn batch_options(batch: &BatchArgs, results: &Path) -> Result<RunOptions, Exit> {
    let live = match batch.live {
        None => None,
        Some(addr) => match crate::live::LiveView::serve(addr) {
            Ok(view) => {
                eprintln!("live: ws://{} (in Foxglove: Open connection, Foxglove WebSocket)", view.addr());
                Some(view)
            }
            Err(e) => {
                print_error_chain(&e);
                return Err(Exit::Failure);
            }
        },
    };
    Ok(RunOptions {
        progress: !batch.quiet,
        fail_fast: batch.fail_fast,
        live,
        realtime: batch.realtime,
        ..RunOptions::new(results)
    })
}

/// Run a batch (`run` or `resume`) on `--jobs` threads with Ctrl-C caught, print its table
/// and folder, and give its exit code.
fn run_batch(batch: &BatchArgs, go: impl FnOnce() -> Result<RunOutput, run::RunError> + Send) -> Exit {
    if let Err(e) = crate::supervisor::catch_interrupts() {
        eprintln!("error: cannot catch Ctrl-C: {e}");
        return Exit::Failure;
    }
    let result = match batch.jobs {
        None => go(),
        Some(n) => match rayon::ThreadPoolBuilder::new().num_threads(usize::from(n)).build() {
            Ok(pool) => pool.install(go),
            Err(e) => {
                eprintln!("error: cannot start {n} worker threads: {e}");
                return Exit::Failure;
            }
        },
    };
    match result {
        Ok(out) => {
            if !batch.quiet {
                print!("{}", out.summary.to_terminal());
            }
            println!("{}", out.run_dir.display());
            let exit = Exit::of(&out);
            let dir = out.run_dir.display();
            match exit {
                Exit::Interrupted => {
                    eprintln!("interrupted: results so far are in {dir}; `softtrack resume {dir}` runs the rest")
                }
                Exit::RigNotReady => {
                    eprintln!("error: the rig was not ready for a trial, so the run stopped; see {dir}/summary.md")
                }
                Exit::TrialsAborted => eprintln!(
                    "error: {} of {} trials aborted; see {dir}/summary.md",
                    out.aborted(),
                    out.summary.trials.len()
                ),
                _ => {}
            }
            exit
        }
        Err(e) => {
            print_error_chain(&e);
            if matches!(e, run::RunError::Rig(_)) { Exit::RigNotReady } else { Exit::Failure }
        }
    }
}

fn probe_cmd(args: ProbeArgs) -> Exit {
    use softtrack_hardware::probe;
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 200.0) {
        eprintln!("error: --rate-hz {}: expected a rate above 0 and at most 200 Hz", args.rate_hz);
        return Exit::Config;
    }
    let ports = if args.ports.is_empty() {
        match serialport::available_ports() {
            Ok(ports) => ports.into_iter().map(|p| p.port_name).collect(),
            Err(e) => {
                eprintln!("error: cannot list the serial ports: {e}; name them: softtrack probe /dev/ttyUSB0 ...");
                return Exit::Failure;
            }
        }
    } else {
        args.ports
    };
    if ports.is_empty() {
        eprintln!("error: this machine has no serial port; is the USB adapter plugged in?");
        return Exit::RigNotReady;
    }
    let mut found = Vec::new();
    for port in ports {
        eprintln!("{port}: asking...");
        match probe::probe(&port) {
            Ok(f) => {
                println!("{port}: {}", f.describe());
                found.push((port, f));
            }
            Err(e) => println!("{port}: cannot open it: {e}"),
        }
    }
    match probe::snippet(&found, args.rate_hz) {
        Some(table) => {
            println!(
                "\nFor a loop at {} Hz, paste this into the experiment file, then `softtrack check` it:\n",
                args.rate_hz
            );
            print!("{table}");
            Exit::Success
        }
        None => {
            let has = |imu: bool| {
                found.iter().any(|(_, f)| match f {
                    probe::Found::Imu { .. } => imu,
                    probe::Found::Firmata { .. } | probe::Found::Line { .. } => !imu,
                    probe::Found::Nothing { .. } => false,
                })
            };
            let missing = match (has(true), has(false)) {
                (false, false) => "no WitMotion sensor and no board",
                (false, true) => "no WitMotion sensor",
                _ => "no board (StandardFirmata or line protocol)",
            };
            eprintln!("error: found {missing}: a rig needs one of each");
            Exit::RigNotReady
        }
    }
}

fn emulate_cmd(args: EmulateArgs) -> Exit {
    let plan = match load(&args.experiment) {
        Ok(p) => p,
        Err(code) => return code,
    };
    let faults = softtrack_hardware::emulator::Faults {
        drop_every: args.drop_every,
        corrupt_every: args.corrupt_every,
        stall_after_s: args.stall_after,
        freeze_after_s: args.freeze_after,
        disconnect_after_s: args.disconnect_after,
        implausible_after_s: args.implausible_after,
        slip_after_s: args.slip_after,
        board_disconnect_after_s: args.board_disconnect_after,
        board_mute_after_s: args.board_mute_after,
    };
    if !(0.0..=30.0).contains(&args.board_boot) {
        eprintln!("error: --board-boot {}: expected seconds, from 0 to 30", args.board_boot);
        return Exit::Config;
    }
    let boot = std::time::Duration::from_secs_f64(args.board_boot);
    let board = crate::emulate::Parts { boot, silent: args.board_silent, imu_factory: args.imu_factory };
    match crate::emulate::run(&plan.cases[0], faults, board, args.hand, args.heading) {
        Ok(()) => Exit::Success,
        Err(e) => {
            eprintln!("error: emulator: {e}");
            Exit::Failure
        }
    }
}

fn teach_cmd(args: TeachArgs) -> Exit {
    let plan = match load(&args.experiment) {
        Ok(p) => p,
        Err(code) => return code,
    };
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 3600.0) {
        eprintln!("error: --duration {}: expected seconds, more than 0 and at most 3600", args.duration);
        return Exit::Config;
    }
    let Some(hw) = run::rig_config(&plan) else {
        eprintln!(
            "error: {}: teach records from a rig; expected backend.kind = \"hardware\" with [backend.hardware]",
            plan.source.display()
        );
        return Exit::Config;
    };
    if let Err(e) = crate::teach::check_output(&args.out) {
        eprintln!("error: {e}");
        return Exit::Failure;
    }
    if let Err(e) = crate::supervisor::catch_interrupts() {
        eprintln!("error: cannot catch Ctrl-C: {e}");
        return Exit::Failure;
    }
    let case = &plan.cases[0];
    let provenance = Provenance::now();
    let mut rig = match hw.open(1.0 / case.period_s) {
        Ok(rig) => rig,
        Err(e) => {
            eprintln!("error: cannot open the rig\n  caused by: {e}");
            return Exit::RigNotReady;
        }
    };
    eprintln!(
        "recording {} s from {}: hold the arm at [{}, {}] rad to start; the pumps are off and the valves vented",
        args.duration, hw.imu.port, case.initial_rad[0], case.initial_rad[1]
    );
    let demo = match crate::supervisor::guarded(|| crate::teach::record(case, &mut *rig, args.duration)) {
        Ok(Ok(d)) => d,
        Ok(Err(e)) => {
            eprintln!("error: recording stopped, nothing written\n  caused by: {e}");
            return Exit::RigNotReady;
        }
        Err((msg, _)) => {
            eprintln!("error: recording panicked, nothing written (the rig was left safe)\n  caused by: {msg}");
            return Exit::Failure;
        }
    };
    let about = format!(
        "softtrack teach {} (case {}), {} samples over {:.3} s from {}\ncalibrated at [{}, {}] rad; started {}; softtrack {} {}",
        plan.source.display(),
        case.name,
        demo.time_s.len(),
        demo.time_s.last().copied().unwrap_or(0.0),
        hw.imu.port,
        case.initial_rad[0],
        case.initial_rad[1],
        provenance.started_utc,
        env!("CARGO_PKG_VERSION"),
        provenance.git_commit.as_deref().unwrap_or("(no git)"),
    );
    if let Err(e) = crate::storage::write_atomic(&args.out, &demo.to_csv(&about)) {
        eprintln!("error: {e}");
        return Exit::Failure;
    }
    println!("{}", args.out.display());
    if demo.interrupted {
        eprintln!("interrupted: the demonstration so far is in {}", args.out.display());
        Exit::Interrupted
    } else {
        Exit::Success
    }
}

fn check_cmd(args: CheckArgs) -> Exit {
    match load(&args.experiment) {
        Ok(plan) => {
            print!("{}", describe(&plan));
            Exit::Success
        }
        Err(code) => code,
    }
}

/// The plan as `check` prints it.
pub fn describe(plan: &Plan) -> String {
    let mut out = String::new();
    let total_s: f64 = plan.cases.iter().map(|c| c.duration_s() * f64::from(c.repetitions)).sum();
    let _ = writeln!(
        out,
        "experiment {}: {} case(s), {} trial(s), {:.1} s of trial time",
        plan.name,
        plan.cases.len(),
        plan.trials(),
        total_s
    );
    if !plan.overrides.is_empty() {
        let _ = writeln!(out, "overrides: {}", plan.overrides.join(" "));
    }
    for case in &plan.cases {
        let backend = match &case.backend {
            config::BackendPlan::Plant { preset, .. } => format!("plant ({preset:?})"),
            config::BackendPlan::Plugin { library, .. } => {
                let mode = if library.is_real_time() { ", real time" } else { "" };
                format!("plugin ({}{mode})", library.path().display())
            }
            config::BackendPlan::Hardware(hw) => {
                let mut parts = vec![format!("IMU {}", hw.imu.port)];
                parts.extend(hw.second_imu.as_ref().map(|i| format!("second IMU {}", i.port)));
                parts.extend(
                    hw.boards().map(|(t, b)| format!("{} {} over {:?}", t.replace('_', " "), b.port, b.protocol)),
                );
                format!("hardware ({})", parts.join(", "))
            }
        };
        let _ = writeln!(
            out,
            "case {}: {} x {:.2} s at {:.4} Hz ({} steps), steady state [{}, {}] s, backend {backend}",
            case.name,
            case.repetitions,
            case.duration_s(),
            1.0 / case.period_s,
            case.steps,
            case.window.start_s,
            case.window.end_s,
        );
        for j in &case.joints {
            let gains = match &j.law {
                ControllerLaw::Gpi { k, xi_wn } => {
                    let design = xi_wn.map_or(String::new(), |(xi, wn)| format!(" from xi = {xi}, wn = {wn} rad/s"));
                    format!("gpi k0 = {:.6}, k1 = {:.6}, k2 = {:.6}, k3 = {:.6}{design}", k[0], k[1], k[2], k[3])
                }
                ControllerLaw::Pid { kp, ki, kd, filter_rad_per_s } => {
                    format!("pid kp = {kp}, ki = {ki}, kd = {kd}, derivative filter {filter_rad_per_s} rad/s")
                }
                ControllerLaw::OpenLoop(p) => {
                    let _ = writeln!(
                        out,
                        "  {} ({}): open loop, PRBS of {} % and {} %, bits of {} s (no feedback)",
                        j.joint.key(),
                        j.joint.symbol(),
                        p.low,
                        p.high,
                        p.bit_s
                    );
                    continue;
                }
            };
            let law = j.controller.feedback;
            let fmt_poles = |poles: Vec<nalgebra::Complex<f64>>| {
                poles.iter().map(|p| format!("{:.4}{:+.4}j", p.re, p.im)).collect::<Vec<_>>().join(", ")
            };
            let continuous = match &j.law {
                ControllerLaw::Gpi { k, .. } => crate::control::GpiGains { k: *k }.law(&j.model),
                ControllerLaw::Pid { kp, ki, kd, filter_rad_per_s } => {
                    crate::control::PidGains { kp: *kp, ki: *ki, kd: *kd, filter_rad_per_s: *filter_rad_per_s }.law()
                }
                ControllerLaw::OpenLoop(_) => unreachable!("handled above"),
            };
            let _ = writeln!(out, "  {} ({}): {gains}", j.joint.key(), j.joint.symbol());
            let _ = writeln!(
                out,
                "    closed-loop poles, s: {}",
                fmt_poles(continuous.continuous_closed_loop_poles(&j.model))
            );
            let _ = writeln!(
                out,
                "    closed-loop poles, z: {}",
                fmt_poles(law.closed_loop_poles(&j.model, case.period_s))
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn clap_definition_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
