//! The built-in plant model: the default backend, so every experiment runs on a laptop and in
//! CI.
//!
//! Per joint i the core is the identified second-order model of docs/src/paper.md section 3,
//! `θ̈ = γ0 v − γ1 θ̇ − γ2 θ`, from the effective input `v` (PWM percent) to the angle (rad).
//! It is integrated exactly under a zero-order hold on `v` over each sub-step, so the `linear`
//! preset (one sub-step per loop period, nothing else) is the discrete plant the controller
//! was designed against, with no integration error at all.
//!
//! The `linear` preset simulates any joints the experiment declares, each on its own. The
//! `mannequin` preset adds what the paper's rig has; it models the shoulder, so it takes only
//! the shoulder's joints ([`softtrack_api::SHOULDER`]). Each addition is one named parameter
//! of [`PlantParams`], most of them per joint (coupling, loads, stops, noise), so that any
//! robot can have them; none depends on the case being run.

mod lanes;

pub use lanes::{LANES, Lane, PlantLanes};
use nalgebra::{Matrix2, Matrix3, Vector2};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
pub use softtrack_api::JointModel;
use softtrack_api::{Backend, BackendError, Command, JointSample, JointSpec, Sample};

/// Which set of defaults [`PlantParams`] starts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// G1 and G2 only: no stops, no load, no noise.
    Linear,
    /// G1 and G2 plus the mannequin's stops, loads, coupling and IMU: the paper's shoulder.
    Mannequin,
}

/// Every modelling choice of the plant, by name. An experiment file picks a preset and may
/// override any field under `[backend.plant]`. The per-joint ones are tables by joint name,
/// e.g. `load_pwm = { thumb = 1.5 }`; a joint a table does not name has none of that effect.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// Integration sub-step in s; 0 means one exact step per loop period. The linear model is
    /// exact at any step; a state-dependent load and the stops need a step short against the
    /// loop period to act when they happen rather than at the next sample.
    pub substep_s: f64,
    /// Input coupling between joints: `coupling.<to>.<from>` is the share of joint `from`'s
    /// pump drive that also acts on joint `to` (a bellow that pushes its neighbour too). The
    /// mannequin's F/E bellow under the arm pushes it outward as well as forward
    /// (`coupling.abad.fe = 0.4`, "one actuator aids the other", finding 3), and its AB/AD
    /// actuator pushes the arm mostly sideways (`coupling.fe.abad = 0.05`).
    #[serde(default)]
    pub coupling: BTreeMap<String, BTreeMap<String, f64>>,
    /// A constant load per joint in PWM percent, against its drive: the mannequin's 2 % is air
    /// lost through the fabric seams and fittings, the `r = 0` disturbance the GPI design
    /// assumes.
    #[serde(default)]
    pub load_pwm: BTreeMap<String, f64>,
    /// Hard stops per joint, `[low, high]` in rad: the joint cannot move past them. The
    /// mannequin's arm hangs at 0.2 rad with an actuator deflated (every trial of the paper
    /// starts there) and a fabric actuator cannot push past full extension, the top of the
    /// joint's range.
    #[serde(default)]
    pub stops_rad: BTreeMap<String, [f64; 2]>,
    /// Standard deviation of each joint's angle noise at rest, in rad: a WitMotion's fused
    /// angle at rest flickers by about one count, so about half of `imu_quantum_rad`.
    #[serde(default)]
    pub imu_noise_rad: BTreeMap<String, f64>,
    /// Angle resolution in rad (0: none): WitMotion angles are int16 over ±180°, so
    /// 180/32768 degrees.
    pub imu_quantum_rad: f64,
    /// Extra angle noise standard deviation in rad per 100 % of total pump drive, on every
    /// joint: the pumps shake the rig and the IMUs on the arm pick it up (the paper
    /// blames IMU vibration for its teach-and-repeat deviations). Chosen, with
    /// `imu_noise_rad`, so that q1..q8 land near the paper's errors as a whole.
    pub imu_vibration_noise_rad: f64,
    /// The shoulder only: gravity load on F/E in PWM percent, applied as
    /// `load · cos θ1 · sin θ2`: flexing the hanging arm lifts its weight through a moment arm
    /// `l_a sin θ2`, and abducting it turns that moment away from the flexion axis by
    /// `cos θ1`. Its size is set so that 100 % F/E drive with the AB/AD pump off ends 1 mrad
    /// short of the F/E limit, which is what the paper's q4 error implies (docs/src/paper.md
    /// section 8, finding 2).
    pub fe_gravity_load_pwm: f64,
}

