//! Which Backend a trial runs on: the one place where simulation and the real rig part
//! ways. A plant case gets a fresh plant per trial, a plugin case a fresh instance (or, if it
//! is real-time, the one the run opened); a hardware case runs on the rig the run opened
//! before anything was written. `--realtime` holds a simulated backend to the wall clock.
//! Everything above (the session, the logs, the tables) sees only the Backend contract.

use softtrack_api::{Backend, BackendError};
use softtrack_plant::{Plant, PlantParams};

use crate::experiment::config::{BackendPlan, Case, Plan};

/// The rig a plan drives, if any of its cases runs on hardware. Validation made sure there
/// is at most one: every hardware case of a file names the same `[backend.hardware]`.
pub fn rig_config(plan: &Plan) -> Option<&softtrack_hardware::config::HardwareConfig> {
    plan.cases.iter().find_map(|c| match &c.backend {
        BackendPlan::Hardware(hw) => Some(&**hw),
        _ => None,
    })
}

/// Whether a case's backend lives for the whole run (a rig, or a real-time plugin), rather
/// than one instance per trial.
pub(crate) fn is_run_wide(backend: &BackendPlan) -> bool {
    match backend {
        BackendPlan::Hardware(_) => true,
        BackendPlan::Plugin { library, .. } => library.is_real_time(),
        BackendPlan::Plant { .. } => false,
    }
}

/// Open the plan's run-wide backend, if it has one (validation allows at most one).
pub fn open_run_wide(plan: &Plan) -> Option<Result<Box<dyn Backend + Send>, BackendError>> {
    let case = plan.cases.iter().find(|c| is_run_wide(&c.backend))?;
    Some(match &case.backend {
        BackendPlan::Hardware(hw) => hw.open(&case.robot, 1.0 / case.period_s),
        BackendPlan::Plugin { library, config } => {
            library.create(case.period_s, &case.robot, config).map(|b| Box::new(b) as Box<dyn Backend + Send>)
        }
        BackendPlan::Plant { .. } => unreachable!("not run-wide"),
    })
}

/// `--realtime`: a simulated backend held to the wall clock. Each sample is handed over no
/// sooner than its trial time after the trial's first sample, so a trial of 30 s takes 30 s.
/// Only when it is handed over changes, never what it holds: the results are the same.
struct Paced<'a> {
    inner: Box<dyn Backend + 'a>,
    start: Option<std::time::Instant>,
}

impl Backend for Paced<'_> {
    fn reset(&mut self, initial_angle: &[f64], seed: u64) -> Result<(), BackendError> {
        self.start = None;
        self.inner.reset(initial_angle, seed)
    }
    fn read(&mut self, sample: &mut softtrack_api::Sample) -> Result<(), BackendError> {
        self.inner.read(sample)?;
        let start = *self.start.get_or_insert_with(std::time::Instant::now);
        if let Ok(at) = std::time::Duration::try_from_secs_f64(sample.time_s) {
            let due = start + at;
            let now = std::time::Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        Ok(())
    }
    fn write(&mut self, command: &softtrack_api::Command) -> Result<(), BackendError> {
        self.inner.write(command)
    }
    fn safe_stop(&mut self) -> Result<(), BackendError> {
        self.inner.safe_stop()
    }
    // Not real time in the sense that matters to the log: the loop's timing is the sleep's,
    // so it is not logged, and the log is the unpaced run's.
    fn is_real_time(&self) -> bool {
        self.inner.is_real_time()
    }
    fn late_truth(&mut self, time_s: f64, joints: &mut [softtrack_api::JointSample]) -> softtrack_api::LateTruth {
        self.inner.late_truth(time_s, joints)
    }
    fn event(&mut self) -> Option<(&'static str, String)> {
        self.inner.event()
    }
    fn bodies(&self) -> Vec<String> {
        self.inner.bodies()
    }
    fn poses(&mut self, time_s: f64, poses: &mut Vec<softtrack_api::BodyPose>) -> Option<u32> {
        self.inner.poses(time_s, poses)
    }
}

/// A backend that could not be created for a trial: the trial fails at its start with why.
struct Unopened(String);

impl Backend for Unopened {
    fn reset(&mut self, _: &[f64], _: u64) -> Result<(), BackendError> {
        Err(BackendError::Other(self.0.clone()))
    }
    fn read(&mut self, _: &mut softtrack_api::Sample) -> Result<(), BackendError> {
        Err(BackendError::Other(self.0.clone()))
    }
    fn write(&mut self, _: &softtrack_api::Command) -> Result<(), BackendError> {
        Err(BackendError::Other(self.0.clone()))
    }
    fn safe_stop(&mut self) -> Result<(), BackendError> {
        Ok(())
    }
}

/// A trial's own backend. The plant is kept as itself so that the trial loop is compiled for
/// it, with its `read` and `write` inlined into the session's; anything else is behind the
/// contract.
pub(crate) enum TrialBackend<'a> {
    Plant(Plant),
    Other(Box<dyn Backend + 'a>),
}

/// A new backend for one trial of `case`, which is not run-wide: the plant, or an instance
/// of the plugin (a plugin that refuses to create one fails the trial at its start, with
/// why). Paced to the wall clock under `realtime`.
pub(crate) fn for_trial(case: &Case, realtime: bool) -> TrialBackend<'_> {
    let backend: Box<dyn Backend> = match &case.backend {
        BackendPlan::Plant { params, .. } => {
            let plant = Plant::new(PlantParams::clone(params), &case.robot, case.period_s);
            if !realtime {
                return TrialBackend::Plant(plant);
            }
            Box::new(plant)
        }
        BackendPlan::Plugin { library, config } => match library.create(case.period_s, &case.robot, config) {
            Ok(plugin) => Box::new(plugin),
            Err(e) => Box::new(Unopened(e.to_string())),
        },
        BackendPlan::Hardware(_) => unreachable!("the rig is run-wide: the run opened it"),
    };
    TrialBackend::Other(if realtime { Box::new(Paced { inner: backend, start: None }) } else { backend })
}
