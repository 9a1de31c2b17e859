//! `softtrack teach` against `softtrack emulate --hand`: a demonstration recorded with the
//! actuators limp, in the format the recorded trajectory reads.

use softtrack::experiment::trajectory::Recorded;

use crate::util::{Emulated, TempDir, softtrack};

#[test]
fn teach_records_the_hand_moved_arm_with_the_board_safe_throughout() {
    let tmp = TempDir::new("teach");
    let emulator = Emulated::start("q1.toml", &[], &["--hand"]);
    let out = tmp.path().join("demo.csv");
    let mut cmd = softtrack();
    cmd.args(["teach", "experiments/q1.toml", "--duration", "6.5", "--out"]).arg(&out);
    for s in emulator.host_sets() {
        cmd.arg("--set").arg(s);
    }
    // A loaded CI machine can starve the emulator's thread past the 100 ms default.
    cmd.args(["--set", "backend.hardware.imu.silence_ms=1000"]);
    let run = cmd.output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    // The hand's stroke: 1 s at rest, then 5 s out to 0.5 rad AB/AD and 0.35 rad F/E and back.
    let abad = Recorded::from_csv(&out, "abad", 0.05).unwrap();
    let fe = Recorded::from_csv(&out, "fe", 0.05).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    let rows: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).skip(1).collect();
    // 650 at 100 Hz; a loaded machine that stalls the reader skips to the newest frame, so
    // some go missing, never more than 650.
    assert!((450..=660).contains(&rows.len()), "{} samples in 6.5 s at 100 Hz", rows.len());
    let last: f64 = rows.last().unwrap().split(',').next().unwrap().parse().unwrap();
    assert!((6.3..=6.5).contains(&last), "recorded until {last} s");
    let peak = |r: &Recorded| (0..650).map(|k| r.at(k as f64 * 0.01).angle).fold(f64::MIN, f64::max);
    // Within a few IMU counts of the hand, once calibrated at rest (0.2 rad).
    assert!((peak(&abad) - 0.5).abs() < 5e-3, "AB/AD peak {}", peak(&abad));
    assert!((peak(&fe) - 0.35).abs() < 5e-3, "F/E peak {}", peak(&fe));
    assert!(text.starts_with("# softtrack teach"), "{text:.200}");
    // The pumps never ran and the valves never closed.
    assert!(emulator.event_now("board live", 0.0).is_none(), "{}", emulator.log());
}

#[test]
fn teach_never_overwrites_a_demonstration() {
    let tmp = TempDir::new("teach-exists");
    let out = tmp.path().join("demo.csv");
    std::fs::write(&out, "time_s,abad_rad\n").unwrap();
    let run = softtrack()
        .args(["teach", "experiments/q1.toml", "--duration", "1", "--out"])
        .arg(&out)
        .args(["--set", "backend.kind=hardware", "--set", "backend.hardware.imu.port=/dev/null"])
        .args(["--set", "backend.hardware.board.port=/dev/null"])
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&run.stderr).contains("exists"));
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "time_s,abad_rad\n");
}
