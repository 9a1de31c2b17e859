//! The loop of one trial: read, check, control, write, log; and the safe stop on every way
//! out of it.

use std::ops::{Deref, DerefMut};

use softtrack_api::{Backend, BodyPose, Command, LateTruth, Sample};

use crate::experiment::config::Case;
use crate::experiment::control::{Output, Reference};
use crate::experiment::trajectory::{Follower, Shape, TopicReference};
use crate::trial::references::ReferenceTable;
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
    /// The tracked bodies' poses at a cycle (motion capture's, on a rig that has it), with the
    /// frame number of the truth sensor nearest that instant; `bodies` names them.
    fn poses(&mut self, _time_s: f64, _frame: u32, _bodies: &[String], _poses: &[BodyPose]) {}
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
///
/// On an x86-64 CPU with AVX2 the loop runs as compiled for it (its three-operand
/// instructions: a tenth fewer instructions a cycle on the shoulder), else as compiled for any
/// x86-64. The two give the same bits: they do the same IEEE operations in the same order,
/// since Rust never fuses a multiply and an add on its own, and the libm calls are the same
/// code in both.
pub fn run_trial<B: Backend + ?Sized, O: Observer + ?Sized>(
    case: &Case,
    backend: &mut B,
    seed: u64,
    observer: &mut O,
) -> Ending {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, the one feature `run_trial_avx2` is compiled to use.
        return unsafe { run_trial_avx2(case, backend, seed, observer) };
    }
    run_trial_baseline(case, backend, seed, observer)
}

/// [`run_trial`]'s loop compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_trial_avx2<B: Backend + ?Sized, O: Observer + ?Sized>(
    case: &Case,
    backend: &mut B,
    seed: u64,
    observer: &mut O,
) -> Ending {
    run_trial_baseline(case, backend, seed, observer)
}

/// [`run_trial`]'s loop, compiled for whatever calls it: inlined into [`run_trial_avx2`] it
/// takes that function's features.
#[inline(always)]
pub(crate) fn run_trial_baseline<B: Backend + ?Sized, O: Observer + ?Sized>(
    case: &Case,
    backend: &mut B,
    seed: u64,
    observer: &mut O,
) -> Ending {
    let mut backend = SafeStop::new(backend);
    let supervisor = Supervisor::new(&case.joints);
    let mut controllers: Vec<_> = case.joints.iter().map(|j| j.controller).collect();
    for c in &mut controllers {
        c.reset();
    }
    let mut cycles = vec![JointCycle::default(); case.joints.len()];
    let real_time = backend.is_real_time();
    // A reference from a topic follows what comes, cycle by cycle; the others are formulas,
    // whose references the trial before on this thread may have worked out already.
    let mut sources: Vec<_> = case
        .joints
        .iter()
        .map(|j| match (&j.trajectory.shape, j.trajectory.follower()) {
            (Shape::Topic(topic), Some(follower)) => Source::Topic(follower, topic),
            _ => Source::Formula(ReferenceTable::take(&j.trajectory, case.steps, real_time)),
        })
        .collect();
    let mut held = Unsettled::default();
    // Every way out: the safe state first, then every cycle already run is logged (with
    // the truth that has come by then), then why it ended.
    let end = |backend: &mut SafeStop<'_, B>, held: &mut Unsettled, observer: &mut O, time_s, fault| {
        let stopped = backend.safe_stop();
        held.drain(&mut **backend, case, observer);
        let fault = match (fault, stopped) {
            (Some(fault), _) => fault,
            (None, Err(e)) => Fault::Actuator(format!("safe stop failed: {e}")),
            (None, Ok(())) => {
                observer.event(time_s, "stop", "completed");
                return Ending::Completed;
            }
        };
        observer.event(time_s, fault.kind().as_str(), &fault.to_string());
        Ending::Aborted { time_s, fault }
    };

    observer.event(0.0, "start", &format!("case {} seed {seed}", case.name));
    held.bodies = backend.bodies();
    if let Err(e) = backend.reset(&case.initial_rad, seed) {
        // Whatever failed, the trial never started: the rig is not ready.
        let fault = match Fault::from(e) {
            Fault::NotReady(m) => Fault::NotReady(m),
            other => Fault::NotReady(other.to_string()),
        };
        return end(&mut backend, &mut held, observer, 0.0, Some(fault));
    }
    let mut last_time = 0.0;
    let (mut missed, mut last_arrival) = (0u64, None::<std::time::Instant>);
    // Made once: a cycle does not allocate. Joints that are not driven keep their 0 %.
    let mut sample = Sample::new(case.robot.len());
    let mut command = Command::safe(case.robot.len());
    for k in 0..case.steps as usize {
        if let Err(e) = backend.read(&mut sample) {
            return end(&mut backend, &mut held, observer, last_time, Some(e.into()));
        }
        let arrival = real_time.then(std::time::Instant::now);
        last_time = sample.time_s;
        missed += u64::from(sample.missed);
        if missed > case.max_missed_cycles {
            let fault = Fault::MissedCycles { missed, limit: case.max_missed_cycles };
            return end(&mut backend, &mut held, observer, sample.time_s, Some(fault));
        }
        if crate::trial::supervisor::interrupted() {
            return end(&mut backend, &mut held, observer, sample.time_s, Some(Fault::Interrupted));
        }
        if let Err(fault) = supervisor.check(&sample) {
            return end(&mut backend, &mut held, observer, sample.time_s, Some(fault));
        }
        for (((plan, ctrl), cycle), source) in
            case.joints.iter().zip(&mut controllers).zip(&mut cycles).zip(&mut sources)
        {
            let i = plan.index;
            let js = sample.joints[i];
            let reference = match source {
                Source::Formula(table) => table.at(&plan.trajectory, k, sample.time_s),
                Source::Topic(f, t) => {
                    let (reference, change) = f.next(t, sample.time_s, case.period_s, plan.trajectory.range);
                    if let Some(change) = change {
                        observer.event(sample.time_s, change.kind(), &change.describe(&plan.name, t));
                    }
                    reference
                }
            };
            let output = ctrl.update(sample.time_s, reference, js.angle);
            command.pwm_percent[i] = output.u;
            *cycle = JointCycle { reference, measured: js.angle, true_angle: None, true_velocity: None, output };
        }
        if let Err(e) = backend.write(&command) {
            return end(&mut backend, &mut held, observer, sample.time_s, Some(e.into()));
        }
        let timing = arrival.map(|arrival| {
            let period = last_arrival.map_or(case.period_s, |prev: std::time::Instant| (arrival - prev).as_secs_f64());
            last_arrival = Some(arrival);
            Timing { period_s: period, compute_s: arrival.elapsed().as_secs_f64(), missed: sample.missed }
        });
        while let Some((kind, message)) = backend.event() {
            observer.event(sample.time_s, kind, &message);
        }
        held.log(&mut *backend, case, observer, sample.time_s, &mut sample.joints, &mut cycles, timing);
        if let Some(why) = observer.failure() {
            return end(&mut backend, &mut held, observer, sample.time_s, Some(Fault::Storage(why)));
        }
    }
    end(&mut backend, &mut held, observer, last_time, None)
}

