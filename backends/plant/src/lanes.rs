//! Several plants stepped together, one lane each: the same trial loop for [`LANES`] trials
//! of a sweep at once, so that their arithmetic is done by the CPU's vector instructions
//! (four `f64` to an AVX2 register), each lane giving the bits [`Plant`] gives for its trial.
//!
//! Every lane does the operations [`Plant`] does, in its order, on its own numbers: IEEE
//! arithmetic is exact lane by lane, and Rust never fuses a multiply and an add on its own.
//! What is not plain arithmetic is made to give the same bits:
//! - the gravity load's `cos` and `sin` are libm's own kernels, written out lane-wise
//!   ([`cos_lanes`], [`sin_lanes`]); an angle past π/4, which libm reduces first, is handed
//!   to libm itself;
//! - each lane draws its IMU noise from its own generator, seeded as [`Plant`] seeds it, in
//!   the same order;
//! - the IMU's rounding to its quantum is [`round_half_away`]'s, with `trunc` for the
//!   conversion to an integer and back (exact below 2^52, where that conversion is exact).

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use crate::Plant;

/// How many trials a [`PlantLanes`] steps at once: an AVX2 register's `f64`s.
pub const LANES: usize = 4;

/// One number per lane.
pub type Lane = [f64; LANES];

/// One joint's step of each lane: `Φ` by rows, `Γ`, its load and its stops.
#[derive(Clone, Debug)]
struct JointLanes {
    phi: [Lane; 4],
    gamma: [Lane; 2],
    load: Lane,
    /// Every lane has stops, or none has.
    stops: Option<(Lane, Lane)>,
    noise: Lane,
    /// The drives that reach this joint, by joint index, with each lane's share.
    coupling: Vec<(usize, Lane)>,
}

/// [`LANES`] plants of the same joints, each with its own parameters, state and noise.
#[derive(Clone, Debug)]
pub struct PlantLanes {
    joints: Vec<JointLanes>,
    period_s: f64,
    substeps: u32,
    /// The shoulder's step ([`Plant::shoulder_period`]): each lane's coupling shares and
    /// gravity load, and whether any lane has a gravity load (else none does trigonometry).
    shoulder: Option<([Lane; 2], Lane, bool)>,
    vibration: Lane,
    quantum: Lane,
    inv_quantum: Lane,
    /// Each joint's angle and velocity, lane by lane.
    angle: Vec<Lane>,
    velocity: Vec<Lane>,
    pwm: Vec<Lane>,
    step: u64,
    rngs: [ChaCha8Rng; LANES],
}

