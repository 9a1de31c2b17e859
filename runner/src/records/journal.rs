//! `journal.jsonl` in the run folder: an append-only record of each trial's state, one JSON
//! object per line, synced before the run goes on. It is what `softtrack resume` reads after
//! a kill -9, a power cut or Ctrl-C, and what `softtrack merge` joins shards from.
//!
//! A trial gets a `started` line before its MCAP is created and a `finished` line, holding
//! its whole outcome, after its MCAP is closed and synced. So a trial with a `finished` line
//! has a complete log on disk; one with only `started` was cut off, and its log is partial.
//! A trial skipped without starting gets only a `finished` line, with status `skipped`.
//! The run's tables are written from the journal, so a run never holds its outcomes.
//!
//! A run of more than 50 cases compresses its journal once its tables are written
//! ([`compact`]): `journal.jsonl.zst` holds the same lines (`zstdcat` prints them), at about a
//! fifth of the size, since a sweep's journal is most of its folder. Every reader here reads
//! either file, and a resume that appends to it makes it plain text again first.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::trial::identity::TrialOutcome;

pub const FILE_NAME: &str = "journal.jsonl";
/// The journal once compressed ([`compact`]).
pub const COMPACT_NAME: &str = "journal.jsonl.zst";

#[derive(Debug, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "lowercase")]
enum Line {
    /// `trial` is the trial's index in the plan (all cases' repetitions in order).
    Started {
        trial: usize,
        file: String,
    },
    Finished {
        trial: usize,
        outcome: TrialOutcome,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("cannot read {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error(transparent)]
    Unreadable(#[from] crate::storage::ReadError),
    #[error(transparent)]
    Sync(#[from] crate::storage::WriteError),
    /// A group of finished trials could not be committed; nothing was appended since.
    #[error("{0}")]
    Commit(String),
    #[error("{path}:{line}: not a journal line: {message}")]
    Corrupt { path: String, line: usize, message: String },
    #[error("cannot append to {path}: {source}")]
    Write { path: String, source: std::io::Error },
}

/// How long a finished trial waits for others to share its group's syncs, at most.
pub const GROUP_TIME: Duration = Duration::from_millis(100);
/// How many finished trials make a group at most, whatever the time. Sweeps of short trials
/// finish a few thousand a second; each group costs a `syncfs`, so a group of 100 made such a
/// sweep a quarter slower than one bounded by time alone.
pub const GROUP_TRIALS: usize = 1000;

/// The journal of a run that is writing it.
///
/// A `started` line is written at once (one `write`, not synced: the page cache outlives a
/// killed process, and a `started` line lost in a power cut only makes its trial look
/// unstarted, which resume runs anyway). A `finished` line waits in a group: every
/// [`GROUP_TIME`], or once [`GROUP_TRIALS`] trials have finished, a committer thread syncs
/// the group's logs and the `trials/` folder, then appends the group's lines in one write and
/// syncs the journal. So a `finished` line is never on disk before its log is, and a power cut
/// loses at most the trials of one group, which resume runs again; the run pays a few syncs a
/// group instead of three a trial.
pub struct Journal {
    path: PathBuf,
    shared: Arc<Shared>,
    committer: Option<std::thread::JoinHandle<()>>,
}

struct Shared {
    path: PathBuf,
    trials_dir: PathBuf,
    file: Mutex<File>,
    group: Mutex<Group>,
    wake: Condvar,
}

#[derive(Default)]
struct Group {
    /// The `finished` lines waiting, whole, one after the other.
    lines: Vec<u8>,
    /// The logs those lines vouch for, still open, to be synced first.
    logs: Vec<PathBuf>,
    count: usize,
    since: Option<Instant>,
    closing: bool,
    /// The first failure of a commit; nothing is appended after it.
    failed: Option<String>,
    /// Groups committed so far, and whether one is being committed now (for `flush`).
    committed: u64,
    busy: bool,
    /// `flush` wants the queued lines committed now.
    urgent: bool,
}

/// A torn last line cut off a journal before anything was appended to it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct TornTail {
    /// Its line number (1-based).
    pub line: usize,
    /// The bytes cut off.
    pub bytes: u64,
}

impl std::fmt::Display for TornTail {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{FILE_NAME}:{}: cut off a torn last line ({} bytes) that a crash or power cut left; its trial runs again",
            self.line, self.bytes
        )
    }
}

/// Cut a torn last line (one without its newline, as a crash in the middle of a write or a
/// power cut leaves) off `<run_dir>/journal.jsonl`, so that what is appended next starts on a
/// line of its own. Reading alone needs no repair: a torn last line is ignored.
///
/// Only the file's end is read to find that line, and its number is counted through the file
/// a block at a time: a sweep's journal is most of a gigabyte, and a resume opens it.
pub fn repair(run_dir: &Path) -> Result<Option<TornTail>, JournalError> {
    use std::io::{Read, Seek, SeekFrom};
    let path = run_dir.join(FILE_NAME);
    let shown = || path.display().to_string();
    let (mut file, size) = match crate::storage::open_regular(&path) {
        Ok(opened) => opened,
        Err(e) if e.is_not_found() => return Ok(None),
        Err(e) => return Err(JournalError::Unreadable(e)),
    };
    if size == 0 {
        return Ok(None);
    }
    let read_err = |source| JournalError::Read { path: shown(), source };
    // The blocks before `end`, last first, until one holds a newline: where the torn line starts.
    let mut block = vec![0u8; 64 << 10];
    let (mut end, mut keep) = (size, 0);
    while end > 0 {
        let start = end.saturating_sub(block.len() as u64);
        let part = &mut block[..(end - start) as usize];
        file.seek(SeekFrom::Start(start)).and_then(|_| file.read_exact(part)).map_err(read_err)?;
        if end == size && part.last() == Some(&b'\n') {
            return Ok(None);
        }
        if let Some(i) = part.iter().rposition(|&b| b == b'\n') {
            keep = start + i as u64 + 1;
            break;
        }
        end = start;
    }
    let mut lines = 0;
    file.seek(SeekFrom::Start(0)).map_err(read_err)?;
    let mut kept = (&mut file).take(keep);
    loop {
        let n = kept.read(&mut block).map_err(read_err)?;
        if n == 0 {
            break;
        }
        lines += block[..n].iter().filter(|&&b| b == b'\n').count();
    }
    let file =
        OpenOptions::new().write(true).open(&path).map_err(|source| JournalError::Write { path: shown(), source })?;
    file.set_len(keep)
        .and_then(|()| file.sync_all())
        .map_err(|source| JournalError::Write { path: shown(), source })?;
    Ok(Some(TornTail { line: lines + 1, bytes: size - keep }))
}

/// The journal's lines as written, from journal.jsonl or, compacted, from journal.jsonl.zst,
/// with the file's name for errors; none if there is neither (the run died before its first
/// trial).
fn lines(run_dir: &Path) -> Result<Option<(Box<dyn std::io::BufRead>, String)>, JournalError> {
    for (name, compressed) in [(FILE_NAME, false), (COMPACT_NAME, true)] {
        let path = run_dir.join(name);
        let shown = path.display().to_string();
        let file = match crate::storage::open_regular(&path) {
            Ok((file, _)) => file,
            Err(e) if e.is_not_found() => continue,
            Err(e) => return Err(e.into()),
        };
        if !compressed {
            return Ok(Some((Box::new(std::io::BufReader::new(file)), shown)));
        }
        let decoder = zstd::Decoder::new(file).map_err(|source| JournalError::Read { path: shown.clone(), source })?;
        return Ok(Some((Box::new(std::io::BufReader::new(decoder)), shown)));
    }
    Ok(None)
}

/// Compress `<run_dir>/journal.jsonl`, which nothing appends to any more, into
/// `journal.jsonl.zst`, written whole and synced under a temporary name first, then remove
/// it. zstd's level 1, with its frame's checksum: at 10⁵ trials its 202 MB become about 41 MB
/// in a second (level 3 made 49 MB, level 9 44 MB in ten times the time).
pub fn compact(run_dir: &Path) -> Result<(), JournalError> {
    compress(run_dir)?;
    remove_plain(run_dir)
}

/// The first half of [`compact`]: `journal.jsonl.zst` written beside `journal.jsonl`, which
/// every reader still reads first, so that the tables can be read from it meanwhile.
pub fn compress(run_dir: &Path) -> Result<(), JournalError> {
    let (file, _) = crate::storage::open_regular(&run_dir.join(FILE_NAME))?;
    crate::storage::write_atomic_with(&run_dir.join(COMPACT_NAME), |w| {
        let mut encoder = zstd::Encoder::new(w, 1)?;
        encoder.include_checksum(true)?;
        std::io::copy(&mut std::io::BufReader::new(file), &mut encoder)?;
        encoder.finish().map(drop)
    })?;
    Ok(())
}

/// The second half of [`compact`]: `journal.jsonl` removed, once [`compress`] wrote the whole
/// of it into `journal.jsonl.zst`.
pub fn remove_plain(run_dir: &Path) -> Result<(), JournalError> {
    let path = run_dir.join(FILE_NAME);
    std::fs::remove_file(&path).map_err(|source| JournalError::Write { path: path.display().to_string(), source })?;
    crate::storage::sync_dir(run_dir)?;
    Ok(())
}

/// Make a compacted journal plain text again, to be appended to: journal.jsonl is written
/// whole and synced under a temporary name, then journal.jsonl.zst goes. Nothing to do for a
/// plain journal (had a crash left both, the plain one is the whole journal too).
fn expand(run_dir: &Path) -> Result<(), JournalError> {
    let (path, compacted) = (run_dir.join(FILE_NAME), run_dir.join(COMPACT_NAME));
    if path.exists() || !compacted.exists() {
        return Ok(());
    }
    let Some((mut lines, _)) = lines(run_dir)? else { return Ok(()) };
    crate::storage::write_atomic_with(&path, |w| std::io::copy(&mut lines, w).map(drop))?;
    std::fs::remove_file(&compacted)
        .map_err(|source| JournalError::Write { path: compacted.display().to_string(), source })?;
    crate::storage::sync_dir(run_dir)?;
    Ok(())
}

impl Journal {
    /// Open `<run_dir>/journal.jsonl` for appending, creating it if needed (durably), after
    /// cutting off a torn last line ([`repair`]), which is returned.
    pub fn open(run_dir: &Path) -> Result<(Journal, Option<TornTail>), JournalError> {
        let path = run_dir.join(FILE_NAME);
        let shown = || path.display().to_string();
        expand(run_dir)?;
        let torn = repair(run_dir)?;
        let existed = path.exists();
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|source| JournalError::Write { path: shown(), source })?;
        if !existed {
            crate::storage::sync_dir(run_dir)?;
        }
        let shared = Arc::new(Shared {
            path: path.clone(),
            trials_dir: run_dir.join("trials"),
            file: Mutex::new(file),
            group: Mutex::new(Group::default()),
            wake: Condvar::new(),
        });
        let s = shared.clone();
        let committer = std::thread::Builder::new()
            .name("journal".into())
            .spawn(move || s.commit_groups())
            .map_err(|source| JournalError::Write { path: shown(), source })?;
        Ok((Journal { path, shared, committer: Some(committer) }, torn))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn started(&self, trial: usize, file: &str) -> Result<(), JournalError> {
        self.shared.failure()?;
        let text = line_text(&Line::Started { trial, file: file.to_string() });
        let mut f = lock(&self.shared.file);
        f.write_all(text.as_bytes()).map_err(|source| JournalError::Write { path: self.shared.shown(), source })
    }

