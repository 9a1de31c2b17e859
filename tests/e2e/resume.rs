//! A protocol killed at several points and resumed each time ends with every trial run to
//! completion exactly once and the tables of an uninterrupted run; likewise with Ctrl-C.
//! Shards merged give the single run's tables.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{TempDir, root, softtrack};

/// Three cases of three trials, each 150 s of trial time (15 000 cycles, some tens of ms),
/// so a kill lands inside a trial as well as between trials.
fn protocol(tmp: &TempDir) -> PathBuf {
    let exp = root().join("experiments");
    let text = format!(
        "name = \"resumable\"\n{}",
        ["q1", "q2", "q5"]
            .iter()
            .map(|q| format!("[[entries]]\nfile = \"{}\"\n", exp.join(format!("{q}.toml")).display()))
            .collect::<String>()
    );
    let path = tmp.path().join("resumable.toml");
    std::fs::write(&path, text).unwrap();
    path
}

const SETS: [&str; 4] = ["--set", "repetitions=3", "--set", "trial.duration_s=150"];
const TRIALS: usize = 9;

fn start_run(file: &Path, results: &Path) -> Child {
    softtrack()
        .arg("run")
        .arg(file)
        .args(SETS)
        .args(["--quiet", "--jobs", "2", "--results"])
        .arg(results)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn start_resume(dir: &Path) -> Child {
    softtrack()
        .args(["resume", "--quiet", "--jobs", "2"])
        .arg(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The journal's whole lines: the run may be appending one as the test reads.
fn journal_lines(dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("journal.jsonl")).unwrap_or_default();
    let whole = text.rfind('\n').map_or("", |end| &text[..end]);
    whole.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// (trial, state, status) of every journal line.
fn journal(dir: &Path) -> Vec<(usize, String, Option<String>)> {
    journal_lines(dir)
        .into_iter()
        .map(|v| {
            let status = v["outcome"]["status"].as_str().map(String::from);
            (v["trial"].as_u64().unwrap() as usize, v["state"].as_str().unwrap().to_string(), status)
        })
        .collect()
}

fn finished(dir: &Path) -> usize {
    journal(dir).iter().filter(|(_, s, _)| s == "finished").count()
}

/// Trials started but not finished: cut off midway.
fn cut_off(dir: &Path) -> usize {
    let j = journal(dir);
    let done: std::collections::BTreeSet<usize> =
        j.iter().filter(|(_, s, _)| s == "finished").map(|(t, _, _)| *t).collect();
    let started: std::collections::BTreeSet<usize> =
        j.iter().filter(|(_, s, _)| s == "started").map(|(t, _, _)| *t).collect();
    started.difference(&done).count()
}

/// Logs in trials/ of the trials cut off midway.
fn cut_off_logs(dir: &Path) -> usize {
    let lines = journal_lines(dir);
    // A trial cut off twice has two `started` lines: count it once.
    let files: std::collections::BTreeSet<&str> = lines
        .iter()
        .filter(|l| l["state"] == "started")
        .filter(|s| !lines.iter().any(|l| l["state"] == "finished" && l["trial"] == s["trial"]))
        .map(|s| s["file"].as_str().unwrap())
        .collect();
    files.iter().filter(|f| dir.join("trials").join(f).exists()).count()
}

/// The single run folder under `results/resumable/`, once it exists.
fn run_dir(results: &Path) -> PathBuf {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(d) = std::fs::read_dir(results.join("resumable")).ok().and_then(|mut d| d.next()) {
            return d.unwrap().path();
        }
        assert!(Instant::now() < deadline, "no run folder appeared");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Wait until `n` more trials than now have finished (by the journal) or the child exits;
/// true if it is still running.
fn wait_for(child: &mut Child, dir: &Path, n: usize) -> bool {
    let n = finished(dir) + n;
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        if finished(dir) >= n {
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("no progress in 60 s");
}

fn signal(child: &Child, sig: &str) {
    assert!(Command::new("kill").arg(format!("-{sig}")).arg(child.id().to_string()).status().unwrap().success());
}

fn uninterrupted(file: &Path, tmp: &TempDir) -> String {
    let results = tmp.path().join("straight");
    let out = start_run(file, &results).wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::read_to_string(run_dir(&results).join("summary.json")).unwrap()
}

/// Each trial has exactly one `finished` line whose outcome is `completed`.
fn assert_each_completed_once(dir: &Path) {
    let mut completed: BTreeMap<usize, usize> = BTreeMap::new();
    for (trial, state, status) in journal(dir) {
        if state == "finished" && status.as_deref() == Some("completed") {
            *completed.entry(trial).or_default() += 1;
        }
    }
    assert_eq!(completed.len(), TRIALS, "{completed:?}");
    assert!(completed.values().all(|&n| n == 1), "a trial completed twice: {completed:?}");
}

#[test]
fn sigkill_at_several_points_then_resume_gives_the_uninterrupted_tables() {
    let tmp = TempDir::new("resume-kill");
    let file = protocol(&tmp);
    let expected = uninterrupted(&file, &tmp);

    let results = tmp.path().join("killed");
    let mut child = start_run(&file, &results);
    let dir = run_dir(&results);
    // Kill before the first trial finished, then each time two more have.
    let mut kills = 0;
    let mut cut = 0;
    let mut logged_cut = 0;
    for target in [0, 2, 2, 2] {
        if target > 0 {
            child = start_resume(&dir);
        }
        if !wait_for(&mut child, &dir, target) {
            break;
        }
        // Let the trials in progress get going (the journal says started).
        let deadline = Instant::now() + Duration::from_secs(10);
        while cut_off(&dir) == 0 && Instant::now() < deadline && child.try_wait().unwrap().is_none() {
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(5));
        signal(&child, "KILL");
        let _ = child.wait();
        kills += 1;
        cut += cut_off(&dir);
        // A trial can be killed after its `started` line but before its log was created.
        logged_cut += cut_off_logs(&dir);
    }
    assert!(kills >= 3, "the run finished before it could be killed three times");
    assert!(cut > 0, "no kill landed inside a trial");
    // Resume to the end.
    let out = start_resume(&dir).wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), dir.display().to_string());

    assert_each_completed_once(&dir);
    // Every cut-off trial's partial log was kept aside, none lost.
    let partial = std::fs::read_dir(dir.join("trials/partial")).map(|d| d.count()).unwrap_or(0);
    assert_eq!(partial, logged_cut, "{partial} partial logs for {logged_cut} cut-off trials with a log");
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
    let run: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["resumed"].as_array().unwrap().len(), kills);
    let beat: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("heartbeat.json")).unwrap()).unwrap();
    assert_eq!((beat["state"].as_str(), beat["trials_done"].as_u64()), (Some("finished"), Some(TRIALS as u64)));
    // Nothing left to do: a second resume runs nothing and gives the same tables.
    let again = start_resume(&dir).wait_with_output().unwrap();
    assert!(again.status.success());
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
    assert_each_completed_once(&dir);
}

