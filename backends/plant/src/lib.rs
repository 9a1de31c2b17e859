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
//! of [`PlantParams`]; none depends on the case being run.

use nalgebra::{Matrix2, Matrix3, Vector2};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
pub use softtrack_api::JointModel;
use softtrack_api::{Backend, BackendError, Command, JointSample, JointSpec, Sample};

/// Which set of defaults [`PlantParams`] starts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// G1 and G2 only: no stops, no load, no noise.
    Linear,
    /// G1 and G2 plus the mannequin's stops, load, synergy, IMU and disturbance.
    Mannequin,
}

/// Every modelling choice of the plant, by name. An experiment file picks a preset and may
/// override any field under `[backend.plant]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// Integration sub-step in s; 0 means one exact step per loop period. The linear model is
    /// exact at any step; the state-dependent load and the stops need a step short against the
    /// loop period to act when they happen rather than at the next sample.
    pub substep_s: f64,
    /// Whether the joint stops at `rest_angle_rad` below and at the top of its range above:
    /// a fabric actuator cannot push past full extension and a deflated one cannot pull the
    /// arm below where it hangs.
    pub hard_stops: bool,
    /// The lowest angle the arm reaches with an actuator deflated (rad, both joints): the arm
    /// hangs there under its own weight, and every trial of the paper starts there (0.2 rad).
    pub rest_angle_rad: f64,
    /// The shoulder only: gravity load on F/E in PWM percent, applied as `load · cos θ1 · sin θ2`: flexing the
    /// hanging arm lifts its weight through a moment arm `l_a sin θ2`, and abducting it turns
    /// that moment away from the flexion axis by `cos θ1`. Its size is set so that 100 % F/E
    /// drive with the AB/AD pump off ends 1 mrad short of the F/E limit, which is what the
    /// paper's q4 error implies (docs/src/paper.md section 8, finding 2).
    pub fe_gravity_load_pwm: f64,
    /// The shoulder only: share of F/E pump drive that also acts on AB/AD: the inflated F/E bellow under the arm
    /// pushes it outward as well as forward ("one actuator aids the other", finding 3).
    pub abad_from_fe_synergy: f64,
    /// The shoulder only: share of AB/AD pump drive that also acts on F/E: the AB/AD actuator pushes the arm
    /// mostly sideways, so this is the smaller of the two.
    pub fe_from_abad_synergy: f64,
    /// Constant disturbance on every actuator in PWM percent (negative: air lost through the
    /// fabric seams and fittings), the `r = 0` disturbance the GPI design assumes.
    pub disturbance_pwm: f64,
    /// IMU angle resolution in rad: WitMotion angles are int16 over ±180°, so 180/32768 degrees.
    pub imu_quantum_rad: f64,
    /// Standard deviation of the IMU angle noise at rest, in rad: a WitMotion's fused angle at
    /// rest flickers by about one count, so about half of `imu_quantum_rad`.
    pub imu_noise_rad: f64,
    /// Extra IMU noise standard deviation in rad per 100 % of total pump drive: the pumps shake
    /// the rig and the IMUs on the arm pick it up (the paper blames IMU vibration for its
    /// teach-and-repeat deviations). Chosen, with `imu_noise_rad`, so that q1..q8 land near
    /// the paper's errors as a whole; see the issue note for the fit.
    pub imu_vibration_noise_rad: f64,
}

impl PlantParams {
    pub fn preset(preset: Preset) -> PlantParams {
        match preset {
            Preset::Linear => PlantParams {
                substep_s: 0.0,
                hard_stops: false,
                rest_angle_rad: 0.2,
                fe_gravity_load_pwm: 0.0,
                abad_from_fe_synergy: 0.0,
                fe_from_abad_synergy: 0.0,
                disturbance_pwm: 0.0,
                imu_quantum_rad: 0.0,
                imu_noise_rad: 0.0,
                imu_vibration_noise_rad: 0.0,
            },
            Preset::Mannequin => PlantParams {
                substep_s: 0.005,
                hard_stops: true,
                rest_angle_rad: 0.2,
                fe_gravity_load_pwm: 77.2,
                abad_from_fe_synergy: 0.4,
                fe_from_abad_synergy: 0.05,
                disturbance_pwm: -2.0,
                imu_quantum_rad: (180.0 / 32768.0_f64).to_radians(),
                imu_noise_rad: 4.0e-5,
                imu_vibration_noise_rad: 6.0e-5,
            },
        }
    }

