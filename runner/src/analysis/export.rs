//! `softtrack export`: trial logs as CSV, for MATLAB's `readtable`, pandas' `read_csv` and
//! spreadsheets, read without options: one header row of plain names, one row per cycle, a
//! comma between fields, `.` for decimals, and an empty field where a value is unknown (the
//! true angle on a rig), which both read as NaN. Numbers are written so that they read back
//! as the log's f64, bit for bit.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::records::logs::{LogError, TrialLog};
use crate::storage::WriteError;
use crate::trial::identity::TrialOutcome;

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
fn trials_csv(outcomes: &[TrialOutcome]) -> String {
    let mut out = String::from("case,repetition,status,joint,metric,value\n");
    for o in outcomes {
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
    out
}

/// `q5-001.mcap` → `q5-001.csv`.
fn csv_name(log: &Path) -> String {
    log.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default() + ".csv"
}

/// Export `input` (a trial's MCAP, or every log of a run folder, in plan order) into
/// `out_dir`, one CSV per trial named as its log, and for a run folder `trials.csv` too; the
/// files written.
pub(crate) fn export(input: &Path, out_dir: Option<&Path>) -> Result<Vec<PathBuf>, ExportError> {
    let bad = |what: String| ExportError::Input { path: input.display().to_string(), what };
    let is_log = input.extension().is_some_and(|x| x.eq_ignore_ascii_case("mcap"));
    if !input.is_dir() && !is_log {
        return Err(bad("expected a trial's .mcap log or a run folder".into()));
    }
    let out_dir = match out_dir {
        Some(dir) => dir.to_path_buf(),
        None if is_log => input.parent().unwrap_or(Path::new(".")).to_path_buf(),
        None => input.join("csv"),
    };
    if !out_dir.is_dir() {
        crate::storage::create_dir(&out_dir)?;
    }
    if is_log {
        let path = out_dir.join(csv_name(input));
        crate::storage::write_atomic(&path, &trial_csv(&crate::records::logs::read(input)?))?;
        return Ok(vec![path]);
    }
    let record = crate::records::run_json::RunRecord::read(input).map_err(|e| bad(e.to_string()))?;
    // Each log is read once, in parallel: its CSV is written as its outcome is computed.
    let written = std::sync::Mutex::new(Vec::new());
    let outcomes = crate::records::logs::outcomes(input, &record.cases, |log, outcome| {
        let path = out_dir.join(csv_name(Path::new(&outcome.file)));
        let result = crate::storage::write_atomic(&path, &trial_csv(log)).map(|()| (outcome.trial, path));
        written.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(result);
    })?;
    let mut written = written
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .into_iter()
        .collect::<Result<Vec<_>, _>>()?;
    written.sort();
    let mut files: Vec<PathBuf> = written.into_iter().map(|(_, path)| path).collect();
    let path = out_dir.join("trials.csv");
    crate::storage::write_atomic(&path, &trials_csv(&outcomes))?;
    files.push(path);
    Ok(files)
}