#[test]
fn sigint_at_several_points_then_resume_gives_the_uninterrupted_tables() {
    let tmp = TempDir::new("resume-int");
    let file = protocol(&tmp);
    let expected = uninterrupted(&file, &tmp);

    let results = tmp.path().join("interrupted");
    let mut first = Some(start_run(&file, &results));
    let dir = run_dir(&results);
    let mut interrupts = 0;
    for target in [1, 2, 2] {
        let mut child = first.take().unwrap_or_else(|| start_resume(&dir));
        if !wait_for(&mut child, &dir, target) {
            break;
        }
        signal(&child, "INT");
        let out = child.wait_with_output().unwrap();
        if out.status.code() == Some(0) {
            break; // it finished just before the signal
        }
        assert_eq!(out.status.code(), Some(130), "{}", String::from_utf8_lossy(&out.stderr));
        interrupts += 1;
        // Ctrl-C writes the tables so far, saying which trials were cut off.
        let summary = std::fs::read_to_string(dir.join("summary.json")).unwrap();
        assert!(summary.contains("\"skipped\"") || summary.contains("\"aborted\""), "{summary}");
    }
    assert!(interrupts >= 2, "the run finished before it could be interrupted twice");
    let out = start_resume(&dir).wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_each_completed_once(&dir);
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
}

