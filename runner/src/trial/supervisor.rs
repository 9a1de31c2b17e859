//! The safety supervisor: checks every sample before the controller sees it. A verdict other
//! than `Ok` ends the trial in the safe state; the run goes on with the next trial.

use softtrack_api::{BackendError, Sample};

use crate::experiment::config::JointPlan;

/// Why the supervisor stopped a trial.
#[derive(Clone, Debug, PartialEq)]
pub enum Fault {
    NonFinite {
        joint: String,
        value: f64,
    },
    OutOfRange {
        joint: String,
        angle: f64,
        lo: f64,
        hi: f64,
    },
    /// The sensor stream stopped, froze, became implausible, or its link failed.
    Sensor(String),
    /// A command could not be delivered to the board.
    Actuator(String),
    /// The trial could not start: the safe state could not be sent, the sensor did not
    /// answer, or the arm did not come back to the start. On a rig this stops the run.
    NotReady(String),
    /// Any other backend failure.
    Backend(String),
    Panic(String),
    /// Ctrl-C or SIGTERM.
    Interrupted,
    /// The trial's log could not be written (a full disk, a failing one): the trial stops,
    /// since a trial nobody can read back is not a result.
    Storage(String),
    /// A real-time loop fell behind its sensor by more samples than allowed.
    MissedCycles {
        missed: u64,
        limit: u64,
    },
}

/// Set by the SIGINT/SIGTERM handler; every trial checks it each cycle.
static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Route Ctrl-C and SIGTERM to [`interrupted`] instead of killing the process, so that the
/// running trial ends in the safe state and the results so far are written.
/// Idempotent: the handler is installed once per process.
pub(crate) fn catch_interrupts() -> Result<(), String> {
    static INSTALLED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    INSTALLED
        .get_or_init(|| {
            ctrlc::set_handler(|| INTERRUPTED.store(true, std::sync::atomic::Ordering::SeqCst))
                .map_err(|e| e.to_string())
        })
        .clone()
}

pub(crate) fn interrupted() -> bool {
    INTERRUPTED.load(std::sync::atomic::Ordering::Relaxed)
}

thread_local! {
    /// Set while this thread runs a trial: its panics are the trial's, handled by `guarded`.
    static IN_TRIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    /// The last trial panic on this thread: its message with location, and its backtrace.
    static LAST_PANIC: std::cell::RefCell<Option<(String, std::backtrace::Backtrace)>> =
        const { std::cell::RefCell::new(None) };
}

/// Run `trial`, catching a panic inside it. The panic hook runs before the stack unwinds,
/// and so before the safe-stop guard: the default hook, printing a symbolised backtrace
/// under RUST_BACKTRACE, held the pumps on for 400 ms on a loaded machine. Inside a trial
/// the hook only records the message and captures the backtrace unresolved; the caller
/// prints them once the safe state is out. Panics elsewhere go to the previous hook.
pub(crate) fn guarded<T>(trial: impl FnOnce() -> T) -> Result<T, (String, std::backtrace::Backtrace)> {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if IN_TRIAL.get() {
                let payload = info.payload();
                let msg = payload
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                let at = info.location().map(|l| format!(" at {}:{}", l.file(), l.line())).unwrap_or_default();
                LAST_PANIC.set(Some((format!("{msg}{at}"), std::backtrace::Backtrace::capture())));
            } else {
                previous(info);
            }
        }));
    });
    let was = IN_TRIAL.replace(true);
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(trial));
    IN_TRIAL.set(was);
    result.map_err(|_| {
        LAST_PANIC.take().unwrap_or_else(|| ("unknown panic".into(), std::backtrace::Backtrace::disabled()))
    })
}

/// What ended a trial, or kept it from starting: the one spelling of it in the log's events,
/// the journal, the manifest and the summary.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    NonFinite,
    OutOfRange,
    Sensor,
    Actuator,
    NotReady,
    Backend,
    Panic,
    Interrupted,
    Storage,
    MissedCycles,
    /// Not started: `--fail-fast`, and an earlier trial aborted.
    FailFast,
    /// Not started: `softtrack report` found no log for it.
    NoLog,
    /// The log ends without a stop event: the process died mid-trial.
    CutOff,
}

