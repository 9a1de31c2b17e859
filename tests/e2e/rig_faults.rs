//! One test per fault the safety supervisor handles, each against `softtrack emulate` over
//! pseudo-terminals: the fault is injected on the emulated rig, and each test asserts that
//! every pump at 0 % and every valve vented reached the emulated board within the deadline,
//! that the fault is on the trial's `/events`, that the MCAP reads, and the exit code.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use softtrack::running::exit::Exit;
use softtrack_api::{Backend, BackendError, Command, Sample};

use crate::util::{Emulated, Run, TempDir, events, experiment_command, finished, root, run_experiment_with_exit};

/// One 4 s q1 trial whose AB/AD move lasts 3 s: the board is live when the fault comes 1 s in
/// (the emulator counts fault times from the board's first command).
const TRIAL: [&str; 6] = [
    "repetitions=1",
    "trial.duration_s=4",
    "trial.steady_state_window.start_s=3",
    "joints.abad.trajectory.move_s=3",
    "joints.abad.trajectory.target_rad=0.3",
    "trial.max_missed_cycles=400",
];

/// The host's sets for a run on `emulator` with `sets`. `backend.kind` comes first, since
/// changing the kind replaces the table. A silence limit of 1 s keeps a CI machine that
/// starves a thread from looking like a silent sensor; the stall test sets its own.
fn host_sets(emulator: &Emulated, sets: &[&str]) -> Vec<String> {
    let ports = emulator.host_sets();
    let mut all = vec![ports[0].clone(), "backend.hardware.imu.silence_ms=1000".into()];
    all.extend(TRIAL.iter().chain(sets).map(|s| s.to_string()));
    // The emulator's ports last, over any placeholder port in `sets`.
    all.extend(ports[1..].iter().cloned());
    all
}

/// The emulated rig of q1 with `sets` (the emulator reads the board protocol from the same
/// file; its ports are its own) and the emulator's `switches`.
fn emulate(switches: &[&str], sets: &[&str]) -> Emulated {
    let mut emulator_sets =
        vec!["backend.kind=hardware", "backend.hardware.imu.port=-", "backend.hardware.board.port=-"];
    emulator_sets.extend(TRIAL.iter().chain(sets));
    Emulated::start("q1.toml", &emulator_sets, switches)
}

/// From a fault's detection to the safe state at the board: one loop period for the host to
/// act, one emulator period for the board to read it, and scheduling slack on a loaded
/// 2-core CI machine. On an idle machine it is one to two periods.
const DEADLINE_S: f64 = 0.25;

/// A run of q1 on the emulated rig with one fault switched on.
struct FaultRun {
    emulator: Emulated,
    run: Run,
    _tmp: TempDir,
}

impl FaultRun {
    /// `switch` is the emulator's fault flag, at 1 s; `sets` are applied to both sides.
    fn new(name: &str, switch: &str, sets: &[&str]) -> FaultRun {
        let tmp = TempDir::new(&format!("fault-{name}"));
        let emulator = emulate(&[switch, "1"], sets);
        let run = run_experiment_with_exit("q1.toml", &host_sets(&emulator, sets), &tmp);
        FaultRun { emulator, run, _tmp: tmp }
    }

    fn exit(&self) -> Option<i32> {
        self.run.output.status.code()
    }

    /// Emulator seconds from the fault's start to the first safe state after it.
    fn fault_to_safe_s(&self, fault: &str) -> f64 {
        let log = || format!("emulator:\n{}host:\n{}", self.emulator.log(), self.run.stderr());
        let (at, _) = self.emulator.event(&format!("fault {fault}"), 0.0).unwrap_or_else(|| panic!("{}", log()));
        let (safe, _) = self.emulator.event("board safe", at).unwrap_or_else(|| panic!("never safe: {}", log()));
        // And it stayed safe: no trial drove the board again after the fault.
        assert!(self.emulator.event_now("board live", safe).is_none(), "{}", log());
        eprintln!("{fault}: {:.3} s from the fault to the safe state at the board", safe - at);
        safe - at
    }

    /// The (kind, message) events of trial `n` (1-based).
    fn events(&self, n: u32) -> Vec<(String, String)> {
        events(&self.run.dir.join(format!("trials/q1-{n:03}.mcap")))
    }

