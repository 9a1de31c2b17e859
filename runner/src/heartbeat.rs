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
        let path = run_dir.join("heartbeat.json");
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
