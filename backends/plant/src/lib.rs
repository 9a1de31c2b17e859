//! The built-in plant model: the default backend, so every experiment runs on a laptop and in
//! CI.
//!
//! Per joint i the core is the identified second-order model of docs/src/paper.md section 3,
//! `θ̈ = γ0 v − γ1 θ̇ − γ2 θ`, from the effective input `v` (PWM percent) to the angle (rad).
//! It is integrated exactly under a zero-order hold on `v` over each sub-step, so the `linear`
//! preset (one sub-step per loop period, nothing else) is the discrete plant the controller
//! was designed against, with no integration error at all.
//!
//! The `mannequin` preset adds what the rig has. Each addition is one named parameter of
//! [`PlantParams`]; none depends on the case being run.

use nalgebra::{Matrix2, Matrix3, Vector2};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use softtrack_api::{Backend, BackendError, Command, JointSample, Sample};

/// One joint's identified model and range, as the experiment file gives them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointModel {
    pub gamma0: f64,
    pub gamma1: f64,
    pub gamma2: f64,
    /// The joint range in rad (docs/src/paper.md section 1).
    pub min_rad: f64,
    pub max_rad: f64,
}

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
    /// Gravity load on F/E in PWM percent, applied as `load · cos θ1 · sin θ2`: flexing the
    /// hanging arm lifts its weight through a moment arm `l_a sin θ2`, and abducting it turns
    /// that moment away from the flexion axis by `cos θ1`. Its size is set so that 100 % F/E
    /// drive with the AB/AD pump off ends 1 mrad short of the F/E limit, which is what the
    /// paper's q4 error implies (docs/src/paper.md section 8, finding 2).
    pub fe_gravity_load_pwm: f64,
    /// Share of F/E pump drive that also acts on AB/AD: the inflated F/E bellow under the arm
    /// pushes it outward as well as forward ("one actuator aids the other", finding 3).
    pub abad_from_fe_synergy: f64,
    /// Share of AB/AD pump drive that also acts on F/E: the AB/AD actuator pushes the arm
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
    models: [JointModel; 2],
    period_s: f64,
    substeps: u32,
    discrete: [Discrete; 2],
    state: [Vector2<f64>; 2],
    pwm: [f64; 2],
    step: u64,
    rng: ChaCha8Rng,
    /// 1 / imu_quantum_rad, so that quantising costs a multiplication.
    inv_quantum: f64,
}