impl FaultKind {
    pub const ALL: [FaultKind; 13] = [
        FaultKind::NonFinite,
        FaultKind::OutOfRange,
        FaultKind::Sensor,
        FaultKind::Actuator,
        FaultKind::NotReady,
        FaultKind::Backend,
        FaultKind::Panic,
        FaultKind::Interrupted,
        FaultKind::Storage,
        FaultKind::MissedCycles,
        FaultKind::FailFast,
        FaultKind::NoLog,
        FaultKind::CutOff,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            FaultKind::NonFinite => "non_finite",
            FaultKind::OutOfRange => "out_of_range",
            FaultKind::Sensor => "sensor",
            FaultKind::Actuator => "actuator",
            FaultKind::NotReady => "not_ready",
            FaultKind::Backend => "backend",
            FaultKind::Panic => "panic",
            FaultKind::Interrupted => "interrupted",
            FaultKind::Storage => "storage",
            FaultKind::MissedCycles => "missed_cycles",
            FaultKind::FailFast => "fail_fast",
            FaultKind::NoLog => "no_log",
            FaultKind::CutOff => "cut_off",
        }
    }

    /// The kind a log's event names, if it names one.
    pub fn parse(name: &str) -> Option<FaultKind> {
        FaultKind::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Whether a trial that ended so is no result and `softtrack resume` runs it again:
    /// Ctrl-C cut it off, the rig was not ready, or its log could not be written. A trial the
    /// supervisor aborted for its own reasons is a result, and is kept.
    pub fn runs_again(self) -> bool {
        matches!(self, FaultKind::Interrupted | FaultKind::NotReady | FaultKind::Storage)
    }
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Fault {
    /// Its kind, for the event log and the manifest.
    pub fn kind(&self) -> FaultKind {
        match self {
            Fault::NonFinite { .. } => FaultKind::NonFinite,
            Fault::OutOfRange { .. } => FaultKind::OutOfRange,
            Fault::Sensor(_) => FaultKind::Sensor,
            Fault::Actuator(_) => FaultKind::Actuator,
            Fault::NotReady(_) => FaultKind::NotReady,
            Fault::Backend(_) => FaultKind::Backend,
            Fault::Panic(_) => FaultKind::Panic,
            Fault::Interrupted => FaultKind::Interrupted,
            Fault::Storage(_) => FaultKind::Storage,
            Fault::MissedCycles { .. } => FaultKind::MissedCycles,
        }
    }
}

impl From<BackendError> for Fault {
    fn from(e: BackendError) -> Fault {
        match e {
            BackendError::Sensor(m) => Fault::Sensor(m),
            BackendError::Actuator(m) => Fault::Actuator(m),
            BackendError::NotReady(m) => Fault::NotReady(m),
            other => Fault::Backend(other.to_string()),
        }
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fault::NonFinite { joint, value } => write!(f, "{joint}: measured angle is {value}"),
            Fault::OutOfRange { joint, angle, lo, hi } => {
                write!(
                    f,
                    "{joint}: measured angle {angle:.4} rad is outside [{lo:.4}, {hi:.4}] (joint range plus margin)"
                )
            }
            Fault::Sensor(m) => write!(f, "sensor: {m}"),
            Fault::Actuator(m) => write!(f, "actuator: {m}"),
            Fault::NotReady(m) => write!(f, "not ready: {m}"),
            Fault::Backend(m) => write!(f, "backend: {m}"),
            Fault::Panic(m) => write!(f, "panic: {m}"),
            Fault::Interrupted => write!(f, "interrupted (Ctrl-C or SIGTERM)"),
            Fault::Storage(m) => write!(f, "storage: {m}"),
            Fault::MissedCycles { missed, limit } => {
                write!(
                    f,
                    "the loop fell behind the sensor by {missed} samples (limit {limit}, trial.max_missed_cycles)"
                )
            }
        }
    }
}

