//! Robots other than the shoulder: joints are data. A robot of made-up joints runs on the
//! linear plant, each joint exactly as it runs alone; a robot of 16 joints runs and its log,
//! CSV, tables and plots hold all 16; a plugin built for ABI 1 is refused for any joints but
//! the shoulder's (plugins of ABI 2 on other robots: plugin.rs).

use crate::util::{TempDir, root, run_experiment, softtrack};

/// gripper.toml as its header (everything before the first joint, without its coupling) and
/// its joint tables.
pub(crate) fn gripper() -> (String, Vec<(String, String)>) {
    let text = std::fs::read_to_string(root().join("experiments/examples/gripper.toml")).unwrap();
    let mut parts = text.split("\n[joints.");
    let header = parts.next().unwrap();
    let (before, after) = header.split_once("\n[backend.plant]\n").expect("the gripper's coupling");
    let header = format!("{before}\n{}", after.split_once("\n\n").map_or("", |(_, rest)| rest));
    let joints = parts
        .map(|p| {
            let name = p.split(']').next().unwrap().to_string();
            (name, format!("\n[joints.{p}"))
        })
        .collect();
    (header, joints)
}

/// The trial log of repetition 1 of `run`'s only case.
fn first_log(run: &crate::util::Run) -> softtrack::records::logs::TrialLog {
    let trials = std::fs::read_dir(run.dir.join("trials")).unwrap();
    let mut logs: Vec<_> = trials.map(|e| e.unwrap().path()).collect();
    logs.sort();
    softtrack::records::logs::read(&logs[0]).unwrap()
}

#[test]
fn three_made_up_joints_each_run_bit_for_bit_as_that_joint_alone() {
    let tmp = TempDir::new("robots-alone");
    let (header, joints) = gripper();
    assert_eq!(joints.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(), ["thumb", "index", "middle"]);
    let all_file = tmp.path().join("all.toml");
    std::fs::write(&all_file, format!("{header}{}", joints.iter().map(|(_, t)| t.as_str()).collect::<String>()))
        .unwrap();
    let all = first_log(&run_experiment(all_file.to_str().unwrap(), &["repetitions=1"], &tmp));
    assert_eq!(all.joints, ["thumb", "index", "middle"], "the file's order");
    for (j, (name, table)) in joints.iter().enumerate() {
        let file = tmp.path().join(format!("{name}.toml"));
        std::fs::write(&file, format!("{header}{table}")).unwrap();
        let alone = first_log(&run_experiment(file.to_str().unwrap(), &["repetitions=1"], &tmp));
        assert_eq!(alone.joints, [name.as_str()]);
        assert_eq!(alone.trace.time_s.len(), all.trace.time_s.len());
        for (k, cycle) in alone.trace.cycles.iter().enumerate() {
            let theirs = &all.trace.cycles[k * 3 + j];
            let bits = |c: &softtrack::trial::session::JointCycle| {
                [c.measured, c.output.u, c.reference.angle, c.true_angle.unwrap_or(f64::NAN)].map(f64::to_bits)
            };
            assert_eq!(bits(cycle), bits(theirs), "{name} at cycle {k}");
        }
    }
}

