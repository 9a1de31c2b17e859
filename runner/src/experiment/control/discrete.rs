//! The discrete-time realisation shared by the GPI and the PID.
//!
//! Both controllers have the form `C(s) = (n2 s² + n1 s + n0) / (s (s + p))`: the GPI of
//! docs/src/paper.md section 4 with r = 0 is exactly that (p = k3, n = k/γ0), and a PID with a
//! first-order derivative filter is too (p = the filter corner). So one realisation serves
//! both: the trapezoidal rule (Tustin, `s = (2/T)(1 − q)/(1 + q)` with `q = z⁻¹`) turns it into
//! `D(q) w = B(q) ε` with `D(q) = (1 − q)(1 − ρ q)`.
//!
//! Anti-windup follows the observer form of Åström and Wittenmark (Computer-Controlled
//! Systems, ch. 9): with the observer polynomial `A(q) = (1 − α q)(1 − ρ q)`, the
//! controller runs
//!
//! ```text
//! A(q) v = B(q) ε + (A(q) − D(q)) w,      u = sat(u_d + v),      w = u − u_d
//! ```
//!
//! where `w` is the feedback part of the input actually applied. While unsaturated `w = v`
//! and this is exactly `D w = B ε`; while saturated the integrator state is driven by what
//! the actuator really receives, so it cannot wind up. `A − D = (1 − α)(1 − ρ q) q` uses only
//! past values, so there is no algebraic loop. `α = exp(−a T)` for an observer pole `a`; the
//! closer `a` is to 0 the weaker the anti-windup (a = 0 is no anti-windup at all).

use nalgebra::{Complex, DMatrix};
use softtrack_plant::{Discrete, JointModel};

/// The continuous controller `(n2 s² + n1 s + n0) / (s (s + p))`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntegratingLaw {
    /// `[n0, n1, n2]`.
    pub n: [f64; 3],
    pub p: f64,
}

/// The Tustin discretisation of an [`IntegratingLaw`] at period `T`, with anti-windup.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TustinRealisation {
    /// `B(q) = b0 + b1 q + b2 q²`, normalised so that `D(q)` is monic.
    pub b: [f64; 3],
    /// The non-integrating root of `D(q) = (1 − q)(1 − ρ q)`.
    pub rho: f64,
    /// The anti-windup observer root, `exp(−a T)`.
    pub alpha: f64,
    /// The recursion's coefficients on `v[k−1], v[k−2], w[k−1], w[k−2]`, from α and ρ, so
    /// each cycle is seven multiply-adds.
    history: [f64; 4],
    /// Past feedback outputs before saturation `v[k−1], v[k−2]`.
    v: [f64; 2],
    /// Past applied feedback `w[k−1], w[k−2]`.
    w: [f64; 2],
    /// Past controller inputs `ε[k−1], ε[k−2]`.
    eps: [f64; 2],
}

impl TustinRealisation {
    pub fn new(law: IntegratingLaw, period_s: f64, anti_windup_rad_per_s: f64) -> Self {
        let c = 2.0 / period_s;
        let [n0, n1, n2] = law.n;
        let p = law.p;
        // Numerator and denominator multiplied by (1 + q)²; a0 = c (c + p) normalises.
        let a0 = c * (c + p);
        let b = [(n2 * c * c + n1 * c + n0) / a0, (-2.0 * n2 * c * c + 2.0 * n0) / a0, (n2 * c * c - n1 * c + n0) / a0];
        let rho = (c - p) / (c + p);
        let alpha = (-anti_windup_rad_per_s * period_s).exp();
        TustinRealisation {
            b,
            rho,
            alpha,
            history: [alpha + rho, -alpha * rho, 1.0 - alpha, -(1.0 - alpha) * rho],
            v: [0.0; 2],
            w: [0.0; 2],
            eps: [0.0; 2],
        }
    }

    /// `D(q)` as `[1, d1, d2]`.
    pub fn denominator(&self) -> [f64; 3] {
        [1.0, -(1.0 + self.rho), self.rho]
    }

    pub fn reset(&mut self) {
        self.v = [0.0; 2];
        self.w = [0.0; 2];
        self.eps = [0.0; 2];
    }

    /// The feedback part `v[k]` for the controller input `ε[k]`, before saturation.
    pub fn feedback(&self, eps: f64) -> f64 {
        let [b0, b1, b2] = self.b;
        let [hv1, hv2, hw1, hw2] = self.history;
        // (α + ρ) v1 − αρ v2 + B(q) ε + (1 − α)(w1 − ρ w2), the new input added last.
        hv1 * self.v[0]
            + hv2 * self.v[1]
            + hw1 * self.w[0]
            + hw2 * self.w[1]
            + b1 * self.eps[0]
            + b2 * self.eps[1]
            + b0 * eps
    }

    /// The weights [`feedback`](TustinRealisation::feedback) gives the error and the last two
    /// cycles' terms: `(b, [v₁, v₂, w₁, w₂])`.
    pub(crate) fn weights(&self) -> ([f64; 3], [f64; 4]) {
        (self.b, self.history)
    }

    /// Shift the history once the applied feedback `w[k]` is known.
    pub fn commit(&mut self, eps: f64, v: f64, w: f64) {
        self.v = [v, self.v[0]];
        self.w = [w, self.w[0]];
        self.eps = [eps, self.eps[0]];
    }

    /// What [`closed_loop_poles`](Self::closed_loop_poles) is computed from, as bits: equal
    /// exactly when the poles are the same computation, so a memo's key, with no text to make
    /// (a sweep's 10⁵ points spent 7 % of their planning spelling it out).
    pub fn poles_key(&self, model: &JointModel, period_s: f64) -> [u64; 8] {
        let [b0, b1, b2] = self.b;
        [b0, b1, b2, self.rho, model.gamma0, model.gamma1, model.gamma2, period_s].map(f64::to_bits)
    }

