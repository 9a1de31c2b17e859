//! An experiment with `backend.kind = "hardware"` against `softtrack emulate`, over
//! pseudo-terminals and in real time, as a user without a rig would run it.

use crate::util::{Emulated, Run, TempDir, run_experiment};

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
    // but of the same order. Tolerances: 5 points of PWM, 20 mrad of error.
    let u = |r: &Run| r.metric("q1", "abad", "u_mean_percent");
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
    // The board was driven during the trial and left in the safe state after it.
    let live = emulator.event("board live", 0.0).expect("the board went live").0;
    emulator.event("board safe", live).expect("the board was left safe");
}
