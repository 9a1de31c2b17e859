//! The emulated Motive (`softtrack emulate --natnet`) as `softtrack probe --natnet` sees it:
//! its version, how it streams, its bodies by name and its frame rate. (OptiTrack's own
//! Python client decodes the same server in .ci/run: tests/natnet/natnetsdk_client.py.)

use crate::hardware::SHORT;
use crate::util::{Emulated, TempDir, softtrack};

/// The emulator of q1's rig with a NatNet server on a free loopback port, and its address.
fn motive(switches: &[&str]) -> (Emulated, String) {
    let sets = ["backend.kind=hardware", "backend.hardware.imu.port=-", "backend.hardware.board.port=-"];
    let mut all = vec!["--natnet", "127.0.0.1:0"];
    all.extend(switches);
    let emulator = Emulated::start("q1.toml", &sets, &all);
    let at = emulator.ports.iter().find(|(table, _)| table == "natnet").expect("a natnet line").1.clone();
    (emulator, at)
}

fn probe(at: &str) -> (i32, String, String) {
    let out = softtrack().args(["probe", "--natnet", at]).output().unwrap();
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (out.status.code().unwrap_or(-1), text(&out.stdout), text(&out.stderr))
}

#[test]
fn probe_finds_the_emulated_motive_its_bodies_and_its_frame_rate() {
    for (version, switches) in [("4.1", vec![]), ("3.0", vec!["--natnet-version", "3.0", "--natnet-rate", "240"])] {
        let (_emulator, at) = motive(&switches);
        let (code, stdout, stderr) = probe(&at);
        assert_eq!(code, 0, "{stdout}{stderr}");
        assert!(
            stdout.contains(&format!("{at}: softtrack emulate 3.1.0.0, NatNet {version}.0.0, streaming unicast")),
            "{stdout}"
        );
        assert!(stdout.contains("2 rigid bodies:\n  torso (id 1)\n  upper_arm (id 2)\n"), "{stdout}");
        // A second of frames at the emulator's rate, give or take the scheduler.
        let rate: f64 = if version == "3.0" { 240.0 } else { 120.0 };
        let frames: f64 = stdout
            .lines()
            .find_map(|l| l.split_once(" frames in ").map(|(n, _)| n))
            .expect("a frame count line")
            .parse()
            .unwrap();
        assert!((frames - rate).abs() <= 0.15 * rate, "{frames} frames in a second at {rate} Hz: {stdout}");
        assert!(stdout.contains(&format!("  upper_arm: tracked in {frames} of {frames}")), "{stdout}");
    }
}

#[test]
fn probe_of_multicast_names_the_group() {
    let (_emulator, at) = motive(&["--natnet-multicast", "239.255.42.99:41511"]);
    let (code, stdout, stderr) = probe(&at);
    assert_eq!(code, 0, "{stdout}{stderr}");
    assert!(stdout.contains("streaming multicast to 239.255.42.99:41511"), "{stdout}");
    assert!(stdout.contains("  torso: tracked in"), "{stdout}");
}

/// q1's rig, shortened, on the emulator with Motive beside it (`switches` for the emulated
/// Motive), and the host's `[backend.hardware.truth]` pointed at it: the run, and the
/// emulator's own record of the plant's true and measured angles.
fn q1_with_mocap(name: &str, switches: &[&str], sets: &[&str]) -> (crate::util::Run, String, TempDir) {
    let tmp = TempDir::new(name);
    let plant_log = tmp.path().join("plant.csv");
    let mut all = vec!["--natnet", "127.0.0.1:0", "--plant-log", plant_log.to_str().unwrap()];
    all.extend(switches);
    let emulator = Emulated::start("q1.toml", &SHORT, &all);
    let at = emulator.ports.iter().find(|(table, _)| table == "natnet").expect("a natnet line").1.clone();
    let mut host: Vec<String> = SHORT.iter().map(|s| s.to_string()).collect();
    host.extend(emulator.host_sets());
    host.extend([
        "backend.hardware.imu.silence_ms=1000".to_string(),
        "trial.steady_state_window.start_s=1".to_string(),
        "backend.hardware.truth.kind=natnet".to_string(),
        format!("backend.hardware.truth.server={at}"),
        "backend.hardware.truth.shoulder.torso=torso".to_string(),
        "backend.hardware.truth.shoulder.upper_arm=upper_arm".to_string(),
    ]);
    host.extend(sets.iter().map(|s| s.to_string()));
    let output = crate::util::experiment_command("q1.toml", &host, &tmp).output().unwrap();
    // A run the rig refused has no folder.
    let run = if output.stdout.is_empty() {
        crate::util::Run { output, dir: Default::default() }
    } else {
        crate::util::finished(output)
    };
    drop(emulator);
    let log = std::fs::read_to_string(&plant_log).unwrap();
    (run, log, tmp)
}