impl PlantLanes {
    /// The lanes of these plants, if they can be stepped together: the same joints, period
    /// and sub-steps, the same shape of coupling, and stops on the same joints. Their
    /// parameters may differ in every number.
    pub fn new(plants: &[Plant; LANES]) -> Option<PlantLanes> {
        let first = &plants[0];
        let n = first.state.len();
        let same_shape = plants.iter().all(|p| {
            p.state.len() == n
                && p.period_s.to_bits() == first.period_s.to_bits()
                && p.substeps == first.substeps
                && p.shoulder.is_some() == first.shoulder.is_some()
                && p.coupling
                    .iter()
                    .zip(&first.coupling)
                    .all(|(a, b)| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.0 == y.0))
                && p.stops.iter().zip(&first.stops).all(|(a, b)| a.is_some() == b.is_some())
        });
        if !same_shape {
            return None;
        }
        let lane = |f: &dyn Fn(&Plant) -> f64| -> Lane { std::array::from_fn(|l| f(&plants[l])) };
        let joints = (0..n)
            .map(|i| JointLanes {
                phi: [(0, 0), (0, 1), (1, 0), (1, 1)].map(|(r, c)| lane(&|p| p.discrete[i].phi[(r, c)])),
                gamma: [0, 1].map(|r| lane(&|p| p.discrete[i].gamma[r])),
                load: lane(&|p| p.load[i]),
                stops: first.stops[i].map(|_| {
                    let at = |p: &Plant| p.stops[i].unwrap_or((f64::NAN, f64::NAN));
                    (lane(&|p| at(p).0), lane(&|p| at(p).1))
                }),
                noise: lane(&|p| p.noise[i]),
                coupling: (0..first.coupling[i].len())
                    .map(|c| (first.coupling[i][c].0, lane(&|p| p.coupling[i][c].1)))
                    .collect(),
            })
            .collect();
        let shoulder = first.shoulder.map(|_| {
            let at = |p: &Plant| p.shoulder.expect("checked above");
            let gravity = lane(&|p| at(p).gravity_load_pwm);
            ([0, 1].map(|j| lane(&|p| at(p).share[j])), gravity, gravity.iter().any(|&g| g != 0.0))
        });
        Some(PlantLanes {
            joints,
            period_s: first.period_s,
            substeps: first.substeps,
            shoulder,
            vibration: lane(&|p| p.params.imu_vibration_noise_rad),
            quantum: lane(&|p| p.params.imu_quantum_rad),
            inv_quantum: lane(&|p| p.inv_quantum),
            angle: vec![[0.0; LANES]; n],
            velocity: vec![[0.0; LANES]; n],
            pwm: vec![[0.0; LANES]; n],
            step: 0,
            rngs: std::array::from_fn(|_| ChaCha8Rng::seed_from_u64(0)),
        })
    }

    /// [`Plant`]'s `reset` for every lane: each joint at rest at its initial angle (held at
    /// its stops), the drives off, and each lane's noise seeded with its seed.
    pub fn reset(&mut self, initial_angle: &[Lane], seeds: [u64; LANES]) {
        for (i, j) in self.joints.iter().enumerate() {
            self.angle[i] = initial_angle[i];
            self.velocity[i] = [0.0; LANES];
            if let Some((lo, hi)) = j.stops {
                (self.angle[i], self.velocity[i]) = hold(self.angle[i], self.velocity[i], lo, hi);
            }
            self.pwm[i] = [0.0; LANES];
        }
        self.step = 0;
        self.rngs = seeds.map(ChaCha8Rng::seed_from_u64);
    }

    /// [`Plant`]'s `read` for every lane: the time of the sample, and each joint's measured
    /// angle (`measured[joint][lane]`). The true angles and velocities are
    /// [`angles`](PlantLanes::angles) and [`velocities`](PlantLanes::velocities) until the
    /// next [`write`](PlantLanes::write).
    #[inline(always)]
    pub fn read(&mut self, measured: &mut [Lane]) -> f64 {
        let mut drive = [0.0; LANES];
        for u in &self.pwm {
            for l in 0..LANES {
                drive[l] += u[l];
            }
        }
        let vibration: Lane = std::array::from_fn(|l| self.vibration[l] * (drive[l] * 0.01));
        for ((y, j), theta) in measured.iter_mut().zip(&self.joints).zip(&self.angle) {
            let mut y_l = *theta;
            for l in 0..LANES {
                let noise_sd = j.noise[l] + vibration[l];
                if noise_sd > 0.0 {
                    let n: f64 = StandardNormal.sample(&mut self.rngs[l]);
                    y_l[l] += noise_sd * n;
                }
            }
            for l in 0..LANES {
                let q = self.quantum[l];
                let rounded = round_half_away(y_l[l] * self.inv_quantum[l]) * q;
                y[l] = if q > 0.0 { rounded } else { y_l[l] };
            }
        }
        self.step as f64 * self.period_s
    }

    /// Each joint's true angle in rad, lane by lane.
    pub fn angles(&self) -> &[Lane] {
        &self.angle
    }

    /// Each joint's true velocity in rad/s, lane by lane.
    pub fn velocities(&self) -> &[Lane] {
        &self.velocity
    }

    /// [`Plant`]'s `write` for every lane: one period under these drives (`pwm[joint][lane]`,
    /// each finite: the caller has checked, as [`Plant`] does).
    #[inline(always)]
    pub fn write(&mut self, pwm: &[Lane]) {
        for (p, u) in self.pwm.iter_mut().zip(pwm) {
            *p = *u;
        }
        match self.shoulder {
            Some(shoulder) => self.shoulder_period(shoulder),
            None => self.period(),
        }
        self.step += 1;
    }

    /// [`Plant`]'s `period` for any joints.
    #[inline(always)]
    fn period(&mut self) {
        for _ in 0..self.substeps {
            for i in 0..self.joints.len() {
                let j = &self.joints[i];
                let mut v = self.pwm[i];
                for (from, share) in &j.coupling {
                    for l in 0..LANES {
                        v[l] += share[l] * self.pwm[*from][l];
                    }
                }
                for l in 0..LANES {
                    v[l] -= j.load[l];
                }
                (self.angle[i], self.velocity[i]) = step(j, self.angle[i], self.velocity[i], v);
            }
            for (i, j) in self.joints.iter().enumerate() {
                if let Some((lo, hi)) = j.stops {
                    (self.angle[i], self.velocity[i]) = hold(self.angle[i], self.velocity[i], lo, hi);
                }
            }
        }
    }

    /// [`Plant`]'s `shoulder_period`: the two joints' drives worked out once, the gravity
    /// load at each sub-step.
    #[inline(always)]
    fn shoulder_period(&mut self, (share, gravity, any_gravity): ([Lane; 2], Lane, bool)) {
        let (Ok(j), Ok(&[u1, u2]), Ok(angle), Ok(velocity)) = (
            <&[JointLanes; 2]>::try_from(&self.joints[..]),
            <&[Lane; 2]>::try_from(&self.pwm[..]),
            <&mut [Lane; 2]>::try_from(&mut self.angle[..]),
            <&mut [Lane; 2]>::try_from(&mut self.velocity[..]),
        ) else {
            unreachable!("the shoulder has two joints")
        };
        let d1: Lane = std::array::from_fn(|l| u1[l] + share[0][l] * u2[l] - j[0].load[l]);
        let d2: Lane = std::array::from_fn(|l| u2[l] + share[1][l] * u1[l] - j[1].load[l]);
        // The state in locals over the sub-steps, each joint's step written out: looped over
        // and reached through the arrays, LLVM left most of it scalar.
        let (mut a1, mut w1, mut a2, mut w2) = (angle[0], velocity[0], angle[1], velocity[1]);
        for _ in 0..self.substeps {
            let mut v2 = [0.0; LANES];
            if any_gravity {
                let (c, s) = (cos_lanes(a1), sin_lanes(a2));
                for l in 0..LANES {
                    let g = if gravity[l] == 0.0 { 0.0 } else { gravity[l] * c[l] * s[l] };
                    v2[l] = d2[l] - g;
                }
            } else {
                for l in 0..LANES {
                    v2[l] = d2[l] - 0.0;
                }
            }
            (a1, w1) = step(&j[0], a1, w1, d1);
            if let Some((lo, hi)) = j[0].stops {
                (a1, w1) = hold(a1, w1, lo, hi);
            }
            (a2, w2) = step(&j[1], a2, w2, v2);
            if let Some((lo, hi)) = j[1].stops {
                (a2, w2) = hold(a2, w2, lo, hi);
            }
        }
        (angle[0], velocity[0], angle[1], velocity[1]) = (a1, w1, a2, w2);
    }
}