    /// The poles of the discrete closed loop with the nominal plant `model` under a
    /// zero-order hold at `period_s`, as roots in z.
    pub fn closed_loop_poles(&self, model: &JointModel, period_s: f64) -> Vec<Complex<f64>> {
        let plant = Discrete::new(model, period_s);
        let (phi, g) = (plant.phi, plant.gamma);
        // G(q) = (β1 q + β2 q²) / (1 − tr q + det q²) from x = (θ, θ̇), y = θ.
        let ap = [1.0, -phi.trace(), phi.determinant()];
        let bp = [0.0, g[0], phi[(0, 1)] * g[1] - phi[(1, 1)] * g[0]];
        // u = −C y closes to A_p D + B_p B = 0, a polynomial of degree 4 in q.
        let d = self.denominator();
        let mut charpoly = [0.0; 5];
        for i in 0..3 {
            for j in 0..3 {
                charpoly[i + j] += ap[i] * d[j] + bp[i] * self.b[j];
            }
        }
        // In z: z⁴ + c1 z³ + … + c4, the same coefficients read from the highest power.
        roots_of_monic(&charpoly)
    }
}

/// Roots of `x^n + c[1] x^(n−1) + … + c[n]` (`c[0]` must be 1) as the eigenvalues of the
/// companion matrix.
pub(crate) fn roots_of_monic(c: &[f64]) -> Vec<Complex<f64>> {
    let n = c.len() - 1;
    let lead = c[0];
    let mut m = DMatrix::<f64>::zeros(n, n);
    for j in 0..n {
        m[(0, j)] = -c[j + 1] / lead;
    }
    for i in 1..n {
        m[(i, i - 1)] = 1.0;
    }
    let mut roots: Vec<_> = m.complex_eigenvalues().iter().copied().collect();
    roots.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
    roots
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// The memo key holds everything the poles are computed from: realisations and models
    /// with the same key give the same poles to the bit, and a change to any input they
    /// depend on changes the key.
    #[test]
    fn the_poles_key_changes_exactly_with_what_the_poles_depend_on() {
        let model = JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 };
        let law = IntegratingLaw { n: [20736.0, 6219.0, 745.4], p: 43.0 };
        let bits = |r: &TustinRealisation, m: &JointModel, t: f64| -> Vec<(u64, u64)> {
            r.closed_loop_poles(m, t).iter().map(|z| (z.re.to_bits(), z.im.to_bits())).collect()
        };
        let base = TustinRealisation::new(law, 0.01, 6.1);
        // Anti-windup and the joint's range do not enter the poles: same key, same poles.
        let other_aw = TustinRealisation::new(law, 0.01, 3.0);
        let other_range = JointModel { min_rad: 0.0, max_rad: 2.0, ..model };
        assert_eq!(base.poles_key(&model, 0.01), other_aw.poles_key(&other_range, 0.01));
        assert_eq!(bits(&base, &model, 0.01), bits(&other_aw, &other_range, 0.01));
        // Each input they do depend on moves the key.
        let key = base.poles_key(&model, 0.01);
        let moved = [
            TustinRealisation::new(IntegratingLaw { n: [20736.0, 6219.0, 745.5], p: 43.0 }, 0.01, 6.1)
                .poles_key(&model, 0.01),
            TustinRealisation::new(IntegratingLaw { p: 43.1, ..law }, 0.01, 6.1).poles_key(&model, 0.01),
            base.poles_key(&JointModel { gamma0: 0.0006, ..model }, 0.01),
            base.poles_key(&JointModel { gamma1: 0.06, ..model }, 0.01),
            base.poles_key(&JointModel { gamma2: 0.045, ..model }, 0.01),
            base.poles_key(&model, 0.02),
        ];
        for (i, k) in moved.iter().enumerate() {
            assert_ne!(*k, key, "change {i}");
        }
    }

    #[test]
    fn tustin_keeps_the_dc_behaviour_of_the_integrator() {
        // D(1) = 0: the integrator stays at z = 1 whatever the period.
        let r = TustinRealisation::new(IntegratingLaw { n: [1.0, 2.0, 3.0], p: 4.0 }, 0.01, 1.0);
        let d = r.denominator();
        assert_relative_eq!(d.iter().sum::<f64>(), 0.0, epsilon = 1e-15);
    }

    #[test]
    fn roots_of_a_known_polynomial() {
        // (x − 1)(x − 2)(x + 3) = x³ − 7x + 6
        let r = roots_of_monic(&[1.0, 0.0, -7.0, 6.0]);
        let re: Vec<f64> = r.iter().map(|z| z.re).collect();
        assert_relative_eq!(re[0], -3.0, epsilon = 1e-10);
        assert_relative_eq!(re[1], 1.0, epsilon = 1e-10);
        assert_relative_eq!(re[2], 2.0, epsilon = 1e-10);
    }

    #[test]
    fn unsaturated_realisation_matches_the_difference_equation_without_observer() {
        // While u is never clipped, the anti-windup observer must not change the output.
        let law = IntegratingLaw { n: [5.0, 3.0, 1.0], p: 7.0 };
        let mut with = TustinRealisation::new(law, 0.01, 20.0);
        let mut plain = TustinRealisation::new(law, 0.01, 0.0);
        for k in 0..200 {
            let eps = ((k as f64) * 0.1).sin();
            let v1 = with.feedback(eps);
            let v2 = plain.feedback(eps);
            assert_relative_eq!(v1, v2, max_relative = 1e-9, epsilon = 1e-12);
            with.commit(eps, v1, v1);
            plain.commit(eps, v2, v2);
        }
    }
}