/// The RMS of the emulated IMU's own error (measured − true) on joint `column` (0: abad)
/// over the last `share` of the ticks while the board was live: the trial's window.
fn known_imu_rms(plant_log: &str, column: usize, share: f64) -> f64 {
    let live: Vec<f64> = plant_log
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(1) == Some("true"))
        .map(|l| {
            let f: Vec<f64> = l.split(',').skip(2).map(|x| x.parse().unwrap()).collect();
            f[2 * column + 1] - f[2 * column]
        })
        .collect();
    let tail = &live[live.len() - (live.len() as f64 * share) as usize..];
    (tail.iter().map(|e| e * e).sum::<f64>() / tail.len() as f64).sqrt()
}

#[test]
fn a_rig_run_with_motive_fills_the_truth_and_the_sensor_error_is_the_emulators_own() {
    for (name, switches) in [
        ("mocap-truth", vec![]),
        ("mocap-truth-late", vec!["--natnet-latency", "50", "--natnet-occlusion", "0.05", "--natnet-drift", "200"]),
    ] {
        // The rig, its IMU and Motive are emulated in real time on the same cores: a machine
        // loaded by the rest of the suite can mis-time one (in a full local run here, a sensor
        // error of 1.78 mrad against the emulator's own 0.064, every cycle with its truth; alone
        // it passed). A run whose sensor error is not the emulator's is made again, at most
        // twice: a truth that is wrong is wrong three times.
        let mut attempt = 0;
        let (run, _tmp) = loop {
            attempt += 1;
            let (run, plant_log, tmp) = q1_with_mocap(name, &switches, &[]);
            assert_eq!(run.output.status.code(), Some(0), "{}", run.stderr());
            let metric = |m: &str| run.metric("q1", "abad", m);
            let (sensor, known) = (metric("sensor_rmse_rad"), known_imu_rms(&plant_log, 0, 7.0 / 8.0));
            eprintln!(
                "{name}, attempt {attempt}: sensor RMSE against Motive {:.3} mrad, the emulator's own IMU error \
                 {:.3} mrad, tracking RMSE against Motive {:.3} mrad (measured {:.3}), {} of 700 cycles without truth",
                sensor * 1e3,
                known * 1e3,
                metric("truth_rmse_rad") * 1e3,
                metric("rmse_rad") * 1e3,
                metric("truth_unknown_cycles"),
            );
            if (sensor - known).abs() < 1e-3 {
                break (run, tmp);
            }
            assert!(attempt < 3, "sensor error {sensor} rad against the emulator's own {known}, three runs in a row");
        };
        let unknown = run.metric("q1", "abad", "truth_unknown_cycles");
        if switches.is_empty() {
            assert_eq!(unknown, 0.0);
        } else {
            assert!(unknown > 0.0 && unknown < 0.2 * 700.0, "{unknown} cycles without truth");
        }
        let events = crate::util::events(&run.dir.join("trials/q1-001.mcap"));
        assert!(events.iter().any(|(kind, m)| kind == "truth" && m.contains("latency")), "{events:?}");
        let md = std::fs::read_to_string(run.dir.join("summary.md")).unwrap();
        assert!(md.contains("## Sensor error") && md.contains("| q1 | abad |"), "{md}");
    }
}