impl PlantParams {
    /// The preset's parameters for these joints. The mannequin's are the shoulder's: its
    /// per-joint tables name `abad` and `fe`, and its upper stops are their ranges' tops.
    pub fn preset(preset: Preset, joints: &[JointSpec]) -> PlantParams {
        match preset {
            Preset::Linear => PlantParams::default(),
            Preset::Mannequin => {
                let [abad, fe] = softtrack_api::SHOULDER;
                let both = |x: f64| BTreeMap::from([(abad.to_string(), x), (fe.to_string(), x)]);
                let from = |j: &str, share: f64| BTreeMap::from([(j.to_string(), share)]);
                PlantParams {
                    substep_s: 0.005,
                    coupling: BTreeMap::from([(abad.to_string(), from(fe, 0.4)), (fe.to_string(), from(abad, 0.05))]),
                    load_pwm: both(2.0),
                    stops_rad: joints
                        .iter()
                        .filter(|j| softtrack_api::SHOULDER.contains(&j.name.as_str()))
                        .map(|j| (j.name.clone(), [0.2, j.model.max_rad]))
                        .collect(),
                    imu_noise_rad: both(4.0e-5),
                    imu_quantum_rad: (180.0 / 32768.0_f64).to_radians(),
                    imu_vibration_noise_rad: 6.0e-5,
                    fe_gravity_load_pwm: 77.2,
                }
            }
        }
    }

    /// The first parameter that is wrong for these joints, as (its key under
    /// `backend.plant`, what is allowed).
    pub fn check(&self, joints: &[JointSpec]) -> Result<(), (String, String)> {
        let finite_nonneg = |x: f64| x.is_finite() && x >= 0.0;
        let bad = |key: &str, allowed: &str| Err((key.to_string(), allowed.to_string()));
        if !finite_nonneg(self.substep_s) {
            return bad("substep_s", "a finite number >= 0");
        }
        for (name, x) in [
            ("fe_gravity_load_pwm", self.fe_gravity_load_pwm),
            ("imu_quantum_rad", self.imu_quantum_rad),
            ("imu_vibration_noise_rad", self.imu_vibration_noise_rad),
        ] {
            if !finite_nonneg(x) {
                return bad(name, "a finite number >= 0");
            }
        }
        let declared = |table: &str, name: &str| -> Result<(), (String, String)> {
            if joints.iter().any(|j| j.name == name) {
                return Ok(());
            }
            let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
            bad(&format!("{table}.{name}"), &format!("a declared joint; the joints are {}", names.join(", ")))
        };
        for (to, from) in &self.coupling {
            declared("coupling", to)?;
            for (j, share) in from {
                declared(&format!("coupling.{to}"), j)?;
                if j == to {
                    return bad(&format!("coupling.{to}.{j}"), "another joint: a joint's own drive reaches it whole");
                }
                if !share.is_finite() {
                    return bad(&format!("coupling.{to}.{j}"), "a finite share of the drive");
                }
            }
        }
        for (name, load) in &self.load_pwm {
            declared("load_pwm", name)?;
            if !load.is_finite() {
                return bad(&format!("load_pwm.{name}"), "a finite number of PWM percent");
            }
        }
        for (name, [lo, hi]) in &self.stops_rad {
            declared("stops_rad", name)?;
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return bad(&format!("stops_rad.{name}"), "[low, high] in rad, finite, low below high");
            }
        }
        for (name, sd) in &self.imu_noise_rad {
            declared("imu_noise_rad", name)?;
            if !finite_nonneg(*sd) {
                return bad(&format!("imu_noise_rad.{name}"), "a finite number >= 0");
            }
        }
        Ok(())
    }
}

