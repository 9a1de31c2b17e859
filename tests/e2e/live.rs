//! `--live` and `--realtime` from the command line. (A Foxglove WebSocket client watching a
//! rig run is tests/ros2/live_client.py, which .ci/run runs with Python's `websockets`.)

use crate::util::{TempDir, experiment_command, finished, run_experiment};

const SHORT: [&str; 3] = ["repetitions=2", "trial.duration_s=0.6", "trial.steady_state_window.start_s=0.3"];

/// Paced, two trials of 0.6 s take at least their 1.2 s of trial time less a period each,
/// with a live server beside them, and give the unpaced run's tables byte for byte.
#[test]
fn realtime_trials_take_their_trial_time_and_give_the_same_tables() {
    let tmp = TempDir::new("realtime");
    let fast = run_experiment("q1.toml", &SHORT, &tmp);
    let started = std::time::Instant::now();
    let mut cmd = experiment_command("q1.toml", &SHORT, &tmp);
    let paced = finished(cmd.args(["--realtime", "--live", "127.0.0.1:0"]).output().unwrap());
    let took = started.elapsed().as_secs_f64();
    assert!(paced.output.status.success(), "{}", paced.stderr());
    assert!(took >= 2.0 * (0.6 - 0.01), "two paced trials of 0.6 s took {took:.3} s");
    assert!(paced.stderr().starts_with("live: ws://127.0.0.1:"), "{}", paced.stderr());
    for file in ["summary.json", "summary.csv", "manifest.json"] {
        let read = |r: &crate::util::Run| std::fs::read(r.dir.join(file)).unwrap();
        assert_eq!(read(&paced), read(&fast), "{file}");
    }
}

/// A port another program holds: exit 1 before any trial, naming the address.
#[test]
fn live_on_a_port_in_use_is_an_error_naming_it() {
    let tmp = TempDir::new("live-busy");
    let holder = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = holder.local_addr().unwrap();
    let mut cmd = experiment_command("q1.toml", &SHORT, &tmp);
    let out = cmd.args(["--live", &addr.to_string()]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.starts_with(&format!("error: --live {addr}: cannot serve the Foxglove WebSocket protocol there")),
        "{stderr}"
    );
    assert!(std::fs::read_dir(tmp.path()).unwrap().next().is_none(), "no run folder");
}