    /// The first parameter that is out of its range, as (field, what is allowed).
    pub fn check(&self) -> Result<(), (&'static str, &'static str)> {
        let finite_nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if !finite_nonneg(self.substep_s) {
            return Err(("substep_s", "a finite number >= 0"));
        }
        if !self.rest_angle_rad.is_finite() {
            return Err(("rest_angle_rad", "a finite number"));
        }
        for (name, x) in [
            ("fe_gravity_load_pwm", self.fe_gravity_load_pwm),
            ("abad_from_fe_synergy", self.abad_from_fe_synergy),
            ("fe_from_abad_synergy", self.fe_from_abad_synergy),
            ("imu_quantum_rad", self.imu_quantum_rad),
            ("imu_noise_rad", self.imu_noise_rad),
            ("imu_vibration_noise_rad", self.imu_vibration_noise_rad),
        ] {
            if !finite_nonneg(x) {
                return Err((name, "a finite number >= 0"));
            }
        }
        if !self.disturbance_pwm.is_finite() {
            return Err(("disturbance_pwm", "a finite number"));
        }
        Ok(())
    }

    /// The shoulder's own terms that are set (non-zero): they name its joints, so they apply
    /// only to an experiment whose joints are [`softtrack_api::SHOULDER`].
    fn shoulder_terms(&self) -> impl Iterator<Item = &'static str> {
        [
            ("fe_gravity_load_pwm", self.fe_gravity_load_pwm),
            ("abad_from_fe_synergy", self.abad_from_fe_synergy),
            ("fe_from_abad_synergy", self.fe_from_abad_synergy),
        ]
        .into_iter()
        .filter(|(_, x)| *x != 0.0)
        .map(|(name, _)| name)
    }
}

