//! `trial.log`: what a trial logs is a choice, and never what it measures. The tables of a
//! run are the same bytes whether its trials log every cycle, one in N, or nothing.

use std::collections::BTreeMap;
use std::path::Path;

use crate::util::{TempDir, run_experiment, softtrack};

/// Each log's messages per topic, and its events' kinds in order.
fn topics(path: &Path) -> (BTreeMap<String, usize>, Vec<u64>) {
    let bytes = std::fs::read(path).unwrap();
    let mut counts = BTreeMap::new();
    let mut event_times = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        if m.channel.topic == "/softtrack/events" {
            event_times.push(m.log_time);
        }
    }
    (counts, event_times)
}

#[test]
fn full_every_and_none_give_the_same_tables_and_log_what_they_say() {
    let tmp = TempDir::new("logging");
    // Five trials: logging nothing, four of them run together in lanes (`trial::lanes`) and
    // the fifth alone, against the scalar loop's five when they log; q8 takes AB/AD past π/4,
    // where the lanes hand the gravity load's cosine to libm.
    let sets = |log: &str| ["repetitions=5".to_string(), format!("trial.log={log}")];
    let full = run_experiment("q8.toml", &sets("\"full\""), &tmp);
    let every = run_experiment("q8.toml", &sets("{ every = 7 }"), &tmp);
    let none = run_experiment("q8.toml", &sets("\"none\""), &tmp);
    for file in ["summary.json", "summary.csv", "summary.md"] {
        let read = |dir: &Path| std::fs::read(dir.join(file)).unwrap();
        assert!(read(&full.dir) == read(&every.dir), "{file}: full and every = 7 differ");
        assert!(read(&full.dir) == read(&none.dir), "{file}: full and none differ");
    }
    // No log at all, and the manifest says so.
    assert_eq!(std::fs::read_dir(none.dir.join("trials")).unwrap().count(), 0);
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(none.dir.join("manifest.json")).unwrap()).unwrap();
    assert!(manifest["trials"].as_array().unwrap().iter().all(|t| t["file"] == ""), "{manifest}");
    // One cycle in 7 (cycles 0, 7, 14, …) and every event, at the full log's times.
    for name in ["q8-001.mcap", "q8-002.mcap"] {
        let (all, all_events) = topics(&full.dir.join("trials").join(name));
        let (some, some_events) = topics(&every.dir.join("trials").join(name));
        let cycles = all["/joint_states"];
        assert_eq!(all["/softtrack/cycle"], cycles);
        assert_eq!(some["/joint_states"], cycles.div_ceil(7), "{some:?}");
        assert_eq!(some["/softtrack/cycle"], cycles.div_ceil(7), "{some:?}");
        assert_eq!(some_events, all_events);
        assert!(all_events.len() >= 2, "{all_events:?}");
    }
    // The reader reads it, and the metadata says it is one cycle in 7.
    let log = softtrack::records::logs::read(&every.dir.join("trials/q8-001.mcap")).unwrap();
    assert_eq!(log.metadata["log"], "every 7");
    assert_eq!(log.trace.time_s[1] - log.trace.time_s[0], 7.0 * 0.01);
    let full_log = softtrack::records::logs::read(&full.dir.join("trials/q8-001.mcap")).unwrap();
    assert_eq!(full_log.metadata["log"], "full");
    // report rebuilds tables from full logs only, and says why it will not from the others.
    for (run, says) in [(&every, "logs one cycle in 7"), (&none, "logs nothing")] {
        let out = softtrack().arg("report").arg(&run.dir).output().unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&format!("case q8 {says}, so its tables cannot be rebuilt from its logs")), "{err}");
    }
    // The report page says why a case has no plot.
    let page = std::fs::read_to_string(none.dir.join("report.md")).unwrap();
    assert!(page.contains("Not plotted: its trials do not keep full logs"), "{page}");
    assert!(full.dir.join("plots/q8.svg").exists());
}

/// summary.csv's rows of `case`.
fn rows(dir: &Path, case: &str) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("summary.csv")).unwrap();
    text.lines().filter(|l| l.starts_with(&format!("{case},"))).map(str::to_string).collect()
}

#[test]
fn rerun_of_a_sweep_that_logged_nothing_gives_its_outcomes_bit_for_bit_with_full_logs() {
    let tmp = TempDir::new("rerun");
    let sweep = run_experiment("sweep-gains.toml", &["trial.log=\"none\""], &tmp);
    let chosen = [
        "sweep-gains-wn_rad_per_s=8.0-xi=0.7-abad=0.0-fe=0.0-imu_vibration_noise_rad=0.0",
        "sweep-gains-wn_rad_per_s=4.0-xi=0.9-abad=0.00004-fe=0.00004-imu_vibration_noise_rad=0.00006",
    ];
    for case in chosen {
        assert_eq!(rows(&sweep.dir, case).len(), 2 + 2, "{case}: a row per trial, then its mean and sd");
    }
    let out =
        softtrack().arg("rerun").arg(&sweep.dir).arg("--quiet").arg("--cases").arg(chosen.join(",")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let again = Path::new(String::from_utf8(out.stdout).unwrap().trim()).to_path_buf();
    assert_eq!(again.parent().unwrap(), sweep.dir.join("reruns"));
    // Every trial of the chosen cases, logged whole, with the sweep's rows.
    for case in chosen {
        assert_eq!(rows(&again, case), rows(&sweep.dir, case), "{case}");
        for r in 1..=2 {
            let log = softtrack::records::logs::read(&again.join(format!("trials/{case}-00{r}.mcap"))).unwrap();
            assert_eq!(log.metadata["log"], "full");
            assert_eq!(log.trace.time_s.len(), 3000);
        }
    }
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(again.join("run.json")).unwrap()).unwrap();
    assert_eq!(record["rerun_of"], std::fs::canonicalize(&sweep.dir).unwrap().display().to_string());
    assert_eq!(record["cases"].as_array().unwrap().len(), 2);

    // A run whose recorded outcome the rerun does not give is reported, trial by trial.
    let journal = sweep.dir.join("journal.jsonl");
    let text = std::fs::read_to_string(&journal).unwrap();
    let line = text.lines().find(|l| l.contains("\"finished\"") && l.contains(chosen[0])).unwrap();
    let mse = line.split("\"mse_rad2\":").nth(1).unwrap().split(',').next().unwrap();
    let changed = line.replacen(&format!("\"mse_rad2\":{mse}"), "\"mse_rad2\":1.0", 1);
    std::fs::write(&journal, text.replacen(line, &changed, 1)).unwrap();
    let out = softtrack().arg("rerun").arg(&sweep.dir).args(["--quiet", "--cases", chosen[0]]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("the rerun did not give the run's outcomes"), "{err}");
    assert!(err.contains(&format!("trials/{}-00", chosen[0])), "{err}");
    assert!(err.contains(": metrics.abad.measured.mse_rad2: the run gave 1.0, this gives "), "{err}");

    // A case the run does not have.
    let out = softtrack().arg("rerun").arg(&sweep.dir).args(["--cases", "q9"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("has no case q9; its cases are sweep-gains-"), "{err}");
}