#[test]
fn motive_going_away_midway_is_a_warning_and_cycles_without_truth_or_with_required_a_fault() {
    // Motive serves the first trial's start and goes away 5 s into the emulator's life,
    // some 2 s into the trial.
    let (run, _, _tmp) = q1_with_mocap("mocap-gone", &["--natnet-stop-after", "5"], &[]);
    assert_eq!(run.output.status.code(), Some(0), "{}", run.stderr());
    let events = crate::util::events(&run.dir.join("trials/q1-001.mcap"));
    let warning = events.iter().find(|(kind, _)| kind == "warning").unwrap_or_else(|| panic!("{events:?}"));
    assert!(warning.1.contains("sent no frame for") && warning.1.contains("truth.silence_ms"), "{warning:?}");
    let unknown = run.metric("q1", "abad", "truth_unknown_cycles");
    assert!(unknown > 300.0, "{unknown} cycles without truth");

    let (run, _, _tmp) =
        q1_with_mocap("mocap-gone-required", &["--natnet-stop-after", "5"], &["backend.hardware.truth.required=true"]);
    assert_eq!(
        run.output.status.code(),
        Some(softtrack::running::exit::Exit::TrialsAborted as i32),
        "{}",
        run.stderr()
    );
    let events = crate::util::events(&run.dir.join("trials/q1-001.mcap"));
    let (kind, message) = events.last().unwrap();
    assert_eq!(kind, "sensor", "{events:?}");
    assert!(message.contains("sent no frame for") && message.contains("(truth.required)"), "{message}");
}

