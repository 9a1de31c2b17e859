//! `softtrack teach`: record a demonstration from the rig's IMU, with every pump off and
//! every valve vented, as the CSV that a `kind = "recorded"` trajectory replays.
//!
//! The person holding the arm starts it at the experiment's initial angles: that pose is the
//! calibration, as at the start of every trial. The board hears the safe state first and
//! nothing else until the safe state again at the end, so the actuators stay limp whatever
//! happens while recording.

use std::fmt::Write as _;
use std::path::Path;

use softtrack_api::{Backend, BackendError};

use crate::experiment::config::{Case, Plan};
use crate::records::provenance::Provenance;
use crate::trial::supervisor::interrupted;

/// A recorded demonstration: time from the first sample, and every joint's angle.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Demonstration {
    /// The joints, in the experiment's order.
    pub joints: Vec<String>,
    pub time_s: Vec<f64>,
    /// One row per sample, one angle per joint.
    pub angles: Vec<Vec<f64>>,
    /// True when Ctrl-C or SIGTERM ended the recording before its time.
    pub interrupted: bool,
}

/// Record from `rig` for `duration_s`, calibrated at `case`'s initial angles. The rig is left
/// in the safe state on every way out.
pub(crate) fn record(case: &Case, rig: &mut dyn Backend, duration_s: f64) -> Result<Demonstration, BackendError> {
    let mut rig = crate::trial::session::SafeStop::new(rig);
    rig.reset(&case.initial_rad, 0)?;
    let mut demo =
        Demonstration { joints: case.robot.iter().map(|j| j.name.clone()).collect(), ..Demonstration::default() };
    let mut t0 = None;
    let mut sample = softtrack_api::Sample::new(case.robot.len());
    loop {
        if interrupted() {
            demo.interrupted = true;
            break;
        }
        rig.read(&mut sample)?;
        let t = sample.time_s - *t0.get_or_insert(sample.time_s);
        if t > duration_s {
            break;
        }
        demo.time_s.push(t);
        demo.angles.push(sample.joints.iter().map(|j| j.angle).collect());
    }
    rig.safe_stop()?;
    Ok(demo)
}

impl Demonstration {
    /// The CSV: `#` comment lines saying where it came from, then `time_s` and a column
    /// `<joint>_rad` per joint (`time_s,abad_rad,fe_rad` for the shoulder).
    pub(crate) fn to_csv(&self, provenance: &str) -> String {
        let mut out = String::new();
        for line in provenance.lines() {
            let _ = writeln!(out, "# {line}");
        }
        out += "time_s";
        for j in &self.joints {
            let _ = write!(out, ",{j}_rad");
        }
        out += "\n";
        for (t, row) in self.time_s.iter().zip(&self.angles) {
            let _ = write!(out, "{t:.6}");
            for a in row {
                let _ = write!(out, ",{a:.6}");
            }
            out += "\n";
        }
        out
    }
}

/// Angles as a person reads them: `[0.2, 0.2]`.
fn angles(a: &[f64]) -> String {
    format!("[{}]", a.iter().map(f64::to_string).collect::<Vec<_>>().join(", "))
}

/// Refuse to overwrite: a demonstration is a measurement that cannot be taken again.
fn check_output(path: &Path) -> Result<(), String> {
    if path.exists() {
        return Err(format!("{} exists; give another --out or move it away first", path.display()));
    }
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() && !dir.is_dir() => {
            Err(format!("{}: no such folder for the demonstration", dir.display()))
        }
        _ => Ok(()),
    }
}

#[derive(Debug, thiserror::Error)]
pub(crate) enum TeachError {
    #[error("{file}: teach records from a rig; expected backend.kind = \"hardware\" with [backend.hardware]")]
    NotARig { file: String },
    #[error("{0}")]
    Output(String),
    #[error("cannot open the rig")]
    Rig(#[source] BackendError),
    #[error("recording stopped, nothing written")]
    Stopped(#[source] BackendError),
    #[error("recording panicked, nothing written (the rig was left safe)")]
    Panicked(#[source] Box<dyn std::error::Error + Send + Sync>),
    #[error(transparent)]
    Write(#[from] crate::storage::WriteError),
}

/// Record `duration_s` from `plan`'s rig, calibrated at its first case's initial angles, into
/// a new CSV `out` that says where it came from. `ready` is told what to ask of the person
/// holding the arm once the rig is open, before recording starts. Ctrl-C must be caught
/// first: it ends the recording early, and what was recorded is written.
pub(crate) fn teach(
    plan: &Plan,
    duration_s: f64,
    out: &Path,
    ready: impl FnOnce(&str),
) -> Result<Demonstration, TeachError> {
    let hw = crate::trial::backends::rig_config(plan)
        .ok_or_else(|| TeachError::NotARig { file: plan.source.display().to_string() })?;
    check_output(out).map_err(TeachError::Output)?;
    let case = &plan.cases[0];
    let provenance = Provenance::now();
    let mut rig = hw.open(&case.robot, 1.0 / case.period_s).map_err(TeachError::Rig)?;
    let sensors = hw.imu.as_ref().map_or_else(|| "the rig's sensors".to_string(), |i| i.port.clone());
    ready(&format!(
        "recording {duration_s} s from {}: hold the arm at {} rad to start; the pumps are off and the valves vented",
        sensors,
        angles(&case.initial_rad)
    ));
    let demo = crate::trial::supervisor::guarded(|| record(case, &mut *rig, duration_s))
        .map_err(|(msg, _)| TeachError::Panicked(msg.into()))?
        .map_err(TeachError::Stopped)?;
    let about = format!(
        "softtrack teach {} (case {}), {} samples over {:.3} s from {}\ncalibrated at {} rad; started {}; softtrack {} {}",
        plan.source.display(),
        case.name,
        demo.time_s.len(),
        demo.time_s.last().copied().unwrap_or(0.0),
        sensors,
        angles(&case.initial_rad),
        provenance.started_utc,
        env!("CARGO_PKG_VERSION"),
        crate::records::provenance::build_commit().unwrap_or("(commit unknown)"),
    );
    crate::storage::write_atomic(out, &demo.to_csv(&about))?;
    Ok(demo)
}
