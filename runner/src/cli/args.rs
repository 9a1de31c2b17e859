//! The command line's arguments, as clap declares them: what each command takes, with its
//! help text. Turning them into ready objects (a plan, faults, run options) is the
//! commands' work; checking one value alone (a shard, a run id, a stroke) is done here, so
//! that clap reports it as a usage error.
//!
//! The doc comments here are clap's help text, read on a terminal as plain text, so paths
//! such as `results/<name>/<run-id>/` are written as a person types them, not as HTML.
#![allow(rustdoc::invalid_html_tags)]

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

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
    /// Run chosen cases of a finished run again, with full logs, into RUN_DIR/reruns/<run-id>/,
    /// and check that every trial gives the run's outcome bit for bit: the logs of the best
    /// points of a sweep that logged nothing.
    Rerun(RerunArgs),
    /// Join the run folders of every shard of a `--shard K/N` run into one run folder, with
    /// the tables a single run would have given.
    Merge(MergeArgs),
    /// Rebuild a run folder's tables from its MCAP logs alone, and draw its plots and report.
    Report(ReportArgs),
    /// A rig run's ground truth from a Motive take recorded beside it (Motive's CSV export of
    /// rigid bodies): each trial found in the take by the correlation of angular speed, its
    /// truth written into copies of its logs and the tables, in RUN_DIR/truth/.
    Truth(TruthArgs),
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
    /// Trial logs as CSV for MATLAB, pandas and spreadsheets: one file per trial, a row per
    /// cycle and a column per field (time_s, abad_angle_rad, abad_u_percent, ...); for a run
    /// folder also trials.csv, a row per trial, joint and metric
    Export(ExportArgs),
    /// The experiment's robot as URDF on stdout, its joints named as on /joint_states, for
    /// robot_state_publisher and RViz: `softtrack urdf FILE > robot.urdf`
    Urdf(UrdfArgs),
    /// The completion script for SHELL on stdout, e.g.
    /// `softtrack completions bash > ~/.local/share/bash-completion/completions/softtrack`
    Completions(CompletionsArgs),
    /// The manual page (roff) on stdout: `softtrack man > softtrack.1; man ./softtrack.1`
    Man,
    /// The JSON Schema of experiment files on stdout, as experiments/softtrack.schema.json
    /// ships it; name it in a file's first line (`#:schema ./softtrack.schema.json`) and a
    /// taplo-based editor (Even Better TOML) completes and checks its keys
    Schema,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// A trial's MCAP log, or a run folder (results/<experiment>/<run-id>): every log in it.
    #[arg(value_name = "LOG_OR_RUN_DIR")]
    pub input: PathBuf,
    /// Where the CSV files go; beside the log, or the run folder's csv/, by default.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct CompletionsArgs {
    #[arg(value_name = "SHELL")]
    pub shell: clap_complete::Shell,
}

#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// A trial's MCAP log, or a CSV with the columns time_s, u_percent and angle_rad.
    #[arg(value_name = "LOG_OR_CSV")]
    pub record: PathBuf,
    /// Which joint of an MCAP that drives several; for a CSV, the joint's name for the table
    /// to paste (default: the CSV's file name, thumb.csv giving thumb, when that is a name).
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
    /// Look for an OptiTrack Motive server instead, at ADDR (its command port; without ADDR,
    /// 127.0.0.1:1510): its version, how it streams, its rigid bodies and its frame rate.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:1510", conflicts_with = "ports")]
    pub natnet: Option<std::net::SocketAddrV4>,
    /// This computer's address on the network towards Motive, where a multicast stream is joined.
    #[arg(long, value_name = "IP", default_value = "127.0.0.1", requires = "natnet")]
    pub natnet_local: std::net::Ipv4Addr,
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
pub struct RerunArgs {
    /// The run folder, results/<experiment>/<run-id>.
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    /// The cases to run again, by name as in summary.csv (comma-separated, or the flag again).
    #[arg(long, value_name = "CASE", value_delimiter = ',', required = true)]
    pub cases: Vec<String>,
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

#[derive(Debug, Args)]
pub struct TruthArgs {
    /// The run folder, results/<experiment>/<run-id>, of a rig run with
    /// [backend.hardware.truth] (kind "take" or "natnet"), which names the bodies.
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    /// The take: Motive's CSV export (File > Export Tracking Data: CSV, Rigid Bodies on,
    /// Rotation Type Quaternion), covering every trial of the run.
    #[arg(value_name = "TAKE")]
    pub take: PathBuf,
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
        default_missing_value = crate::records::live::DEFAULT_ADDR,
        value_parser = crate::records::live::parse_addr
    )]
    pub live: Option<std::net::SocketAddr>,
    /// Join the ROS 2 graph as a node (`/softtrack`, or as `[ros2]` says; domain
    /// `ROS_DOMAIN_ID`): the running trial on /joint_states and /softtrack/*, the run on
    /// /softtrack/status, the robot on /robot_description. One trial is published at a
    /// time; a subscriber that falls behind loses messages, never the loop's cycles. A
    /// trajectory of kind `topic` joins it without the flag.
    #[arg(long)]
    pub ros2: bool,
    /// Hold simulated trials to the wall clock, one after the other, so that a person can
    /// watch them (with --live or --ros2). The results are the same.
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
    pub shard: Option<crate::trial::identity::Shard>,
    /// Name the run folder ID instead of the start time. If <results>/<experiment>/ID (with
    /// its -shard-K-of-N) already holds this run, it is resumed rather than started again,
    /// so a cluster task that is requeued simply goes on: --run-id "$SLURM_ARRAY_JOB_ID".
    #[arg(long, value_name = "ID", value_parser = parse_run_id)]
    pub run_id: Option<String>,
    #[command(flatten)]
    pub batch: BatchArgs,
}