impl Plant {
    /// A plant for the given joints, sampled every `period_s`.
    pub fn new(params: PlantParams, models: [JointModel; 2], period_s: f64) -> Plant {
        let substeps = if params.substep_s > 0.0 { (period_s / params.substep_s).ceil().max(1.0) as u32 } else { 1 };
        let h = period_s / f64::from(substeps);
        Plant {
            params,
            models,
            period_s,
            substeps,
            discrete: models.map(|m| Discrete::new(&m, h)),
            state: [Vector2::zeros(); 2],
            pwm: [0.0; 2],
            step: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            inv_quantum: if params.imu_quantum_rad > 0.0 { 1.0 / params.imu_quantum_rad } else { 0.0 },
        }
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// The true joint angles in rad.
    pub fn true_angles(&self) -> [f64; 2] {
        [self.state[0][0], self.state[1][0]]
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

    /// Effective input per joint in PWM percent: pump drive plus the other pump's synergy,
    /// less the gravity load, plus the constant disturbance.
    fn effective_input(&self) -> [f64; 2] {
        let p = &self.params;
        let [u1, u2] = self.pwm;
        // Skipped when there is no load, which keeps the linear preset free of trigonometry.
        let load = if p.fe_gravity_load_pwm == 0.0 {
            0.0
        } else {
            p.fe_gravity_load_pwm * self.state[0][0].cos() * self.state[1][0].sin()
        };
        [
            u1 + p.abad_from_fe_synergy * u2 + p.disturbance_pwm,
            u2 + p.fe_from_abad_synergy * u1 + p.disturbance_pwm - load,
        ]
    }

    fn apply_stops(&mut self) {
        for (x, m) in self.state.iter_mut().zip(&self.models) {
            let lo = self.params.rest_angle_rad;
            if x[0] < lo {
                x[0] = lo;
                x[1] = x[1].max(0.0);
            } else if x[0] > m.max_rad {
                x[0] = m.max_rad;
                x[1] = x[1].min(0.0);
            }
        }
    }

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

impl Backend for Plant {
    fn reset(&mut self, initial_angle: [f64; 2], seed: u64) -> Result<(), BackendError> {
        self.state = initial_angle.map(|a| Vector2::new(a, 0.0));
        if self.params.hard_stops {
            self.apply_stops();
        }
        self.pwm = [0.0; 2];
        self.step = 0;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        Ok(())
    }

    // Inlined into the session loop: this is the hot path of every simulated trial.
    #[inline]
    fn read(&mut self) -> Result<Sample, BackendError> {
        let p = &self.params;
        let drive = (self.pwm[0] + self.pwm[1]) * 0.01;
        let noise_sd = p.imu_noise_rad + p.imu_vibration_noise_rad * drive;
        let mut joints = [JointSample::default(); 2];
        for (i, js) in joints.iter_mut().enumerate() {
            let x = self.state[i];
            *js = JointSample {
                angle: self.measure(x[0], noise_sd),
                velocity: None,
                true_angle: Some(x[0]),
                true_velocity: Some(x[1]),
            };
        }
        Ok(Sample { time_s: self.step as f64 * self.period_s, joints, missed: 0 })
    }

    #[inline]
    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        if command.pwm_percent.iter().any(|u| !u.is_finite()) {
            return Err(BackendError::Actuator(format!("non-finite PWM command {:?}", command.pwm_percent)));
        }
        // Element by element: the runner fills the command one joint at a time, and one
        // 16-byte load of two 8-byte stores stalls on store forwarding.
        let [u1, u2] = &command.pwm_percent;
        self.pwm[0] = *u1;
        self.pwm[1] = *u2;
        for _ in 0..self.substeps {
            let v = self.effective_input();
            for i in 0..2 {
                let d = &self.discrete[i];
                self.state[i] = d.phi * self.state[i] + d.gamma * v[i];
            }
            if self.params.hard_stops {
                self.apply_stops();
            }
        }
        self.step += 1;
        Ok(())
    }

    fn safe_stop(&mut self) -> Result<(), BackendError> {
        self.pwm = [0.0; 2];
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

    #[test]
    fn linear_plant_settles_at_the_dc_gain() {
        // DC gain γ0/γ2: AB/AD 0.01301 rad per percent (docs/src/paper.md section 3).
        let mut plant = Plant::new(PlantParams::preset(Preset::Linear), [G1, G2], 0.01);
        plant.reset([0.0, 0.0], 1).unwrap();
        for _ in 0..400_000 {
            plant.write(&Command { pwm_percent: [10.0, 10.0] }).unwrap();
        }
        let th = plant.true_angles();
        assert_relative_eq!(th[0], 10.0 * G1.gamma0 / G1.gamma2, max_relative = 1e-9);
        assert_relative_eq!(th[1], 10.0 * G2.gamma0 / G2.gamma2, max_relative = 1e-9);
    }

    #[test]
    fn sub_steps_do_not_change_the_exact_linear_solution() {
        let mut one = Plant::new(PlantParams::preset(Preset::Linear), [G1, G2], 0.065);
        let mut params = PlantParams::preset(Preset::Linear);
        params.substep_s = 0.001;
        let mut many = Plant::new(params, [G1, G2], 0.065);
        one.reset([0.2, 0.2], 1).unwrap();
        many.reset([0.2, 0.2], 1).unwrap();
        for k in 0..500 {
            let u = [(k % 37) as f64, (k % 11) as f64 * 9.0];
            one.write(&Command { pwm_percent: u }).unwrap();
            many.write(&Command { pwm_percent: u }).unwrap();
        }
        for i in 0..2 {
            assert_relative_eq!(one.true_angles()[i], many.true_angles()[i], max_relative = 1e-10);
        }
    }

    #[test]
    fn deflated_mannequin_rests_on_its_stop() {
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin), [G1, G2], 0.01);
        plant.reset([0.2, 0.2], 1).unwrap();
        for _ in 0..1000 {
            plant.write(&Command::SAFE).unwrap();
        }
        assert_eq!(plant.true_angles(), [0.2, 0.2]);
    }

    #[test]
    fn fe_at_full_drive_stops_short_of_its_limit_with_the_arm_down() {
        // Finding 2 of docs/src/paper.md section 8: q4 saturates and does not reach 0.5585 rad.
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin), [G1, G2], 0.01);
        plant.reset([0.2, 0.2], 1).unwrap();
        for _ in 0..100_000 {
            plant.write(&Command { pwm_percent: [0.0, 100.0] }).unwrap();
        }
        let th2 = plant.true_angles()[1];
        assert!(th2 < G2.max_rad - 2e-4 && th2 > G2.max_rad - 5e-3, "θ2 = {th2}");
    }

    #[test]
    fn measurements_are_quantised_to_the_imu_resolution() {
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin), [G1, G2], 0.01);
        plant.reset([0.5, 0.3], 7).unwrap();
        let q = plant.params().imu_quantum_rad;
        for _ in 0..100 {
            let s = plant.read().unwrap();
            for j in s.joints {
                let n = j.angle / q;
                assert!((n - n.round()).abs() < 1e-6);
            }
            plant.write(&Command { pwm_percent: [30.0, 30.0] }).unwrap();
        }
    }

    #[test]
    fn same_seed_same_measurements() {
        let run = |seed| {
            let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin), [G1, G2], 0.01);
            plant.reset([0.5, 0.3], seed).unwrap();
            (0..50)
                .map(|_| {
                    let s = plant.read().unwrap();
                    plant.write(&Command { pwm_percent: [40.0, 40.0] }).unwrap();
                    s.joints[0].angle.to_bits()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }
}
