//! What a run records about itself: the run id, the code that ran, the files its plan was
//! read from, the resolved configuration. Wall-clock time appears here and in run.json only,
//! never in a metric or a summary table.
//!
//! The code is the binary's: its version and the commit it was built from are fixed into it
//! by the build (`build.rs`), so a copied or installed binary says the same. The files are
//! the plan's: each one's SHA-256 as read, and where it lies in a git repository, that
//! repository's commit and whether the file differs from it, read from `.git` in-process
//! (gix: the file's blob id against the commit's tree, without scanning the work tree).
//! Nothing here starts a process.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::{Value, json};

use crate::experiment::config::Case;
use crate::storage::Input;
use crate::trial::identity::TrialSpec;

#[derive(Clone, Debug)]
pub struct Provenance {
    /// `YYYYMMDDTHHMMSSZ` of the start, UTC.
    pub run_id: String,
    pub started_utc: String,
    pub command_line: Vec<String>,
}

/// The commit the binary was built from, if it was built in a git checkout.
pub fn build_commit() -> Option<&'static str> {
    Some(env!("SOFTTRACK_COMMIT")).filter(|c| !c.is_empty())
}

/// Whether the binary's sources differed from [`build_commit`] when it was built.
pub fn build_dirty() -> Option<bool> {
    match env!("SOFTTRACK_DIRTY") {
        "true" => Some(true),
        "false" => Some(false),
        _ => None,
    }
}

impl Provenance {
    pub fn now() -> Provenance {
        let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let (date, time) = utc(secs);
        Provenance {
            run_id: format!("{}T{}Z", date.replace('-', ""), time.replace(':', "")),
            started_utc: format!("{date}T{time}Z"),
            command_line: std::env::args().collect(),
        }
    }

    /// run.json's `build`: the binary's version, commit and target.
    pub(crate) fn build() -> Value {
        json!({
            "softtrack": env!("CARGO_PKG_VERSION"),
            "commit": build_commit(),
            "dirty": build_dirty(),
            "target": std::env::consts::ARCH.to_string() + "-" + std::env::consts::OS,
        })
    }

    /// The MCAP metadata record of one trial: with it, `softtrack report` rebuilds the
    /// trial's row of the tables from the log alone. Numbers are written by `Display`, which
    /// reads back as the same f64.
    pub fn trial_metadata(&self, spec: &TrialSpec<'_>) -> BTreeMap<String, String> {
        let case: &Case = spec.case;
        let mut m = BTreeMap::new();
        m.insert("experiment".into(), spec.experiment.to_string());
        m.insert("trial".into(), spec.index.to_string());
        m.insert("case".into(), case.name.to_string());
        // A reader of a log that holds one cycle in N must not take it for the whole trial.
        let log = match case.log.every() {
            Some(1) | None => "full".to_string(),
            Some(n) => format!("every {n}"),
        };
        m.insert("log".into(), log);
        m.insert("description".into(), case.description.to_string());
        m.insert("joints".into(), case.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>().join(","));
        m.insert("repetition".into(), (spec.repetition + 1).to_string());
        m.insert("repetitions".into(), case.repetitions.to_string());
        m.insert("seed".into(), spec.seed.to_string());
        m.insert("period_s".into(), case.period_s.to_string());
        m.insert("window_start_s".into(), case.window.start_s.to_string());
        m.insert("window_end_s".into(), case.window.end_s.to_string());
        m.insert("resolved_config".into(), toml::to_string(&case.resolved.table()).unwrap_or_default());
        m.insert("run_id".into(), self.run_id.clone());
        m.insert("softtrack_version".into(), env!("CARGO_PKG_VERSION").into());
        m.insert("softtrack_commit".into(), build_commit().unwrap_or_default().into());
        m.insert("softtrack_dirty".into(), build_dirty().map(|d| d.to_string()).unwrap_or_default());
        m
    }
}

/// run.json's `inputs`: each file with its SHA-256 and, where it lies in a git repository,
/// `git`: the repository, its HEAD commit, the file's path in it, and its `state` against that
/// commit: `unmodified`, `modified`, or `untracked` (not in the commit). Each repository is
/// opened once.
pub(crate) fn inputs(inputs: &[Input]) -> Value {
    let mut repos: BTreeMap<PathBuf, Option<gix::Repository>> = BTreeMap::new();
    let files: Vec<Value> = inputs
        .iter()
        .map(|input| {
            let absolute = std::fs::canonicalize(&input.path).unwrap_or_else(|_| input.path.clone());
            let dir = absolute.parent().map(Path::to_path_buf).unwrap_or_default();
            let repo = repos.entry(dir.clone()).or_insert_with(|| discover(&dir));
            json!({
                "path": input.path.display().to_string(),
                "sha256": input.sha256,
                "git": repo.as_ref().and_then(|r| git_state(r, &absolute, &input.git_blob)),
            })
        })
        .collect();
    Value::Array(files)
}

/// The repository `dir` lies in, found as git finds it (so `GIT_DIR` and
/// `GIT_CEILING_DIRECTORIES` count).
fn discover(dir: &Path) -> Option<gix::Repository> {
    gix::ThreadSafeRepository::discover_with_environment_overrides(dir).ok().map(Into::into)
}

/// Where `file` (absolute) lies in `repo`, and whether its blob (`blob`, as read) is the one
/// HEAD's tree holds there.
fn git_state(repo: &gix::Repository, file: &Path, blob: &str) -> Option<Value> {
    let workdir = std::fs::canonicalize(repo.workdir()?).ok()?;
    let relative = file.strip_prefix(&workdir).ok()?;
    let commit = repo.head_commit().ok();
    let entry = commit.as_ref().and_then(|c| c.tree().ok()?.lookup_entry_by_path(relative).ok().flatten());
    let state = match entry {
        None => "untracked",
        Some(e) if e.object_id().to_string() == blob => "unmodified",
        Some(_) => "modified",
    };
    Some(json!({
        "repository": workdir.display().to_string(),
        "commit": commit.map(|c| c.id.to_string()),
        "path": relative.display().to_string(),
        "state": state,
    }))
}

pub fn toml_to_json(t: &toml::Table) -> serde_json::Value {
    serde_json::to_value(t).unwrap_or(serde_json::Value::Null)
}

/// (YYYY-MM-DD, HH:MM:SS) of a Unix time, by the civil-from-days algorithm (Hinnant).
fn utc(secs: u64) -> (String, String) {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    (format!("{y:04}-{m:02}-{d:02}"), format!("{:02}:{:02}:{:02}", rem / 3600, rem / 60 % 60, rem % 60))
}

#[cfg(test)]
mod tests {
    #[test]
    fn utc_of_known_instants() {
        assert_eq!(super::utc(0), ("1970-01-01".into(), "00:00:00".into()));
        assert_eq!(super::utc(1_781_334_000), ("2026-06-13".into(), "07:00:00".into()));
        assert_eq!(super::utc(951_782_400), ("2000-02-29".into(), "00:00:00".into()));
    }
}
