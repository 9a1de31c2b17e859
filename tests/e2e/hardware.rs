//! An experiment with `backend.kind = "hardware"` against `softtrack emulate`, over
//! pseudo-terminals and in real time, as a user without a rig would run it.

use crate::util::{Emulated, Run, TempDir, run_experiment};

/// q1 shortened to 8 s so that CI pays 8 s of real time, not 30 s per trial. The missed-cycle
/// limit is raised because this shared VM stalls the emulator's thread for 40 to 60 ms a few
/// times a second (measured with a plain reader on the emulator's port), and each stall makes
/// the host skip the frames that arrive together after it.
pub(crate) const SHORT: [&str; 6] = [
    "repetitions=1",
    "trial.max_missed_cycles=400",
    "trial.duration_s=8",
    "trial.steady_state_window.start_s=6",
    "joints.abad.trajectory.move_s=5",
    "joints.abad.trajectory.target_rad=0.3",
];

/// How far the rig's mean PWM over the window may be from the plant's, in points. The
/// window starts 1 s after the 5 s move, so it still sees the end of the transient, and a
/// loaded CI machine makes the rig's loop skip samples, which changes that transient: 2 points
/// apart on an idle machine, 5 seen under a full test run with a fuzzer beside it. The full
/// 30 s q1 on the emulated rig agrees within 1 point (issue 3's note).
pub(crate) const PU_TOLERANCE: f64 = 8.0;

#[test]
fn q1_on_the_emulated_rig_agrees_with_the_plant() {
    let tmp = TempDir::new("hardware");
    let plant = run_experiment("q1.toml", &SHORT, &tmp);
    let emulator = Emulated::start("q1.toml", &SHORT, &[]);
    let mut sets: Vec<String> = SHORT.iter().map(|s| s.to_string()).collect();
    sets.extend(emulator.host_sets());
    // A generous silence limit: the other tests of this binary may load both cores and
    // starve the emulator's thread for longer than the 100 ms default.
    sets.push("backend.hardware.imu.silence_ms=1000".into());
    let rig = run_experiment("q1.toml", &sets, &tmp);
    assert_eq!(rig.summary()["cases"][0]["completed"], 1, "{}", rig.stderr());
    // The input that holds the arm at the target is physics, the same on both; the loop on
    // the rig has one period more delay (sensor to host to board), so its error is larger
    // but of the same order. Tolerances: PU_TOLERANCE points of PWM, 20 mrad of error.
    let u = |r: &Run| r.metric("q1", "abad", "u_mean_percent");
    assert!((u(&rig) - u(&plant)).abs() < PU_TOLERANCE, "mean u: rig {} vs plant {}", u(&rig), u(&plant));
    let e = rig.metric("q1", "abad", "mean_error_rad");
    assert!(e.abs() < 0.02, "rig steady-state mean error {e} rad");
    // The MCAP of the rig's trial reads like any other.
    let bytes = std::fs::read(rig.dir.join("trials/q1-001.mcap")).unwrap();
    let count = |topic: &str| {
        mcap::MessageStream::new(&bytes).unwrap().filter(|m| m.as_ref().unwrap().channel.topic == topic).count()
    };
    assert_eq!(count("/joint_states"), 800);
    // Each cycle's wall-clock timing is logged on a rig, and only there.
    assert_eq!(count("/softtrack/loop"), 800);
    let plant_mcap = std::fs::read(plant.dir.join("trials/q1-001.mcap")).unwrap();
    assert!(mcap::MessageStream::new(&plant_mcap).unwrap().all(|m| m.unwrap().channel.topic != "/softtrack/loop"));
    // The board was driven during the trial and left in the safe state after it.
    let live = emulator.event("board live", 0.0).expect("the board went live").0;
    emulator.event("board safe", live).expect("the board was left safe");
}