/// `x ← Φ x + Γ v`, as nalgebra works it out: each row of `Φ x` summed column by column.
#[inline(always)]
fn step(j: &JointLanes, angle: Lane, velocity: Lane, v: Lane) -> (Lane, Lane) {
    let [p00, p01, p10, p11] = j.phi;
    let [g0, g1] = j.gamma;
    let mut out = ([0.0; LANES], [0.0; LANES]);
    for l in 0..LANES {
        let (a, w) = (angle[l], velocity[l]);
        out.0[l] = (p00[l] * a + p01[l] * w) + g0[l] * v[l];
        out.1[l] = (p10[l] * a + p11[l] * w) + g1[l] * v[l];
    }
    out
}

/// [`crate::hold`] for every lane, without branches.
#[inline(always)]
fn hold(angle: Lane, velocity: Lane, lo: Lane, hi: Lane) -> (Lane, Lane) {
    let mut out = ([0.0; LANES], [0.0; LANES]);
    for l in 0..LANES {
        let (a, w) = (angle[l], velocity[l]);
        let below = a < lo[l];
        let above = !below && a > hi[l];
        out.0[l] = if below {
            lo[l]
        } else if above {
            hi[l]
        } else {
            a
        };
        out.1[l] = if below {
            w.max(0.0)
        } else if above {
            w.min(0.0)
        } else {
            w
        };
    }
    out
}

