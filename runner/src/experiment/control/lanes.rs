//! One joint's controller in [`LANES`] trials at once: [`JointController::update`] lane by
//! lane, the same operations in the same order, so each lane gives its trial's bits.

use softtrack_plant::{LANES, Lane};

use super::{JointController, Output, Reference};

/// The feedback laws, feedforwards and limits of one joint in each lane, and each lane's
/// last two cycles.
#[derive(Clone, Debug)]
pub(crate) struct ControllerLanes {
    b: [Lane; 3],
    history: [Lane; 4],
    v: [Lane; 2],
    w: [Lane; 2],
    eps: [Lane; 2],
    /// `(1/γ0, γ1, γ2)` of each lane's feedforward, and whether the lane has one.
    feedforward: [Lane; 3],
    has_feedforward: [bool; LANES],
    pwm_min: Lane,
    pwm_max: Lane,
}

impl ControllerLanes {
    /// These controllers, reset, in lanes; none if one is open loop (its input is not worked
    /// out from the angle) or has limits `clamp` would refuse.
    pub(crate) fn new(controllers: [&JointController; LANES]) -> Option<ControllerLanes> {
        if controllers.iter().any(|c| c.open_loop.is_some() || !(c.pwm_min <= c.pwm_max)) {
            return None;
        }
        let lane = |f: &dyn Fn(&JointController) -> f64| -> Lane { std::array::from_fn(|l| f(controllers[l])) };
        let weights = controllers.map(|c| c.feedback.weights());
        let ff = |c: &JointController| c.feedforward.map_or([0.0; 3], |f| [f.inv_gamma0, f.gamma1, f.gamma2]);
        Some(ControllerLanes {
            b: std::array::from_fn(|i| std::array::from_fn(|l| weights[l].0[i])),
            history: std::array::from_fn(|i| std::array::from_fn(|l| weights[l].1[i])),
            v: [[0.0; LANES]; 2],
            w: [[0.0; LANES]; 2],
            eps: [[0.0; LANES]; 2],
            feedforward: std::array::from_fn(|i| lane(&|c| ff(c)[i])),
            has_feedforward: controllers.map(|c| c.feedforward.is_some()),
            pwm_min: lane(&|c| c.pwm_min),
            pwm_max: lane(&|c| c.pwm_max),
        })
    }

    /// [`JointController::update`] in every lane, with each lane's reference and measured
    /// angle.
    #[inline(always)]
    pub(crate) fn update(&mut self, reference: &[Reference; LANES], measured: &Lane) -> [Output; LANES] {
        let [b0, b1, b2] = &self.b;
        let [hv1, hv2, hw1, hw2] = &self.history;
        let [inv_gamma0, gamma1, gamma2] = &self.feedforward;
        let mut out = [Output::default(); LANES];
        for l in 0..LANES {
            let r = reference[l];
            let ff = (r.acceleration + gamma1[l] * r.velocity + gamma2[l] * r.angle) * inv_gamma0[l];
            let u_d = if self.has_feedforward[l] { ff } else { 0.0 };
            let eps = r.angle - measured[l];
            let v = hv1[l] * self.v[0][l]
                + hv2[l] * self.v[1][l]
                + hw1[l] * self.w[0][l]
                + hw2[l] * self.w[1][l]
                + b1[l] * self.eps[0][l]
                + b2[l] * self.eps[1][l]
                + b0[l] * eps;
            let u_unsat = u_d + v;
            // `f64::clamp`, without its check of the limits (`new` made it).
            let mut u = u_unsat;
            if u < self.pwm_min[l] {
                u = self.pwm_min[l];
            }
            if u > self.pwm_max[l] {
                u = self.pwm_max[l];
            }
            (self.v[1][l], self.v[0][l]) = (self.v[0][l], v);
            (self.w[1][l], self.w[0][l]) = (self.w[0][l], u - u_d);
            (self.eps[1][l], self.eps[0][l]) = (self.eps[0][l], eps);
            out[l] = Output { u, u_unsat, u_d };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::control::{Feedforward, GpiGains, PidGains, TustinRealisation};
    use softtrack_plant::JointModel;

    const G1: JointModel =
        JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 };

    fn bits(o: Output) -> [u64; 3] {
        [o.u, o.u_unsat, o.u_d].map(f64::to_bits)
    }

    #[test]
    fn each_lane_is_its_own_controller_to_the_bit() {
        let gpi = |wn: f64, aw: f64| JointController {
            feedback: TustinRealisation::new(GpiGains::from_design(&G1, 0.9, wn).law(&G1), 0.01, aw),
            feedforward: Some(Feedforward::new(&G1)),
            pwm_min: 0.0,
            pwm_max: 100.0,
            open_loop: None,
        };
        let pid = JointController {
            feedback: TustinRealisation::new(
                PidGains { kp: 40.0, ki: 8.0, kd: 2.0, filter_rad_per_s: 20.0 }.law(),
                0.01,
                0.0,
            ),
            feedforward: None,
            pwm_min: -20.0,
            pwm_max: 60.0,
            open_loop: None,
        };
        let mut scalar = [gpi(6.1, 6.1), gpi(9.0, 0.0), pid, gpi(4.0, 3.0)];
        let mut lanes = ControllerLanes::new(scalar.each_ref()).expect("closed loop");
        for k in 0..5000 {
            let t = k as f64 * 0.01;
            // A reference moving faster than the limits allow, so that each saturates.
            let r: [Reference; LANES] = std::array::from_fn(|l| Reference {
                angle: (t * (1.0 + l as f64)).sin(),
                velocity: (t * 0.7).cos() * 3.0,
                acceleration: -(t * 0.3).sin() * 9.0,
            });
            let measured: Lane = std::array::from_fn(|l| 0.5 * (t * 0.9 + l as f64).cos());
            let got = lanes.update(&r, &measured);
            for l in 0..LANES {
                assert_eq!(bits(got[l]), bits(scalar[l].update(t, r[l], measured[l])), "cycle {k}, lane {l}");
            }
        }
    }

    #[test]
    fn an_open_loop_input_does_not_go_in_lanes() {
        let c = JointController {
            feedback: TustinRealisation::new(GpiGains::from_design(&G1, 0.9, 6.1).law(&G1), 0.01, 6.1),
            feedforward: None,
            pwm_min: 0.0,
            pwm_max: 100.0,
            open_loop: Some(super::super::Prbs { low: 0.0, high: 50.0, bit_s: 0.5 }),
        };
        let closed = JointController { open_loop: None, ..c };
        assert!(ControllerLanes::new([&closed, &closed, &c, &closed]).is_none());
        assert!(ControllerLanes::new([&closed; LANES]).is_some());
    }
}