/// Where a joint's reference comes from, cycle by cycle.
enum Source<'a> {
    /// Its formula (or recording), read back where the trial before worked it out.
    Formula(ReferenceTable),
    /// The messages of a topic, as they come.
    Topic(Follower, &'a TopicReference),
}

/// A real-time cycle's wall-clock timing, as [`Observer::timing`] takes it.
#[derive(Clone, Copy, Debug)]
struct Timing {
    period_s: f64,
    compute_s: f64,
    missed: u32,
}

/// One cycle run and not yet logged: its sample's joints, whose truth may still come.
#[derive(Debug, Default)]
struct Held {
    time_s: f64,
    joints: Vec<softtrack_api::JointSample>,
    cycles: Vec<JointCycle>,
    timing: Option<Timing>,
}

/// The cycles run whose truth the backend has not settled, in order. Each is logged, with
/// its timing, once it is settled, so that the log holds every cycle in order with its
/// truth. A backend whose truth comes with its sample (every simulation) settles each at
/// once, and the cycle is logged in the cycle it ran, as before. Entries are reused: the
/// loop does not allocate once the queue has reached its depth.
#[derive(Debug, Default)]
struct Unsettled {
    queue: std::collections::VecDeque<Held>,
    spare: Vec<Held>,
    /// The backend's tracked bodies, and the poses of the cycle being logged.
    bodies: Vec<String>,
    poses: Vec<BodyPose>,
}

/// How long the end of a trial waits for truth still to come, at most, whatever the
/// backend says: a backend that never settles cannot hang a run.
const TRUTH_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