/// Why a preset and its parameters cannot simulate these joints, if they cannot: the
/// mannequin is the paper's shoulder, and its gravity load names the shoulder's joints. The
/// message names the key to change (`None` for the preset itself).
pub fn check_joints(
    preset: Preset,
    params: &PlantParams,
    joints: &[JointSpec],
) -> Result<(), (Option<&'static str>, String)> {
    if softtrack_api::is_shoulder(joints) {
        return Ok(());
    }
    // Debug of a list of names is how a TOML array writes it: ["abad", "fe"].
    let (names, shoulder): (Vec<&str>, _) = (joints.iter().map(|j| j.name.as_str()).collect(), softtrack_api::SHOULDER);
    if preset == Preset::Mannequin {
        return Err((
            None,
            format!(
                "the mannequin is the paper's shoulder and simulates only its joints {shoulder:?}, in that order, \
                 not {names:?}; use preset = \"linear\" for any other robot"
            ),
        ));
    }
    if params.fe_gravity_load_pwm != 0.0 {
        return Err((
            Some("fe_gravity_load_pwm"),
            format!(
                "is a term of the shoulder's model and needs its joints {shoulder:?}; set it to 0 for these joints"
            ),
        ));
    }
    Ok(())
}

/// Exact zero-order-hold discretisation of one joint over a step h:
/// `x[k+1] = phi · x[k] + gamma · v[k]` with `x = (θ, θ̇)`. The runner uses the same
/// discretisation to compute the discrete closed-loop poles it validates gains against.
#[derive(Clone, Copy, Debug)]
pub struct Discrete {
    pub phi: Matrix2<f64>,
    pub gamma: Vector2<f64>,
}

impl Discrete {
    pub fn new(m: &JointModel, h: f64) -> Discrete {
        // exp of the augmented matrix [[A, B], [0, 0]]·h holds both Φ and Γ.
        let aug = Matrix3::new(
            0.0, 1.0, 0.0, //
            -m.gamma2, -m.gamma1, m.gamma0, //
            0.0, 0.0, 0.0,
        ) * h;
        let e = aug.exp();
        Discrete { phi: e.fixed_view::<2, 2>(0, 0).into_owned(), gamma: e.fixed_view::<2, 1>(0, 2).into_owned() }
    }
}

/// What the shoulder's two-joint step reads on every sub-step, looked up once: the share of
/// the other joint's drive that reaches each joint, and the gravity load on F/E.
#[derive(Clone, Copy, Debug)]
struct Shoulder {
    share: [f64; 2],
    gravity_load_pwm: f64,
}

/// The plant backend. Runs in virtual time: `write` advances the state by one loop period.
#[derive(Clone, Debug)]
pub struct Plant {
    params: PlantParams,
    models: Vec<JointModel>,
    period_s: f64,
    substeps: u32,
    discrete: Vec<Discrete>,
    state: Vec<Vector2<f64>>,
    pwm: Vec<f64>,
    /// [`PlantParams`]' per-joint tables by joint index: for each joint, the (joint, share)
    /// of every drive that reaches it, its load, its stops and its noise.
    coupling: Vec<Vec<(usize, f64)>>,
    load: Vec<f64>,
    stops: Vec<Option<(f64, f64)>>,
    noise: Vec<f64>,
    /// When the joints are the shoulder's, in its order: the step is written for its two
    /// joints, with the gravity load ([`check_joints`] refuses that for any other joints).
    shoulder: Option<Shoulder>,
    step: u64,
    rng: ChaCha8Rng,
    /// 1 / imu_quantum_rad, so that quantising costs a multiplication.
    inv_quantum: f64,
}