    fn statuses(&self) -> Vec<String> {
        let s = self.run.summary();
        s["trials"].as_array().unwrap().iter().map(|t| t["status"].as_str().unwrap().to_string()).collect()
    }
}

/// The events of an aborted trial: its start, then the fault, whose message says `what`.
fn assert_aborted_by(events: &[(String, String)], kind: &str, what: &str) {
    assert_eq!(events.len(), 2, "{events:?}");
    assert_eq!(events[0].0, "start");
    assert_eq!(events[1].0, kind, "{events:?}");
    assert!(events[1].1.contains(what), "{events:?}");
}

#[test]
fn a_stalled_imu_stream_vents_the_rig_within_the_silence_limit() {
    let f = FaultRun::new("stall", "--stall-after", &["backend.hardware.imu.silence_ms=300"]);
    assert_eq!(f.exit(), Some(Exit::TrialsAborted as i32), "{}", f.run.stderr());
    let took = f.fault_to_safe_s("stall");
    assert!(took <= 0.3 + DEADLINE_S, "stall to safe: {took} s");
    assert_aborted_by(&f.events(1), "sensor", "no valid IMU frame");
}

#[test]
fn a_frozen_imu_stream_vents_the_rig_after_max_repeats_frames() {
    let f = FaultRun::new("freeze", "--freeze-after", &[]);
    assert_eq!(f.exit(), Some(Exit::TrialsAborted as i32), "{}", f.run.stderr());
    // 50 repeats (the default imu.max_repeats) of a 100 Hz frame, and the first frozen one.
    let took = f.fault_to_safe_s("freeze");
    assert!(took <= 0.51 + DEADLINE_S, "freeze to safe: {took} s");
    assert_aborted_by(&f.events(1), "sensor", "have not changed");
}

#[test]
fn an_implausible_quaternion_vents_the_rig_at_once() {
    let f = FaultRun::new("implausible", "--implausible-after", &[]);
    assert_eq!(f.exit(), Some(Exit::TrialsAborted as i32), "{}", f.run.stderr());
    let took = f.fault_to_safe_s("implausible");
    assert!(took <= DEADLINE_S, "implausible to safe: {took} s");
    assert_aborted_by(&f.events(1), "sensor", "not a rotation");
}

/// A slipped strap reads 1.5 rad more AB/AD: outside the range plus margin. The arm never
/// reads as back at the start, so the next trial does not start and the run stops.
#[test]
fn an_angle_past_the_range_vents_the_rig_and_latches_until_the_arm_is_back() {
    let f = FaultRun::new("slip", "--slip-after", &["repetitions=3", "backend.hardware.start_check.timeout_s=1"]);
    assert_eq!(f.exit(), Some(Exit::RigNotReady as i32), "{}", f.run.stderr());
    let took = f.fault_to_safe_s("slip");
    assert!(took <= DEADLINE_S, "slip to safe: {took} s");
    assert_aborted_by(&f.events(1), "out_of_range", "outside");
    assert_aborted_by(&f.events(2), "not_ready", "did not come back");
    assert_eq!(f.statuses(), ["aborted", "aborted", "skipped"]);
}

/// With a second IMU on the arm, a strap that slips is caught by the two disagreeing, before
/// the angle need leave its range.
#[test]
fn a_second_imu_that_disagrees_vents_the_rig_at_once() {
    let f = FaultRun::new(
        "disagree",
        "--slip-after",
        &["backend.hardware.second_imu.port=-", "backend.hardware.second_imu.silence_ms=1000"],
    );
    assert_eq!(f.exit(), Some(Exit::TrialsAborted as i32), "{}", f.run.stderr());
    let took = f.fault_to_safe_s("slip");
    assert!(took <= DEADLINE_S, "slip to safe: {took} s");
    assert_aborted_by(&f.events(1), "sensor", "the two IMUs disagree");
}

/// An unplugged IMU: the host's reads fail (EIO on a pseudo-terminal whose other end closed).
#[test]
fn a_lost_imu_port_vents_the_rig_and_stops_the_run() {
    let f = FaultRun::new("disconnect", "--disconnect-after", &["repetitions=2"]);
    assert_eq!(f.exit(), Some(Exit::RigNotReady as i32), "{}", f.run.stderr());
    let took = f.fault_to_safe_s("disconnect");
    assert!(took <= DEADLINE_S, "disconnect to safe: {took} s");
    assert_aborted_by(&f.events(1), "sensor", "IMU link");
    assert_aborted_by(&f.events(2), "not_ready", "IMU link");
}

