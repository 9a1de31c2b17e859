//! The loop of one trial: read, check, control, write, log; and the safe stop on every way
//! out of it.

use std::ops::{Deref, DerefMut};

use softtrack_api::{Backend, Command, Sample};

use crate::experiment::config::Case;
use crate::experiment::control::{Output, Reference};
use crate::trial::supervisor::{Fault, Supervisor};

/// One control cycle of one driven joint.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointCycle {
    pub reference: Reference,
    pub measured: f64,
    pub true_angle: Option<f64>,
    pub true_velocity: Option<f64>,
    pub output: Output,
}

/// Receives every cycle as it happens (the MCAP writer, the metrics trace).
pub trait Observer {
    /// `joints` has one entry per driven joint of the case, in its order.
    fn cycle(&mut self, time_s: f64, joints: &[JointCycle]);
    fn event(&mut self, time_s: f64, kind: &str, message: &str);
    /// On a real-time backend, each cycle's wall-clock timing: the time since the previous
    /// sample arrived, the time from this sample to the command sent, and the sensor samples
    /// skipped because the loop was late.
    fn timing(&mut self, _time_s: f64, _period_s: f64, _compute_s: f64, _missed: u32) {}
    /// Why this observer can no longer keep up (its log cannot be written), which ends the
    /// trial in the safe state.
    fn failure(&self) -> Option<String> {
        None
    }
}

/// How a trial ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Ending {
    Completed,
    Aborted { time_s: f64, fault: Fault },
}

/// Holds a backend for one trial and sends the safe state when dropped, so that an early
/// return, an error or a panic leaves the pumps off and the valves vented.
pub struct SafeStop<'a, B: Backend + ?Sized> {
    backend: &'a mut B,
}

impl<'a, B: Backend + ?Sized> SafeStop<'a, B> {
    pub fn new(backend: &'a mut B) -> Self {
        SafeStop { backend }
    }
}

impl<B: Backend + ?Sized> Deref for SafeStop<'_, B> {
    type Target = B;
    fn deref(&self) -> &B {
        self.backend
    }
}

impl<B: Backend + ?Sized> DerefMut for SafeStop<'_, B> {
    fn deref_mut(&mut self) -> &mut B {
        self.backend
    }
}

impl<B: Backend + ?Sized> Drop for SafeStop<'_, B> {
    fn drop(&mut self) {
        // Nothing useful can be done with an error here; the backend logs its own.
        let _ = self.backend.safe_stop();
    }
}

/// Run one trial of `case` against `backend`. The safe state is sent on every way out.
pub fn run_trial<B: Backend + ?Sized>(case: &Case, backend: &mut B, seed: u64, observer: &mut dyn Observer) -> Ending {
    let mut backend = SafeStop::new(backend);
    let supervisor = Supervisor::new(&case.joints);
    let mut controllers: Vec<_> = case.joints.iter().map(|j| j.controller).collect();
    for c in &mut controllers {
        c.reset();
    }
    let mut cycles = vec![JointCycle::default(); case.joints.len()];
    let abort = |observer: &mut dyn Observer, time_s: f64, fault: Fault| {
        observer.event(time_s, fault.kind().as_str(), &fault.to_string());
        Ending::Aborted { time_s, fault }
    };

    observer.event(0.0, "start", &format!("case {} seed {seed}", case.name));
    if let Err(e) = backend.reset(&case.initial_rad, seed) {
        // Whatever failed, the trial never started: the rig is not ready.
        let fault = match Fault::from(e) {
            Fault::NotReady(m) => Fault::NotReady(m),
            other => Fault::NotReady(other.to_string()),
        };
        return abort(observer, 0.0, fault);
    }
    let mut last_time = 0.0;
    let real_time = backend.is_real_time();
    let (mut missed, mut last_arrival) = (0u64, None::<std::time::Instant>);
    // Made once: a cycle does not allocate. Joints that are not driven keep their 0 %.
    let mut sample = Sample::new(case.robot.len());
    let mut command = Command::safe(case.robot.len());
    for _ in 0..case.steps {
        if let Err(e) = backend.read(&mut sample) {
            return abort(observer, last_time, e.into());
        }
        let arrival = real_time.then(std::time::Instant::now);
        last_time = sample.time_s;
        missed += u64::from(sample.missed);
        if missed > case.max_missed_cycles {
            return abort(observer, sample.time_s, Fault::MissedCycles { missed, limit: case.max_missed_cycles });
        }
        if crate::trial::supervisor::interrupted() {
            return abort(observer, sample.time_s, Fault::Interrupted);
        }
        if let Err(fault) = supervisor.check(&sample) {
            return abort(observer, sample.time_s, fault);
        }
        for ((plan, ctrl), cycle) in case.joints.iter().zip(&mut controllers).zip(&mut cycles) {
            let i = plan.index;
            let js = sample.joints[i];
            let reference = plan.trajectory.at(sample.time_s);
            let output = ctrl.update(sample.time_s, reference, js.angle);
            command.pwm_percent[i] = output.u;
            *cycle = JointCycle {
                reference,
                measured: js.angle,
                true_angle: js.true_angle,
                true_velocity: js.true_velocity,
                output,
            };
        }
        if let Err(e) = backend.write(&command) {
            return abort(observer, sample.time_s, e.into());
        }
        if let Some(arrival) = arrival {
            let period = last_arrival.map_or(case.period_s, |prev: std::time::Instant| (arrival - prev).as_secs_f64());
            observer.timing(sample.time_s, period, arrival.elapsed().as_secs_f64(), sample.missed);
            last_arrival = Some(arrival);
        }
        observer.cycle(sample.time_s, &cycles);
        if let Some(why) = observer.failure() {
            return abort(observer, sample.time_s, Fault::Storage(why));
        }
    }
    if let Err(e) = backend.safe_stop() {
        return abort(observer, last_time, Fault::Actuator(format!("safe stop failed: {e}")));
    }
    observer.event(last_time, "stop", "completed");
    Ending::Completed
}

