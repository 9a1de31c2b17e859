//! Joint controllers: the GPI of SPEC.md section 4 and a plain PID, with the same interface.
//!
//! Each is a plain struct: gains in, `update(reference, measured)` out, `reset` between
//! trials. The session loop does not know which one it runs.

pub mod discrete;
pub mod gpi;
pub mod pid;

pub use discrete::{IntegratingLaw, TustinRealisation, roots_of_monic};
pub use gpi::GpiGains;
pub use pid::PidGains;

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
    pub gamma0: f64,
    pub gamma1: f64,
    pub gamma2: f64,
}

impl Feedforward {
    pub fn at(&self, r: &Reference) -> f64 {
        (r.acceleration + self.gamma1 * r.velocity + self.gamma2 * r.angle) / self.gamma0
    }
}

/// One joint's controller: a feedback law realised in discrete time, an optional
/// feedforward, and the PWM limits it saturates at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointController {
    pub feedback: TustinRealisation,
    pub feedforward: Option<Feedforward>,
    pub pwm_min: f64,
    pub pwm_max: f64,
}

impl JointController {
    pub fn reset(&mut self) {
        self.feedback.reset();
    }

    /// One control cycle: `u = sat(u_d − C(z) e)` with `e = θ − θd`.
    pub fn update(&mut self, reference: &Reference, measured: f64) -> Output {
        let u_d = self.feedforward.map_or(0.0, |f| f.at(reference));
        let eps = reference.angle - measured;
        let v = self.feedback.feedback(eps);
        let u_unsat = u_d + v;
        let u = u_unsat.clamp(self.pwm_min, self.pwm_max);
        self.feedback.commit(eps, v, u - u_d);
        Output { u, u_unsat, u_d }
    }
}