#[test]
fn a_body_motive_does_not_have_is_refused_before_any_pump_moves() {
    let (run, _, _tmp) = q1_with_mocap("mocap-unknown-body", &[], &["backend.hardware.truth.shoulder.torso=chest"]);
    let stderr = run.stderr();
    assert_eq!(run.output.status.code(), Some(softtrack::running::exit::Exit::RigNotReady as i32), "{stderr}");
    assert!(
        stderr.contains(r#"has no rigid body named "chest"; its rigid bodies are ["torso", "upper_arm"]"#),
        "{stderr}"
    );
}

/// Each `/tf` message of a log as (its time, s; its MCAP sequence: the Motive frame nearest).
fn tf_frames(mcap_path: &std::path::Path) -> Vec<(f64, u32)> {
    let bytes = std::fs::read(mcap_path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == "/tf")
        .map(|m| (m.log_time as f64 * 1e-9, m.sequence))
        .collect()
}

/// How late a trial's measured angles are against its streamed truth, s: the slope of the
/// sensor's error on the true speed (measured(t) = true(t - lag) is, to first order,
/// true(t) - lag × speed(t)), over its driven joint's cycles, each demeaned.
fn sensor_lag_s(mcap_path: &std::path::Path) -> f64 {
    let log = softtrack::records::logs::read(mcap_path).unwrap();
    let joints = log.trace.cycles.len() / log.trace.time_s.len();
    let pairs: Vec<(f64, f64)> = log
        .trace
        .cycles
        .iter()
        .step_by(joints)
        .filter_map(|c| Some((c.measured - c.true_angle?, c.true_velocity?)))
        .collect();
    let n = pairs.len() as f64;
    let (e0, v0) = pairs.iter().fold((0.0, 0.0), |(e, v), p| (e + p.0 / n, v + p.1 / n));
    let cov: f64 = pairs.iter().map(|(e, v)| (e - e0) * (v - v0)).sum();
    let var: f64 = pairs.iter().map(|(_, v)| (v - v0).powi(2)).sum();
    -cov / var
}

/// Whether `softtrack truth` refused a trial as it refuses one a loaded machine disturbed:
/// nowhere in the take correlates well enough (exit 2), as for a trial the take does not hold.
fn disturbed(truth: &std::process::Output) -> bool {
    truth.status.code() == Some(2) && String::from_utf8_lossy(&truth.stderr).contains("the take does not cover")
}

#[test]
fn softtrack_truth_finds_each_trial_in_the_emulators_take_and_gives_the_streamed_tables() {
    let tmp = TempDir::new("mocap-take");
    let take = tmp.path().join("take.csv");
    // No occlusions: a body occluded at a trial's start calibrates the stream from the nearest
    // frame it has by then, the take from the nearest of all (tests below count occlusions).
    let switches = ["--natnet-take", take.to_str().unwrap()];
    // Two repetitions of one move: each alone matches both places in the take as well.
    // The take's alignment is by the IMUs' signal, so it counts any delay of their frames as
    // part of the offset (the module says so), and a trial a loaded machine disturbed
    // correlates less than a trial that is in the take does (0.95). Neither is a run the
    // comparison below can be made on: the delay is measured from the run's own log, the
    // correlation is truth's, and such a run is made again, at most twice. (A rig's IMU has
    // the same delay on a loaded laptop; what is checked here is the alignment.)
    let mut attempt = 0;
    let (run, stdout, _tmp) = loop {
        attempt += 1;
        let (run, _, tmp) =
            q1_with_mocap("mocap-take-run", &switches, &["repetitions=2", "trial.steady_state_window.start_s=6"]);
        assert_eq!(run.output.status.code(), Some(0), "{}", run.stderr());
        let lags: Vec<f64> = (1..=2).map(|k| sensor_lag_s(&run.dir.join(format!("trials/q1-00{k}.mcap")))).collect();
        let output = softtrack().arg("truth").arg(&run.dir).arg(&take).output().unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout).to_string();
        let stderr = String::from_utf8_lossy(&output.stderr).to_string();
        let shown: Vec<String> = lags.iter().map(|lag| format!("{:+.2}", lag * 1e3)).collect();
        // A trial so disturbed that nowhere in the take correlates 0.8 is refused by truth
        // (exit 2), as a trial that is not in the take is: that too is a disturbed run.
        let correlations: Vec<f64> = if output.status.success() {
            let alignment = std::fs::read_to_string(run.dir.join("truth/alignment.csv")).unwrap();
            alignment.lines().skip(1).map(|l| l.split(',').nth(4).unwrap().parse().unwrap()).collect()
        } else {
            assert!(disturbed(&output) && attempt < 3, "attempt {attempt} (IMU delays {shown:?} ms): {stdout}{stderr}");
            eprintln!("attempt {attempt}: {stderr}");
            vec![0.0]
        };
        eprintln!(
            "attempt {attempt}: the IMU frames' delay against the streamed truth, ms: {shown:?}; \
             correlations {correlations:?}"
        );
        // Idle, the delay measures under 0.6 ms; 1 ms of it moves the sensor metrics below by
        // about their 10 µrad tolerance.
        if lags.iter().all(|lag| lag.abs() < 1e-3) && correlations.iter().all(|&c| c >= 0.95) {
            break (run, stdout, tmp);
        }
        assert!(
            attempt < 3,
            "three runs in a row were disturbed: IMU delays {shown:?} ms, correlations {correlations:?}"
        );
    };
    eprintln!("{stdout}");
    let out = run.dir.join("truth");
    let period = 1.0 / 120.0;
    let alignment = std::fs::read_to_string(out.join("alignment.csv")).unwrap();
    // The largest |found − used| of the trials, s, the largest RMS true speed and the
    // largest true speed of any cycle, rad/s.
    let (mut misaligned, mut fastest, mut fastest_cycle) = (0.0f64, 0.0f64, 0.0f64);
    for (k, line) in alignment.lines().skip(1).enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let (file, found): (&str, f64) = (f[1], f[2].parse().unwrap());
        assert_eq!(file, format!("trials/q1-00{}.mcap", k + 1));
        // The streamed run's truth says where each cycle lies among Motive's frames: the
        // take's frame n is the emulator's n-th, n / 120 s into the take.
        let tf = tf_frames(&run.dir.join(file));
        let used = tf.iter().map(|&(t, n)| f64::from(n) * period - t).sum::<f64>() / tf.len() as f64;
        eprintln!("{file}: found {found:.5} s, the emulator's {used:.5} s: {:+.2} ms", (found - used) * 1e3);
        assert!((found - used).abs() < period, "{file}: found {found} s, the emulator's {used} s");
        misaligned = misaligned.max((found - used).abs());
        let log = softtrack::records::logs::read(&run.dir.join(file)).unwrap();
        // A rig's logs default to zstd chunks, and truth's copies keep what the original had.
        let copy = softtrack::records::logs::read(&out.join(file)).unwrap();
        let zstd = softtrack::records::messages::LogCompression::Zstd;
        assert_eq!((log.compression, copy.compression), (zstd, zstd), "{file}");
        // The RMS true speed over the metrics' window (from 6 s), as the metrics are taken:
        // a rig's true speed is Motive's poses differenced, so its largest is their noise.
        let joints = log.trace.cycles.len() / log.trace.time_s.len();
        let window: Vec<f64> = log
            .trace
            .cycles
            .chunks(joints)
            .zip(&log.trace.time_s)
            .filter(|&(_, &t)| t >= 6.0)
            .flat_map(|(c, _)| c.iter().filter_map(|c| c.true_velocity))
            .collect();
        let rms = (window.iter().map(|v| v * v).sum::<f64>() / window.len() as f64).sqrt();
        fastest = fastest.max(rms);
        fastest_cycle = window.iter().fold(fastest_cycle, |m, v| m.max(v.abs()));
    }
    // The tables from the take against the streamed run's: the tracking against the truth
    // within 1 %, the sensor's error (tens of µrad) within 10 µrad, each also within what the
    // alignment's own error explains: a truth read `misaligned` s off differs by about
    // `fastest × misaligned` (half a millisecond of it at this move's 0.05 rad/s is 25 µrad).
    // What is left is the six decimals of Motive's export. The largest error is one cycle's,
    // so its slack is that of the fastest cycle (the last of a trial can be 0.25 rad/s: a
    // run here differed by 77 µrad there), which motion capture's noise makes loose.
    let slack = fastest * misaligned;
    let slack_cycle = fastest_cycle * misaligned;
    eprintln!(
        "alignment off by up to {:.2} ms, RMS true speed up to {fastest:.3} rad/s: {slack:.1e} rad, \
         any cycle's up to {fastest_cycle:.3} rad/s: {slack_cycle:.1e} rad",
        misaligned * 1e3
    );
    let summary = |dir: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
    };
    let metrics = |s: serde_json::Value| s["cases"][0]["joints"]["abad"]["metrics"].clone();
    let (streamed, taken) = (metrics(summary(&run.dir)), metrics(summary(&out)));
    let mut compared = 0;
    let mut off = Vec::new();
    for (name, value) in streamed.as_object().unwrap() {
        let (a, b) = (value["mean"].as_f64().unwrap(), taken[name]["mean"].as_f64().unwrap());
        let relative = (a - b).abs() / a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
        eprintln!("{name}: streamed {a:e}, from the take {b:e}, relative {relative:.1e}");
        let close = match name.as_str() {
            n if n.ends_with("_mse_rad2") && n != "mse_rad2" => {
                (a.sqrt() - b.sqrt()).abs() <= 1e-5 + slack || relative <= 1e-2 && n.starts_with("truth_")
            }
            "sensor_max_abs_error_rad" => (a - b).abs() <= 5e-5 + slack_cycle,
            n if n.starts_with("sensor_") => (a - b).abs() <= 1e-5 + slack,
            n if n.starts_with("truth_") => relative <= 1e-2 || (a - b).abs() <= 1e-5 + slack,
            _ => a == b,
        };
        if !close {
            off.push(format!("{name}: streamed {a}, from the take {b}"));
        }
        compared += 1;
    }
    assert!(off.is_empty(), "{off:#?}");
    assert!(compared >= 20, "{streamed}");
    assert!(!tf_frames(&out.join("trials/q1-002.mcap")).is_empty(), "the copy has the take's poses on /tf");

    // The take cut before the second trial ends does not cover it.
    let text = std::fs::read_to_string(&take).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let cut = tmp.path().join("cut.csv");
    std::fs::write(&cut, lines[..lines.len() * 3 / 4].join("\n")).unwrap();
    let output = softtrack().arg("truth").arg(&run.dir).arg(&cut).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("cut.csv: the take does not cover"), "{stderr}");
}

