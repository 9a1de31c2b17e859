//! `heartbeat.json` in the run folder, rewritten every [`INTERVAL`] while the run is alive, so
//! that a watcher (a cron job, a lab dashboard) can tell a live run from a dead one overnight
//! without parsing logs: a heartbeat older than a few intervals with `"state": "running"` is a
//! run that died (power cut, kill -9, a hung rig).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// How often the file is rewritten.
pub const INTERVAL: Duration = Duration::from_secs(2);

pub const FILE_NAME: &str = "heartbeat.json";

/// What the run has done so far, shared with the thread that writes the file.
#[derive(Debug, Default)]
struct State {
    done: AtomicUsize,
    stop: AtomicBool,
    finished: Mutex<Option<&'static str>>,
}

pub struct Heartbeat {
    state: Arc<State>,
    thread: Option<std::thread::JoinHandle<()>>,
    path: PathBuf,
    total: usize,
}

/// Write to a temporary name and rename, so a watcher never reads half a file. Not synced:
/// a heartbeat is about now, and a power cut makes it stale either way.
fn write(path: &std::path::Path, total: usize, done: usize, state: &str) {
    let tmp = path.with_extension("json.tmp");
    // A heartbeat that cannot be written must not stop the run it reports on.
    if std::fs::write(&tmp, contents(total, done, state)).is_ok() {
        let _ = std::fs::rename(&tmp, path);
    }
}

fn contents(total: usize, done: usize, state: &str) -> String {
    let now = SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default();
    let v = serde_json::json!({
        "state": state,
        "pid": std::process::id(),
        "updated_unix_s": now.as_secs(),
        "trials_done": done,
        "trials_total": total,
        "interval_s": INTERVAL.as_secs(),
    });
    serde_json::to_string_pretty(&v).expect("serialises") + "\n"
}

impl Heartbeat {
    /// Start beating into `<run_dir>/heartbeat.json`, `done` of `total` trials already done
    /// (a resumed run).
    pub fn start(run_dir: &std::path::Path, total: usize, done: usize) -> Heartbeat {
        let path = run_dir.join(FILE_NAME);
        let state = Arc::new(State { done: AtomicUsize::new(done), ..State::default() });
        write(&path, total, done, "running");
        let (s, p) = (state.clone(), path.clone());
        let thread = std::thread::spawn(move || {
            // Parked between beats; `stop` unparks it, so a short run does not wait out an
            // interval at its end.
            loop {
                std::thread::park_timeout(INTERVAL);
                if s.stop.load(Ordering::Relaxed) {
                    return;
                }
                write(&p, total, s.done.load(Ordering::Relaxed), "running");
            }
        });
        Heartbeat { state, thread: Some(thread), path, total }
    }

    pub fn trial_done(&self) {
        self.state.done.fetch_add(1, Ordering::Relaxed);
    }

    /// The last beat: `finished` or `interrupted`.
    pub fn finish(mut self, state: &'static str) {
        *self.state.finished.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(state);
        self.stop();
    }

    fn stop(&mut self) {
        self.state.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
        let state = self.state.finished.lock().unwrap_or_else(std::sync::PoisonError::into_inner).unwrap_or("failed");
        write(&self.path, self.total, self.state.done.load(Ordering::Relaxed), state);
    }
}

impl Drop for Heartbeat {
    /// A run that returns early with an error leaves `failed`, not a stale `running`.
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.stop();
        }
    }
}

/// A run folder's last beat, as read back.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Beat {
    pub running: bool,
    pub pid: u64,
    pub age_s: u64,
}

/// The last beat in `run_dir`, if it has a readable one: a folder without one, or with a
/// damaged one, is not alive as far as the heartbeat can tell.
pub fn last_beat(run_dir: &std::path::Path) -> Option<Beat> {
    let text = crate::storage::read_text(&run_dir.join(FILE_NAME), crate::storage::Limit::Small).ok()?;
    let beat: serde_json::Value = serde_json::from_str(&text).ok()?;
    let now = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    Some(Beat {
        running: beat["state"] == "running",
        pid: beat["pid"].as_u64().unwrap_or(0),
        age_s: now.saturating_sub(beat["updated_unix_s"].as_u64().unwrap_or(0)),
    })
}

impl Beat {
    /// Whether the run that beat is alive: it says `running`, beat within the last three
    /// intervals, and its process still exists. (A run killed a second ago has a fresh beat
    /// but no process, and can be resumed at once.)
    pub fn alive(&self) -> bool {
        self.running && self.age_s <= 3 * INTERVAL.as_secs() && process_exists(self.pid)
    }
}

/// Whether a process `pid` exists. Where /proc does not tell, assume it does: the beat's age
/// then decides alone.
fn process_exists(pid: u64) -> bool {
    let proc = std::path::Path::new("/proc");
    !proc.is_dir() || proc.join(pid.to_string()).exists()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_beat_reads_back_and_this_process_is_alive() {
        let dir = std::env::temp_dir().join(format!("softtrack-heartbeat-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(last_beat(&dir), None);
        write(&dir.join(FILE_NAME), 10, 3, "running");
        let beat = last_beat(&dir).unwrap();
        assert!(beat.running && beat.pid == u64::from(std::process::id()) && beat.age_s <= 1, "{beat:?}");
        assert!(beat.alive());
        write(&dir.join(FILE_NAME), 10, 10, "finished");
        assert!(!last_beat(&dir).unwrap().alive());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_stale_beat_or_a_dead_process_is_not_alive() {
        let fresh = Beat { running: true, pid: u64::from(std::process::id()), age_s: 0 };
        assert!(fresh.alive());
        assert!(!Beat { age_s: 3 * INTERVAL.as_secs() + 1, ..fresh.clone() }.alive());
        // Linux's pid_max is at most 2^22.
        if std::path::Path::new("/proc").is_dir() {
            assert!(!Beat { pid: 1 << 23, ..fresh }.alive());
        }
    }
}
