//! Trials of a sweep stepped together in lanes: [`LANES`] trials on the built-in plant run
//! [`run_trial`](crate::trial::session::run_trial)'s loop at once, each in its own lane of
//! the CPU's vector registers, for a quarter of the instructions a trial.
//!
//! Each lane is its trial, to the bit: the plant ([`PlantLanes`]) and the controllers
//! ([`ControllerLanes`]) do each lane's operations in the scalar loop's order, the references
//! and the metrics are the scalar loop's own code, lane by lane. A lane whose trial would end
//! early (an angle out of its range, not finite, a command not finite) leaves the lanes, and
//! its trial is run again alone by the scalar loop, which ends it as it always has: the
//! lanes only ever finish a trial that the scalar loop would complete, or stop every lane at
//! an interrupt as the scalar loop stops its trial.
//!
//! A trial goes in lanes when nothing in it needs the scalar loop: it runs on the plant in
//! virtual time, logs nothing (`trial.log = "none"`, no plotted case), follows formulas, not
//! topics, and closes the loop on every joint ([`fits`]).

use softtrack_plant::{LANES, Lane, Plant, PlantLanes};

use crate::experiment::config::Case;
use crate::experiment::control::Reference;
use crate::experiment::control::lanes::ControllerLanes;
use crate::experiment::trajectory::Shape;
use crate::trial::metrics::Tally;
use crate::trial::references::ReferenceTable;
use crate::trial::session::{Ending, JointCycle, Observer};
use crate::trial::supervisor::{self, Fault, Supervisor};

/// Whether a trial of `case` could go in lanes, as far as the case itself says: on the
/// plant, not paced, logging nothing, with formula references and closed loops.
pub(crate) fn fits(case: &Case, realtime: bool) -> bool {
    !realtime
        && matches!(case.backend, crate::experiment::config::BackendPlan::Plant { .. })
        && case.log.every().is_none()
        && case
            .joints
            .iter()
            .all(|j| !matches!(j.trajectory.shape, Shape::Topic(_)) && j.controller.open_loop.is_none())
}

/// How one lane's trial came out.
#[derive(Debug)]
pub(crate) enum LaneEnd {
    /// As the scalar loop would have ended it; its tally holds every cycle.
    Ended(Ending),
    /// Its trial must be run again by the scalar loop (its tally is partial).
    Alone,
}

/// Where one joint's references come from in every lane: one table when every lane follows
/// the same formula (a gain sweep's), else each lane's own.
enum References {
    Shared(ReferenceTable),
    Each(Box<[ReferenceTable; LANES]>),
}

/// Trials of as many cases as there are lanes, ready to run together.
pub(crate) struct Batch<'a> {
    cases: [&'a Case; LANES],
    plant: PlantLanes,
    controllers: Vec<ControllerLanes>,
}

impl<'a> Batch<'a> {
    /// The trials of `cases` on their `plants`, if they can share lanes: the same joints
    /// driven, steps and period, plants of the same shape ([`PlantLanes::new`]) and closed
    /// loops ([`ControllerLanes::new`]).
    pub(crate) fn new(cases: [&'a Case; LANES], plants: &[Plant; LANES]) -> Option<Batch<'a>> {
        let first = cases[0];
        let same = cases.iter().all(|c| {
            c.steps == first.steps
                && c.period_s.to_bits() == first.period_s.to_bits()
                && c.robot.len() == first.robot.len()
                && c.initial_rad.len() == c.robot.len()
                && c.joints.len() == first.joints.len()
                && c.joints.iter().zip(&first.joints).all(|(a, b)| a.index == b.index)
        });
        if !same {
            return None;
        }
        let plant = PlantLanes::new(plants)?;
        let controllers = (0..first.joints.len())
            .map(|j| ControllerLanes::new(cases.map(|c| &c.joints[j].controller)))
            .collect::<Option<Vec<_>>>()?;
        Some(Batch { cases, plant, controllers })
    }

    /// Run the trials with these `seeds`, each summed into its tally.
    pub(crate) fn run(self, seeds: [u64; LANES], tallies: &mut [Tally; LANES]) -> [LaneEnd; LANES] {
        let Batch { cases, plant, controllers } = self;
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, the one feature `run_lanes_avx2` is compiled to use.
            return unsafe { run_lanes_avx2(cases, plant, controllers, seeds, tallies) };
        }
        run_lanes(cases, plant, controllers, seeds, tallies)
    }
}

/// [`run_lanes`] compiled for AVX2: four lanes to a register.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_lanes_avx2(
    cases: [&Case; LANES],
    plant: PlantLanes,
    controllers: Vec<ControllerLanes>,
    seeds: [u64; LANES],
    tallies: &mut [Tally; LANES],
) -> [LaneEnd; LANES] {
    run_lanes(cases, plant, controllers, seeds, tallies)
}

