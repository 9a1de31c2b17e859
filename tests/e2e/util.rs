//! The one harness of the end-to-end tests: a temp-dir helper and a way to run the binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The workspace root, where `experiments/` lives.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("runner/ has a parent").to_path_buf()
}

/// A fresh directory, removed when dropped (kept if the test panicked, to look at).
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        static N: AtomicUsize = AtomicUsize::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("softtrack-test-{name}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create temp dir");
        TempDir(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

pub fn softtrack() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_softtrack"));
    c.current_dir(root());
    c
}

/// A finished run of the binary.
pub struct Run {
    pub output: Output,
    /// The run folder, printed as the last line of stdout.
    pub dir: PathBuf,
}

impl Run {
    pub fn stderr(&self) -> String {
        String::from_utf8_lossy(&self.output.stderr).into_owned()
    }

    pub fn summary(&self) -> serde_json::Value {
        let text = std::fs::read_to_string(self.dir.join("summary.json")).expect("summary.json");
        serde_json::from_str(&text).expect("summary.json parses")
    }

    /// `metric` (mean over trials) of `joint` in `case`.
    pub fn metric(&self, case: &str, joint: &str, metric: &str) -> f64 {
        let s = self.summary();
        let c = s["cases"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["case"] == case)
            .unwrap_or_else(|| panic!("no case {case}"));
        c["joints"][joint]["metrics"][metric]["mean"]
            .as_f64()
            .unwrap_or_else(|| panic!("no {metric} for {case}/{joint}"))
    }
}

/// Run `experiments/<file>` with the given `--set`s into `tmp`, expecting success.
pub fn run_experiment(file: &str, sets: &[&str], tmp: &TempDir) -> Run {
    let run = run_experiment_with_exit(file, sets, tmp);
    assert!(run.output.status.success(), "softtrack {file} failed: {}", run.stderr());
    run
}

/// Run `experiments/<file>` whatever its exit code; it must still print its run folder.
pub fn run_experiment_with_exit(file: &str, sets: &[&str], tmp: &TempDir) -> Run {
    let mut cmd = softtrack();
    cmd.arg("run").arg(root().join("experiments").join(file)).arg("--quiet").arg("--results").arg(tmp.path());
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    let output = cmd.output().expect("run softtrack");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let dir = PathBuf::from(
        stdout
            .lines()
            .last()
            .unwrap_or_else(|| panic!("no run folder on stdout: {}", String::from_utf8_lossy(&output.stderr)))
            .trim(),
    );
    Run { output, dir }
}

/// The `kind` of every message on `/events` of an MCAP file, in order.
pub fn event_kinds(mcap_path: &Path) -> Vec<String> {
    let bytes = std::fs::read(mcap_path).unwrap_or_else(|e| panic!("{}: {e}", mcap_path.display()));
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/events")
        .map(|m| serde_json::from_slice::<serde_json::Value>(&m.data).unwrap()["kind"].as_str().unwrap().to_string())
        .collect()
}