#[test]
fn softtrack_truth_refuses_a_simulated_run() {
    let tmp = TempDir::new("truth-plant");
    let run = crate::util::run_experiment("q1.toml", &SHORT, &tmp);
    let output = softtrack().arg("truth").arg(&run.dir).arg("take.csv").output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("case q1 did not run on a rig: a simulation knows its truth already"), "{stderr}");
}

#[test]
fn a_rig_run_that_records_a_take_gets_its_sensor_error_from_softtrack_truth() {
    // The lab's own way: the rig runs with the bodies named (kind = "take") and no stream,
    // Motive records, and the take is given to the run afterwards.
    // A trial a loaded machine disturbed correlates less with the take than a trial in the
    // take does, and truth refuses it (exit 2): such a run is made again, at most twice (the
    // take-alignment test above says why; a full test run here correlated 0.704).
    let mut attempt = 0;
    let (taken, plant_log, _tmp) = loop {
        attempt += 1;
        let tmp = TempDir::new("mocap-take-only");
        let (take, plant_log) = (tmp.path().join("take.csv"), tmp.path().join("plant.csv"));
        let switches = [
            "--natnet",
            "127.0.0.1:0",
            "--natnet-take",
            take.to_str().unwrap(),
            "--plant-log",
            plant_log.to_str().unwrap(),
            "--natnet-occlusion",
            "0.05",
        ];
        let emulator = Emulated::start("q1.toml", &SHORT, &switches);
        let mut host: Vec<String> = SHORT.iter().map(|s| s.to_string()).collect();
        host.extend(emulator.host_sets());
        host.extend(
            [
                "backend.hardware.imu.silence_ms=1000",
                "trial.steady_state_window.start_s=1",
                "backend.hardware.truth.kind=take",
                "backend.hardware.truth.shoulder.torso=torso",
                "backend.hardware.truth.shoulder.upper_arm=upper_arm",
            ]
            .map(String::from),
        );
        let run = crate::util::finished(crate::util::experiment_command("q1.toml", &host, &tmp).output().unwrap());
        drop(emulator);
        assert_eq!(run.output.status.code(), Some(0), "{}", run.stderr());
        let events = crate::util::events(&run.dir.join("trials/q1-001.mcap"));
        assert!(!events.iter().any(|(kind, _)| kind == "truth"), "no stream, no truth events: {events:?}");
        let output = softtrack().arg("truth").arg(&run.dir).arg(&take).output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr).to_string();
        if output.status.success() {
            break (crate::util::Run { output, dir: run.dir.join("truth") }, plant_log, tmp);
        }
        assert!(disturbed(&output) && attempt < 3, "attempt {attempt}: {stderr}");
        eprintln!("attempt {attempt}: {stderr}");
    };
    let (sensor, known) = (
        taken.metric("q1", "abad", "sensor_rmse_rad"),
        known_imu_rms(&std::fs::read_to_string(&plant_log).unwrap(), 0, 7.0 / 8.0),
    );
    eprintln!(
        "sensor RMSE against the take {:.3} mrad, the emulator's own IMU error {:.3} mrad",
        sensor * 1e3,
        known * 1e3
    );
    assert!((sensor - known).abs() < 1e-3, "sensor error {sensor} rad against the emulator's own {known}");
    let unknown = taken.metric("q1", "abad", "truth_unknown_cycles");
    assert!(unknown > 0.0 && unknown < 0.2 * 700.0, "{unknown} cycles without truth");
}
