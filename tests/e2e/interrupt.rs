//! Ctrl-C and SIGTERM end the running trial in the safe state, start no other, write the
//! results so far and exit 130.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{TempDir, event_kinds, root};

fn interrupted_by(signal: &str) {
    let tmp = TempDir::new(&format!("interrupt-{signal}"));
    let child = Command::new(env!("CARGO_BIN_EXE_softtrack"))
        .current_dir(root())
        .args(["run", "experiments/q5.toml", "--quiet", "--results"])
        .arg(tmp.path())
        .args(["--set", "trial.duration_s=90000", "--set", "repetitions=3"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the first trials are running (their MCAP files exist).
    let start = Instant::now();
    let trials = tmp.path().join("q5");
    while start.elapsed() < Duration::from_secs(10) {
        let found = std::fs::read_dir(&trials)
            .ok()
            .and_then(|mut d| d.next())
            .and_then(|run| std::fs::read_dir(run.ok()?.path().join("trials")).ok())
            .is_some_and(|mut t| t.next().is_some());
        if found {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // The heartbeat says the run is alive, and beats again within two intervals.
    let run_dir = std::fs::read_dir(&trials).unwrap().next().unwrap().unwrap().path();
    let beat = || -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("heartbeat.json")).unwrap()).unwrap()
    };
    let first = beat();
    assert_eq!(first["state"], "running");
    assert_eq!(first["pid"], child.id());
    assert_eq!(first["trials_total"], 3);
    let deadline = Instant::now() + 2 * softtrack::records::heartbeat::INTERVAL + Duration::from_secs(1);
    while beat()["updated_unix_s"] == first["updated_unix_s"] {
        assert!(Instant::now() < deadline, "the heartbeat stopped: {first}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let status = Command::new("kill").arg(format!("-{signal}")).arg(child.id().to_string()).status().unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", String::from_utf8_lossy(&out.stderr));
    let run_dir = std::path::PathBuf::from(String::from_utf8_lossy(&out.stdout).lines().last().unwrap().trim());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap();
    let statuses: Vec<&str> =
        summary["trials"].as_array().unwrap().iter().map(|t| t["status"].as_str().unwrap()).collect();
    assert_eq!(statuses.len(), 3);
    assert!(statuses.contains(&"skipped") && statuses.contains(&"aborted"), "{statuses:?}");
    // The interrupted trial's log is complete and says why it ended.
    let kinds = event_kinds(&run_dir.join("trials/q5-001.mcap"));
    assert_eq!(kinds, ["start", "interrupted"]);
    assert_eq!(beat()["state"], "interrupted");
}

#[test]
fn sigint_ends_the_run_in_the_safe_state_with_results_written() {
    interrupted_by("INT");
}

#[test]
fn sigterm_ends_the_run_in_the_safe_state_with_results_written() {
    interrupted_by("TERM");
}
