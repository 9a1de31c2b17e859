//! Joint controllers: the GPI of docs/src/paper.md section 4 and a plain PID, with the same interface.
//!
//! Each is a plain struct: gains in, `update(reference, measured)` out, `reset` between
//! trials. The session loop does not know which one it runs.

pub(crate) mod discrete;
pub(crate) mod gpi;
pub(crate) mod lanes;
pub(crate) mod pid;

pub(crate) use discrete::{IntegratingLaw, TustinRealisation, roots_of_monic};
pub(crate) use gpi::GpiGains;
pub(crate) use pid::PidGains;

/// The desired motion of one joint at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reference {
    pub angle: f64,
    pub velocity: f64,
    pub acceleration: f64,
}

/// What the controller decided in one cycle, in PWM percent.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Output {
    /// The input sent to the actuator, within the PWM limits.
    pub u: f64,
    /// The input before the limits.
    pub u_unsat: f64,
    /// The nominal feedforward input (0 for a controller without one).
    pub u_d: f64,
}

impl Output {
    pub fn saturated(&self) -> bool {
        self.u != self.u_unsat
    }
}

/// The nominal-input feedforward of the GPI, `u_d = (θ̈d + γ1 θ̇d + γ2 θd) / γ0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Feedforward {
    inv_gamma0: f64,
    gamma1: f64,
    gamma2: f64,
}

impl Feedforward {
    pub fn new(model: &softtrack_plant::JointModel) -> Feedforward {
        Feedforward { inv_gamma0: 1.0 / model.gamma0, gamma1: model.gamma1, gamma2: model.gamma2 }
    }

    pub fn at(&self, r: Reference) -> f64 {
        (r.acceleration + self.gamma1 * r.velocity + self.gamma2 * r.angle) * self.inv_gamma0
    }
}

/// An open-loop input for identifying the plant: a maximum-length pseudo-random binary
/// sequence (9-bit LFSR, x⁹ + x⁵ + 1, 511 bits before it repeats), `low` or `high` percent,
/// each bit held `bit_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prbs {
    pub low: f64,
    pub high: f64,
    pub bit_s: f64,
}

impl Prbs {
    /// Bit `n` of the sequence (the same every run).
    pub fn bit(n: usize) -> bool {
        let mut state: u16 = 0x1ff;
        let mut bit = 1;
        for _ in 0..=n % 511 {
            bit = (state ^ (state >> 4)) & 1;
            state = (state >> 1) | (bit << 8);
        }
        bit == 1
    }

    pub fn at(&self, time_s: f64) -> f64 {
        // A hair of slack so that a sample on a bit edge belongs to the new bit.
        let n = ((time_s + 1e-9 * self.bit_s) / self.bit_s).floor().max(0.0) as usize;
        if Prbs::bit(n) { self.high } else { self.low }
    }
}

/// One joint's controller: a feedback law realised in discrete time, an optional
/// feedforward, and the PWM limits it saturates at; or, for identification, an open-loop
/// input that ignores the angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointController {
    pub feedback: TustinRealisation,
    pub feedforward: Option<Feedforward>,
    pub pwm_min: f64,
    pub pwm_max: f64,
    pub open_loop: Option<Prbs>,
}

impl JointController {
    pub fn reset(&mut self) {
        self.feedback.reset();
    }

    /// One control cycle at `time_s`: `u = sat(u_d − C(z) e)` with `e = θ − θd`, or the
    /// open-loop input.
    // Inlined into the session loop, once per joint and cycle: a call here costs more than
    // the update's own arithmetic, and its output, returned through memory, stalls the loop's
    // next 16-byte load of it on store forwarding. (A plain `#[inline]` was not taken.)
    #[inline(always)]
    pub fn update(&mut self, time_s: f64, reference: Reference, measured: f64) -> Output {
        if let Some(p) = self.open_loop {
            let v = p.at(time_s);
            return Output { u: v.clamp(self.pwm_min, self.pwm_max), u_unsat: v, u_d: v };
        }
        let u_d = self.feedforward.map_or(0.0, |f| f.at(reference));
        let eps = reference.angle - measured;
        let v = self.feedback.feedback(eps);
        let u_unsat = u_d + v;
        let u = u_unsat.clamp(self.pwm_min, self.pwm_max);
        self.feedback.commit(eps, v, u - u_d);
        Output { u, u_unsat, u_d }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::trajectory::Quintic;
    use softtrack_api::{Backend, Command, JointSpec, Sample};
    use softtrack_plant::{JointModel, Plant, PlantParams, Preset};

    const G1: JointModel =
        JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 };

    /// Largest overshoot past the target (rad) when the GPI drives the linear G1 through a
    /// quintic too fast for 0..100 % PWM, so that the input saturates for seconds.
    fn overshoot(anti_windup_rad_per_s: f64, move_s: f64) -> f64 {
        let (period_s, wn) = (0.01, 6.1);
        let law = GpiGains::from_design(&G1, 0.9, wn).law(&G1);
        let mut c = JointController {
            feedback: TustinRealisation::new(law, period_s, anti_windup_rad_per_s),
            feedforward: Some(Feedforward::new(&G1)),
            pwm_min: 0.0,
            pwm_max: 100.0,
            open_loop: None,
        };
        let knee = [JointSpec { name: "knee".into(), model: G1 }];
        let mut plant = Plant::new(PlantParams::preset(Preset::Linear, &knee), &knee, period_s);
        plant.reset(&[0.2], 0).unwrap();
        let mut s = Sample::new(1);
        let q = Quintic { start_rad: 0.2, target_rad: 0.6981, delay_s: 0.0, move_s };
        let mut worst = f64::NEG_INFINITY;
        let mut saturated = 0;
        for _ in 0..6000 {
            plant.read(&mut s).unwrap();
            let out = c.update(s.time_s, q.at(s.time_s), s.joints[0].angle);
            saturated += usize::from(out.saturated());
            plant.write(&Command { pwm_percent: vec![out.u] }).unwrap();
            worst = worst.max(s.joints[0].angle - q.target_rad);
        }
        assert!(saturated > 100, "the test must saturate the input ({saturated} cycles)");
        worst
    }

    /// The stated bound: 50 mrad past the end point, 10 % of the 0.5 rad move. (Measured:
    /// 27 mrad with anti-windup, 1.44 rad without. Faster moves overshoot even with it, since
    /// at 0 % PWM the arm brakes at only γ2 θ ≈ 0.03 rad/s²: no controller within 0..100 % can
    /// stop it sooner.)
    const OVERSHOOT_BOUND_RAD: f64 = 5e-2;

    #[test]
    fn anti_windup_keeps_overshoot_under_the_bound_where_the_plain_loop_exceeds_it() {
        // An 8 s move asks for about 110 % while accelerating and below 0 % while braking.
        let with = overshoot(6.1, 8.0);
        let without = overshoot(0.0, 8.0);
        assert!(with < OVERSHOOT_BOUND_RAD, "with anti-windup: {with} rad");
        assert!(without > OVERSHOOT_BOUND_RAD, "without anti-windup: {without} rad");
    }
}