impl Plant {
    /// A plant for the given joints, sampled every `period_s`. [`PlantParams::check`] and
    /// [`check_joints`] say whether the parameters apply to these joints; a table entry that
    /// names no joint of them is ignored here.
    pub fn new(params: PlantParams, joints: &[JointSpec], period_s: f64) -> Plant {
        let substeps = if params.substep_s > 0.0 { (period_s / params.substep_s).ceil().max(1.0) as u32 } else { 1 };
        let h = period_s / f64::from(substeps);
        let models: Vec<JointModel> = joints.iter().map(|j| j.model).collect();
        let n = models.len();
        let index = |name: &str| joints.iter().position(|j| j.name == name);
        // In joint order, so that the sum of a joint's inputs is always taken the same way.
        let coupling: Vec<Vec<(usize, f64)>> = joints
            .iter()
            .map(|to| {
                let from = params.coupling.get(&to.name);
                let mut shares: Vec<(usize, f64)> =
                    from.into_iter().flatten().filter_map(|(j, &share)| Some((index(j)?, share))).collect();
                shares.sort_by_key(|&(j, _)| j);
                shares
            })
            .collect();
        let per_joint = |table: &BTreeMap<String, f64>| -> Vec<f64> {
            joints.iter().map(|j| table.get(&j.name).copied().unwrap_or(0.0)).collect()
        };
        let shoulder = softtrack_api::is_shoulder(joints).then(|| {
            let share = |to: usize| coupling[to].first().map_or(0.0, |&(_, c)| c);
            Shoulder { share: [share(0), share(1)], gravity_load_pwm: params.fe_gravity_load_pwm }
        });
        Plant {
            discrete: models.iter().map(|m| Discrete::new(m, h)).collect(),
            coupling,
            load: per_joint(&params.load_pwm),
            stops: joints.iter().map(|j| params.stops_rad.get(&j.name).map(|&[lo, hi]| (lo, hi))).collect(),
            noise: per_joint(&params.imu_noise_rad),
            models,
            period_s,
            substeps,
            state: vec![Vector2::zeros(); n],
            pwm: vec![0.0; n],
            shoulder,
            step: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            inv_quantum: if params.imu_quantum_rad > 0.0 { 1.0 / params.imu_quantum_rad } else { 0.0 },
            params,
        }
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// The true joint angles in rad, one per joint.
    pub fn true_angles(&self) -> Vec<f64> {
        self.state.iter().map(|x| x[0]).collect()
    }

    /// Where joint `i` comes to rest with its actuator vented: its lower stop, else the
    /// bottom of its range.
    pub fn rest_angle(&self, i: usize) -> f64 {
        self.stops[i].map_or(self.models[i].min_rad, |(lo, _)| lo)
    }

    /// Let joint `i` fall back towards its [`rest_angle`](Plant::rest_angle) for `dt_s` with
    /// time constant `tau_s`, at rest. The linear model describes an inflated actuator; a
    /// vented one holds no pressure, and the arm drops back under its own weight. The emulator
    /// calls this for each joint whose valve is open, so that a rig's arm returns to rest
    /// between trials.
    pub fn deflate(&mut self, i: usize, dt_s: f64, tau_s: f64) {
        let rest = self.rest_angle(i);
        let x = &mut self.state[i];
        x[0] = rest + (x[0] - rest) * (-dt_s / tau_s).exp();
        x[1] = 0.0;
    }

    /// One period of every joint, in sub-steps of `x ← Φ x + Γ v` with the effective input
    /// `v` in PWM percent: the joint's own pump drive, plus the shares of the others' that
    /// reach it, less its load (and on the shoulder, less the gravity load). Then the stops.
    // Inlined into `write`, and so into the session loop: a plain `#[inline]` was not taken.
    #[inline(always)]
    fn period(&mut self) {
        if let Some(shoulder) = self.shoulder {
            self.shoulder_period(shoulder);
            return;
        }
        for _ in 0..self.substeps {
            for i in 0..self.state.len() {
                let mut v = self.pwm[i];
                for &(j, share) in &self.coupling[i] {
                    v += share * self.pwm[j];
                }
                let d = &self.discrete[i];
                self.state[i] = d.phi * self.state[i] + d.gamma * (v - self.load[i]);
            }
            self.apply_stops();
        }
    }

    /// [`period`](Plant::period) for the shoulder's two joints, as arrays, so that the coupled
    /// step is as unrolled as it was when the plant knew only them. The drive is the same
    /// over the period, so only the gravity load is worked out again at each sub-step, and
    /// the state stays in registers between them. The same operations in the same order as
    /// one sub-step at a time: the same bits.
    #[inline(always)]
    fn shoulder_period(&mut self, Shoulder { share, gravity_load_pwm: gravity }: Shoulder) {
        // `new` made them all the same length.
        let (Ok(x), Ok(d), Ok(&[u1, u2]), Ok([l1, l2]), Ok(stops)) = (
            <&mut [Vector2<f64>; 2]>::try_from(&mut self.state[..]),
            <&[Discrete; 2]>::try_from(&self.discrete[..]),
            <&[f64; 2]>::try_from(&self.pwm[..]),
            <&[f64; 2]>::try_from(&self.load[..]),
            <&[Option<(f64, f64)>; 2]>::try_from(&self.stops[..]),
        ) else {
            unreachable!("the shoulder has two joints")
        };
        // F/E's input is `u2 + share u1 - l2 - g`, evaluated left to right: all but `g` is the
        // same at every sub-step.
        let drive = [u1 + share[0] * u2 - l1, u2 + share[1] * u1 - l2];
        let mut s = *x;
        for _ in 0..self.substeps {
            // Skipped when there is no load, which keeps the linear preset free of trigonometry.
            // libm's, not the system's: glibc picks its sin and cos by CPU, and its FMA and
            // SSE2 variants differ in the last bit for some angles.
            let g = if gravity == 0.0 { 0.0 } else { gravity * libm::cos(s[0][0]) * libm::sin(s[1][0]) };
            let v = [drive[0], drive[1] - g];
            for i in 0..2 {
                s[i] = d[i].phi * s[i] + d[i].gamma * v[i];
                if let Some((lo, hi)) = stops[i] {
                    hold(&mut s[i], lo, hi);
                }
            }
        }
        *x = s;
    }

    fn apply_stops(&mut self) {
        for (x, stop) in self.state.iter_mut().zip(&self.stops) {
            if let &Some((lo, hi)) = stop {
                hold(x, lo, hi);
            }
        }
    }

    // Inlined into `read`: called, its two calls a cycle spilled the loop's registers.
    #[inline(always)]
    fn measure(&mut self, theta: f64, noise_sd: f64) -> f64 {
        let mut y = theta;
        if noise_sd > 0.0 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            y += noise_sd * n;
        }
        let q = self.params.imu_quantum_rad;
        if q > 0.0 { round_half_away(y * self.inv_quantum) * q } else { y }
    }
}

