//! What a run records about itself: the run id, the code version, the resolved
//! configuration. Wall-clock time appears here and in run.json only, never in a metric or a
//! summary table.

use std::collections::BTreeMap;
use std::process::Command;
use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::json;

use crate::experiment::config::Case;
use crate::trial::identity::TrialSpec;

#[derive(Clone, Debug)]
pub struct Provenance {
    /// `YYYYMMDDTHHMMSSZ` of the start, UTC.
    pub run_id: String,
    pub started_utc: String,
    pub git_commit: Option<String>,
    pub git_dirty: Option<bool>,
    pub command_line: Vec<String>,
}

impl Provenance {
    pub fn now() -> Provenance {
        let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let (date, time) = utc(secs);
        // The source tree the binary was built from, where git can tell.
        let repo = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
        let git = |args: &[&str]| {
            Command::new("git")
                .arg("-C")
                .arg(repo)
                .args(args)
                .output()
                .ok()
                .filter(|o| o.status.success())
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        };
        Provenance {
            run_id: format!("{}T{}Z", date.replace('-', ""), time.replace(':', "")),
            started_utc: format!("{date}T{time}Z"),
            git_commit: git(&["rev-parse", "HEAD"]),
            git_dirty: git(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty()),
            command_line: std::env::args().collect(),
        }
    }

    pub(crate) fn versions() -> serde_json::Value {
        json!({
            "softtrack": env!("CARGO_PKG_VERSION"),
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
        m.insert("case".into(), case.name.clone());
        m.insert("description".into(), case.description.clone());
        m.insert("joints".into(), case.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>().join(","));
        m.insert("repetition".into(), (spec.repetition + 1).to_string());
        m.insert("repetitions".into(), case.repetitions.to_string());
        m.insert("seed".into(), spec.seed.to_string());
        m.insert("period_s".into(), case.period_s.to_string());
        m.insert("window_start_s".into(), case.window.start_s.to_string());
        m.insert("window_end_s".into(), case.window.end_s.to_string());
        m.insert("resolved_config".into(), toml::to_string(&case.resolved).unwrap_or_default());
        m.insert("run_id".into(), self.run_id.clone());
        m.insert("git_commit".into(), self.git_commit.clone().unwrap_or_default());
        m.insert("git_dirty".into(), self.git_dirty.map(|d| d.to_string()).unwrap_or_default());
        m.insert("softtrack_version".into(), env!("CARGO_PKG_VERSION").into());
        m
    }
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