/// An unplugged board cannot hear the safe state; a board running the line protocol vents
/// by itself when the host's lines stop for its watchdog time (200 ms by default).
#[test]
fn a_lost_board_port_is_vented_by_the_line_protocol_watchdog() {
    let f = FaultRun::new("board", "--board-disconnect-after", &["backend.hardware.board.protocol=line"]);
    assert_eq!(f.exit(), Some(Exit::TrialsAborted as i32), "{}", f.run.stderr());
    let took = f.fault_to_safe_s("board-disconnect");
    assert!(took <= 0.2 + DEADLINE_S, "board disconnect to safe: {took} s");
    assert_aborted_by(&f.events(1), "actuator", "");
}

/// What the supervisor cannot do: StandardFirmata has no watchdog, so a Firmata board that
/// loses its host keeps its last outputs. This is why docs/src/safety.md asks for a relief valve and
/// a board-side watchdog (the line protocol) before the rig is single-fault safe.
#[test]
fn a_lost_firmata_board_keeps_its_outputs_which_is_why_the_line_protocol_exists() {
    let f = FaultRun::new("firmata-board", "--board-disconnect-after", &[]);
    assert_eq!(f.exit(), Some(Exit::TrialsAborted as i32), "{}", f.run.stderr());
    let (at, _) = f.emulator.event("fault board-disconnect", 0.0).expect("the fault started");
    std::thread::sleep(Duration::from_millis(500));
    assert!(f.emulator.event_now("board safe", at).is_none(), "{}", f.emulator.log());
    assert_aborted_by(&f.events(1), "actuator", "");
}

#[test]
fn ctrl_c_on_the_rig_vents_it_at_once_and_exits_130() {
    let tmp = TempDir::new("fault-sigint");
    let emulator = Emulated::start("q1.toml", &TRIAL, &[]);
    let sets = host_sets(&emulator, &["repetitions=2"]);
    let child = experiment_command("q1.toml", &sets, &tmp)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (live, _) = emulator.event("board live", 0.0).expect("the trial started");
    std::thread::sleep(Duration::from_millis(500));
    let sent = Instant::now();
    assert!(std::process::Command::new("kill").arg("-INT").arg(child.id().to_string()).status().unwrap().success());
    let run = finished(child.wait_with_output().unwrap());
    assert_eq!(run.output.status.code(), Some(Exit::Interrupted as i32), "{}", run.stderr());
    // Measured on the test's clock, from the signal to reading the emulator's line: an
    // upper bound.
    let (_, seen) = emulator.event("board safe", live).expect("the board was vented");
    let took = seen.saturating_duration_since(sent).as_secs_f64();
    eprintln!("SIGINT: at most {took:.3} s from the signal to the safe state at the board");
    assert!(took <= DEADLINE_S, "SIGINT to safe: {took} s");
    assert_aborted_by(&events(&run.dir.join("trials/q1-001.mcap")), "interrupted", "Ctrl-C");
}

/// A backend that panics in its `n`-th write: a driver bug. The panic cannot be injected
/// into the binary from outside, so this test runs the library's `run_on` in-process on the
/// real hardware backend to the emulator, and checks the exit code the binary would give.
struct PanicsAt {
    inner: Box<dyn Backend + Send>,
    writes: usize,
    at: usize,
    panicked: Arc<Mutex<Option<Instant>>>,
}

impl Backend for PanicsAt {
    fn reset(&mut self, initial: &[f64], seed: u64) -> Result<(), BackendError> {
        self.inner.reset(initial, seed)
    }
    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        self.inner.read(sample)
    }
    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        self.writes += 1;
        if self.writes == self.at {
            *self.panicked.lock().unwrap() = Some(Instant::now());
            panic!("driver bug in write {}", self.at);
        }
        self.inner.write(command)
    }
    fn safe_stop(&mut self) -> Result<(), BackendError> {
        self.inner.safe_stop()
    }
    fn is_real_time(&self) -> bool {
        self.inner.is_real_time()
    }
}