/// The lanes' loop: the scalar loop's read, check, control, write and sums, in each lane.
#[inline(always)]
fn run_lanes(
    cases: [&Case; LANES],
    mut plant: PlantLanes,
    mut controllers: Vec<ControllerLanes>,
    seeds: [u64; LANES],
    tallies: &mut [Tally; LANES],
) -> [LaneEnd; LANES] {
    let first = cases[0];
    let (n, driven) = (first.robot.len(), first.joints.len());
    let initial: Vec<Lane> = (0..n).map(|i| cases.map(|c| c.initial_rad[i])).collect();
    plant.reset(&initial, seeds);
    let mut sources: Vec<References> = (0..driven)
        .map(|j| {
            let trajectory = &first.joints[j].trajectory;
            if cases.iter().all(|c| ReferenceTable::same_formula(&c.joints[j].trajectory, trajectory)) {
                References::Shared(ReferenceTable::take(trajectory, first.steps, false))
            } else {
                References::Each(Box::new(cases.map(|c| ReferenceTable::take(&c.joints[j].trajectory, c.steps, false))))
            }
        })
        .collect();
    // Each lane's supervisor's limits, by driven joint.
    let supervisors = cases.map(|c| Supervisor::new(&c.joints));
    let mut limits = vec![([0.0; LANES], [0.0; LANES]); driven];
    for (l, lane) in supervisors.iter().enumerate() {
        for (j, (_, lo, hi)) in lane.limits().enumerate() {
            (limits[j].0[l], limits[j].1[l]) = (lo, hi);
        }
    }
    let mut ends: [Option<LaneEnd>; LANES] = Default::default();
    let mut measured = vec![[0.0; LANES]; n];
    let mut pwm = vec![[0.0; LANES]; n];
    let mut cycles: [Vec<JointCycle>; LANES] = std::array::from_fn(|_| vec![JointCycle::default(); driven]);
    let mut references = [Reference::default(); LANES];
    for k in 0..first.steps as usize {
        let time_s = plant.read(&mut measured);
        if supervisor::interrupted() {
            for end in ends.iter_mut().filter(|e| e.is_none()) {
                *end = Some(LaneEnd::Ended(Ending::Aborted { time_s, fault: Fault::Interrupted }));
            }
            break;
        }
        for (j, (lo, hi)) in limits.iter().enumerate() {
            let angle = &measured[first.joints[j].index];
            for l in 0..LANES {
                if !supervisor::admits(angle[l], lo[l], hi[l]) && ends[l].is_none() {
                    ends[l] = Some(LaneEnd::Alone);
                }
            }
        }
        for (j, (ctrl, source)) in controllers.iter_mut().zip(&mut sources).enumerate() {
            let i = first.joints[j].index;
            match source {
                References::Shared(table) => {
                    references = [table.at(&first.joints[j].trajectory, k, time_s); LANES];
                }
                References::Each(tables) => {
                    for (l, table) in tables.iter_mut().enumerate() {
                        references[l] = table.at(&cases[l].joints[j].trajectory, k, time_s);
                    }
                }
            }
            let outputs = ctrl.update(&references, &measured[i]);
            let (angles, velocities) = (&plant.angles()[i], &plant.velocities()[i]);
            for l in 0..LANES {
                pwm[i][l] = outputs[l].u;
                cycles[l][j] = JointCycle {
                    reference: references[l],
                    measured: measured[i][l],
                    true_angle: Some(angles[l]),
                    true_velocity: Some(velocities[l]),
                    output: outputs[l],
                };
            }
        }
        // The plant refuses a command that is not finite.
        for l in 0..LANES {
            if ends[l].is_none() && pwm.iter().any(|u| !u[l].is_finite()) {
                ends[l] = Some(LaneEnd::Alone);
            }
        }
        plant.write(&pwm);
        for l in 0..LANES {
            if ends[l].is_none() {
                tallies[l].cycle(time_s, &cycles[l]);
            }
        }
        if ends.iter().all(Option::is_some) {
            break;
        }
    }
    ends.map(|e| e.unwrap_or(LaneEnd::Ended(Ending::Completed)))
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::experiment::config::{BackendPlan, JointPlan};
    use crate::experiment::control::{GpiGains, TustinRealisation};
    use crate::trial::session::run_trial;

    fn plant(case: &Case) -> Plant {
        let BackendPlan::Plant { params, .. } = &case.backend else { panic!("a case on the plant") };
        Plant::new(softtrack_plant::PlantParams::clone(params), &case.robot, case.period_s)
    }

    /// The first case of an experiment, with its joints changed by `change`.
    fn case(file: &str, change: impl Fn(&mut JointPlan)) -> Case {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments").join(file);
        let mut case = crate::experiment::config::load(&path, &[]).unwrap().cases.swap_remove(0);
        for joint in &mut case.joints {
            let mut j = JointPlan::clone(joint);
            change(&mut j);
            *joint = Arc::new(j);
        }
        case
    }

    /// The GPI with another natural frequency (and the same damping and anti-windup).
    fn retuned(j: &mut JointPlan, wn: f64) {
        let law = GpiGains::from_design(&j.model, 0.9, wn).law(&j.model);
        j.controller.feedback = TustinRealisation::new(law, 0.01, wn);
    }

    /// Each case's trial alone, by the scalar loop: how it ended and its sums.
    fn alone(case: &Case, seed: u64) -> (Ending, String) {
        let mut tally = Tally::new(case.joints.len(), case.window, case.period_s);
        let ending = run_trial(case, &mut plant(case), seed, &mut tally);
        (ending, format!("{tally:?}"))
    }

    fn in_lanes(cases: [&Case; LANES], seeds: [u64; LANES]) -> [(LaneEnd, String); LANES] {
        let plants = cases.map(plant);
        let mut tallies = cases.map(|c| Tally::new(c.joints.len(), c.window, c.period_s));
        let ends = Batch::new(cases, &plants).expect("cases that share lanes").run(seeds, &mut tallies);
        // The loop as compiled for any x86-64 (or any other CPU), beside the one `run` chose.
        let mut portable = cases.map(|c| Tally::new(c.joints.len(), c.window, c.period_s));
        let Batch { cases: c, plant, controllers } = Batch::new(cases, &plants).unwrap();
        let portable_ends = run_lanes(c, plant, controllers, seeds, &mut portable);
        assert_eq!(format!("{ends:?}{tallies:?}"), format!("{portable_ends:?}{portable:?}"));
        let mut sums = tallies.iter().map(|t| format!("{t:?}"));
        ends.map(|e| (e, sums.next().unwrap()))
    }

    #[test]
    fn each_lane_sums_the_bits_of_its_trial_run_alone() {
        // A gain sweep's points on the mannequin (both joints, gravity, noise, the IMU's
        // rounding), each with its own seed and one from another start; then four trials of
        // AB/AD alone, each with a harmonic reference of its own, clamped to the range.
        let mut gains = [4.0, 5.5, 7.0, 8.5].map(|wn| case("q5.toml", |j| retuned(j, wn)));
        Arc::make_mut(&mut gains[2].common).initial_rad = Arc::from([0.25, 0.3]);
        let harmonics = ["a", "b", "c", "d"].map(|h| case(&format!("harmonic-{h}.toml"), |_| {}));
        let batches: [([&Case; LANES], [u64; LANES]); 2] =
            [(gains.each_ref(), [1, 2, 3, 4]), (harmonics.each_ref(), [9, 9, 10, 11])];
        for (cases, seeds) in batches {
            let lanes = in_lanes(cases, seeds);
            for (l, (end, sums)) in lanes.into_iter().enumerate() {
                let (ending, alone_sums) = alone(cases[l], seeds[l]);
                assert_eq!(ending, Ending::Completed);
                assert!(matches!(end, LaneEnd::Ended(Ending::Completed)), "lane {l}: {end:?}");
                assert!(sums == alone_sums, "lane {l}: {sums}\nagainst its trial alone:\n{alone_sums}");
            }
        }
    }

    #[test]
    fn a_lane_whose_trial_aborts_leaves_the_lanes_and_the_others_go_on() {
        // AB/AD's abort limit below its target: the scalar loop aborts that trial on the way.
        let short = case("q5.toml", |j| {
            if j.name == "abad" {
                j.abort_margin_rad = 0.5 - j.model.max_rad;
            }
        });
        let whole = case("q5.toml", |_| {});
        let cases = [&whole, &short, &whole, &whole];
        let seeds = [5, 6, 7, 8];
        let lanes = in_lanes(cases, seeds);
        for (l, (end, sums)) in lanes.into_iter().enumerate() {
            let (ending, alone_sums) = alone(cases[l], seeds[l]);
            if l == 1 {
                assert!(matches!(ending, Ending::Aborted { fault: Fault::OutOfRange { .. }, .. }), "{ending:?}");
                assert!(matches!(end, LaneEnd::Alone), "{end:?}");
            } else {
                assert_eq!(ending, Ending::Completed);
                assert!(matches!(end, LaneEnd::Ended(Ending::Completed)), "lane {l}: {end:?}");
                assert!(sums == alone_sums, "lane {l}");
            }
        }
    }

    #[test]
    fn cases_of_other_shapes_do_not_share_lanes() {
        let q5 = case("q5.toml", |_| {});
        let q1 = case("q1.toml", |_| {});
        let mut longer = q5.clone();
        Arc::make_mut(&mut longer.common).steps += 1;
        for other in [&q1, &longer] {
            let cases = [&q5, &q5, other, &q5];
            assert!(Batch::new(cases, &cases.map(plant)).is_none());
        }
        // q5 logs every cycle: its trials need the scalar loop, unless they log nothing.
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/q5.toml");
        let quiet =
            crate::experiment::config::load(&path, &["trial.log=\"none\"".into()]).unwrap().cases.swap_remove(0);
        assert!(!fits(&q5, false) && fits(&quiet, false) && !fits(&quiet, true));
    }
}