    /// Queue a trial's `finished` line, to be committed with its group after `log` (the
    /// trial's closed MCAP, in `trials/`) is synced. An error means an earlier
    /// group could not be committed: the run must start no more trials.
    pub fn finished(&self, trial: usize, outcome: &TrialOutcome, log: Option<PathBuf>) -> Result<(), JournalError> {
        let text = line_text(&Line::Finished { trial, outcome: outcome.clone() });
        let mut g = lock(&self.shared.group);
        if let Some(e) = &g.failed {
            return Err(JournalError::Commit(e.clone()));
        }
        g.lines.extend_from_slice(text.as_bytes());
        g.logs.extend(log);
        g.count += 1;
        g.since.get_or_insert_with(Instant::now);
        // The committer waits for a group's first line, then for its time or its last: a wake
        // for any other line would only send it back to sleep, and each costs a system call
        // (a sweep finishes thousands of trials a second).
        if g.count == 1 || g.count == GROUP_TRIALS {
            self.shared.wake.notify_all();
        }
        Ok(())
    }

    /// Commit what is queued now and wait for it (the tables are read from the journal).
    pub fn flush(&self) -> Result<(), JournalError> {
        let mut g = lock(&self.shared.group);
        let target = g.committed + u64::from(g.busy) + u64::from(g.count > 0);
        g.urgent = true;
        self.shared.wake.notify_all();
        while g.committed < target && g.failed.is_none() {
            g = self.shared.wake.wait(g).unwrap_or_else(PoisonError::into_inner);
        }
        match &g.failed {
            Some(e) => Err(JournalError::Commit(e.clone())),
            None => Ok(()),
        }
    }