/// `x.round()`, to the bit, without its call: on x86-64 without SSE4.1 `f64::round` is a
/// call into compiler-builtins, once per joint and cycle. Below 2^52 the conversion to an
/// integer truncates exactly and `x - trunc(x)` is exact, so the half-way test is exact too.
#[inline(always)]
fn round_half_away(x: f64) -> f64 {
    // 2^52: from here on every f64 is an integer (and NaN and the infinities stay as they are).
    if !(x.abs() < 4_503_599_627_370_496.0) {
        return x;
    }
    let t = (x as i64) as f64;
    let r = if (x - t).abs() >= 0.5 { t + 1.0f64.copysign(x) } else { t };
    // -0.3 rounds to -0.0, as `round` gives it.
    r.copysign(x)
}

/// Hold a joint's state `x = (θ, θ̇)` at its stops: below at `lo`, above at `hi`, where it
/// can only move back into its range.
#[inline]
fn hold(x: &mut Vector2<f64>, lo: f64, hi: f64) {
    if x[0] < lo {
        x[0] = lo;
        x[1] = x[1].max(0.0);
    } else if x[0] > hi {
        x[0] = hi;
        x[1] = x[1].min(0.0);
    }
}

/// Why a command cannot be applied: out of the hot path, so the loop stays small.
#[cold]
fn bad_command(pwm: &[f64], joints: usize) -> BackendError {
    if pwm.len() != joints {
        BackendError::Actuator(format!("{} PWM values for a plant of {joints} joints", pwm.len()))
    } else {
        BackendError::Actuator(format!("non-finite PWM command {pwm:?}"))
    }
}