#[test]
fn a_panic_in_the_loop_vents_the_rig_and_the_run_goes_on() {
    let tmp = TempDir::new("fault-panic");
    let emulator = Emulated::start("q1.toml", &TRIAL, &[]);
    let sets = host_sets(&emulator, &["repetitions=2"]);
    let plan = softtrack::experiment::config::load(&root().join("experiments/q1.toml"), &sets).unwrap();
    let rig = softtrack::trial::backends::rig_config(&plan)
        .unwrap()
        .open(&plan.cases[0].robot, 1.0 / plan.cases[0].period_s)
        .unwrap();
    let panicked = Arc::new(Mutex::new(None));
    let backend = PanicsAt { inner: rig, writes: 0, at: 100, panicked: panicked.clone() };
    let opts = softtrack::running::run::RunOptions::new(tmp.path());
    let provenance = softtrack::records::provenance::Provenance::now();
    let out = softtrack::running::run::run_on(plan, Some(Box::new(backend)), &opts, &provenance).unwrap();
    assert_eq!(Exit::of(&out), Exit::TrialsAborted);
    let at = panicked.lock().unwrap().expect("the backend panicked");
    let (live, _) = emulator.event("board live", 0.0).unwrap();
    let (_, seen) = emulator.event("board safe", live).expect("the board was vented");
    let took = seen.saturating_duration_since(at).as_secs_f64();
    eprintln!("panic: at most {took:.3} s from the panic to the safe state at the board");
    assert!(took <= DEADLINE_S, "panic to safe: {took} s");
    assert_aborted_by(&events(&out.run_dir.join("trials/q1-001.mcap")), "panic", "driver bug");
    // The panic latched like any fault: the second trial started once the arm was back, and
    // completed.
    let statuses: Vec<&str> = out.outcomes().unwrap().iter().map(|o| o.status.as_str()).collect();
    assert_eq!(statuses, ["aborted", "completed"]);
}

/// A line-protocol board whose replies stop (it still obeys): the host counts it gone once a
/// heartbeat has gone unanswered for `watchdog_ms`, an actuator fault, and vents it.
#[test]
fn a_line_board_that_stops_acking_is_an_actuator_fault_within_its_watchdog_time() {
    let f = FaultRun::new("board-mute", "--board-mute-after", &["backend.hardware.board.protocol=line"]);
    assert_eq!(f.exit(), Some(Exit::TrialsAborted as i32), "{}", f.run.stderr());
    let took = f.fault_to_safe_s("board-mute");
    assert!(took <= 0.2 + DEADLINE_S, "replies stopped to safe: {took} s");
    assert_aborted_by(&f.events(1), "actuator", "the board stopped answering: heartbeat");
}

/// The rig could not be brought up: exit 5, the reason on stderr, no run folder, and the
/// emulated board never driven.
fn refused_at_connect(name: &str, switches: &[&str], sets: &[&str]) -> String {
    let tmp = TempDir::new(name);
    let emulator = emulate(switches, sets);
    let out = experiment_command("q1.toml", &host_sets(&emulator, sets), &tmp).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(Exit::RigNotReady as i32), "{stderr}");
    assert!(std::fs::read_dir(tmp.path()).unwrap().next().is_none(), "no run folder");
    assert!(emulator.event_now("board live", 0.0).is_none(), "{}", emulator.log());
    stderr
}

#[test]
fn a_board_that_answers_nothing_is_refused_naming_its_port_and_what_was_expected() {
    let stderr = refused_at_connect("board-silent", &["--board-silent"], &["backend.hardware.board.handshake_ms=1000"]);
    assert!(
        stderr.contains(": no answer in 1.0 s; expected StandardFirmata (Firmata protocol 2.x) to report its version"),
        "{stderr}"
    );
    assert!(
        stderr.starts_with("error: cannot open the rig\n  caused by: cannot open backend: board /dev/pts/"),
        "{stderr}"
    );
}

#[test]
fn a_pump_on_a_pin_without_pwm_is_refused_with_the_pins_that_have_it() {
    let stderr = refused_at_connect("pin-without-pwm", &[], &["backend.hardware.board.pumps=[9, 8]"]);
    assert!(
        stderr.contains(": pump pin 8 cannot do PWM: pin 8 supports INPUT, PULLUP, OUTPUT, SERVO; this board does PWM on pins 3, 5, 6, 9, 10, 11"),
        "{stderr}"
    );
}