/// An Uno resets as its port opens and its bootloader swallows 1.6 s of bytes (the
/// emulator's default, as the board comes out of the box); the host waits for
/// StandardFirmata's version report before it sets a pin. q1 then tracks as on a board
/// without reset: mean PWM within 2 points, steady-state mean error within 1 mrad.
#[test]
fn q1_on_an_uno_that_resets_as_its_port_opens_tracks_as_on_one_that_does_not() {
    let tmp = TempDir::new("uno-reset");
    let run_on = |switches: &[&str]| {
        let emulator = Emulated::start("q1.toml", &SHORT, switches);
        let mut sets: Vec<String> = SHORT.iter().map(|s| s.to_string()).collect();
        sets.extend(emulator.host_sets());
        sets.push("backend.hardware.imu.silence_ms=1000".into());
        let rig = run_experiment("q1.toml", &sets, &tmp);
        assert_eq!(rig.summary()["cases"][0]["completed"], 1, "{}", rig.stderr());
        (rig, emulator)
    };
    let u = |r: &Run| r.metric("q1", "abad", "u_mean_percent");
    let e = |r: &Run| r.metric("q1", "abad", "mean_error_rad");
    // Both runs are real time against emulators on the same cores: a machine loaded by the
    // rest of the suite can disturb one (in a clean-clone CI run here, 3.57 mrad of mean error
    // against 1.69; alone, four runs differed by at most 0.25 mrad). A pair out of tolerance is
    // run again, at most twice: a board whose reset breaks the tracking fails all three.
    for attempt in 1..=3 {
        let (resetting, emulator) = run_on(&[]);
        let at = |what: &str| emulator.event(what, 0.0).unwrap_or_else(|| panic!("no `{what}`: {}", emulator.log())).0;
        let (opened, started, live) = (at("board port opened"), at("board firmware started"), at("board live"));
        assert!((started - opened - 1.6).abs() < 0.1, "boot from {opened} to {started}");
        assert!(live >= started, "PWM at {live} before the firmware started at {started}: {}", emulator.log());
        let (steady, _e) = run_on(&["--board-boot", "0"]);
        let (du, de) = ((u(&resetting) - u(&steady)).abs(), (e(&resetting) - e(&steady)).abs());
        eprintln!(
            "attempt {attempt}, uno reset: mean u {:.3} vs {:.3} %, mean error {:.6} vs {:.6} rad",
            u(&resetting),
            u(&steady),
            e(&resetting),
            e(&steady)
        );
        if du < 2.0 && de < 1e-3 {
            return;
        }
        assert!(attempt < 3, "three pairs in a row differ: mean u by {du} %, mean error by {de} rad");
    }
}

/// A WT901 as it comes out of the box (9600 baud, 10 Hz, no quaternion): the rig is refused
/// before any port of the board is opened, with the baud, the outputs, the rate and the keys
/// that fix them; with those keys, the same run works.
#[test]
fn a_factory_wt901_is_refused_with_the_keys_that_set_it_up_and_works_with_them() {
    let tmp = TempDir::new("factory-imu");
    let sets = ["repetitions=1", "trial.duration_s=2", "trial.steady_state_window.start_s=1"];
    let host = |emulator: &Emulated, extra: &[&str]| {
        let mut all: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        all.extend(emulator.host_sets());
        all.push("backend.hardware.imu.silence_ms=1000".into());
        all.extend(extra.iter().map(|s| s.to_string()));
        all
    };
    let emulator = Emulated::start("q1.toml", &sets, &["--imu-factory"]);
    let out = crate::util::experiment_command("q1.toml", &host(&emulator, &[]), &tmp).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(5), "{stderr}");
    let fix = [
        "backend.hardware.imu.baud=9600",
        r#"backend.hardware.imu.configure={ rate_hz = 100, outputs = ["quaternion", "angle"], baud = 115200, save = true }"#,
    ];
    assert!(
        stderr.contains(
            "no valid WitMotion frame at 115200 baud (",
        ) && stderr.contains(
            "the sensor speaks 9600 baud, and sends acceleration, angular velocity, angle and magnetic field at 10 Hz, \
             but no quaternion. Set:\n    imu.baud = 9600\n    imu.configure = { rate_hz = 100, outputs = [\"quaternion\", \"angle\"], baud = 115200, save = true }"
        ),
        "{stderr}"
    );
    assert!(
        emulator.event_now("board port opened", 0.0).is_none(),
        "the board was not even opened: {}",
        emulator.log()
    );
    drop(emulator);
    // The keys it gave, on a fresh factory sensor.
    let emulator = Emulated::start("q1.toml", &sets, &["--imu-factory"]);
    let run = run_experiment("q1.toml", &host(&emulator, &fix), &tmp);
    assert_eq!(run.summary()["cases"][0]["completed"], 1, "{}", run.stderr());
    // Set up at 50 Hz instead, the sensor would pace the loop at half its rate: refused.
    let emulator = Emulated::start("q1.toml", &sets, &["--imu-factory"]);
    let slow = [fix[0], &fix[1].replace("rate_hz = 100", "rate_hz = 50")];
    let out = crate::util::experiment_command("q1.toml", &host(&emulator, &slow), &tmp).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(5), "{stderr}");
    assert!(stderr.contains("far from trial.rate_hz = 100, and it paces the loop"), "{stderr}");
}

