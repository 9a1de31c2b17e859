//! A formula trajectory's references remembered from one trial to the next on a thread: a
//! sweep's points mostly differ in a gain, and each of them would work out the same quintic
//! or harmonic at the same instants again (a tenth of a plant cycle's instructions).
//!
//! A remembered reference is used only at the cycle it was worked out for and only when the
//! cycle's time has the same bits as then; anywhere else the formula is worked out. A formula
//! is a function of its fields and the time alone, so a trial gives the same bits with the
//! memo as without it, whatever the backend's clock does.

use std::cell::RefCell;

use crate::experiment::control::Reference;
use crate::experiment::trajectory::{OutOfRange, Trajectory};

/// What a remembered table is of: the formula and its range as bits, and what it does
/// outside the range.
type Key = ([u64; 7], OutOfRange);

/// Each cycle's time and reference, in cycle order.
type Cycles = Vec<(f64, Reference)>;

/// The longest trial remembered, in cycles (32 bytes a cycle: 2 MiB a joint). A longer trial
/// works its reference out at every cycle, as any trial did before.
const LONGEST: u64 = 1 << 16;

/// How many tables a thread keeps, most recently used first: a gain sweep's points track a
/// joint's trajectory each, and the two or three of a case are kept with room to spare.
const KEPT: usize = 8;

thread_local! {
    static KEPT_TABLES: RefCell<Vec<(Key, Cycles)>> = const { RefCell::new(Vec::new()) };
}

/// The key a table of `trajectory`'s references is remembered by, if it has a formula.
fn key(trajectory: &Trajectory) -> Option<Key> {
    trajectory.formula_key().map(|k| (k, trajectory.out_of_range))
}

/// One joint's references over one trial: those remembered from a trial before, and those
/// worked out in this one from where they end. Given back to its thread when dropped.
#[derive(Debug)]
pub(crate) struct ReferenceTable {
    key: Option<Key>,
    /// Its capacity is the trial's cycles, or 0 when nothing is remembered: nothing is pushed
    /// past it, so the loop never allocates.
    cycles: Cycles,
}

impl ReferenceTable {
    /// The table for a trial of `steps` cycles tracking `trajectory`: the one this thread
    /// remembers for it, else an empty one to fill. Nothing is remembered for a real-time
    /// backend (its clock gives no instant twice, and its loop waits for the sensor anyway),
    /// for a trial longer than [`LONGEST`], or for a trajectory with no formula.
    pub(crate) fn take(trajectory: &Trajectory, steps: u64, real_time: bool) -> ReferenceTable {
        let Some(key) = key(trajectory).filter(|_| !real_time && steps <= LONGEST) else {
            return ReferenceTable { key: None, cycles: Vec::new() };
        };
        let kept = KEPT_TABLES.with_borrow_mut(|kept| {
            let i = kept.iter().position(|(k, _)| *k == key)?;
            Some(kept.remove(i).1)
        });
        let mut cycles = kept.unwrap_or_default();
        // `steps <= LONGEST`, so the cast is exact.
        cycles.reserve_exact((steps as usize).saturating_sub(cycles.len()));
        ReferenceTable { key: Some(key), cycles }
    }

    /// Whether `a` and `b` are the same formula, range and clamping, so that one table gives
    /// the references of both at any instant.
    pub(crate) fn same_formula(a: &Trajectory, b: &Trajectory) -> bool {
        key(a).is_some_and(|k| key(b) == Some(k))
    }

    /// The reference at cycle `k`, at time `t`: the one remembered when it was for this
    /// instant to the bit, else worked out (and remembered, if it is the next cycle to be).
    #[inline(always)]
    pub(crate) fn at(&mut self, trajectory: &Trajectory, k: usize, t: f64) -> Reference {
        if let Some(&(at, reference)) = self.cycles.get(k)
            && at.to_bits() == t.to_bits()
        {
            return reference;
        }
        let reference = trajectory.at(t);
        if k == self.cycles.len() && k < self.cycles.capacity() {
            self.cycles.push((t, reference));
        }
        reference
    }
}