#[cfg(test)]
mod tests {
    use super::*;
    use softtrack_api::{BackendError, JointSample};

    /// A backend that records every call and can be told to fail.
    #[derive(Default)]
    struct Mock {
        calls: Vec<String>,
        reads: usize,
        fail_read_at: Option<usize>,
        panic_write_at: Option<usize>,
        angle_at: Option<(usize, f64)>,
        last_pwm: Vec<f64>,
        /// Samples skipped before each read, as a late real-time backend reports.
        missed_each: u32,
    }

    impl Backend for Mock {
        fn reset(&mut self, _: &[f64], _: u64) -> Result<(), BackendError> {
            self.calls.push("reset".into());
            Ok(())
        }
        fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
            self.reads += 1;
            if self.fail_read_at == Some(self.reads) {
                return Err(BackendError::Sensor("no frame".into()));
            }
            let angle = match self.angle_at {
                Some((at, a)) if self.reads >= at => a,
                _ => 0.2,
            };
            sample.joints.fill(JointSample { angle, ..Default::default() });
            sample.time_s = (self.reads - 1) as f64 * 0.01;
            sample.missed = self.missed_each;
            Ok(())
        }
        fn write(&mut self, c: &Command) -> Result<(), BackendError> {
            if self.panic_write_at == Some(self.reads) {
                panic!("driver bug");
            }
            self.last_pwm = c.pwm_percent.clone();
            self.calls.push("write".into());
            Ok(())
        }
        fn safe_stop(&mut self) -> Result<(), BackendError> {
            self.last_pwm = vec![0.0; 2];
            self.calls.push("safe_stop".into());
            Ok(())
        }
    }

    struct Null;
    impl Observer for Null {
        fn cycle(&mut self, _: f64, _: &[JointCycle]) {}
        fn event(&mut self, _: f64, _: &str, _: &str) {}
    }

    fn case() -> Case {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/q1.toml");
        let mut plan = crate::experiment::config::load(
            &path,
            &["trial.duration_s=1.0".into(), "trial.steady_state_window.start_s=0.5".into()],
        )
        .expect("q1 loads");
        plan.cases.remove(0)
    }

    fn assert_ends_safe(m: &Mock) {
        assert_eq!(m.calls.last().map(String::as_str), Some("safe_stop"), "{:?}", m.calls);
        assert_eq!(m.last_pwm, [0.0, 0.0]);
    }

    #[test]
    fn normal_end_leaves_the_safe_state() {
        let mut m = Mock::default();
        assert_eq!(run_trial(&case(), &mut m, 1, &mut Null), Ending::Completed);
        assert_eq!(m.calls.iter().filter(|c| *c == "write").count(), 100);
        assert_ends_safe(&m);
    }

    #[test]
    fn backend_error_aborts_in_the_safe_state() {
        let mut m = Mock { fail_read_at: Some(30), ..Default::default() };
        let ending = run_trial(&case(), &mut m, 1, &mut Null);
        assert!(matches!(ending, Ending::Aborted { fault: Fault::Sensor(_), .. }), "{ending:?}");
        assert_ends_safe(&m);
    }

    #[test]
    fn angle_outside_the_range_aborts_in_the_safe_state() {
        let mut m = Mock { angle_at: Some((40, 1.5)), ..Default::default() };
        let ending = run_trial(&case(), &mut m, 1, &mut Null);
        assert!(matches!(ending, Ending::Aborted { fault: Fault::OutOfRange { .. }, .. }), "{ending:?}");
        assert_ends_safe(&m);
    }

    #[test]
    fn non_finite_angle_aborts_in_the_safe_state() {
        let mut m = Mock { angle_at: Some((10, f64::NAN)), ..Default::default() };
        let ending = run_trial(&case(), &mut m, 1, &mut Null);
        assert!(matches!(ending, Ending::Aborted { fault: Fault::NonFinite { .. }, .. }), "{ending:?}");
        assert_ends_safe(&m);
    }

    #[test]
    fn falling_behind_the_sensor_past_the_limit_aborts_in_the_safe_state() {
        let mut m = Mock { missed_each: 1, ..Default::default() };
        let c = case();
        let ending = run_trial(&c, &mut m, 1, &mut Null);
        let Ending::Aborted { fault: Fault::MissedCycles { missed, limit }, .. } = ending else { panic!("{ending:?}") };
        assert_eq!((missed, limit), (c.max_missed_cycles + 1, c.max_missed_cycles));
        assert_ends_safe(&m);
    }

    #[test]
    fn panic_inside_the_loop_still_leaves_the_safe_state() {
        let mut m = Mock { panic_write_at: Some(20), ..Default::default() };
        let c = case();
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_trial(&c, &mut m, 1, &mut Null)));
        assert!(result.is_err());
        assert_ends_safe(&m);
    }
}