/// [`crate::round_half_away`], with `trunc` for its conversion to an integer and back: the
/// two agree wherever that conversion is taken (below 2^52 in size), and above it, and for
/// the infinities, `trunc` is the number itself, as `round_half_away` returns it.
#[inline(always)]
fn round_half_away(x: f64) -> f64 {
    let t = x.trunc();
    let r = if (x - t).abs() >= 0.5 { t + 1.0f64.copysign(x) } else { t };
    r.copysign(x)
}

// fdlibm's kernels of cos and sin on [-π/4, π/4], as libm 0.2 (musl's) computes them: the
// same coefficients, the same expressions, so the same bits.
const C1: f64 = 4.16666666666666019037e-02;
const C2: f64 = -1.38888888888741095749e-03;
const C3: f64 = 2.48015872894767294178e-05;
const C4: f64 = -2.75573143513906633035e-07;
const C5: f64 = 2.08757232129817482790e-09;
const C6: f64 = -1.13596475577881948265e-11;
const S1: f64 = -1.66666666666666324348e-01;
const S2: f64 = 8.33333333332248946124e-03;
const S3: f64 = -1.98412698298579493134e-04;
const S4: f64 = 2.75573137070700676789e-06;
const S5: f64 = -2.50507602534068634195e-08;
const S6: f64 = 1.58969099521155010221e-10;

/// libm's test `ix <= 0x3fe921fb` on the high word of |x| (its "|x| ≲ π/4"), as a comparison
/// of floats: |x| below the first float whose high word is past it. NaN is not below it.
const KERNEL_BELOW: f64 = f64::from_bits(0x3fe9_21fc_0000_0000);
/// cos's `ix < 0x3e46a09e` (|x| < 2^-27 √2), where it returns 1.
const COS_ONE_BELOW: f64 = f64::from_bits(0x3e46_a09e_0000_0000);
/// sin's `ix < 0x3e500000` (|x| < 2^-26), where it returns x.
const SIN_SELF_BELOW: f64 = f64::from_bits(0x3e50_0000_0000_0000);

/// `libm::cos` of each lane, to the bit.
#[inline(always)]
pub(crate) fn cos_lanes(x: Lane) -> Lane {
    let mut out = [0.0; LANES];
    for l in 0..LANES {
        let x = x[l];
        let z = x * x;
        let w = z * z;
        let r = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
        let hz = 0.5 * z;
        let w = 1.0 - hz;
        let k = w + (((1.0 - w) - hz) + (z * r - x * 0.0));
        out[l] = if x.abs() < COS_ONE_BELOW { 1.0 } else { k };
    }
    if x.iter().any(|x| !(x.abs() < KERNEL_BELOW)) {
        outside_kernel(&mut out, x, libm::cos);
    }
    out
}