fn parse_run_id(s: &str) -> Result<String, String> {
    crate::running::run::check_run_id(s).map(|()| s.to_string())
}

#[derive(Debug, Args)]
pub struct UrdfArgs {
    #[command(flatten)]
    pub experiment: ExperimentArgs,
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
    /// The first joint's analog angle sensor reads 0 (a broken wiper wire) S seconds into
    /// the first trial.
    #[arg(long, value_name = "S")]
    pub sensor_lost_after: Option<f64>,
    /// The board resets when its port opens and its bootloader holds the line this long, in
    /// seconds, as an Uno or Mega does (DTR); 0 for a board that does not reset.
    #[arg(long, value_name = "S", default_value_t = 1.6)]
    pub board_boot: f64,
    /// The board answers nothing: no firmware, or another sketch than the config says.
    #[arg(long)]
    pub board_silent: bool,
    /// The board is not emulated but outside (the line-board firmware in simavr, say): the
    /// host opens its own port, and its outputs come on stdin, one line per change, as
    /// `... pumps=<tenths of a percent>,... valves=<vent|hold|float>,...` (a floating pin
    /// is off; an unpowered valve vents). The plant follows them.
    #[arg(long, conflicts_with_all = ["board_boot", "board_silent", "board_mute_after", "board_disconnect_after"])]
    pub external_board: bool,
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
    /// Play OptiTrack Motive too: a NatNet server with its command port at ADDR (e.g.
    /// 127.0.0.1:1510; port 0 takes a free one), streaming the arm's true pose in unicast,
    /// and by multicast with --natnet-multicast. Prints `natnet ADDR` first.
    #[arg(long, value_name = "ADDR")]
    pub natnet: Option<std::net::SocketAddrV4>,
    /// Also stream to this multicast group and data port (Motive's default: 239.255.42.99:1511).
    #[arg(long, value_name = "GROUP:PORT", requires = "natnet")]
    pub natnet_multicast: Option<std::net::SocketAddrV4>,
    /// The NatNet version it streams: 3.0, 3.1 or 4.1.
    #[arg(long, value_name = "X.Y", default_value = "4.1", requires = "natnet", value_parser = parse_natnet_version)]
    pub natnet_version: natnet::Version,
    /// Its frame rate, in Hz.
    #[arg(long, value_name = "HZ", default_value_t = 120.0, requires = "natnet")]
    pub natnet_rate: f64,
    /// Write each body of each frame it sends to this CSV.
    #[arg(long, value_name = "FILE", requires = "natnet")]
    pub natnet_log: Option<PathBuf>,
    /// Record a take too, and write it to this file as Motive's CSV export does (format 1.23,
    /// rigid bodies, quaternions, in Motive's world as streamed): frame 0 is the first frame
    /// streamed, with the same noise and occlusions. For `softtrack truth`.
    #[arg(long, value_name = "FILE", requires = "natnet")]
    pub natnet_take: Option<PathBuf>,
    /// Motive's latency from a frame's mid-exposure to its transmission, in ms (as it
    /// stamps each frame).
    #[arg(long, value_name = "MS", default_value_t = 4.0, requires = "natnet")]
    pub natnet_latency: f64,
    /// How much faster Motive's clock runs than this machine's, in parts per million.
    #[arg(long, value_name = "PPM", default_value_t = 0.0, requires = "natnet")]
    pub natnet_drift: f64,
    /// The share of frames, 0 to 0.5, in which one body is occluded, in runs of 6 frames.
    #[arg(long, value_name = "FRACTION", default_value_t = 0.0, requires = "natnet")]
    pub natnet_occlusion: f64,
    /// Each body's orientation noise: a turn of this SD about each axis, in rad.
    #[arg(long, value_name = "RAD", default_value_t = 0.0, requires = "natnet")]
    pub natnet_noise: f64,
    /// Motive goes away (sends and answers nothing) this many seconds after it started.
    #[arg(long, value_name = "S", requires = "natnet")]
    pub natnet_stop_after: Option<f64>,
    /// Write the plant's true and measured angles at every IMU period to this CSV
    /// (`time_s,live,<joint>_true_rad,<joint>_measured_rad,...`): the sensors' own error,
    /// known.
    #[arg(long, value_name = "FILE")]
    pub plant_log: Option<PathBuf>,
}

fn parse_natnet_version(s: &str) -> Result<natnet::Version, String> {
    let (major, minor) = s.split_once('.').ok_or("expected MAJOR.MINOR, e.g. 4.1")?;
    let version = natnet::Version::new(
        major.parse().map_err(|_| "expected MAJOR.MINOR, e.g. 4.1")?,
        minor.parse().map_err(|_| "expected MAJOR.MINOR, e.g. 4.1")?,
        0,
        0,
    );
    // Not 4.0: OptiTrack's Python sample reads 4.1's precision timestamps in 4.0 frames too,
    // where the SDK's notes put them in 4.1 only; which one Motive 3.0 sends is unconfirmed.
    match (version.major, version.minor) {
        (3, 0 | 1) | (4, 1) => Ok(version),
        _ => Err("the emulator streams NatNet 3.0, 3.1 or 4.1".into()),
    }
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

#[cfg(test)]
mod tests {
    #[test]
    fn clap_definition_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }

    #[test]
    fn a_stroke_is_three_finite_numbers_with_a_positive_period() {
        let s = super::parse_stroke("0.3, 0.15,5").unwrap();
        assert_eq!((s.abad_rad, s.fe_rad, s.period_s), (0.3, 0.15, 5.0));
        for bad in ["0.3,0.15", "0.3,0.15,0", "0.3,nan,5", "a,b,c", "1,2,3,4"] {
            assert!(super::parse_stroke(bad).is_err(), "{bad}");
        }
    }
}
