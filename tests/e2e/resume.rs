//! A protocol killed at several points and resumed each time ends with every trial run to
//! completion exactly once and the tables of an uninterrupted run; likewise with Ctrl-C.
//! Shards merged give the single run's tables.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{TempDir, root, softtrack};

/// Three cases, q1, q2 and q5, of three trials of 150 s ([`SETS`]: 15 000 cycles, some tens
/// of ms) or eight of 400 s ([`LONG`]), so a kill lands inside a trial as well as between.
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
/// 24 trials of 400 s, about 1.3 s in all on 2 cores: long enough to be killed many times
/// although finished trials reach the journal only in groups a tenth of a second apart.
const LONG: [&str; 4] = ["--set", "repetitions=8", "--set", "trial.duration_s=400"];
const LONG_TRIALS: usize = 24;

fn start_run(file: &Path, results: &Path) -> Child {
    start_run_with(file, results, &SETS)
}

fn start_run_with(file: &Path, results: &Path, sets: &[&str]) -> Child {
    softtrack()
        .arg("run")
        .arg(file)
        .args(sets)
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
    wait_for_lines(child, dir, "finished", n)
}

/// Wait until `n` more `state` lines than now are in the journal or the child exits; true if
/// it is still running.
fn wait_for_lines(child: &mut Child, dir: &Path, state: &str, n: usize) -> bool {
    let count = || journal(dir).iter().filter(|(_, s, _)| s == state).count();
    let n = count() + n;
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        if count() >= n {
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
    uninterrupted_with(file, tmp, &SETS).0
}

/// The summary of an uninterrupted run, and how long it took.
fn uninterrupted_with(file: &Path, tmp: &TempDir, sets: &[&str]) -> (String, Duration) {
    let results = tmp.path().join("straight");
    let t0 = Instant::now();
    let out = start_run_with(file, &results, sets).wait_with_output().unwrap();
    let took = t0.elapsed();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    (std::fs::read_to_string(run_dir(&results).join("summary.json")).unwrap(), took)
}

/// Each trial has exactly one `finished` line whose outcome is `completed`.
fn assert_each_completed_once(dir: &Path) {
    assert_each_of_completed_once(dir, TRIALS);
}

fn assert_each_of_completed_once(dir: &Path, trials: usize) {
    let mut completed: BTreeMap<usize, usize> = BTreeMap::new();
    for (trial, state, status) in journal(dir) {
        if state == "finished" && status.as_deref() == Some("completed") {
            *completed.entry(trial).or_default() += 1;
        }
    }
    assert_eq!(completed.len(), trials, "{completed:?}");
    assert!(completed.values().all(|&n| n == 1), "a trial completed twice: {completed:?}");
}

#[test]
fn sigkill_at_several_points_then_resume_gives_the_uninterrupted_tables() {
    let tmp = TempDir::new("resume-kill");
    let file = protocol(&tmp);
    let expected = uninterrupted_with(&file, &tmp, &LONG).0;

    let results = tmp.path().join("killed");
    let mut child = start_run_with(&file, &results, &LONG);
    let dir = run_dir(&results);
    // Kill before the first trial finished, then each time two more have.
    let mut kills = 0;
    let mut cut = 0;
    let mut logged_cut = 0;
    let mut resumes = 0;
    for target in [0, 2, 2, 2] {
        if target > 0 {
            child = start_resume(&dir);
            resumes += 1;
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

    assert_each_of_completed_once(&dir, LONG_TRIALS);
    // Every cut-off trial's partial log was kept aside, none lost.
    let partial = std::fs::read_dir(dir.join("trials/partial")).map(|d| d.count()).unwrap_or(0);
    assert_eq!(partial, logged_cut, "{partial} partial logs for {logged_cut} cut-off trials with a log");
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
    let run: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
    // Each resume is recorded, the last one (to the end) too.
    assert_eq!(run["resumed"].as_array().unwrap().len(), resumes + 1);
    let beat: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("heartbeat.json")).unwrap()).unwrap();
    assert_eq!((beat["state"].as_str(), beat["trials_done"].as_u64()), (Some("finished"), Some(LONG_TRIALS as u64)));
    // Nothing left to do: a second resume runs nothing and gives the same tables.
    let again = start_resume(&dir).wait_with_output().unwrap();
    assert!(again.status.success());
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
    assert_each_of_completed_once(&dir, LONG_TRIALS);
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
    // Finished lines reach the journal in groups, a tenth of a second apart, so the
    // interrupts are timed by trials started: the third trial of a run starts once one of the
    // first two has finished.
    for _ in 0..3 {
        let mut child = first.take().unwrap_or_else(|| start_resume(&dir));
        if !wait_for_lines(&mut child, &dir, "started", 3) {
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
    // A shard given twice (a task that ran twice) names both folders.
    let twice = [&dirs[..], &dirs[..1]].concat();
    let dup = softtrack().arg("merge").args(&twice).arg("--out").arg(&merged).output().unwrap();
    let stderr = String::from_utf8_lossy(&dup.stderr);
    assert_eq!(dup.status.code(), Some(2), "{stderr}");
    let both = format!("shard 3/3 is given more than once: {} and {}", dirs[0].display(), dirs[0].display());
    assert!(stderr.contains(&both), "{stderr}");
    let out = softtrack().arg("merge").args(&dirs).arg("--out").arg(&merged).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read_to_string(merged.join("summary.json")).unwrap(), expected);
    assert_eq!(std::fs::read_dir(merged.join("trials")).unwrap().count(), TRIALS);
    // Merge draws the plots and the report page of the single run, byte for byte.
    let single = run_dir(&tmp.path().join("straight"));
    for file in ["report.md", "plots/q1.svg", "plots/q2.svg", "plots/q5.svg"] {
        let (a, b) = (std::fs::read(merged.join(file)), std::fs::read(single.join(file)));
        assert!(a.is_ok() && a.ok() == b.ok(), "{file} differs from the single run's");
    }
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

/// SplitMix64: the test's own reproducible randomness.
struct SplitMix(u64);

impl SplitMix {
    fn below(&mut self, n: u64) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        (z ^ (z >> 31)) % n.max(1)
    }
}

/// Cut the journal's last whole line at a random byte, as a power cut tears the write in
/// flight. False if there is no whole line to cut.
fn tear_last_line(dir: &Path, rng: &mut SplitMix) -> bool {
    let path = dir.join("journal.jsonl");
    let bytes = std::fs::read(&path).unwrap_or_default();
    if !bytes.ends_with(b"\n") {
        return false;
    }
    let start = bytes[..bytes.len() - 1].iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let keep = start as u64 + rng.below((bytes.len() - start) as u64);
    std::fs::OpenOptions::new().write(true).open(&path).unwrap().set_len(keep).unwrap();
    true
}

/// Cut short the newest log in trials/ that no `finished` line vouches for, as a power cut
/// loses the tail of a log still in the page cache. False if there is none.
fn cut_newest_unvouched_log(dir: &Path, rng: &mut SplitMix) -> bool {
    let vouched: Vec<String> = journal_lines(dir)
        .iter()
        .filter(|l| l["state"] == "finished")
        .filter_map(|l| l["outcome"]["file"].as_str().map(|f| f.trim_start_matches("trials/").to_string()))
        .collect();
    let newest = std::fs::read_dir(dir.join("trials"))
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().ends_with(".mcap"))
        .filter(|e| !vouched.iter().any(|v| *v == *e.file_name().to_string_lossy()))
        .max_by_key(|e| e.metadata().unwrap().modified().unwrap());
    let Some(log) = newest else { return false };
    let len = log.metadata().unwrap().len();
    std::fs::OpenOptions::new().write(true).open(log.path()).unwrap().set_len(rng.below(len.max(1))).unwrap();
    true
}

/// Power cuts and kills at random: forty times a protocol is started or resumed and killed
/// at a random moment; after a third of the kills the journal's last line is cut at a random
/// byte (a write torn by a power cut), after another third the newest log that no `finished`
/// line vouches for is cut short (its tail was still in the page cache). At the end every
/// trial completed exactly once and the tables are the uninterrupted run's, byte for byte.
#[test]
fn killed_and_torn_at_random_forty_times_then_resumed_gives_the_uninterrupted_tables() {
    let tmp = TempDir::new("resume-torn");
    let file = protocol(&tmp);
    let (expected, took) = uninterrupted_with(&file, &tmp, &LONG);
    // A kill comes at most a twelfth of the whole run after the start, so that no few kills
    // finish it, and late enough for a group of finished trials to be committed now and then.
    let span_ms = (took.as_millis() as u64 / 12).max(250);
    let mut rng = SplitMix(0x5eed_2026);
    let results = tmp.path().join("torn");
    let mut dir = None::<PathBuf>;
    let (mut kills, mut tears, mut cuts) = (0, 0, 0);
    for _ in 0..40 {
        let mut child = match &dir {
            None => start_run_with(&file, &results, &LONG),
            Some(d) => start_resume(d),
        };
        let d = dir.get_or_insert_with(|| run_dir(&results)).clone();
        // The first run is killed once it has its journal, so that it is a run to resume.
        while !d.join("journal.jsonl").exists() && child.try_wait().unwrap().is_none() {
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(rng.below(span_ms)));
        let killed = child.try_wait().unwrap().is_none();
        if killed {
            signal(&child, "KILL");
            kills += 1;
        }
        let out = child.wait_with_output().unwrap();
        assert!(killed || out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        match rng.below(3) {
            0 => tears += usize::from(tear_last_line(&d, &mut rng)),
            1 => cuts += usize::from(cut_newest_unvouched_log(&d, &mut rng)),
            _ => {}
        }
    }
    eprintln!("{kills} kills, {tears} journals torn, {cuts} logs cut (a whole run takes {took:?})");
    assert!(kills >= 10 && tears >= 1 && cuts >= 1, "{kills} kills, {tears} tears, {cuts} cuts");
    let dir = dir.unwrap();
    let out = start_resume(&dir).wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_each_of_completed_once(&dir, LONG_TRIALS);
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
    // What the report rebuilds from the logs alone agrees: no cut log was taken for a trial.
    let report = softtrack().arg("report").arg(&dir).output().unwrap();
    assert!(report.status.success(), "{}", String::from_utf8_lossy(&report.stderr));
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
}

/// A cluster task that is requeued runs the same command line again. With `--run-id` it finds
/// its folder and goes on where it stopped, instead of starting a second run beside it.
#[test]
fn a_run_with_a_fixed_id_started_again_goes_on_where_it_stopped() {
    let tmp = TempDir::new("run-id");
    let file = protocol(&tmp);
    let expected = uninterrupted_with(&file, &tmp, &LONG).0;
    let results = tmp.path().join("r");
    let start = |id: &str| {
        softtrack()
            .arg("run")
            .arg(&file)
            .args(LONG)
            .args(["--quiet", "--jobs", "2", "--run-id", id, "--results"])
            .arg(&results)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut child = start("4242");
    let dir = results.join("resumable/4242");
    let deadline = Instant::now() + Duration::from_secs(20);
    while !dir.join("journal.jsonl").exists() {
        assert!(Instant::now() < deadline, "no journal in {}", dir.display());
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(wait_for(&mut child, &dir, 2), "finished before it could be killed");
    signal(&child, "KILL");
    let _ = child.wait();
    let again = start("4242").wait_with_output().unwrap();
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    assert_eq!(String::from_utf8_lossy(&again.stdout).trim(), dir.display().to_string());
    assert_eq!(std::fs::read_dir(results.join("resumable")).unwrap().count(), 1, "a second run folder appeared");
    assert_each_of_completed_once(&dir, LONG_TRIALS);
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
    // The same id for another plan is refused, naming what differs.
    let other = softtrack()
        .arg("run")
        .arg(&file)
        .args(["--quiet", "--run-id", "4242", "--set", "repetitions=2", "--results"])
        .arg(&results)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&other.stderr);
    assert_eq!(other.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("case \"q1\" differs in repetitions; give another --run-id for another run"), "{stderr}");
    // An id names one folder, nothing above it.
    let bad = softtrack().args(["run", "experiments/q1.toml", "--run-id", "../x"]).output().unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected letters, digits"));
}

/// A resume whose experiment file no longer validates says why, to the key: the whole cause
/// chain, not only "cannot reload the experiment".
#[test]
fn regression_a_resume_whose_experiment_no_longer_validates_names_the_key() {
    let tmp = crate::util::TempDir::new("resume-invalid");
    let file = tmp.path().join("short.toml");
    let q1 = crate::util::root().join("experiments/q1.toml");
    let text = format!(
        "extends = {:?}\nrepetitions = 2\n[trial]\nduration_s = 0.5\nsteady_state_window = {{ start_s = 0.2 }}\n",
        q1.display().to_string()
    );
    std::fs::write(&file, &text).unwrap();
    let results = tmp.path().join("results");
    let run =
        crate::util::softtrack().arg("run").arg(&file).arg("--quiet").arg("--results").arg(&results).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let dir = String::from_utf8_lossy(&run.stdout).lines().last().unwrap().trim().to_string();
    std::fs::write(&file, text.replace("repetitions = 2", "repetitions = -1")).unwrap();
    let resume = crate::util::softtrack().args(["resume", &dir]).output().unwrap();
    let stderr = String::from_utf8_lossy(&resume.stderr);
    assert_eq!(resume.status.code(), Some(2), "{stderr}");
    assert_eq!(
        stderr,
        format!(
            "error: cannot reload the experiment the run started from\n  caused by: {}:2:15: repetitions = -1: \
             invalid value: integer `-1`, expected u32\n",
            file.display()
        )
    );
}

#[test]
fn regression_a_run_that_logs_nothing_killed_twice_then_resumed_gives_the_uninterrupted_tables() {
    let tmp = TempDir::new("resume-no-log");
    let file = protocol(&tmp);
    // Ten times LONG's trials: without logs they run that much faster.
    let sets = ["--set", "repetitions=8", "--set", "trial.duration_s=4000", "--set", "trial.log=\"none\""];
    let expected = uninterrupted_with(&file, &tmp, &sets).0;
    let results = tmp.path().join("killed");
    let mut child = start_run_with(&file, &results, &sets);
    let dir = run_dir(&results);
    for kill in 0..2 {
        if kill > 0 {
            child = start_resume(&dir);
        }
        assert!(wait_for(&mut child, &dir, 2), "the run finished before kill {kill}");
        signal(&child, "KILL");
        let _ = child.wait();
    }
    let out = start_resume(&dir).wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_each_of_completed_once(&dir, LONG_TRIALS);
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
    // No log was ever written, nor set aside.
    assert_eq!(std::fs::read_dir(dir.join("trials")).unwrap().count(), 0);
}

/// A sweep's run.json writes its merged file once and each point's keys: a sweep cut short
/// (its journal's last trials lost, as a kill loses them) resumes against that record, runs
/// just the lost trials, and ends with the tables of the sweep run whole.
#[test]
fn a_sweep_cut_short_resumes_against_its_points_keys_to_the_whole_runs_tables() {
    let tmp = TempDir::new("sweep-resume");
    let file = root().join("experiments/sweep-gains.toml");
    let sets = ["--set", "repetitions=1"];
    let run = |name: &str| {
        let results = tmp.path().join(name);
        let out = start_run_with(&file, &results, &sets).wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    };
    let expected = std::fs::read_to_string(run("whole").join("summary.json")).unwrap();
    let dir = run("cut");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(record["sweep_bases"].as_array().unwrap().len(), 1);
    let point = &record["cases"][0];
    assert!(point.get("resolved_config").is_none(), "{point}");
    assert_eq!(point["resolved_point"]["keys"]["joints.abad.controller.wn_rad_per_s"], 4.0, "{point}");
    // Keep the journal's lines up to the sixth trial's `finished`: the other six run again.
    let text = std::fs::read_to_string(dir.join("journal.jsonl")).unwrap();
    let mut finished = 0;
    let kept: String = text
        .lines()
        .take_while(|l| {
            let go = finished < 6;
            finished += usize::from(l.contains("\"finished\""));
            go
        })
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(dir.join("journal.jsonl"), kept).unwrap();
    let resumed = start_resume(&dir).wait_with_output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert_each_of_completed_once(&dir, 12);
    assert_eq!(std::fs::read_to_string(dir.join("summary.json")).unwrap(), expected);
}

/// A run of more than 50 cases compresses its journal once its tables are written. Cut short
/// (its compressed journal holding only its first trials, as a kill leaves the text, then
/// compressed), it resumes from journal.jsonl.zst: the lost trials run again, the tables are
/// the whole run's (summary.parquet too), and the journal is compressed again at the end.
/// A sweep of 6 × 10 = 60 short trials that log nothing (a large run: more than 50 cases),
/// written to `tmp`, with the xi values starting at `xi_from`.
fn sixty_point_sweep(tmp: &TempDir, xi_from: f64) -> PathBuf {
    let wn = (0..6).map(|i| format!("{:.1}", 4.0 + 0.5 * f64::from(i))).collect::<Vec<_>>().join(", ");
    let xi = (0..10).map(|i| format!("{:.2}", xi_from + 0.05 * f64::from(i))).collect::<Vec<_>>().join(", ");
    let file = tmp.path().join("wide.toml");
    std::fs::write(
        &file,
        format!(
            "extends = \"{}\"\nname = \"wide\"\nrepetitions = 1\n[trial]\nduration_s = 2.0\nlog = \"none\"\n\
             steady_state_window = {{ start_s = 1.5 }}\n[joints.abad.trajectory]\nmove_s = 1.0\n[sweep.grid]\n\
             \"joints.abad.controller.wn_rad_per_s\" = [{wn}]\n\"joints.abad.controller.xi\" = [{xi}]\n",
            root().join("experiments/q1.toml").display()
        ),
    )
    .unwrap();
    file
}

/// The five tables of a large run, as compared.
const LARGE_RUN_TABLES: [&str; 5] = ["summary.json", "summary.csv", "summary.parquet", "summary.md", "manifest.json"];

fn tables_of(dir: &Path) -> Vec<Vec<u8>> {
    LARGE_RUN_TABLES.iter().map(|t| std::fs::read(dir.join(t)).unwrap()).collect()
}

#[test]
fn a_large_sweep_resumes_from_its_compressed_journal_to_the_whole_runs_tables() {
    let tmp = TempDir::new("large-resume");
    let file = sixty_point_sweep(&tmp, 0.6);
    let run = |name: &str| {
        let out = start_run_with(&file, &tmp.path().join(name), &[]).wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    };
    let tables = LARGE_RUN_TABLES;
    let expected = tables_of(&run("whole"));
    let dir = run("cut");
    assert!(!dir.join("journal.jsonl").exists() && dir.join("journal.jsonl.zst").exists());
    let text = zstd::decode_all(&std::fs::read(dir.join("journal.jsonl.zst")).unwrap()[..]).unwrap();
    let text = String::from_utf8(text).unwrap();
    // The lines up to the 20th trial's `finished`: the other 40 run again.
    let mut finished = 0;
    let lines: Vec<&str> = text
        .lines()
        .take_while(|l| {
            let go = finished < 20;
            finished += usize::from(l.contains("\"finished\""));
            go
        })
        .collect();
    let kept_trials = lines.iter().filter(|l| l.contains("\"finished\"")).count();
    assert_eq!(kept_trials, 20);
    let kept: String = lines.iter().map(|l| format!("{l}\n")).collect();
    std::fs::write(dir.join("journal.jsonl.zst"), zstd::encode_all(kept.as_bytes(), 1).unwrap()).unwrap();
    let resumed = start_resume(&dir).wait_with_output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert!(!dir.join("journal.jsonl").exists() && dir.join("journal.jsonl.zst").exists());
    // The resume read the compressed journal: it kept what it said, and ran only the rest.
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
    let resumed = &record["resumed"][0];
    assert_eq!(
        (resumed["trials_kept"].as_u64(), resumed["trials_to_run"].as_u64()),
        (Some(kept_trials as u64), Some(60 - kept_trials as u64)),
        "{resumed}"
    );
    for (t, want) in tables.iter().zip(&expected) {
        assert!(std::fs::read(dir.join(t)).unwrap() == *want, "{t} differs from the whole run's");
    }
    let text = zstd::decode_all(&std::fs::read(dir.join("journal.jsonl.zst")).unwrap()[..]).unwrap();
    let finished = String::from_utf8(text).unwrap().lines().filter(|l| l.contains("\"finished\"")).count();
    assert!(finished >= 60, "{finished} finished lines for 60 trials");
}

/// A large run's run.json records its sweep as its grid, one entry for its 60 points. Its
/// shards merge to the whole run's tables (regression: a merge read back every completed
/// trial's log for the plots, and a trial that logs nothing has none, so a merge of such a
/// sweep failed on its first); a point reruns from that record; a resume refuses a grid that
/// changed.
#[test]
fn regression_a_large_sweep_recorded_as_its_grid_merges_reruns_and_refuses_another_grid() {
    let tmp = TempDir::new("large-grid");
    let file = sixty_point_sweep(&tmp, 0.6);
    let run = |name: &str, sets: &[&str]| {
        let out = start_run_with(&file, &tmp.path().join(name), sets).wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    };
    let whole = run("whole", &[]);
    let text = std::fs::read_to_string(whole.join("run.json")).unwrap();
    let record: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cases = record["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 1, "{text}");
    let points = &cases[0]["points"];
    assert_eq!((points["first"].as_u64(), points["count"].as_u64()), (Some(0), Some(60)), "{points}");
    assert_eq!(points["name_prefix"], "wide", "{points}");
    // The grid's keys in their order, the first the slowest, each with its values.
    let grid = &points["sweep"]["grid"];
    assert_eq!(
        (&grid[0][0], &grid[1][0]),
        (&"joints.abad.controller.wn_rad_per_s".into(), &"joints.abad.controller.xi".into())
    );
    assert_eq!((grid[0][1].as_array().unwrap().len(), grid[1][1].as_array().unwrap().len()), (6, 10), "{points}");
    assert!(text.len() < 20_000, "run.json is {} bytes", text.len());

    let shards: Vec<PathBuf> = (1..=2).map(|k| run("shards", &["--shard", &format!("{k}/2")])).collect();
    let merged = tmp.path().join("merged");
    let out = softtrack().arg("merge").args(&shards).arg("--out").arg(&merged).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(tables_of(&merged) == tables_of(&whole), "the merged tables differ from the whole run's");
    assert!(merged.join("journal.jsonl.zst").exists() && merged.join("report.md").exists());

    let point = "wide-wn_rad_per_s=5.5-xi=0.85";
    let out = softtrack().arg("rerun").arg(&whole).args(["--cases", point]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let reruns = std::fs::read_dir(whole.join("reruns")).unwrap().next().unwrap().unwrap().path();
    assert!(reruns.join(format!("trials/{point}-001.mcap")).exists(), "{}", reruns.display());

    // The same folder against a grid whose xi values moved.
    sixty_point_sweep(&tmp, 0.65);
    let out = softtrack().arg("resume").arg(&whole).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("case \"wide-wn_rad_per_s=4.0-xi=0.65\" differs in points"), "{stderr}");
}