    /// Commit what is queued and stop the committer.
    pub fn close(mut self) -> Result<(), JournalError> {
        self.stop();
        self.shared.failure()
    }

    fn stop(&mut self) {
        lock(&self.shared.group).closing = true;
        self.shared.wake.notify_all();
        if let Some(t) = self.committer.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Journal {
    /// A run that returns early still commits the trials that finished.
    fn drop(&mut self) {
        self.stop();
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn line_text(line: &Line) -> String {
    let mut text = serde_json::to_string(line).expect("journal lines serialise");
    text.push('\n');
    text
}

impl Shared {
    fn shown(&self) -> String {
        self.path.display().to_string()
    }

    fn failure(&self) -> Result<(), JournalError> {
        match &lock(&self.group).failed {
            Some(e) => Err(JournalError::Commit(e.clone())),
            None => Ok(()),
        }
    }

    /// The committer thread: one group after another until closed.
    fn commit_groups(&self) {
        let mut g = lock(&self.group);
        loop {
            while g.count == 0 && !g.closing {
                g = self.wake.wait(g).unwrap_or_else(PoisonError::into_inner);
            }
            if g.count == 0 {
                return;
            }
            // Wait for the group to fill, or its time to pass.
            loop {
                let due = g.since.map_or(Instant::now(), |t| t + GROUP_TIME);
                let now = Instant::now();
                if g.closing || g.urgent || g.count >= GROUP_TRIALS || now >= due {
                    break;
                }
                g = self.wake.wait_timeout(g, due - now).unwrap_or_else(PoisonError::into_inner).0;
            }
            let lines = std::mem::take(&mut g.lines);
            let logs = std::mem::take(&mut g.logs);
            (g.count, g.since, g.urgent, g.busy) = (0, None, false, true);
            let failed = g.failed.is_some();
            drop(g);
            let result = if failed { Ok(()) } else { self.commit(&lines, logs) };
            g = lock(&self.group);
            if let Err(e) = result {
                g.failed.get_or_insert(e.to_string());
            }
            g.committed += 1;
            g.busy = false;
            self.wake.notify_all();
        }
    }

    /// Logs first, then the folder that names them, then the lines that vouch for them.
    fn commit(&self, lines: &[u8], logs: Vec<PathBuf>) -> Result<(), JournalError> {
        crate::storage::sync_files(&self.trials_dir, &logs)?;
        if !logs.is_empty() {
            crate::storage::sync_dir(&self.trials_dir)?;
        }
        drop(logs);
        let mut f = lock(&self.file);
        f.write_all(lines)
            .and_then(|()| f.sync_data())
            .map_err(|source| JournalError::Write { path: self.shown(), source })
    }
}

/// The outcome on one `finished` line of a journal.
pub fn outcome_of_line(line: &str) -> Result<TrialOutcome, String> {
    // The line read as a plain struct, not as `Line`: serde reads an internally tagged enum
    // by first copying the whole line into a tree of its own values, and the tables read every
    // trial's line several times (a sweep's 10⁵ lines are 200 MB).
    #[derive(Deserialize)]
    struct AnyLine {
        state: String,
        trial: usize,
        outcome: Option<TrialOutcome>,
    }
    match serde_json::from_str::<AnyLine>(line.trim_end()) {
        Ok(AnyLine { state, outcome: Some(outcome), .. }) if state == "finished" => Ok(outcome),
        Ok(AnyLine { state, trial, .. }) if state == "started" => {
            Err(format!("expected trial {trial}'s finished line, found its started line"))
        }
        Ok(AnyLine { state, .. }) => Err(format!("not a journal line: state {state:?} with no outcome")),
        Err(e) => Err(format!("not a journal line: {e}")),
    }
}

/// The byte offset of each trial's last `finished` line, by trial index (for trials
/// `0..total`), read without holding any outcome: what a run's tables are written from.
pub fn finished_offsets(run_dir: &Path, total: usize) -> Result<Vec<Option<u64>>, JournalError> {
    use std::io::BufRead;
    #[derive(Deserialize)]
    struct Head {
        state: String,
        trial: usize,
    }
    let path = run_dir.join(FILE_NAME);
    let shown = path.display().to_string();
    let (file, _) = crate::storage::open_regular(&path)?;
    let mut reader = std::io::BufReader::new(file);
    let mut offsets = vec![None; total];
    let (mut offset, mut number, mut line) = (0u64, 0usize, Vec::new());
    loop {
        line.clear();
        let n =
            reader.read_until(b'\n', &mut line).map_err(|source| JournalError::Read { path: shown.clone(), source })?;
        // The end, or a torn last line (which may end inside a character).
        if n == 0 || !line.ends_with(b"\n") {
            break;
        }
        number += 1;
        if !line.trim_ascii().is_empty() {
            let head: Head = serde_json::from_slice(&line).map_err(|e| JournalError::Corrupt {
                path: shown.clone(),
                line: number,
                message: e.to_string(),
            })?;
            if head.state == "finished"
                && let Some(slot) = offsets.get_mut(head.trial)
            {
                *slot = Some(offset);
            }
        }
        offset += n as u64;
    }
    Ok(offsets)
}

/// What a journal says about a run's trials.
#[derive(Debug, Default)]
pub struct Replay {
    /// Trials with a `started` line, whether or not they finished.
    pub started: Vec<usize>,
    /// The last `finished` outcome of each trial that has one.
    pub finished: BTreeMap<usize, TrialOutcome>,
}

/// Read `<run_dir>/journal.jsonl`. A missing journal is an empty one (the run died before
/// its first trial). A last line without its newline was torn by a crash and is ignored; any
/// other line that does not parse is an error, since the journal would then be lying.
/// It is read a line at a time, so no limit on its size applies.
pub fn read(run_dir: &Path) -> Result<Replay, JournalError> {
    match lines(run_dir)? {
        Some((lines, shown)) => parse(lines, &shown),
        None => Ok(Replay::default()),
    }
}

/// [`read`] of a journal's bytes, `shown` naming it in errors. The torn last line may end
/// anywhere, even inside a character.
pub fn parse(bytes: impl std::io::BufRead, shown: &str) -> Result<Replay, JournalError> {
    let mut replay = Replay::default();
    each_line(bytes, shown, |line| match line {
        Line::Started { trial, .. } => replay.started.push(trial),
        Line::Finished { trial, outcome } => {
            replay.finished.insert(trial, outcome);
        }
    })?;
    Ok(replay)
}

/// How a trial's last `finished` line says it ended: what `resume` needs of it.
#[derive(Clone, Debug, PartialEq)]
pub struct Ended {
    /// It must run again (what `TrialOutcome::unfinished` says of its outcome).
    pub unfinished: bool,
    /// Its log (relative to the run folder) if it completed and kept one; else empty.
    pub log: String,
}

/// [`read`], keeping of each finished trial only how it ended: a resume of 10⁵ trials would
/// otherwise hold the whole journal and every outcome in it. Every line is still read whole,
/// so a damaged one is the same error.
pub fn read_ended(run_dir: &Path) -> Result<BTreeMap<usize, Ended>, JournalError> {
    let Some((lines, shown)) = lines(run_dir)? else { return Ok(BTreeMap::new()) };
    let mut ended = BTreeMap::new();
    each_line(lines, &shown, |line| {
        if let Line::Finished { trial, outcome } = line {
            let unfinished = outcome.unfinished();
            let completed = outcome.status == crate::trial::identity::Status::Completed;
            let log = if completed { outcome.file } else { String::new() };
            ended.insert(trial, Ended { unfinished, log });
        }
    })?;
    Ok(ended)
}

/// `f` on every whole line of a journal, in order; the torn last line, which may end
/// anywhere, even inside a character, is left out.
fn each_line(mut reader: impl std::io::BufRead, shown: &str, mut f: impl FnMut(Line)) -> Result<(), JournalError> {
    let corrupt = |line: usize, message: String| JournalError::Corrupt { path: shown.to_string(), line, message };
    let mut bytes = Vec::new();
    for number in 1.. {
        bytes.clear();
        reader
            .read_until(b'\n', &mut bytes)
            .map_err(|source| JournalError::Read { path: shown.to_string(), source })?;
        if bytes.pop() != Some(b'\n') {
            break;
        }
        let line = std::str::from_utf8(&bytes).map_err(|e| corrupt(number, format!("not UTF-8 text: {e}")))?;
        if line.trim().is_empty() {
            continue;
        }
        f(serde_json::from_str::<Line>(line).map_err(|e| corrupt(number, e.to_string()))?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trial::identity::Status;

    fn outcome(case: &str, metric: f64) -> TrialOutcome {
        let m = crate::trial::metrics::JointMetrics {
            samples: 3,
            effort_pwm2_s: metric,
            measured: crate::trial::metrics::ErrorStats { mse_rad2: metric / 3.0, ..Default::default() },
            ..Default::default()
        };
        TrialOutcome {
            trial: 0,
            case: case.into(),
            repetition: 0,
            seed: u64::MAX,
            file: format!("trials/{case}-001.mcap"),
            status: Status::Completed,
            fault_kind: None,
            fault: None,
            fault_time_s: None,
            metrics: [("abad".to_string(), m)].into_iter().collect(),
            loop_timing: None,
        }
    }

    #[test]
    fn outcomes_read_back_bit_for_bit_and_a_torn_last_line_is_ignored() {
        let dir = temp("outcomes");
        let (j, torn) = Journal::open(&dir).unwrap();
        assert_eq!(torn, None);
        // 0.1 + 0.2 and 1/3 are the values a parser that is not correctly rounded gets wrong.
        let a = outcome("q1", 0.1 + 0.2);
        j.started(0, "q1-001.mcap").unwrap();
        j.finished(0, &a, None).unwrap();
        j.flush().unwrap();
        j.started(1, "q1-002.mcap").unwrap();
        j.close().unwrap();
        let mut f = OpenOptions::new().append(true).open(dir.join(FILE_NAME)).unwrap();
        f.write_all(b"{\"state\":\"finished\",\"trial\":1,\"outc").unwrap();
        let r = read(&dir).unwrap();
        assert_eq!(r.started, [0, 1]);
        assert_eq!(r.finished.len(), 1);
        let back = &r.finished[&0];
        assert_eq!(back.metrics["abad"].effort_pwm2_s.to_bits(), (0.1f64 + 0.2).to_bits());
        assert_eq!(back.metrics["abad"].measured.mse_rad2.to_bits(), ((0.1f64 + 0.2) / 3.0).to_bits());
        assert_eq!(back.seed, u64::MAX);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_compacted_journal_reads_as_it_was_written_and_is_plain_again_to_be_appended_to() {
        let dir = temp("compact");
        let (j, _) = Journal::open(&dir).unwrap();
        for trial in 0..3 {
            j.started(trial, "q1-001.mcap").unwrap();
            j.finished(trial, &TrialOutcome { trial, ..outcome("q1", 1.0 / (trial + 3) as f64) }, None).unwrap();
        }
        j.close().unwrap();
        let plain = std::fs::read(dir.join(FILE_NAME)).unwrap();
        let (before, ended) = (read(&dir).unwrap(), read_ended(&dir).unwrap());
        compact(&dir).unwrap();
        assert!(!dir.join(FILE_NAME).exists());
        // The same lines, as zstd itself decompresses them, and the same reading.
        let compacted = std::fs::read(dir.join(COMPACT_NAME)).unwrap();
        assert!(compacted.len() < plain.len());
        assert_eq!(zstd::decode_all(&compacted[..]).unwrap(), plain);
        let after = read(&dir).unwrap();
        assert_eq!(after.started, before.started);
        assert_eq!(format!("{:?}", after.finished), format!("{:?}", before.finished));
        assert_eq!(read_ended(&dir).unwrap(), ended);
        assert_eq!(repair(&dir).unwrap(), None);
        // A resume appends: the journal is plain text again, whole, and the compacted one goes.
        let (j, torn) = Journal::open(&dir).unwrap();
        assert_eq!(torn, None);
        j.started(3, "q1-004.mcap").unwrap();
        j.close().unwrap();
        assert!(!dir.join(COMPACT_NAME).exists());
        let text = std::fs::read(dir.join(FILE_NAME)).unwrap();
        assert!(text.starts_with(&plain) && text.len() > plain.len());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("softtrack-journal-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("trials")).unwrap();
        dir
    }

    /// The bug: a resume appended after a torn line, which then was no longer the last, and
    /// every later read refused the journal.
    #[test]
    fn regression_a_torn_line_is_cut_off_before_anything_is_appended() {
        let dir = temp("torn");
        let (j, _) = Journal::open(&dir).unwrap();
        j.started(0, "q1-001.mcap").unwrap();
        j.finished(0, &outcome("q1", 1.0), None).unwrap();
        j.close().unwrap();
        let whole = std::fs::read(dir.join(FILE_NAME)).unwrap();
        let torn = b"{\"state\":\"finished\",\"trial\":1,\"outc";
        std::fs::write(dir.join(FILE_NAME), [&whole[..], torn].concat()).unwrap();
        let (j, cut) = Journal::open(&dir).unwrap();
        assert_eq!(cut, Some(TornTail { line: 3, bytes: torn.len() as u64 }));
        assert_eq!(
            cut.unwrap().to_string(),
            format!(
                "{FILE_NAME}:3: cut off a torn last line (35 bytes) that a crash or power cut left; its trial runs again"
            )
        );
        j.started(1, "q1-002.mcap").unwrap();
        j.finished(1, &outcome("q1", 2.0), None).unwrap();
        j.close().unwrap();
        let r = read(&dir).unwrap();
        assert_eq!(r.started, [0, 1]);
        assert_eq!(r.finished.len(), 2);
        // Nothing to repair the second time.
        assert_eq!(repair(&dir).unwrap(), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The repair reads the journal's end a block at a time: a torn line longer than three
    /// blocks, one of a byte, one that straddles a block's edge, and a journal of only a torn
    /// line are cut where the whole file says, with the line number the whole file gives.
    #[test]
    fn a_torn_line_is_found_from_the_end_across_blocks() {
        let dir = temp("blocks");
        let block = 64 << 10;
        let line = |i: usize| format!("{{\"state\":\"started\",\"trial\":{i},\"file\":\"q1-{i:06}.mcap\"}}\n");
        let whole: String = (0..5000).map(line).collect();
        assert!(whole.len() > 3 * block);
        for (kept, torn) in [
            (whole.len(), 3 * block + 17),
            (whole.len(), 1),
            // Kept lines end short of two blocks; the torn line runs past that edge.
            (2 * block + 1 - line(0).len(), block - 1),
            (0, block + 3),
            (0, 5),
        ] {
            let kept_text = &whole.as_bytes()[..kept];
            // Cut at a line's end, as a journal is.
            let kept = kept_text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
            let bytes = [&whole.as_bytes()[..kept], &vec![b'x'; torn][..]].concat();
            std::fs::write(dir.join(FILE_NAME), &bytes).unwrap();
            let line_no = bytes[..kept].iter().filter(|&&b| b == b'\n').count() + 1;
            assert_eq!(
                repair(&dir).unwrap(),
                Some(TornTail { line: line_no, bytes: torn as u64 }),
                "kept {kept}, torn {torn}"
            );
            assert_eq!(std::fs::read(dir.join(FILE_NAME)).unwrap(), &bytes[..kept]);
        }
        std::fs::write(dir.join(FILE_NAME), whole.as_bytes()).unwrap();
        assert_eq!(repair(&dir).unwrap(), None);
        std::fs::write(dir.join(FILE_NAME), b"").unwrap();
        assert_eq!(repair(&dir).unwrap(), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Regression: the repair read the whole journal, under the 1 GiB limit of a run record,
    /// so a resume refused a sweep's journal past 1 GiB (some 5·10⁵ trials). A sparse file
    /// past 1 GiB whose last line is whole is left alone, its end alone read. (Counting a torn
    /// line's number reads through the file, block by block, as the test above checks; here it
    /// would read a gigabyte.)
    #[test]
    fn regression_a_journal_over_a_gibibyte_is_repaired() {
        use std::io::{Seek, SeekFrom, Write};
        let dir = temp("huge");
        let size = (1 << 30) + 1;
        let mut file = std::fs::File::create(dir.join(FILE_NAME)).unwrap();
        file.set_len(size).unwrap();
        file.seek(SeekFrom::End(-1)).unwrap();
        file.write_all(b"\n").unwrap();
        drop(file);
        assert_eq!(repair(&dir).unwrap(), None);
        assert_eq!(std::fs::metadata(dir.join(FILE_NAME)).unwrap().len(), size);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_line_torn_inside_a_character_is_still_only_a_torn_line() {
        let dir = temp("utf8");
        let (j, _) = Journal::open(&dir).unwrap();
        j.started(0, "q1-001.mcap").unwrap();
        j.close().unwrap();
        let mut bytes = std::fs::read(dir.join(FILE_NAME)).unwrap();
        // "θ" is two bytes; the power cut came between them.
        bytes.extend_from_slice("{\"state\":\"finished\",\"trial\":0,\"outcome\":{\"fault\":\"θ".as_bytes());
        bytes.pop();
        std::fs::write(dir.join(FILE_NAME), &bytes).unwrap();
        assert_eq!(read(&dir).unwrap().started, [0]);
        assert_eq!(finished_offsets(&dir, 1).unwrap(), [None]);
        assert!(repair(&dir).unwrap().is_some());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn finished_lines_reach_the_file_in_groups_and_all_by_close() {
        let dir = temp("group");
        let (j, _) = Journal::open(&dir).unwrap();
        for t in 0..(GROUP_TRIALS + 5) {
            let log = dir.join("trials").join(format!("q1-{t:03}.mcap"));
            std::fs::write(&log, b"log").unwrap();
            j.finished(t, &outcome("q1", t as f64), Some(log)).unwrap();
        }
        j.close().unwrap();
        let r = read(&dir).unwrap();
        assert_eq!(r.finished.len(), GROUP_TRIALS + 5);
        assert_eq!(finished_offsets(&dir, GROUP_TRIALS + 5).unwrap().iter().flatten().count(), GROUP_TRIALS + 5);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The committer is woken for a group's first line only: each group still reaches the
    /// file on its own, long before close.
    #[test]
    fn each_group_is_committed_without_waiting_for_close() {
        let dir = temp("wake");
        let (j, _) = Journal::open(&dir).unwrap();
        let committed = |n: usize| {
            // GROUP_TIME is 100 ms; a lost wake-up would leave the line queued until close.
            let deadline = Instant::now() + Duration::from_secs(20);
            while Instant::now() < deadline {
                if read(&dir).unwrap().finished.len() == n {
                    return true;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            false
        };
        for group in 0..3 {
            for t in 0..2 {
                j.finished(2 * group + t, &outcome("q1", t as f64), None).unwrap();
            }
            assert!(committed(2 * group + 2), "group {group} was not committed before close");
        }
        j.close().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_group_that_cannot_be_synced_fails_every_later_line() {
        let dir = temp("fail");
        let (j, _) = Journal::open(&dir).unwrap();
        // The folder the logs are named in is gone: the group cannot be made durable.
        let log = dir.join("trials").join("q1-001.mcap");
        std::fs::write(&log, b"log").unwrap();
        std::fs::remove_dir_all(dir.join("trials")).unwrap();
        j.finished(0, &outcome("q1", 1.0), Some(log)).unwrap();
        let e = j.flush().unwrap_err().to_string();
        assert!(e.starts_with(&format!("cannot write {}", dir.join("trials").display())), "{e}");
        assert!(j.finished(1, &outcome("q1", 1.0), None).is_err());
        assert!(j.started(2, "q1-003.mcap").is_err());
        assert!(j.close().is_err());
        assert!(read(&dir).unwrap().finished.is_empty(), "nothing is journalled after the failure");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn how_each_trial_ended_is_what_the_whole_outcomes_say() {
        let dir = temp("ended");
        let (j, _) = Journal::open(&dir).unwrap();
        let interrupted = TrialOutcome {
            status: Status::Aborted,
            fault_kind: Some(crate::trial::supervisor::FaultKind::Interrupted),
            ..outcome("q2", 1.0)
        };
        let log_free = TrialOutcome { file: String::new(), ..outcome("q3", 1.0) };
        j.started(0, "q1-001.mcap").unwrap();
        j.finished(0, &outcome("q1", 1.0), None).unwrap();
        j.started(1, "q2-001.mcap").unwrap();
        j.finished(1, &interrupted, None).unwrap();
        j.finished(2, &log_free, None).unwrap();
        j.started(3, "q4-001.mcap").unwrap();
        j.close().unwrap();
        // A torn last line, as a crash leaves it.
        let mut f = OpenOptions::new().append(true).open(dir.join(FILE_NAME)).unwrap();
        f.write_all(b"{\"state\":\"finished\",\"tri").unwrap();
        let whole: BTreeMap<usize, Ended> = read(&dir)
            .unwrap()
            .finished
            .into_iter()
            .map(|(i, o)| {
                let log = if o.status == Status::Completed { o.file.clone() } else { String::new() };
                (i, Ended { unfinished: o.unfinished(), log })
            })
            .collect();
        let ended = read_ended(&dir).unwrap();
        assert_eq!(ended, whole);
        assert_eq!(ended.len(), 3);
        assert_eq!(ended[&0].log, "trials/q1-001.mcap");
        assert!(ended[&1].unfinished && ended[&1].log.is_empty());
        assert!(!ended[&2].unfinished && ended[&2].log.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_corrupt_line_before_the_end_is_an_error_naming_it() {
        let dir = temp("bad");
        std::fs::write(dir.join(FILE_NAME), "{\"state\":\"started\",\"trial\":0,\"file\":\"a\"}\nnonsense\n").unwrap();
        let e = read(&dir).unwrap_err().to_string();
        assert!(e.ends_with(&format!("{FILE_NAME}:2: not a journal line: expected ident at line 1 column 2")), "{e}");
        assert_eq!(read_ended(&dir).unwrap_err().to_string(), e, "resume's reading says the same");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