/// The paper's rig has two IMUs and one microcontroller per actuator. Here AB/AD's pump and
/// valve are on the second board (line protocol) and F/E's on the first (Firmata), and a
/// second IMU, turned 0.7 rad about the arm against the first, cross-checks every reading.
#[test]
fn q1_on_two_boards_with_a_second_imu_agrees_with_the_plant() {
    let tmp = TempDir::new("two-boards");
    let layout = [
        "backend.hardware.board.pumps=[9]",
        "backend.hardware.board.valves=[{ pin = 7 }]",
        "backend.hardware.second_board.protocol=line",
        "backend.hardware.second_board.pumps=[0]",
        "backend.hardware.second_board.valves=[{ pin = 0 }]",
        "backend.hardware.joints.abad.pump=1",
        "backend.hardware.joints.fe.pump=0",
    ];
    let plant = run_experiment("q1.toml", &SHORT, &tmp);
    let mut emulator_sets = vec![
        "backend.kind=hardware",
        "backend.hardware.imu.port=-",
        "backend.hardware.second_imu.port=-",
        "backend.hardware.board.port=-",
        "backend.hardware.second_board.port=-",
    ];
    emulator_sets.extend(layout.iter().chain(&SHORT));
    let emulator = Emulated::start("q1.toml", &emulator_sets, &[]);
    let tables: Vec<&str> = emulator.ports.iter().map(|(t, _)| t.as_str()).collect();
    assert_eq!(tables, ["imu", "second_imu", "board", "second_board"]);
    let ports = emulator.host_sets();
    let mut sets = vec![ports[0].clone()];
    sets.push("backend.hardware.imu.silence_ms=1000".into());
    sets.push("backend.hardware.second_imu.silence_ms=1000".into());
    sets.extend(layout.iter().chain(&SHORT).map(|s| s.to_string()));
    sets.extend(ports[1..].iter().cloned());
    let rig = run_experiment("q1.toml", &sets, &tmp);
    let u = |r: &Run| r.metric("q1", "abad", "u_mean_percent");
    assert!((u(&rig) - u(&plant)).abs() < PU_TOLERANCE, "mean u: rig {} vs plant {}", u(&rig), u(&plant));
    let e = rig.metric("q1", "abad", "mean_error_rad");
    assert!(e.abs() < 0.02, "rig steady-state mean error {e} rad");
}

/// `softtrack probe` on the emulated rig with a factory sensor: it names the sensor's baud,
/// rate and outputs (read back from its registers too) and the board's firmware, version and
/// PWM pins, and prints a `[backend.hardware]` that `softtrack check` accepts.
#[test]
fn probe_names_the_parts_of_the_emulated_rig_and_its_table_passes_check() {
    let tmp = TempDir::new("probe");
    let emulator = Emulated::start("q1.toml", &[] as &[&str], &["--imu-factory"]);
    let port = |table: &str| emulator.ports.iter().find(|(t, _)| t == table).unwrap().1.clone();
    let (imu, board) = (port("imu"), port("board"));
    let out = crate::util::softtrack().args(["probe", &imu, &board]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        stdout.contains(&format!(
            "{imu}: a WitMotion sensor at 9600 baud, sending acceleration, angular velocity, angle and magnetic field \
             at 10 Hz; its registers: outputs acceleration, angular velocity, angle, magnetic field (RSW 0x001e), \
             rate 10 Hz, baud 9600"
        )),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!(
            "{board}: a Firmata board at 57600 baud: StandardFirmata.ino 2.5, Firmata protocol 2.5; PWM on pins 3, 5, 6, 9, 10, 11"
        )),
        "{stdout}"
    );
    let table = &stdout[stdout.find("[backend]").expect("a table")..];
    assert!(table.contains(&format!(
        "imu = {{ port = \"{imu}\", baud = 9600, configure = {{ rate_hz = 100, outputs = [\"quaternion\", \"angle\"], baud = 115200, save = true }} }}"
    )), "{table}");
    assert!(table.contains("pumps = [9, 10], valves = [{ pin = 7 }, { pin = 8 }]"), "{table}");
    let file = tmp.path().join("rig.toml");
    let q1 = crate::util::root().join("experiments/q1.toml");
    std::fs::write(&file, format!("extends = {:?}\n{table}", q1.display().to_string())).unwrap();
    let check = crate::util::softtrack().arg("check").arg(&file).output().unwrap();
    assert!(
        check.status.success(),
        "{}{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
    // Nothing was driven.
    assert!(emulator.event_now("board live", 0.0).is_none(), "{}", emulator.log());
}
