//! `softtrack export`: trial logs as CSV, for MATLAB's `readtable`, pandas' `read_csv` and
//! spreadsheets, read without options: one header row of plain names, one row per cycle, a
//! comma between fields, `.` for decimals, and an empty field where a value is unknown (the
//! true angle on a rig), which both read as NaN. Numbers are written so that they read back
//! as the log's f64, bit for bit.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::logs::{LogError, TrialLog};
use crate::storage::WriteError;

#[derive(Debug, thiserror::Error)]
pub(crate) enum ExportError {
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("{path}: {what}")]
    Input { path: String, what: String },
}

/// The columns of one joint, after `<joint>_`, and how each is read off a cycle.
const JOINT_COLUMNS: [&str; 9] = [
    "reference_rad",
    "reference_velocity_rad_per_s",
    "reference_acceleration_rad_per_s2",
    "angle_rad",
    "true_angle_rad",
    "true_velocity_rad_per_s",
    "u_percent",
    "u_unsaturated_percent",
    "u_feedforward_percent",
];

/// The header of a trial's CSV: `time_s`, each joint's columns, and on a rig the loop's
/// timing.
pub(crate) fn header(log: &TrialLog) -> Vec<String> {
    let mut names = vec!["time_s".to_string()];
    for joint in &log.joints {
        names.extend(JOINT_COLUMNS.iter().map(|c| format!("{joint}_{c}")));
    }
    if has_timing(log) {
        names.extend(["loop_period_s", "loop_compute_s", "loop_missed"].map(String::from));
    }
    names
}

fn has_timing(log: &TrialLog) -> bool {
    !log.trace.timing.is_empty() && log.trace.timing.len() == log.trace.time_s.len()
}

/// A value as its shortest text that reads back as the same f64; empty where unknown.
fn cell(out: &mut String, x: Option<f64>) {
    out.push(',');
    if let Some(x) = x.filter(|x| x.is_finite()) {
        let _ = write!(out, "{x}");
    }
}

/// The CSV of one trial's log.
pub(crate) fn trial_csv(log: &TrialLog) -> String {
    let mut out = header(log).join(",");
    out.push('\n');
    let joints = log.trace.joints.max(1);
    let timing = has_timing(log);
    for (k, &t) in log.trace.time_s.iter().enumerate() {
        let _ = write!(out, "{t}");
        for c in &log.trace.cycles[k * joints..(k + 1) * joints] {
            let values = [
                Some(c.reference.angle),
                Some(c.reference.velocity),
                Some(c.reference.acceleration),
                Some(c.measured),
                c.true_angle,
                c.true_velocity,
                Some(c.output.u),
                Some(c.output.u_unsat),
                Some(c.output.u_d),
            ];
            values.into_iter().for_each(|v| cell(&mut out, v));
        }
        if timing {
            let (period, compute, missed) = log.trace.timing[k];
            cell(&mut out, Some(period));
            cell(&mut out, Some(compute));
            let _ = write!(out, ",{missed}");
        }
        out.push('\n');
    }
    out
}

/// One row per completed trial, joint and metric, and one per trial that did not complete:
/// `case,repetition,status,joint,metric,value`, the shape pandas and MATLAB pivot from.
pub(crate) fn trials_csv(run_dir: &Path) -> Result<String, ExportError> {
    let record = crate::run_json::RunRecord::read(run_dir)
        .map_err(|e| ExportError::Input { path: run_dir.display().to_string(), what: e.to_string() })?;
    let outcomes = crate::logs::outcomes(run_dir, &record.cases, |_, _| {})?;
    let mut out = String::from("case,repetition,status,joint,metric,value\n");
    for o in &outcomes {
        if o.metrics.is_empty() {
            let _ = writeln!(out, "{},{},{},,,", o.case, o.repetition + 1, o.status);
        }
        for (joint, m) in o.metrics.iter() {
            for (name, value) in m.fields() {
                let _ = write!(out, "{},{},{},{joint},{name}", o.case, o.repetition + 1, o.status);
                cell(&mut out, Some(value));
                out.push('\n');
            }
        }
    }
    Ok(out)
}

/// Export `input` (a trial's MCAP, or a run folder's every log) into `out_dir`, one CSV per
/// trial named as its log, and for a run folder `trials.csv` too; the files written.
pub(crate) fn export(input: &Path, out_dir: Option<&Path>) -> Result<Vec<PathBuf>, ExportError> {
    let bad = |what: &str| ExportError::Input { path: input.display().to_string(), what: what.to_string() };
    let (logs, out_dir, run_dir) = if input.is_dir() {
        let trials = input.join("trials");
        let mut logs: Vec<PathBuf> = std::fs::read_dir(&trials)
            .map_err(|e| bad(&format!("not a run folder: cannot list trials/: {e}")))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        logs.sort();
        (logs, out_dir.map_or_else(|| input.join("csv"), Path::to_path_buf), Some(input))
    } else if input.extension().is_some_and(|x| x.eq_ignore_ascii_case("mcap")) {
        let beside = input.parent().unwrap_or(Path::new(".")).to_path_buf();
        (vec![input.to_path_buf()], out_dir.map_or(beside, Path::to_path_buf), None)
    } else {
        return Err(bad("expected a trial's .mcap log or a run folder"));
    };
    if !out_dir.is_dir() {
        crate::storage::create_dir(&out_dir)?;
    }
    let mut written = Vec::new();
    for log in &logs {
        let csv = trial_csv(&crate::logs::read(log)?);
        let name = log.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default() + ".csv";
        let path = out_dir.join(name);
        crate::storage::write_atomic(&path, &csv)?;
        written.push(path);
    }
    if let Some(run) = run_dir {
        let path = out_dir.join("trials.csv");
        crate::storage::write_atomic(&path, &trials_csv(run)?)?;
        written.push(path);
    }
    Ok(written)
}