impl Backend for Plant {
    fn reset(&mut self, initial_angle: &[f64], seed: u64) -> Result<(), BackendError> {
        if initial_angle.len() != self.state.len() {
            return Err(BackendError::Other(format!(
                "{} initial angles for a plant of {} joints",
                initial_angle.len(),
                self.state.len()
            )));
        }
        for (x, &a) in self.state.iter_mut().zip(initial_angle) {
            *x = Vector2::new(a, 0.0);
        }
        self.apply_stops();
        self.pwm.fill(0.0);
        self.step = 0;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        Ok(())
    }

    // Inlined into the session loop: this is the hot path of every simulated trial, and
    // left to itself the compiler calls it (and write) since they take any joint count.
    #[inline(always)]
    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        // Joint by joint in order, as the shoulder's two were: the sum is the same number.
        let drive = self.pwm.iter().fold(0.0, |sum, u| sum + u) * 0.01;
        let vibration = self.params.imu_vibration_noise_rad * drive;
        // The noise draws come from one generator in joint order, so a sample is the same
        // whatever the caller does with the last one.
        for (js, i) in sample.joints.iter_mut().zip(0..self.state.len()) {
            let x = self.state[i];
            let noise_sd = self.noise[i] + vibration;
            *js = JointSample {
                angle: self.measure(x[0], noise_sd),
                velocity: None,
                true_angle: Some(x[0]),
                true_velocity: Some(x[1]),
            };
        }
        sample.time_s = self.step as f64 * self.period_s;
        sample.missed = 0;
        Ok(())
    }

    #[inline(always)]
    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        if command.pwm_percent.len() != self.pwm.len() || command.pwm_percent.iter().any(|u| !u.is_finite()) {
            return Err(bad_command(&command.pwm_percent, self.pwm.len()));
        }
        // Element by element: a two-joint copy_from_slice is a call to memmove.
        for (p, u) in self.pwm.iter_mut().zip(&command.pwm_percent) {
            *p = *u;
        }
        self.period();
        self.step += 1;
        Ok(())
    }

    fn safe_stop(&mut self) -> Result<(), BackendError> {
        self.pwm.fill(0.0);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const G1: JointModel =
        JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 };
    const G2: JointModel =
        JointModel { gamma0: 0.0003665, gamma1: 0.213, gamma2: 0.04079, min_rad: 0.1745, max_rad: 0.5585 };

    /// The shoulder, or any joints with these models under other names.
    fn joints(names: &[&str], models: &[JointModel]) -> Vec<JointSpec> {
        names.iter().zip(models).map(|(n, m)| JointSpec { name: n.to_string(), model: *m }).collect()
    }

    fn shoulder() -> Vec<JointSpec> {
        joints(&softtrack_api::SHOULDER, &[G1, G2])
    }

    fn cmd(u: &[f64]) -> Command {
        Command { pwm_percent: u.to_vec() }
    }

    #[test]
    fn linear_plant_settles_at_the_dc_gain() {
        // DC gain γ0/γ2: AB/AD 0.01301 rad per percent (docs/src/paper.md section 3).
        let mut plant = Plant::new(PlantParams::preset(Preset::Linear, &shoulder()), &shoulder(), 0.01);
        plant.reset(&[0.0, 0.0], 1).unwrap();
        for _ in 0..400_000 {
            plant.write(&cmd(&[10.0, 10.0])).unwrap();
        }
        let th = plant.true_angles();
        assert_relative_eq!(th[0], 10.0 * G1.gamma0 / G1.gamma2, max_relative = 1e-9);
        assert_relative_eq!(th[1], 10.0 * G2.gamma0 / G2.gamma2, max_relative = 1e-9);
    }

    #[test]
    fn sub_steps_do_not_change_the_exact_linear_solution() {
        let mut one = Plant::new(PlantParams::preset(Preset::Linear, &shoulder()), &shoulder(), 0.065);
        let mut params = PlantParams::preset(Preset::Linear, &shoulder());
        params.substep_s = 0.001;
        let mut many = Plant::new(params, &shoulder(), 0.065);
        one.reset(&[0.2, 0.2], 1).unwrap();
        many.reset(&[0.2, 0.2], 1).unwrap();
        for k in 0..500 {
            let u = [(k % 37) as f64, (k % 11) as f64 * 9.0];
            one.write(&cmd(&u)).unwrap();
            many.write(&cmd(&u)).unwrap();
        }
        for i in 0..2 {
            assert_relative_eq!(one.true_angles()[i], many.true_angles()[i], max_relative = 1e-10);
        }
    }

    #[test]
    fn deflated_mannequin_rests_on_its_stop() {
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin, &shoulder()), &shoulder(), 0.01);
        plant.reset(&[0.2, 0.2], 1).unwrap();
        for _ in 0..1000 {
            plant.write(&Command::safe(2)).unwrap();
        }
        assert_eq!(plant.true_angles(), [0.2, 0.2]);
    }

    #[test]
    fn fe_at_full_drive_stops_short_of_its_limit_with_the_arm_down() {
        // Finding 2 of docs/src/paper.md section 8: q4 saturates and does not reach 0.5585 rad.
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin, &shoulder()), &shoulder(), 0.01);
        plant.reset(&[0.2, 0.2], 1).unwrap();
        for _ in 0..100_000 {
            plant.write(&cmd(&[0.0, 100.0])).unwrap();
        }
        let th2 = plant.true_angles()[1];
        assert!(th2 < G2.max_rad - 2e-4 && th2 > G2.max_rad - 5e-3, "θ2 = {th2}");
    }

    #[test]
    fn measurements_are_quantised_to_the_imu_resolution() {
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin, &shoulder()), &shoulder(), 0.01);
        plant.reset(&[0.5, 0.3], 7).unwrap();
        let q = plant.params().imu_quantum_rad;
        for _ in 0..100 {
            let mut s = Sample::new(2);
            plant.read(&mut s).unwrap();
            for j in s.joints {
                let n = j.angle / q;
                assert!((n - n.round()).abs() < 1e-6);
            }
            plant.write(&cmd(&[30.0, 30.0])).unwrap();
        }
    }

    #[test]
    fn the_quantiser_rounds_as_round_does_to_the_bit() {
        let edges = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            2.5,
            -2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            9_007_199_254_740_993.0,
            1e300,
            f64::MIN_POSITIVE,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let random = (0..100_000).map(|_| {
            let n: f64 = StandardNormal.sample(&mut rng);
            n * 10f64.powi((n * 7.0) as i32)
        });
        for x in edges.into_iter().chain(random) {
            assert_eq!(round_half_away(x).to_bits(), x.round().to_bits(), "{x:e}");
        }
    }

    #[test]
    fn same_seed_same_measurements() {
        let run = |seed| {
            let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin, &shoulder()), &shoulder(), 0.01);
            plant.reset(&[0.5, 0.3], seed).unwrap();
            (0..50)
                .map(|_| {
                    let mut s = Sample::new(2);
                    plant.read(&mut s).unwrap();
                    plant.write(&cmd(&[40.0, 40.0])).unwrap();
                    s.joints[0].angle.to_bits()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn linear_joints_are_independent_of_how_many_there_are() {
        // Three made-up joints against each alone: the same angles, bit for bit.
        let names = ["thumb", "index", "middle"];
        let models = [G1, G2, JointModel { gamma0: 0.001, gamma1: 0.5, gamma2: 0.1, min_rad: 0.0, max_rad: 1.0 }];
        let u = |k: usize, i: usize| ((k * (i + 3)) % 53) as f64;
        let params = PlantParams::preset(Preset::Linear, &[]);
        let mut all = Plant::new(params.clone(), &joints(&names, &models), 0.01);
        all.reset(&[0.2, 0.3, 0.4], 9).unwrap();
        let mut alone: Vec<Plant> =
            (0..3).map(|i| Plant::new(params.clone(), &joints(&names[i..=i], &models[i..=i]), 0.01)).collect();
        for (i, p) in alone.iter_mut().enumerate() {
            p.reset(&[[0.2, 0.3, 0.4][i]], 9).unwrap();
        }
        let (mut s3, mut s1) = (Sample::new(3), Sample::new(1));
        for k in 0..2000 {
            all.read(&mut s3).unwrap();
            all.write(&cmd(&[u(k, 0), u(k, 1), u(k, 2)])).unwrap();
            for (i, p) in alone.iter_mut().enumerate() {
                p.read(&mut s1).unwrap();
                assert_eq!(s1.joints[0].angle.to_bits(), s3.joints[i].angle.to_bits(), "joint {i} step {k}");
                p.write(&cmd(&[u(k, i)])).unwrap();
            }
        }
    }

    #[test]
    fn the_mannequin_takes_only_the_shoulder() {
        let m = PlantParams::preset(Preset::Mannequin, &shoulder());
        assert_eq!(check_joints(Preset::Mannequin, &m, &shoulder()), Ok(()));
        let (key, why) = check_joints(Preset::Mannequin, &m, &joints(&["knee"], &[G1])).unwrap_err();
        assert_eq!(key, None);
        assert!(why.contains("[\"knee\"]"), "{why}");
        let (key, _) = check_joints(Preset::Mannequin, &m, &joints(&["fe", "abad"], &[G2, G1])).unwrap_err();
        assert_eq!(key, None);
        let mut linear = PlantParams::preset(Preset::Linear, &[]);
        assert_eq!(check_joints(Preset::Linear, &linear, &joints(&["knee"], &[G1])), Ok(()));
        linear.fe_gravity_load_pwm = 1.0;
        let (key, _) = check_joints(Preset::Linear, &linear, &joints(&["knee"], &[G1])).unwrap_err();
        assert_eq!(key, Some("fe_gravity_load_pwm"));
    }

    #[test]
    fn a_command_of_the_wrong_size_is_an_error_not_a_panic() {
        let mut plant = Plant::new(PlantParams::preset(Preset::Linear, &shoulder()), &shoulder(), 0.01);
        plant.reset(&[0.2, 0.2], 1).unwrap();
        assert!(plant.write(&cmd(&[1.0])).is_err());
        assert!(plant.reset(&[0.2], 1).is_err());
    }

    #[test]
    fn coupling_loads_and_stops_act_on_any_joints_by_name() {
        // Three fingers: the thumb's drive reaches the index, the middle carries a load and
        // stops at 0.3 rad. With the thumb alone driven, the index rises and the middle, at
        // full drive against its load, stops.
        let names = ["thumb", "index", "middle"];
        let robot = joints(&names, &[G1, G1, G1]);
        let mut p = PlantParams::preset(Preset::Linear, &robot);
        p.coupling.insert("index".into(), BTreeMap::from([("thumb".into(), 0.5)]));
        p.load_pwm.insert("middle".into(), 10.0);
        p.stops_rad.insert("middle".into(), [0.2, 0.3]);
        assert_eq!(p.check(&robot), Ok(()));
        let mut plant = Plant::new(p.clone(), &robot, 0.01);
        plant.reset(&[0.2, 0.2, 0.2], 1).unwrap();
        for _ in 0..200_000 {
            plant.write(&cmd(&[10.0, 0.0, 100.0])).unwrap();
        }
        let th = plant.true_angles();
        let dc = G1.gamma0 / G1.gamma2;
        assert_relative_eq!(th[0], 10.0 * dc, max_relative = 1e-6);
        assert_relative_eq!(th[1], 5.0 * dc, max_relative = 1e-6);
        assert_eq!(th[2], 0.3, "held at its upper stop");
        assert_eq!(plant.rest_angle(2), 0.2);
        assert_eq!(plant.rest_angle(0), G1.min_rad);
        // Each table names declared joints only, and a joint's drive reaches it whole.
        let mut bad = p.clone();
        bad.load_pwm.insert("pinky".into(), 1.0);
        assert_eq!(bad.check(&robot).unwrap_err().0, "load_pwm.pinky");
        let mut own = p;
        own.coupling.insert("thumb".into(), BTreeMap::from([("thumb".into(), 0.5)]));
        assert_eq!(own.check(&robot).unwrap_err().0, "coupling.thumb.thumb");
    }
}