/// `libm::sin` of each lane, to the bit.
#[inline(always)]
pub(crate) fn sin_lanes(x: Lane) -> Lane {
    let mut out = [0.0; LANES];
    for l in 0..LANES {
        let x = x[l];
        let z = x * x;
        let w = z * z;
        let r = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
        let v = z * x;
        let k = x + v * (S1 + z * r);
        // `x * 1.0` is x, to the bit; written `x`, LLVM left the whole kernel scalar.
        out[l] = if x.abs() < SIN_SELF_BELOW { x * 1.0 } else { k };
    }
    if x.iter().any(|x| !(x.abs() < KERNEL_BELOW)) {
        outside_kernel(&mut out, x, libm::sin);
    }
    out
}

/// The lanes past the kernel's range, from libm itself. Out of line and cold: inlined, LLVM
/// fused this loop with the kernel's and left both scalar. (AB/AD goes past π/4 in q2, q7
/// and q8, for most of their trials: there the lanes' other work stays vector.)
#[cold]
#[inline(never)]
fn outside_kernel(out: &mut Lane, x: Lane, f: fn(f64) -> f64) {
    for l in 0..LANES {
        if !(x[l].abs() < KERNEL_BELOW) {
            out[l] = f(x[l]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{PlantParams, Preset};
    use rand_chacha::rand_core::Rng;
    use softtrack_api::{Backend, Command, JointModel, JointSpec, Sample};

    /// Random doubles of every size around the kernels' edges, their neighbours, the edges
    /// themselves, and every special value.
    fn arguments() -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut xs = vec![0.0, -0.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, f64::MIN_POSITIVE, 5e-324];
        for edge in [KERNEL_BELOW, COS_ONE_BELOW, SIN_SELF_BELOW, std::f64::consts::FRAC_PI_4] {
            for d in -3i64..=3 {
                let e = f64::from_bits((edge.to_bits() as i64 + d) as u64);
                xs.extend([e, -e]);
            }
        }
        for _ in 0..400_000 {
            // Uniform in angle over the range a joint moves in, and uniform in exponent.
            let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            xs.push(4.0 * u - 2.0);
            let e = (rng.next_u64() % 1100) as i32 - 1074;
            xs.push(u * 2f64.powi(e.min(10)) * if rng.next_u64() & 1 == 0 { 1.0 } else { -1.0 });
        }
        xs
    }

    #[test]
    fn the_lanes_cos_and_sin_are_libms_to_the_bit() {
        let xs = arguments();
        for chunk in xs.chunks_exact(LANES) {
            let x: Lane = chunk.try_into().unwrap();
            let (c, s) = (cos_lanes(x), sin_lanes(x));
            for l in 0..LANES {
                assert_eq!(c[l].to_bits(), libm::cos(x[l]).to_bits(), "cos({:e})", x[l]);
                assert_eq!(s[l].to_bits(), libm::sin(x[l]).to_bits(), "sin({:e})", x[l]);
            }
        }
    }

    #[test]
    fn the_lanes_rounding_is_the_plants_to_the_bit() {
        for x in arguments().into_iter().chain([0.5, -0.5, 1.5, -2.5, 4_503_599_627_370_495.5, 2f64.powi(53) + 2.0]) {
            for y in [x, x * 1e3, x * 1e6] {
                let (a, b) = (round_half_away(y), crate::round_half_away(y));
                assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()), "{y:e}: {a:e} against {b:e}");
            }
        }
    }

    const G1: JointModel =
        JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 };
    const G2: JointModel =
        JointModel { gamma0: 0.0003665, gamma1: 0.213, gamma2: 0.04079, min_rad: 0.1745, max_rad: 0.5585 };

    /// Each lane of [`PlantLanes`] against its own [`Plant`] under the same drives, which
    /// sweep the whole PWM range and beyond (to reach the stops), for `steps` periods.
    fn lanes_against_plants(joints: &[JointSpec], params: [PlantParams; LANES], period_s: f64, steps: usize) {
        let mut plants = params.map(|p| Plant::new(p, joints, period_s));
        let mut lanes = PlantLanes::new(&plants).expect("the same shape");
        let n = joints.len();
        let initial: Vec<Lane> = (0..n).map(|i| std::array::from_fn(|l| 0.1 + 0.05 * (i + l) as f64)).collect();
        let seeds = [11, 12, 13, 14];
        lanes.reset(&initial, seeds);
        for (l, p) in plants.iter_mut().enumerate() {
            p.reset(&initial.iter().map(|a| a[l]).collect::<Vec<_>>(), seeds[l]).unwrap();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut measured, mut sample) = (vec![[0.0; LANES]; n], Sample::new(n));
        for k in 0..steps {
            let t = lanes.read(&mut measured);
            let pwm: Vec<Lane> =
                (0..n).map(|_| std::array::from_fn(|_| (rng.next_u64() % 1300) as f64 / 10.0 - 10.0)).collect();
            for (l, p) in plants.iter_mut().enumerate() {
                p.read(&mut sample).unwrap();
                assert_eq!(t.to_bits(), sample.time_s.to_bits());
                for i in 0..n {
                    let js = sample.joints[i];
                    let bits = [measured[i][l], lanes.angles()[i][l], lanes.velocities()[i][l]].map(f64::to_bits);
                    let want = [js.angle, js.true_angle.unwrap(), js.true_velocity.unwrap()].map(f64::to_bits);
                    assert_eq!(bits, want, "step {k}, lane {l}, joint {i}");
                }
                p.write(&Command { pwm_percent: pwm.iter().map(|u| u[l]).collect() }).unwrap();
            }
            lanes.write(&pwm);
        }
    }

    fn shoulder() -> Vec<JointSpec> {
        softtrack_api::SHOULDER
            .iter()
            .zip([G1, G2])
            .map(|(n, model)| JointSpec { name: n.to_string(), model })
            .collect()
    }

    #[test]
    fn each_lane_of_the_mannequin_is_its_own_plant_to_the_bit() {
        let joints = shoulder();
        let base = PlantParams::preset(Preset::Mannequin, &joints);
        let params = std::array::from_fn(|l| {
            let mut p = base.clone();
            p.fe_gravity_load_pwm *= 1.0 + 0.3 * l as f64;
            p.imu_vibration_noise_rad *= l as f64;
            if l == 3 {
                // One lane without the gravity load, beside three with it.
                p.fe_gravity_load_pwm = 0.0;
                p.imu_quantum_rad = 0.0;
            }
            p
        });
        lanes_against_plants(&joints, params, 0.01, 3000);
    }

    #[test]
    fn each_lane_of_a_three_joint_robot_is_its_own_plant_to_the_bit() {
        let joints: Vec<JointSpec> = ["a", "b", "c"]
            .iter()
            .zip([G1, G2, G1])
            .map(|(n, model)| JointSpec { name: n.to_string(), model })
            .collect();
        let params = std::array::from_fn(|l| {
            let mut p = PlantParams::preset(Preset::Linear, &joints);
            p.substep_s = 0.002;
            p.coupling.insert("b".into(), [("a".to_string(), 0.1 * l as f64), ("c".into(), 0.2)].into());
            p.load_pwm.insert("c".into(), 1.0 + l as f64);
            p.stops_rad.insert("a".into(), [0.2, 0.9]);
            p.imu_noise_rad.insert("b".into(), 1e-3 * l as f64);
            p
        });
        lanes_against_plants(&joints, params, 0.01, 2000);
    }

    #[test]
    fn plants_of_different_shapes_do_not_share_lanes() {
        let joints = shoulder();
        let base = PlantParams::preset(Preset::Mannequin, &joints);
        let mut other = base.clone();
        other.substep_s /= 2.0;
        let plants = [&base, &base, &other, &base].map(|p| Plant::new(p.clone(), &joints, 0.01));
        assert!(PlantLanes::new(&plants).is_none());
        let plants = [&base; LANES].map(|p| Plant::new(p.clone(), &joints, 0.01));
        assert!(PlantLanes::new(&plants).is_some());
    }
}