#[test]
fn resume_refuses_a_changed_experiment_and_a_live_run() {
    let tmp = TempDir::new("resume-refuse");
    let file = protocol(&tmp);
    let results = tmp.path().join("r");
    let mut child = start_run(&file, &results);
    let dir = run_dir(&results);
    assert!(wait_for(&mut child, &dir, 1), "finished too soon");
    // While it runs, a resume is refused.
    let live = softtrack().arg("resume").arg(&dir).output().unwrap();
    let stderr = String::from_utf8_lossy(&live.stderr);
    assert_eq!(live.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("is still running (pid"), "{stderr}");
    signal(&child, "KILL");
    let _ = child.wait();
    // The file changes under the run: a resume would mix two plans.
    std::fs::write(&file, std::fs::read_to_string(&file).unwrap().replace("q2.toml", "q3.toml")).unwrap();
    let changed = softtrack().arg("resume").arg(&dir).output().unwrap();
    let stderr = String::from_utf8_lossy(&changed.stderr);
    assert_eq!(changed.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("is not the experiment") && stderr.contains("case \"q2\" differs in name"), "{stderr}");
}

#[test]
fn three_shards_merged_equal_the_single_run() {
    let tmp = TempDir::new("shards");
    let file = protocol(&tmp);
    let expected = uninterrupted(&file, &tmp);
    let results = tmp.path().join("shards");
    let mut dirs = Vec::new();
    for k in 1..=3 {
        let out = softtrack()
            .arg("run")
            .arg(&file)
            .args(SETS)
            .args(["--quiet", "--shard", &format!("{k}/3"), "--results"])
            .arg(&results)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let dir = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
        assert!(dir.display().to_string().ends_with(&format!("-shard-{k}-of-3")), "{}", dir.display());
        assert_eq!(std::fs::read_dir(dir.join("trials")).unwrap().count(), 3);
        dirs.push(dir);
    }
    // Merge takes the shards in any order.
    dirs.reverse();
    let merged = tmp.path().join("merged");
    let missing = softtrack().arg("merge").args(&dirs[..2]).arg("--out").arg(&merged).output().unwrap();
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("shard 1/3 is missing: merge needs every shard"));
    let out = softtrack().arg("merge").args(&dirs).arg("--out").arg(&merged).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read_to_string(merged.join("summary.json")).unwrap(), expected);
    assert_eq!(std::fs::read_dir(merged.join("trials")).unwrap().count(), TRIALS);
    // The merged folder is a run folder like any other: its report rebuilds the same tables.
    let report = softtrack().arg("report").arg(&merged).output().unwrap();
    assert!(report.status.success(), "{}", String::from_utf8_lossy(&report.stderr));
    assert_eq!(std::fs::read_to_string(merged.join("summary.json")).unwrap(), expected);
}

#[test]
fn fail_fast_skips_the_trials_after_an_abort_and_resume_leaves_the_abort_alone() {
    let tmp = TempDir::new("fail-fast");
    // A linear arm (no stops) asked for a 1.1 rad move in 2 s overshoots past its range, in
    // every trial (as in tracking.rs).
    let run = softtrack()
        .args(["run", "experiments/q1.toml", "--quiet", "--jobs", "1", "--fail-fast", "--results"])
        .arg(tmp.path())
        .args(["--set", "backend.preset=linear", "--set", "repetitions=3"])
        .args(["--set", "joints.abad.trajectory.target_rad=1.3", "--set", "joints.abad.trajectory.move_s=2.0"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(4), "{stderr}");
    let dir = PathBuf::from(String::from_utf8_lossy(&run.stdout).trim());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let statuses: Vec<&str> =
        summary["trials"].as_array().unwrap().iter().map(|t| t["status"].as_str().unwrap()).collect();
    assert_eq!(statuses, ["aborted", "skipped", "skipped"]);
    let why = summary["trials"][1]["fault"].as_str().unwrap();
    assert_eq!(why, "not started: --fail-fast, and trials/q1-001.mcap aborted");
    // Resume runs the skipped trials; the aborted one is a result and stays.
    let out = softtrack().args(["resume", "--quiet"]).arg(&dir).output().unwrap();
    assert_eq!(out.status.code(), Some(4), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let statuses: Vec<&str> =
        summary["trials"].as_array().unwrap().iter().map(|t| t["status"].as_str().unwrap()).collect();
    assert_eq!(statuses, ["aborted", "aborted", "aborted"]);
    assert_eq!(journal(&dir).iter().filter(|(t, s, _)| *t == 0 && s == "started").count(), 1);
}