/// Limits per driven joint, fixed for the trial.
#[derive(Clone, Debug)]
pub(crate) struct Supervisor {
    /// (index in the sample, name, lowest, highest angle) per driven joint.
    limits: Vec<(usize, String, f64, f64)>,
}

impl Supervisor {
    pub(crate) fn new(joints: &[std::sync::Arc<JointPlan>]) -> Supervisor {
        Supervisor {
            limits: joints
                .iter()
                .map(|j| {
                    let m = j.abort_margin_rad;
                    (j.index, j.name.clone(), j.model.min_rad - m, j.model.max_rad + m)
                })
                .collect(),
        }
    }

    pub(crate) fn check(&self, sample: &Sample) -> Result<(), Fault> {
        for (i, joint, lo, hi) in &self.limits {
            let (lo, hi) = (*lo, *hi);
            let angle = sample.joints[*i].angle;
            if !admits(angle, lo, hi) {
                return Err(if angle.is_finite() {
                    Fault::OutOfRange { joint: joint.clone(), angle, lo, hi }
                } else {
                    Fault::NonFinite { joint: joint.clone(), value: angle }
                });
            }
        }
        Ok(())
    }

    /// Each driven joint's index in the sample and its lowest and highest angle, in the
    /// joints' order.
    pub(crate) fn limits(&self) -> impl Iterator<Item = (usize, f64, f64)> + '_ {
        self.limits.iter().map(|&(i, _, lo, hi)| (i, lo, hi))
    }
}

/// Whether [`Supervisor::check`] lets `angle` through between `lo` and `hi`: finite and
/// within them.
#[inline(always)]
pub(crate) fn admits(angle: f64, lo: f64, hi: f64) -> bool {
    angle.is_finite() && !(angle < lo || angle > hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use softtrack_api::JointSample;

    fn plan() -> crate::experiment::config::Plan {
        crate::experiment::config::load(std::path::Path::new("../experiments/q5.toml"), &[]).unwrap()
    }

    fn sample(angles: [f64; 2]) -> Sample {
        Sample {
            time_s: 0.0,
            joints: angles.map(|angle| JointSample { angle, ..Default::default() }).to_vec(),
            missed: 0,
        }
    }

    #[test]
    fn the_limits_are_the_models_range_widened_by_the_margin() {
        let plan = plan();
        let joints = &plan.cases[0].joints;
        let supervisor = Supervisor::new(joints);
        let mut angles = [0.0; 2];
        for j in joints {
            angles[j.index] = (j.model.min_rad + j.model.max_rad) / 2.0;
        }
        assert_eq!(supervisor.check(&sample(angles)), Ok(()));
        for j in joints {
            let (lo, hi) = (j.model.min_rad - j.abort_margin_rad, j.model.max_rad + j.abort_margin_rad);
            for (angle, ok) in [(lo, true), (hi, true), (lo - 1e-9, false), (hi + 1e-9, false)] {
                let mut a = angles;
                a[j.index] = angle;
                assert_eq!(supervisor.check(&sample(a)).is_ok(), ok, "{} at {angle}", j.name);
            }
            let mut a = angles;
            a[j.index] = f64::NAN;
            assert!(matches!(supervisor.check(&sample(a)), Err(Fault::NonFinite { .. })));
        }
    }

    #[test]
    fn a_backend_error_keeps_its_kind() {
        assert_eq!(Fault::from(BackendError::Sensor("s".into())).kind(), FaultKind::Sensor);
        assert_eq!(Fault::from(BackendError::Actuator("a".into())).kind(), FaultKind::Actuator);
        assert_eq!(Fault::from(BackendError::NotReady("n".into())).kind(), FaultKind::NotReady);
        assert_eq!(Fault::from(BackendError::Other("o".into())).kind(), FaultKind::Backend);
    }

    #[test]
    fn a_panic_inside_guarded_is_caught_with_its_message() {
        let (msg, _) = guarded(|| panic!("the loop broke")).unwrap_err();
        assert!(msg.starts_with("the loop broke at ") && msg.contains("supervisor.rs"), "{msg}");
        assert!(matches!(guarded(|| 5), Ok(5)));
    }
}
