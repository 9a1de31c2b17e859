//! An experiment with `backend.kind = "hardware"` against `softtrack emulate`, over
//! pseudo-terminals and in real time, as a user without a rig would run it.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use crate::util::{TempDir, root, run_experiment};

/// q1 shortened to 8 s so that CI pays 8 s of real time, not 30 s per trial. The missed-cycle
/// limit is raised because this shared VM stalls the emulator's thread for 40 to 60 ms a few
/// times a second (measured with a plain reader on the emulator's port), and each stall makes
/// the host skip the frames that arrive together after it.
const SHORT: [&str; 6] = [
    "repetitions=1",
    "trial.max_missed_cycles=400",
    "trial.duration_s=8",
    "trial.steady_state_window.start_s=6",
    "joints.abad.trajectory.move_s=5",
    "joints.abad.trajectory.target_rad=0.3",
];

struct Emulator(Child);

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Start `softtrack emulate` for q1 and read the two port paths it prints.
fn emulate() -> (Emulator, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_softtrack"));
    cmd.current_dir(root()).arg("emulate").arg("experiments/q1.toml").stdout(Stdio::piped());
    for s in SHORT {
        cmd.arg("--set").arg(s);
    }
    let mut child = cmd.spawn().expect("start the emulator");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut path = |what: &str| {
        let line = lines.next().expect("a line from the emulator").unwrap();
        line.strip_prefix(&format!("{what} "))
            .unwrap_or_else(|| panic!("expected `{what} PATH`, got {line}"))
            .to_string()
    };
    let (imu, board) = (path("imu"), path("board"));
    (Emulator(child), imu, board)
}

#[test]
fn q1_on_the_emulated_rig_agrees_with_the_plant() {
    let tmp = TempDir::new("hardware");
    let plant = run_experiment("q1.toml", &SHORT, &tmp);
    let (_emulator, imu, board) = emulate();
    let imu_set = format!("backend.hardware.imu.port={imu}");
    let board_set = format!("backend.hardware.board.port={board}");
    let mut sets: Vec<&str> = SHORT.to_vec();
    // A generous silence limit: the other tests of this binary may load both cores and
    // starve the emulator's thread for longer than the 100 ms default.
    sets.extend(["backend.kind=hardware", &imu_set, &board_set, "backend.hardware.imu.silence_ms=1000"]);
    let rig = run_experiment("q1.toml", &sets, &tmp);
    assert_eq!(rig.summary()["cases"][0]["completed"], 1, "{}", rig.stderr());
    // The input that holds the arm at the target is physics, the same on both; the loop on
    // the rig has one period more delay (sensor to host to board), so its error is larger
    // but of the same order. Tolerances: 5 points of PWM, 20 mrad of error.
    let u = |r: &crate::util::Run| r.metric("q1", "abad", "u_mean_percent");
    assert!((u(&rig) - u(&plant)).abs() < 5.0, "mean u: rig {} vs plant {}", u(&rig), u(&plant));
    let e = rig.metric("q1", "abad", "mean_error_rad");
    assert!(e.abs() < 0.02, "rig steady-state mean error {e} rad");
    // The MCAP of the rig's trial reads like any other.
    let bytes = std::fs::read(rig.dir.join("trials/q1-001.mcap")).unwrap();
    let count = |topic: &str| {
        mcap::MessageStream::new(&bytes).unwrap().filter(|m| m.as_ref().unwrap().channel.topic == topic).count()
    };
    assert_eq!(count("/abad/measured"), 800);
    // Each cycle's wall-clock timing is logged on a rig, and only there.
    assert_eq!(count("/loop"), 800);
    let plant_mcap = std::fs::read(plant.dir.join("trials/q1-001.mcap")).unwrap();
    assert!(mcap::MessageStream::new(&plant_mcap).unwrap().all(|m| m.unwrap().channel.topic != "/loop"));
}
