//! `journal.jsonl` in the run folder: an append-only record of each trial's state, one JSON
//! object per line, synced before the run goes on. It is what `softtrack resume` reads after
//! a kill -9, a power cut or Ctrl-C, and what `softtrack merge` joins shards from.
//!
//! A trial gets a `started` line before its MCAP is created and a `finished` line, holding
//! its whole outcome, after its MCAP is closed and synced. So a trial with a `finished` line
//! has a complete log on disk; one with only `started` was cut off, and its log is partial.
//! A trial skipped without starting gets only a `finished` line, with status `skipped`.
//! The run's tables are written from the journal, so a run never holds its outcomes.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};

use crate::run::TrialOutcome;

pub const FILE_NAME: &str = "journal.jsonl";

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
    #[error("{path}:{line}: not a journal line: {message}")]
    Corrupt { path: String, line: usize, message: String },
    #[error("cannot append to {path}: {source}")]
    Write { path: String, source: std::io::Error },
}

/// The journal of a run that is writing it.
pub struct Journal {
    path: PathBuf,
    file: Mutex<File>,
}

impl Journal {
    /// Open `<run_dir>/journal.jsonl` for appending, creating it if needed.
    pub fn open(run_dir: &Path) -> Result<Journal, JournalError> {
        let path = run_dir.join(FILE_NAME);
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|source| JournalError::Write { path: path.display().to_string(), source })?;
        Ok(Journal { path, file: Mutex::new(file) })
    }

    pub fn started(&self, trial: usize, file: &str) -> Result<(), JournalError> {
        self.append(&Line::Started { trial, file: file.to_string() })
    }

    pub fn finished(&self, trial: usize, outcome: &TrialOutcome) -> Result<(), JournalError> {
        self.append(&Line::Finished { trial, outcome: outcome.clone() })
    }

    /// One `write` of a whole line, then a sync: after a power cut the journal ends with a
    /// whole line, or at worst one torn last line, which [`read`] ignores.
    fn append(&self, line: &Line) -> Result<(), JournalError> {
        let mut text = serde_json::to_string(line).expect("journal lines serialise");
        text.push('\n');
        let mut file = self.file.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        file.write_all(text.as_bytes())
            .and_then(|()| file.sync_data())
            .map_err(|source| JournalError::Write { path: self.path.display().to_string(), source })
    }
}

/// The outcome on one `finished` line of a journal.
pub fn outcome_of_line(line: &str) -> Result<TrialOutcome, String> {
    match serde_json::from_str::<Line>(line.trim_end()) {
        Ok(Line::Finished { outcome, .. }) => Ok(outcome),
        Ok(Line::Started { trial, .. }) => {
            Err(format!("expected trial {trial}'s finished line, found its started line"))
        }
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
    let file = File::open(&path).map_err(|source| JournalError::Read { path: shown.clone(), source })?;
    let mut reader = std::io::BufReader::new(file);
    let mut offsets = vec![None; total];
    let (mut offset, mut number, mut line) = (0u64, 0usize, String::new());
    loop {
        line.clear();
        let n = reader.read_line(&mut line).map_err(|source| JournalError::Read { path: shown.clone(), source })?;
        // The end, or a torn last line.
        if n == 0 || !line.ends_with('\n') {
            break;
        }
        number += 1;
        if !line.trim().is_empty() {
            let head: Head = serde_json::from_str(&line).map_err(|e| JournalError::Corrupt {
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
pub fn read(run_dir: &Path) -> Result<Replay, JournalError> {
    let path = run_dir.join(FILE_NAME);
    let shown = path.display().to_string();
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Replay::default()),
        Err(source) => return Err(JournalError::Read { path: shown, source }),
    };
    let whole = text.rfind('\n').map_or("", |end| &text[..end]);
    let mut replay = Replay::default();
    for (i, line) in whole.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        match serde_json::from_str::<Line>(line) {
            Ok(Line::Started { trial, .. }) => replay.started.push(trial),
            Ok(Line::Finished { trial, outcome }) => {
                replay.finished.insert(trial, outcome);
            }
            Err(e) => return Err(JournalError::Corrupt { path: shown, line: i + 1, message: e.to_string() }),
        }
    }
    Ok(replay)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::Status;

    fn outcome(case: &str, metric: f64) -> TrialOutcome {
        let m = crate::metrics::JointMetrics {
            samples: 3,
            effort_pwm2_s: metric,
            measured: crate::metrics::ErrorStats { mse_rad2: metric / 3.0, ..Default::default() },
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
        let dir = std::env::temp_dir().join(format!("softtrack-journal-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let j = Journal::open(&dir).unwrap();
        // 0.1 + 0.2 and 1/3 are the values a parser that is not correctly rounded gets wrong.
        let a = outcome("q1", 0.1 + 0.2);
        j.started(0, "q1-001.mcap").unwrap();
        j.finished(0, &a).unwrap();
        j.started(1, "q1-002.mcap").unwrap();
        drop(j);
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
    fn a_corrupt_line_before_the_end_is_an_error_naming_it() {
        let dir = std::env::temp_dir().join(format!("softtrack-journal-bad-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(FILE_NAME), "{\"state\":\"started\",\"trial\":0,\"file\":\"a\"}\nnonsense\n").unwrap();
        let e = read(&dir).unwrap_err().to_string();
        assert!(e.ends_with(&format!("{FILE_NAME}:2: not a journal line: expected ident at line 1 column 2")), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