impl Unsettled {
    /// Log the cycle just run, once its truth is settled: at once when nothing is held and
    /// the backend settles it now (every simulation, every cycle: nothing is copied), else
    /// after the cycles held before it.
    // Inlined into the loop, which then sums each cycle's metrics in place: called, as it was
    // from the loop compiled for AVX2, it took back a third of what that saved.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn log<B: Backend + ?Sized, O: Observer + ?Sized>(
        &mut self,
        backend: &mut B,
        case: &Case,
        observer: &mut O,
        time_s: f64,
        joints: &mut [softtrack_api::JointSample],
        cycles: &mut [JointCycle],
        timing: Option<Timing>,
    ) {
        if self.queue.is_empty() && backend.late_truth(time_s, joints) == LateTruth::Settled {
            for (plan, cycle) in case.joints.iter().zip(cycles.iter_mut()) {
                (cycle.true_angle, cycle.true_velocity) =
                    (joints[plan.index].true_angle, joints[plan.index].true_velocity);
            }
            if let Some(t) = timing {
                observer.timing(time_s, t.period_s, t.compute_s, t.missed);
            }
            observer.cycle(time_s, cycles);
            if !self.bodies.is_empty() {
                self.poses.clear();
                if let Some(frame) = backend.poses(time_s, &mut self.poses) {
                    observer.poses(time_s, frame, &self.bodies, &self.poses);
                }
            }
            return;
        }
        self.push(time_s, joints, cycles, timing);
        self.settle(backend, case, observer);
    }

    fn push(
        &mut self,
        time_s: f64,
        joints: &[softtrack_api::JointSample],
        cycles: &[JointCycle],
        timing: Option<Timing>,
    ) {
        let mut held = self.spare.pop().unwrap_or_default();
        held.time_s = time_s;
        held.joints.clear();
        held.joints.extend_from_slice(joints);
        held.cycles.clear();
        held.cycles.extend_from_slice(cycles);
        held.timing = timing;
        self.queue.push_back(held);
    }

    /// Log every cycle at the front whose truth is settled.
    fn settle<B: Backend + ?Sized, O: Observer + ?Sized>(&mut self, backend: &mut B, case: &Case, observer: &mut O) {
        while let Some(front) = self.queue.front_mut() {
            if backend.late_truth(front.time_s, &mut front.joints) == LateTruth::Pending {
                return;
            }
            self.poses.clear();
            let frame = if self.bodies.is_empty() { None } else { backend.poses(front.time_s, &mut self.poses) };
            self.log_front(case, observer, frame);
        }
    }

    /// Log the front cycle, with its bodies' poses at `frame` if it has them.
    fn log_front<O: Observer + ?Sized>(&mut self, case: &Case, observer: &mut O, frame: Option<u32>) {
        let Some(mut held) = self.queue.pop_front() else { return };
        for (plan, cycle) in case.joints.iter().zip(&mut held.cycles) {
            let truth = held.joints[plan.index];
            cycle.true_angle = truth.true_angle;
            cycle.true_velocity = truth.true_velocity;
        }
        if let Some(t) = held.timing {
            observer.timing(held.time_s, t.period_s, t.compute_s, t.missed);
        }
        observer.cycle(held.time_s, &held.cycles);
        if let Some(frame) = frame {
            observer.poses(held.time_s, frame, &self.bodies, &self.poses);
        }
        self.spare.push(held);
    }

    /// At the end of a trial, with the rig safe: wait for the truth still to come, then log
    /// every cycle left, settled or not (as far as the truth goes, unknown).
    fn drain<B: Backend + ?Sized, O: Observer + ?Sized>(&mut self, backend: &mut B, case: &Case, observer: &mut O) {
        let begin = std::time::Instant::now();
        loop {
            self.settle(backend, case, observer);
            if self.queue.is_empty() || begin.elapsed() > TRUTH_WAIT {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        while !self.queue.is_empty() {
            if let Some(front) = self.queue.front_mut() {
                for j in &mut front.joints {
                    (j.true_angle, j.true_velocity) = (None, None);
                }
            }
            self.log_front(case, observer, None);
        }
    }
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

    /// A plant-like backend whose truth (the sample's time, as the angle) comes `lag`
    /// reads after its sample, or once it is stopped; never, with `lag` none.
    struct LateTruthMock {
        reads: usize,
        lag: Option<usize>,
        stopped: bool,
    }

    impl Backend for LateTruthMock {
        fn reset(&mut self, _: &[f64], _: u64) -> Result<(), BackendError> {
            Ok(())
        }
        fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
            self.reads += 1;
            sample.joints.fill(JointSample { angle: 0.2, ..Default::default() });
            sample.time_s = (self.reads - 1) as f64 * 0.01;
            Ok(())
        }
        fn write(&mut self, _: &Command) -> Result<(), BackendError> {
            Ok(())
        }
        fn safe_stop(&mut self) -> Result<(), BackendError> {
            self.stopped = true;
            Ok(())
        }
        fn late_truth(&mut self, time_s: f64, joints: &mut [JointSample]) -> LateTruth {
            let read = (time_s / 0.01).round() as usize + 1;
            match self.lag {
                Some(lag) if self.reads >= read + lag || self.stopped => {
                    joints.fill(JointSample { true_angle: Some(time_s), true_velocity: Some(1.0), ..joints[0] });
                    LateTruth::Settled
                }
                _ => LateTruth::Pending,
            }
        }
    }

    #[derive(Default)]
    struct Cycles(Vec<(f64, Option<f64>)>, Vec<String>);
    impl Observer for Cycles {
        fn cycle(&mut self, t: f64, joints: &[JointCycle]) {
            self.0.push((t, joints[0].true_angle));
        }
        fn event(&mut self, _: f64, kind: &str, _: &str) {
            self.1.push(kind.into());
        }
    }

    #[test]
    fn truth_that_comes_late_is_logged_with_its_own_cycle_in_order() {
        let mut m = LateTruthMock { reads: 0, lag: Some(3), stopped: false };
        let mut seen = Cycles::default();
        assert_eq!(run_trial(&case(), &mut m, 1, &mut seen), Ending::Completed);
        assert_eq!(seen.0.len(), 100);
        // Every cycle with the truth of its own instant, the last three too: their truth
        // comes after the rig is safe, while the runner waits for it.
        for (k, (t, truth)) in seen.0.iter().enumerate() {
            assert_eq!(*t, k as f64 * 0.01);
            assert_eq!(*truth, Some(*t), "cycle {k}");
        }
        assert_eq!(seen.1, ["start", "stop"]);
    }

    #[test]
    fn truth_that_never_comes_does_not_hang_the_trial_nor_lose_its_cycles() {
        let mut m = LateTruthMock { reads: 0, lag: None, stopped: false };
        let mut seen = Cycles::default();
        let begin = std::time::Instant::now();
        assert_eq!(run_trial(&case(), &mut m, 1, &mut seen), Ending::Completed);
        assert!(begin.elapsed() < TRUTH_WAIT + std::time::Duration::from_secs(1));
        assert_eq!(seen.0.len(), 100);
        assert!(seen.0.iter().all(|(_, truth)| truth.is_none()));
        assert_eq!(seen.1, ["start", "stop"]);
    }

    /// Every cycle's numbers, as bits.
    #[derive(Default)]
    struct Bits(Vec<u64>);

    impl Observer for Bits {
        fn cycle(&mut self, t: f64, joints: &[JointCycle]) {
            self.0.push(t.to_bits());
            for c in joints {
                let r = c.reference;
                let o = c.output;
                let truth = [c.true_angle, c.true_velocity].map(|x| x.map_or(u64::MAX, f64::to_bits));
                self.0
                    .extend([r.angle, r.velocity, r.acceleration, c.measured, o.u, o.u_unsat, o.u_d].map(f64::to_bits));
                self.0.extend(truth);
            }
        }
        fn event(&mut self, _: f64, _: &str, _: &str) {}
    }

    #[test]
    fn the_loop_compiled_for_avx2_gives_the_bits_of_the_loop_for_any_x86_64() {
        // q5 and harmonic-a on the mannequin: both joints, the gravity term's sin and cos,
        // the noise and the IMU's rounding, for the whole trial.
        let experiments = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        for file in ["q5.toml", "harmonic-a.toml"] {
            let plan = crate::experiment::config::load(&experiments.join(file), &[]).unwrap();
            let case = &plan.cases[0];
            let crate::experiment::config::BackendPlan::Plant { params, .. } = &case.backend else {
                panic!("{file} runs on the plant")
            };
            let run = |dispatched: bool| {
                let mut plant = softtrack_plant::Plant::new(
                    softtrack_plant::PlantParams::clone(params),
                    &case.robot,
                    case.period_s,
                );
                let mut bits = Bits::default();
                let ending = match dispatched {
                    true => run_trial(case, &mut plant, 7, &mut bits),
                    false => run_trial_baseline(case, &mut plant, 7, &mut bits),
                };
                assert_eq!(ending, Ending::Completed, "{file}");
                bits.0
            };
            let (dispatched, baseline) = (run(true), run(false));
            assert_eq!(dispatched.len(), baseline.len());
            assert!(dispatched == baseline, "{file}: the two loops differ");
        }
        // On a CPU without AVX2 both runs took the same loop, and the test shows nothing.
        #[cfg(target_arch = "x86_64")]
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("this CPU has no AVX2: both runs took the loop for any x86-64");
        }
    }
}