/// Why a preset and its parameters cannot simulate these joints, if they cannot: the
/// mannequin is the paper's shoulder, and its gravity load and synergies name the shoulder's
/// joints. The message names the key to change (`None` for the preset itself).
pub fn check_joints(
    preset: Preset,
    params: &PlantParams,
    joints: &[JointSpec],
) -> Result<(), (Option<&'static str>, String)> {
    if softtrack_api::is_shoulder(joints) {
        return Ok(());
    }
    let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
    let shoulder = softtrack_api::SHOULDER.join("\", \"");
    if preset == Preset::Mannequin {
        return Err((
            None,
            format!(
                "the mannequin is the paper's shoulder and simulates only its joints [\"{shoulder}\"], in that order, \
                 not [\"{}\"]; use preset = \"linear\" for any other robot",
                names.join("\", \"")
            ),
        ));
    }
    if let Some(term) = params.shoulder_terms().next() {
        return Err((
            Some(term),
            format!(
                "is a term of the shoulder's model and needs its joints [\"{shoulder}\"]; set it to 0 for these joints"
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
    /// Whether the shoulder's coupled terms apply: the joints are the shoulder's, in its
    /// order ([`check_joints`] refuses the terms for any other joints).
    shoulder: bool,
    step: u64,
    rng: ChaCha8Rng,
    /// 1 / imu_quantum_rad, so that quantising costs a multiplication.
    inv_quantum: f64,
}

impl Plant {
    /// A plant for the given joints, sampled every `period_s`. [`check_joints`] says whether
    /// the parameters apply to these joints; the shoulder's terms are used only for them.
    pub fn new(params: PlantParams, joints: &[JointSpec], period_s: f64) -> Plant {
        let substeps = if params.substep_s > 0.0 { (period_s / params.substep_s).ceil().max(1.0) as u32 } else { 1 };
        let h = period_s / f64::from(substeps);
        let models: Vec<JointModel> = joints.iter().map(|j| j.model).collect();
        let n = models.len();
        Plant {
            params,
            discrete: models.iter().map(|m| Discrete::new(m, h)).collect(),
            models,
            period_s,
            substeps,
            state: vec![Vector2::zeros(); n],
            pwm: vec![0.0; n],
            shoulder: softtrack_api::is_shoulder(joints),
            step: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            inv_quantum: if params.imu_quantum_rad > 0.0 { 1.0 / params.imu_quantum_rad } else { 0.0 },
        }
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// The true joint angles in rad, one per joint.
    pub fn true_angles(&self) -> Vec<f64> {
        self.state.iter().map(|x| x[0]).collect()
    }

    /// How many joints it simulates.
    pub fn joints(&self) -> usize {
        self.state.len()
    }

    /// Let joint `i` fall back towards `rest_angle_rad` for `dt_s` with time constant
    /// `tau_s`, at rest. The linear model describes an inflated actuator; a vented one holds
    /// no pressure, and the arm drops back under its own weight. The emulator calls this for
    /// each joint whose valve is open, so that a rig's arm returns to rest between trials.
    pub fn deflate(&mut self, i: usize, dt_s: f64, tau_s: f64) {
        let rest = self.params.rest_angle_rad;
        let x = &mut self.state[i];
        x[0] = rest + (x[0] - rest) * (-dt_s / tau_s).exp();
        x[1] = 0.0;
    }

    /// One sub-step of every joint: `x ← Φ x + Γ v` with the effective input `v` in PWM
    /// percent, the pump drive plus the constant disturbance; on the shoulder, plus the other
    /// pump's synergy and less the gravity load. Then the stops, if there are any.
    #[inline]
    fn substep(&mut self) {
        let p = &self.params;
        if self.shoulder {
            // The shoulder's two joints as arrays, so that the coupled step is as unrolled as
            // it was when the plant knew only them. `new` made all three the same length.
            let (Ok(x), Ok(d), Ok(&[u1, u2])) = (
                <&mut [Vector2<f64>; 2]>::try_from(&mut self.state[..]),
                <&[Discrete; 2]>::try_from(&self.discrete[..]),
                <&[f64; 2]>::try_from(&self.pwm[..]),
            ) else {
                unreachable!("the shoulder has two joints")
            };
            // Skipped when there is no load, which keeps the linear preset free of trigonometry.
            let load =
                if p.fe_gravity_load_pwm == 0.0 { 0.0 } else { p.fe_gravity_load_pwm * x[0][0].cos() * x[1][0].sin() };
            let v = [
                u1 + p.abad_from_fe_synergy * u2 + p.disturbance_pwm,
                u2 + p.fe_from_abad_synergy * u1 + p.disturbance_pwm - load,
            ];
            for i in 0..2 {
                x[i] = d[i].phi * x[i] + d[i].gamma * v[i];
            }
            if p.hard_stops {
                let rest = p.rest_angle_rad;
                for (x, m) in x.iter_mut().zip(&self.models) {
                    stop(x, rest, m.max_rad);
                }
            }
        } else {
            for ((x, d), u) in self.state.iter_mut().zip(&self.discrete).zip(&self.pwm) {
                *x = d.phi * *x + d.gamma * (u + p.disturbance_pwm);
            }
            if p.hard_stops {
                self.apply_stops();
            }
        }
    }

    fn apply_stops(&mut self) {
        let rest = self.params.rest_angle_rad;
        for (x, m) in self.state.iter_mut().zip(&self.models) {
            stop(x, rest, m.max_rad);
        }
    }

    #[inline]
    fn measure(&mut self, theta: f64, noise_sd: f64) -> f64 {
        let mut y = theta;
        if noise_sd > 0.0 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            y += noise_sd * n;
        }
        let q = self.params.imu_quantum_rad;
        if q > 0.0 { (y * self.inv_quantum).round() * q } else { y }
    }
}

/// Hold a joint's state `x = (θ, θ̇)` at its stops: below at `lo`, above at `hi`, where it
/// can only move back into its range.
#[inline]
fn stop(x: &mut Vector2<f64>, lo: f64, hi: f64) {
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
        if self.params.hard_stops {
            self.apply_stops();
        }
        self.pwm.fill(0.0);
        self.step = 0;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        Ok(())
    }

    // Inlined into the session loop: this is the hot path of every simulated trial, and
    // left to itself the compiler calls it (and write) since they take any joint count.
    #[inline(always)]
    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        let p = &self.params;
        // Joint by joint in order, as the shoulder's two were: the sum is the same number.
        let drive = self.pwm.iter().fold(0.0, |sum, u| sum + u) * 0.01;
        let noise_sd = p.imu_noise_rad + p.imu_vibration_noise_rad * drive;
        // The noise draws come from one generator in joint order, so a sample is the same
        // whatever the caller does with the last one.
        for (js, i) in sample.joints.iter_mut().zip(0..self.state.len()) {
            let x = self.state[i];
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
        for _ in 0..self.substeps {
            self.substep();
        }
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
        let mut plant = Plant::new(PlantParams::preset(Preset::Linear), &shoulder(), 0.01);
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
        let mut one = Plant::new(PlantParams::preset(Preset::Linear), &shoulder(), 0.065);
        let mut params = PlantParams::preset(Preset::Linear);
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
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin), &shoulder(), 0.01);
        plant.reset(&[0.2, 0.2], 1).unwrap();
        for _ in 0..1000 {
            plant.write(&Command::safe(2)).unwrap();
        }
        assert_eq!(plant.true_angles(), [0.2, 0.2]);
    }

    #[test]
    fn fe_at_full_drive_stops_short_of_its_limit_with_the_arm_down() {
        // Finding 2 of docs/src/paper.md section 8: q4 saturates and does not reach 0.5585 rad.
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin), &shoulder(), 0.01);
        plant.reset(&[0.2, 0.2], 1).unwrap();
        for _ in 0..100_000 {
            plant.write(&cmd(&[0.0, 100.0])).unwrap();
        }
        let th2 = plant.true_angles()[1];
        assert!(th2 < G2.max_rad - 2e-4 && th2 > G2.max_rad - 5e-3, "θ2 = {th2}");
    }

    #[test]
    fn measurements_are_quantised_to_the_imu_resolution() {
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin), &shoulder(), 0.01);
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
    fn same_seed_same_measurements() {
        let run = |seed| {
            let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin), &shoulder(), 0.01);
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
        let params = PlantParams::preset(Preset::Linear);
        let mut all = Plant::new(params, &joints(&names, &models), 0.01);
        all.reset(&[0.2, 0.3, 0.4], 9).unwrap();
        let mut alone: Vec<Plant> =
            (0..3).map(|i| Plant::new(params, &joints(&names[i..=i], &models[i..=i]), 0.01)).collect();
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
        let m = PlantParams::preset(Preset::Mannequin);
        assert_eq!(check_joints(Preset::Mannequin, &m, &shoulder()), Ok(()));
        let (key, why) = check_joints(Preset::Mannequin, &m, &joints(&["knee"], &[G1])).unwrap_err();
        assert_eq!(key, None);
        assert!(why.contains("[\"knee\"]"), "{why}");
        let (key, _) = check_joints(Preset::Mannequin, &m, &joints(&["fe", "abad"], &[G2, G1])).unwrap_err();
        assert_eq!(key, None);
        let mut linear = PlantParams::preset(Preset::Linear);
        assert_eq!(check_joints(Preset::Linear, &linear, &joints(&["knee"], &[G1])), Ok(()));
        linear.abad_from_fe_synergy = 0.1;
        let (key, _) = check_joints(Preset::Linear, &linear, &joints(&["knee"], &[G1])).unwrap_err();
        assert_eq!(key, Some("abad_from_fe_synergy"));
    }

    #[test]
    fn a_command_of_the_wrong_size_is_an_error_not_a_panic() {
        let mut plant = Plant::new(PlantParams::preset(Preset::Linear), &shoulder(), 0.01);
        plant.reset(&[0.2, 0.2], 1).unwrap();
        assert!(plant.write(&cmd(&[1.0])).is_err());
        assert!(plant.reset(&[0.2], 1).is_err());
    }
}