#[test]
fn sixteen_joints_run_and_their_log_csv_tables_and_plots_hold_all_sixteen() {
    let tmp = TempDir::new("robots-16");
    let mut text = String::from(
        "name = \"arm16\"\nseed = 5\nrepetitions = 1\n[trial]\nrate_hz = 100.0\nduration_s = 3.0\n\
         steady_state_window = { start_s = 2.0 }\n[backend]\nkind = \"plant\"\npreset = \"linear\"\n",
    );
    let names: Vec<String> = (1..=16).map(|j| format!("chamber_{j:02}")).collect();
    for (j, name) in names.iter().enumerate() {
        text += &format!(
            "[joints.{name}]\ngamma0 = 0.0005725\ngamma1 = 0.05725\ngamma2 = 0.044\nmin_rad = 0.1745\nmax_rad = 1.3963\n\
             pwm_min = 0.0\npwm_max = 100.0\ninitial_rad = 0.2\nabort_margin_rad = 0.05\n\
             controller = {{ kind = \"gpi\", xi = 0.9, wn_rad_per_s = 6.1 }}\n\
             trajectory = {{ kind = \"quintic\", target_rad = {:.2}, move_s = 2.0 }}\n",
            0.22 + 0.01 * j as f64
        );
    }
    let file = tmp.path().join("arm16.toml");
    std::fs::write(&file, text).unwrap();
    let run = run_experiment(file.to_str().unwrap(), &[] as &[&str], &tmp);
    let log = first_log(&run);
    assert_eq!(log.joints, names);
    assert_eq!(log.trace.cycles.len(), 300 * 16);
    // The tables: a row per joint, in the file's order.
    let summary = run.summary();
    let tabled: Vec<&String> = summary["cases"][0]["joints"].as_object().unwrap().keys().collect();
    assert_eq!(tabled.len(), 16);
    let md = std::fs::read_to_string(run.dir.join("summary.md")).unwrap();
    let at: Vec<usize> =
        names.iter().map(|n| md.find(&format!(" {n} ")).unwrap_or_else(|| panic!("{n}: {md}"))).collect();
    assert!(at.windows(2).all(|w| w[0] < w[1]), "rows in the file's order: {md}");
    // The CSV: time and nine columns per joint.
    let out = softtrack().arg("export").arg(&run.dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let csv = std::fs::read_to_string(run.dir.join("csv/arm16-001.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    assert_eq!(header.len(), 1 + 16 * 9);
    for name in &names {
        assert!(header.contains(&format!("{name}_angle_rad").as_str()), "{name}: {header:?}");
    }
    // The plot: a panel per joint, each titled by its name.
    let svg = std::fs::read_to_string(run.dir.join("plots/arm16.svg")).unwrap();
    for name in &names {
        assert!(svg.contains(name.as_str()), "{name} has no panel");
    }
}

#[test]
fn a_plugin_built_for_abi_1_is_refused_for_a_robot_that_is_not_the_shoulder() {
    let tmp = TempDir::new("robots-abi1");
    let (header, joints) = gripper();
    let Some(lib) = crate::plugin::abi1_plugin(tmp.path()) else { return };
    let header = header.replace(
        "[backend]\nkind = \"plant\"\npreset = \"linear\"\n",
        &format!("[backend]\nkind = \"plugin\"\npath = {:?}\n", lib.display().to_string()),
    );
    let file = tmp.path().join("gripper-plugin.toml");
    std::fs::write(&file, format!("{header}{}", joints.iter().map(|(_, t)| t.as_str()).collect::<String>())).unwrap();
    let out = softtrack().arg("check").arg(&file).output().unwrap();
    let line = header.lines().position(|l| l.starts_with("path = ")).unwrap() + 1;
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(
        String::from_utf8_lossy(&out.stderr),
        format!(
            "error: {}:{line}:8: backend.path = {:?}: cannot open backend: {} is built for plugin ABI 1, which carries \
             only the shoulder's joints [\"abad\", \"fe\"] in that order, not [\"thumb\", \"index\", \"middle\"]: \
             rebuild it against softtrack_plugin.h (ABI 2) for other joints\n",
            file.display(),
            lib.display().to_string(),
            lib.display()
        )
    );
}

/// A run written by softtrack before joints were data (commit b9e027a: a q5 of two short
/// trials, `tests/e2e/fixtures/run-before-joints-by-name`): its logs and journal still read.
/// `report` rebuilds its tables byte for byte, `export` writes each joint's columns by name,
/// and `resume`, after its second trial is taken back as a kill would leave it, runs that
/// trial again to the tables the old binary wrote.
#[test]
fn a_run_written_before_joints_by_name_still_reports_exports_and_resumes() {
    fn copy(from: &std::path::Path, to: &std::path::Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap() {
            let path = entry.unwrap().path();
            let into = to.join(path.file_name().unwrap());
            if path.is_dir() { copy(&path, &into) } else { std::fs::copy(&path, &into).map(drop).unwrap() }
        }
    }
    let fixture = root().join("tests/e2e/fixtures/run-before-joints-by-name");
    let tmp = TempDir::new("robots-old-run");
    copy(&fixture, tmp.path());
    let run = tmp.path().join("run");
    let ok = |args: &[&str]| {
        let out = softtrack().current_dir(tmp.path()).args(args).arg(&run).output().unwrap();
        assert!(out.status.success(), "softtrack {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    };
    let read = |name: &str| std::fs::read_to_string(run.join(name)).unwrap();
    let old = std::fs::read_to_string(fixture.join("run/summary.csv")).unwrap();
    ok(&["report"]);
    // Every column the old tables had, with the same values; the report may add columns
    // of metrics softtrack has learnt since (the sensor's error against the truth).
    let holds_the_old = |new: &str| {
        let table =
            |text: &str| text.lines().map(|l| l.split(',').map(String::from).collect::<Vec<_>>()).collect::<Vec<_>>();
        let (old_rows, new_rows) = (table(&old), table(new));
        assert_eq!(old_rows.len(), new_rows.len(), "{new}");
        let columns: Vec<usize> = old_rows[0]
            .iter()
            .map(|c| new_rows[0].iter().position(|n| n == c).unwrap_or_else(|| panic!("column {c} is gone: {new}")))
            .collect();
        for (o, n) in old_rows.iter().zip(&new_rows) {
            assert_eq!(*o, columns.iter().map(|&k| n[k].clone()).collect::<Vec<_>>(), "{new}");
        }
    };
    holds_the_old(&read("summary.csv"));
    ok(&["export"]);
    let csv = read("csv/q5-001.csv");
    let header = csv.lines().next().unwrap();
    assert!(header.starts_with("time_s,abad_reference_rad,") && header.contains(",fe_angle_rad,"), "{header}");
    assert_eq!(csv.lines().count(), 1 + 60);
    // Trial 2 taken back: its log gone, its journal ending at its start.
    std::fs::remove_file(run.join("trials/q5-002.mcap")).unwrap();
    let journal: String = read("journal.jsonl")
        .lines()
        .filter(|l| !l.contains("\"finished\",\"trial\":1,"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(run.join("journal.jsonl"), journal).unwrap();
    ok(&["resume", "--quiet"]);
    assert!(run.join("trials/q5-002.mcap").exists(), "trial 2 ran again");
    holds_the_old(&read("summary.csv"));
}

/// gripper-rig.toml with a line board per finger: thumb on `board`, index on `second_board`,
/// middle on `boards.palm`, each finger on its board's pump 0, valve 0 and channel 0.
const FINGERS_ON_THREE_BOARDS: [&str; 13] = [
    "repetitions=1",
    "backend.hardware.board.pumps=[0]",
    "backend.hardware.board.valves=[{ pin = 0 }]",
    "backend.hardware.second_board={ protocol = \"line\", port = \"-\", baud = 115200, pumps = [0], valves = [{ pin = 0 }] }",
    "backend.hardware.boards.palm={ protocol = \"line\", port = \"-\", baud = 115200, pumps = [0], valves = [{ pin = 0 }] }",
    "backend.hardware.joints.index.angle.board=\"second_board\"",
    "backend.hardware.joints.index.angle.channel=0",
    "backend.hardware.joints.middle.angle.board=\"boards.palm\"",
    "backend.hardware.joints.middle.angle.channel=0",
    "trial.max_missed_cycles=400",
    "trial.duration_s=5",
    "trial.steady_state_window.start_s=4",
    "backend.hardware.start_check.timeout_s=5",
];

/// gripper-imus.toml as the tests run it, each finger measured by the IMU on its tip: the
/// thumb against the palm's IMU (the palm sways), the index against gravity (its inner link
/// level, the IMU's heading wandering) and the middle against the index's IMU (a chain).
const FINGERS_ON_IMUS: [&str; 7] = [
    "repetitions=1",
    "backend.hardware.joints.index.angle.relative_to=\"gravity\"",
    "backend.hardware.joints.middle.angle.relative_to=\"imus.index\"",
    "trial.max_missed_cycles=400",
    "trial.duration_s=5",
    "trial.steady_state_window.start_s=4",
    "backend.hardware.start_check.timeout_s=5",
];

/// The emulated three-finger rig, with the emulator's fault `switches`, and a run on it.
fn fingers_on_the_rig(
    name: &str,
    switches: &[&str],
    sets: &[&str],
) -> (crate::util::Emulated, crate::util::Run, TempDir) {
    fingers_of("examples/gripper-rig.toml", &FINGERS_ON_THREE_BOARDS, name, switches, sets)
}

/// The emulated finger rig of `file` with the `base` sets and `sets`, with the emulator's
/// fault `switches`, and a run on it.
fn fingers_of(
    file: &str,
    base: &[&str],
    name: &str,
    switches: &[&str],
    sets: &[&str],
) -> (crate::util::Emulated, crate::util::Run, TempDir) {
    let tmp = TempDir::new(name);
    let mut all: Vec<&str> = base.to_vec();
    all.extend(sets);
    let emulator = crate::util::Emulated::start(file, &all, switches);
    let mut host: Vec<String> = all.iter().map(|s| s.to_string()).collect();
    host.extend(emulator.host_sets());
    let run = crate::util::run_experiment_with_exit(file, &host, &tmp);
    (emulator, run, tmp)
}

/// Three fingers, each on its pump, valve and bend sensor, on three line boards with no
/// IMU (the host's clock paces the loop): each tracks as the same fingers do on the plant,
/// within the sensor's resolution (about 2 mrad a count) and one cycle's more delay.
#[test]
fn a_three_finger_rig_of_analog_sensors_on_three_boards_tracks_as_the_plant_does() {
    let (emulator, rig, tmp) = fingers_on_the_rig("robots-rig", &[], &[]);
    assert_eq!(rig.output.status.code(), Some(0), "{}\nemulator:\n{}", rig.stderr(), emulator.log());
    tracks_as_on_the_plant(&rig, "gripper-rig", &FINGERS_ON_THREE_BOARDS, &tmp);
}

/// Three fingers, each measured by the IMU on its tip against another IMU or gravity, with
/// no IMU pacing (the host's clock paces, and each cycle takes every IMU's newest
/// orientation): each tracks as on the plant, though the palm's IMU sways by 0.3 rad and
/// every IMU's heading wanders by 0.5 rad, which a joint measured wrongly would show.
#[test]
fn a_three_finger_rig_of_one_imu_per_finger_tracks_as_the_plant_does() {
    let (emulator, rig, tmp) = fingers_of("examples/gripper-imus.toml", &FINGERS_ON_IMUS, "robots-imus", &[], &[]);
    assert_eq!(rig.output.status.code(), Some(0), "{}\nemulator:\n{}", rig.stderr(), emulator.log());
    let ports: Vec<&str> = emulator.ports.iter().map(|(table, _)| table.as_str()).collect();
    assert_eq!(ports, ["imus.index", "imus.middle", "imus.palm", "imus.thumb", "board"]);
    tracks_as_on_the_plant(&rig, "gripper-imus", &FINGERS_ON_IMUS, &tmp);
}

/// An IMU of one finger stops sending: every valve vents within its silence (100 ms) and a
/// cycle or two.
#[test]
fn a_finger_imu_that_stops_vents_every_valve() {
    let (emulator, run, _tmp) =
        fingers_of("examples/gripper-imus.toml", &FINGERS_ON_IMUS, "robots-imus-stall", &["--stall-after", "1"], &[]);
    assert_eq!(
        run.output.status.code(),
        Some(softtrack::running::exit::Exit::TrialsAborted as i32),
        "{}",
        run.stderr()
    );
    assert!(fault_to_safe_s(&emulator, "stall", &run) <= 0.1 + 0.25);
    let (kind, message) = fault_of(&run, "gripper-imus");
    assert_eq!(kind, "sensor");
    assert!(message.contains("imus.index: "), "{message}");
}

/// Each finger of `rig` (a run of experiment `name`) tracks as the same fingers do on the
/// plant, with the trial's `sets`, within the sensor's resolution and one cycle's more delay.
fn tracks_as_on_the_plant(rig: &crate::util::Run, name: &str, sets: &[&str], tmp: &TempDir) {
    // The same fingers on the plant, starting open as on the rig, without the palm's coupling,
    // which the emulator does not play.
    let mut plant_sets: Vec<&str> =
        sets.iter().copied().filter(|s| s.starts_with("trial.") || s.starts_with("rep")).collect();
    plant_sets.extend([
        "joints.thumb.initial_rad=0.0",
        "joints.index.initial_rad=0.0",
        "joints.middle.initial_rad=0.0",
    ]);
    plant_sets.extend(["backend.plant.coupling.index.thumb=0", "backend.plant.coupling.index.middle=0"]);
    plant_sets.push("backend.plant.coupling.middle.index=0");
    let plant = run_experiment("examples/gripper.toml", &plant_sets, tmp);
    for joint in ["thumb", "index", "middle"] {
        let (u_rig, u_plant) =
            (rig.metric(name, joint, "u_mean_percent"), plant.metric("gripper", joint, "u_mean_percent"));
        let rmse = rig.metric(name, joint, "rmse_rad");
        eprintln!(
            "{joint} on the rig: mean u {u_rig:.2} % (plant {u_plant:.2} %), steady-state RMSE {:.2} mrad",
            rmse * 1e3
        );
        assert!((u_rig - u_plant).abs() < crate::hardware::PU_TOLERANCE, "{joint}: mean u {u_rig} vs {u_plant}");
        assert!(rmse < 0.01, "{joint}: RMSE {rmse} rad");
    }
}

/// The emulator seconds from a fault's start to the safe state of every pump and valve of
/// every board, which must stay safe after it.
fn fault_to_safe_s(emulator: &crate::util::Emulated, fault: &str, run: &crate::util::Run) -> f64 {
    let log = || format!("emulator:\n{}host:\n{}", emulator.log(), run.stderr());
    let (at, _) = emulator.event(&format!("fault {fault}"), 0.0).unwrap_or_else(|| panic!("{}", log()));
    let (safe, _) = emulator.event("board safe", at).unwrap_or_else(|| panic!("never safe: {}", log()));
    assert!(emulator.event_now("board live", safe).is_none(), "{}", log());
    eprintln!("{fault} on the finger rig: {:.3} s from the fault to every valve of every board vented", safe - at);
    safe - at
}

/// The fault event of the first trial of experiment `name`: (kind, message).
fn fault_of(run: &crate::util::Run, name: &str) -> (String, String) {
    let events = crate::util::events(&run.dir.join(format!("trials/{name}-001.mcap")));
    assert_eq!(events.len(), 2, "{events:?}");
    events[1].clone()
}

#[test]
fn a_lost_finger_sensor_vents_every_valve_of_every_board() {
    let (emulator, run, _tmp) = fingers_on_the_rig("robots-rig-lost", &["--sensor-lost-after", "1"], &[]);
    assert_eq!(
        run.output.status.code(),
        Some(softtrack::running::exit::Exit::TrialsAborted as i32),
        "{}",
        run.stderr()
    );
    assert!(fault_to_safe_s(&emulator, "sensor-lost", &run) <= 0.25);
    let (kind, message) = fault_of(&run, "gripper-rig");
    assert_eq!(kind, "sensor");
    assert!(message.contains("analog channel 0 of board 0 reads 0, a rail"), "{message}");
}

#[test]
fn a_finger_past_its_range_vents_every_valve_of_every_board() {
    let (emulator, run, _tmp) = fingers_on_the_rig("robots-rig-slip", &["--slip-after", "1"], &[]);
    assert_eq!(
        run.output.status.code(),
        Some(softtrack::running::exit::Exit::TrialsAborted as i32),
        "{}",
        run.stderr()
    );
    assert!(fault_to_safe_s(&emulator, "slip", &run) <= 0.25);
    let (kind, message) = fault_of(&run, "gripper-rig");
    assert_eq!(kind, "out_of_range", "{message}");
    assert!(message.contains("thumb"), "{message}");
}

/// Every board unplugged: none hears the safe state, and each vents by its own watchdog.
#[test]
fn lost_boards_vent_by_their_own_watchdogs() {
    let (emulator, run, _tmp) = fingers_on_the_rig("robots-rig-boards", &["--board-disconnect-after", "1"], &[]);
    assert_eq!(
        run.output.status.code(),
        Some(softtrack::running::exit::Exit::TrialsAborted as i32),
        "{}",
        run.stderr()
    );
    assert!(fault_to_safe_s(&emulator, "board-disconnect", &run) <= 0.2 + 0.25);
    assert_eq!(fault_of(&run, "gripper-rig").0, "actuator");
}

/// The knee exosuit on a rig whose one IMU, strapped to the shank, gives the knee as its
/// pitch (the `axis` source), pacing the loop: the knee tracks as on the plant. Both start
/// where the vented knee rests, at 0 rad, where the rig calibrates.
#[test]
fn a_knee_on_one_euler_angle_of_the_pacing_imu_tracks_as_the_plant_does() {
    let tmp = TempDir::new("robots-knee-axis");
    let trial =
        ["repetitions=1", "trial.duration_s=5", "trial.steady_state_window.start_s=4", "joints.knee.initial_rad=0.0"];
    let mut sets: Vec<&str> = trial.to_vec();
    sets.extend([
        "backend.kind=hardware",
        "backend.hardware.imu.port=-",
        "backend.hardware.board={ protocol = \"line\", port = \"-\", baud = 115200, pumps = [0], valves = [{ pin = 0 }] }",
        "backend.hardware.joints.knee.angle={ kind = \"axis\", axis = \"pitch\", sign = -1 }",
    ]);
    let emulator = crate::util::Emulated::start("examples/knee.toml", &sets, &[]);
    let ports: Vec<&str> = emulator.ports.iter().map(|(table, _)| table.as_str()).collect();
    assert_eq!(ports, ["imu", "board"]);
    let mut host: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    host.extend(emulator.host_sets());
    let rig = crate::util::run_experiment_with_exit("examples/knee.toml", &host, &tmp);
    assert_eq!(rig.output.status.code(), Some(0), "{}\nemulator:\n{}", rig.stderr(), emulator.log());
    let plant = run_experiment("examples/knee.toml", &trial, &tmp);
    let (u_rig, u_plant) =
        (rig.metric("knee", "knee", "u_mean_percent"), plant.metric("knee", "knee", "u_mean_percent"));
    let (e_rig, e_plant) = (rig.metric("knee", "knee", "rmse_rad"), plant.metric("knee", "knee", "rmse_rad"));
    eprintln!(
        "knee on the rig: mean u {u_rig:.2} % (plant {u_plant:.2} %), RMSE {:.2} mrad (plant {:.2})",
        e_rig * 1e3,
        e_plant * 1e3
    );
    assert!((u_rig - u_plant).abs() < crate::hardware::PU_TOLERANCE, "mean u {u_rig} vs {u_plant}");
    assert!((e_rig - e_plant).abs() < 0.01, "RMSE {e_rig} vs {e_plant} rad");
}

/// The three-finger rig with the emulated Motive beside it (a `base` body and one per
/// finger, each turned about Motive's horizontal x axis by its joint): each finger's truth
/// from its own body, the thumb and the middle against the base's, the index against
/// gravity. Each finger's sensor error against that truth is a few mrad (the bend sensor's
/// resolution and the age of its reading), and no cycle lacks truth.
#[test]
fn fingers_with_a_motive_body_each_know_their_true_angles() {
    let tmp = TempDir::new("robots-mocap");
    let emulator = crate::util::Emulated::start(
        "examples/gripper-rig.toml",
        &FINGERS_ON_THREE_BOARDS,
        &["--natnet", "127.0.0.1:0"],
    );
    let at = emulator.ports.iter().find(|(table, _)| table == "natnet").expect("a natnet line").1.clone();
    let mut host: Vec<String> = FINGERS_ON_THREE_BOARDS.iter().map(|s| s.to_string()).collect();
    host.extend(emulator.host_sets());
    host.extend([
        "backend.hardware.truth.kind=\"natnet\"".to_string(),
        format!("backend.hardware.truth.server=\"{at}\""),
        "backend.hardware.joints.thumb.truth={ body = \"thumb\", axis = [1.0, 0.0, 0.0], relative_to = \"base\" }"
            .into(),
        "backend.hardware.joints.index.truth={ body = \"index\", axis = [1.0, 0.0, 0.0] }".into(),
        "backend.hardware.joints.middle.truth={ body = \"middle\", axis = [1.0, 0.0, 0.0], relative_to = \"base\" }"
            .into(),
    ]);
    let rig = crate::util::run_experiment_with_exit("examples/gripper-rig.toml", &host, &tmp);
    assert_eq!(rig.output.status.code(), Some(0), "{}\nemulator:\n{}", rig.stderr(), emulator.log());
    for joint in ["thumb", "index", "middle"] {
        let metric = |m: &str| rig.metric("gripper-rig", joint, m);
        let (mean, sd) = (metric("sensor_mean_error_rad"), metric("sensor_sd_rad"));
        let unknown = metric("truth_unknown_cycles");
        eprintln!(
            "{joint}: the bend sensor's error against Motive {:.3} mrad RMS: mean {:.3} mrad, SD {:.3} mrad; {unknown} cycles without truth",
            metric("sensor_rmse_rad") * 1e3,
            mean * 1e3,
            sd * 1e3
        );
        // The bend sensor is absolute and Motive's angles are calibrated to the trial's
        // initial angle: their difference holds how far from it the finger really started
        // (the start check allows 50 mrad). What varies is the sensor's resolution and its
        // age: on this rig the host's clock paces the loop and a cycle takes the board's
        // newest reading, up to a period old, which the truth at the cycle's instant shows
        // (0.6 to 1.4 mrad SD measured). A wrong axis, sign or reference is off by the finger's
        // whole move, hundreds of mrad.
        assert!(sd < 5e-3, "{joint}: sensor error SD {sd} rad");
        assert!(mean.abs() < 0.01, "{joint}: sensor error mean {mean} rad");
        assert_eq!(unknown, 0.0, "{joint}");
    }
}