impl Drop for ReferenceTable {
    fn drop(&mut self) {
        let Some(key) = self.key else { return };
        let cycles = std::mem::take(&mut self.cycles);
        // `try_with`: a table dropped while its thread ends has nowhere to go, and is freed.
        let _ = KEPT_TABLES.try_with(|kept| {
            let mut kept = kept.borrow_mut();
            // Two joints of a trial may track the same formula: the later given back is kept.
            kept.retain(|(k, _)| *k != key);
            kept.insert(0, (key, cycles));
            kept.truncate(KEPT);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::trajectory::{Harmonic, Quintic, Shape};

    fn quintic(target_rad: f64) -> Trajectory {
        let q = Quintic { start_rad: 0.0, target_rad, delay_s: 0.5, move_s: 2.0 };
        Trajectory { shape: Shape::Quintic(q), out_of_range: OutOfRange::Reject, range: (-1.0, 1.0) }
    }

    fn bits(r: Reference) -> [u64; 3] {
        [r.angle, r.velocity, r.acceleration].map(f64::to_bits)
    }

    // Each test runs on a thread of its own, so the tables one remembers are its alone.
    fn kept() -> Vec<Key> {
        KEPT_TABLES.with_borrow(|kept| kept.iter().map(|(k, _)| *k).collect())
    }

    #[test]
    fn a_remembered_reference_is_the_formulas_to_the_bit_and_only_at_its_own_instant() {
        let trajectory = quintic(0.7);
        let times: Vec<f64> = (0..300).map(|k| k as f64 * 0.01).collect();
        {
            let mut first = ReferenceTable::take(&trajectory, 300, false);
            for (k, &t) in times.iter().enumerate() {
                assert_eq!(bits(first.at(&trajectory, k, t)), bits(trajectory.at(t)));
            }
            assert_eq!(first.cycles.len(), 300);
        }
        let mut again = ReferenceTable::take(&trajectory, 300, false);
        assert_eq!(again.cycles.len(), 300, "the second trial finds the first one's table");
        for (k, &t) in times.iter().enumerate() {
            assert_eq!(bits(again.at(&trajectory, k, t)), bits(trajectory.at(t)));
        }
        // What is read back is the table's: marked, cycle 150 gives the mark at its own
        // instant, and the formula at any other (a clock that differs in its last bit, or
        // another cycle's instant).
        let mark = Reference { angle: 7.0, velocity: 8.0, acceleration: 9.0 };
        again.cycles[150].1 = mark;
        assert_eq!(bits(again.at(&trajectory, 150, times[150])), bits(mark));
        let late = f64::from_bits(times[150].to_bits() + 1);
        assert_eq!(bits(again.at(&trajectory, 150, late)), bits(trajectory.at(late)));
        assert_eq!(bits(again.at(&trajectory, 150, times[200])), bits(trajectory.at(times[200])));
    }

    #[test]
    fn a_table_is_kept_for_its_formula_range_and_clamping_and_for_nothing_else() {
        let base = quintic(0.7);
        let clamped = Trajectory { out_of_range: OutOfRange::Clamp, ..base.clone() };
        let ranged = Trajectory { range: (-1.0, 0.9), ..base.clone() };
        let h = Harmonic { amplitude_rad: 0.2, frequency_rad_per_s: 1.0, phase_rad: 0.0 };
        let harmonic = Trajectory { shape: Shape::Harmonic(h), ..base.clone() };
        for t in [&base, &clamped, &ranged, &harmonic, &quintic(0.6)] {
            let mut table = ReferenceTable::take(t, 10, false);
            assert!(table.cycles.is_empty(), "{t:?} found another's table");
            table.at(t, 0, 0.0);
        }
        assert_eq!(kept().len(), 5);
        // A real-time backend's trial, or one too long, remembers nothing and finds nothing.
        for (steps, real_time) in [(10, true), (LONGEST + 1, false)] {
            let mut table = ReferenceTable::take(&base, steps, real_time);
            assert!(table.cycles.is_empty() && table.cycles.capacity() == 0);
            table.at(&base, 0, 0.0);
            assert!(table.cycles.is_empty());
        }
        assert_eq!(kept().len(), 5);
    }

    #[test]
    fn a_thread_keeps_its_most_recent_tables_and_lets_the_oldest_go() {
        let trajectories: Vec<Trajectory> = (0..KEPT + 1).map(|i| quintic(0.1 + 0.05 * i as f64)).collect();
        for t in &trajectories {
            let mut table = ReferenceTable::take(t, 3, false);
            table.at(t, 0, 0.0);
        }
        let keys = kept();
        assert_eq!(keys.len(), KEPT);
        let key = |t: &Trajectory| (t.formula_key().unwrap(), t.out_of_range);
        assert_eq!(keys[0], key(&trajectories[KEPT]), "the last given back comes first");
        assert!(!keys.contains(&key(&trajectories[0])), "the oldest is let go");
    }
}
