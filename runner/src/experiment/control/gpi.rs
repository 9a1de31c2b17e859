//! The GPI controller of docs/src/paper.md section 4 (r = 0, constant disturbance).

use nalgebra::Complex;
use softtrack_plant::JointModel;

use super::{IntegratingLaw, roots_of_monic};

/// The gains `k0..k3` of `K_GPI(s) = (k2 s² + k1 s + k0) / (s (s + k3))`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct GpiGains {
    pub k: [f64; 4],
}

impl GpiGains {
    /// Gains that place the closed loop's four poles at the double pair of
    /// `(s² + 2 ξ ωn s + ωn²)²` (docs/src/paper.md section 4, with the corrected polynomial of
    /// section 9.1).
    pub(crate) fn from_design(model: &JointModel, xi: f64, wn: f64) -> GpiGains {
        let (g1, g2) = (model.gamma1, model.gamma2);
        let k3 = 4.0 * xi * wn - g1;
        GpiGains {
            k: [
                wn.powi(4),
                4.0 * xi * wn.powi(3) - g2 * k3,
                2.0 * wn * wn + 4.0 * xi * xi * wn * wn - g1 * k3 - g2,
                k3,
            ],
        }
    }

    /// Gains that place the closed loop's four poles at `poles` (complex ones with their
    /// conjugates): the characteristic polynomial `s⁴ + (k3 + γ1) s³ + (k2 + k3 γ1 + γ2) s²
    /// + (k3 γ2 + k1) s + k0` matched to `∏ (s − p)`.
    pub(crate) fn from_poles(model: &JointModel, poles: &[Complex<f64>; 4]) -> GpiGains {
        // ∏ (s − p), highest power first; real for a conjugate-closed set.
        let mut c = vec![Complex::new(1.0, 0.0)];
        for p in poles {
            let mut next = vec![Complex::new(0.0, 0.0); c.len() + 1];
            for (i, ci) in c.iter().enumerate() {
                next[i] += ci;
                next[i + 1] -= ci * p;
            }
            c = next;
        }
        let [c3, c2, c1, c0] = [c[1].re, c[2].re, c[3].re, c[4].re];
        let (g1, g2) = (model.gamma1, model.gamma2);
        let k3 = c3 - g1;
        GpiGains { k: [c0, c1 - k3 * g2, c2 - k3 * g1 - g2, k3] }
    }

    /// `K_GPI(s) / γ0`, the law of eq:imple.
    pub(crate) fn law(&self, model: &JointModel) -> IntegratingLaw {
        let [k0, k1, k2, k3] = self.k;
        let g0 = model.gamma0;
        IntegratingLaw { n: [k0 / g0, k1 / g0, k2 / g0], p: k3 }
    }
}

impl IntegratingLaw {
    /// Roots of the continuous closed loop `s (s + p)(s² + γ1 s + γ2) + γ0 N(s)`.
    pub fn continuous_closed_loop_poles(&self, model: &JointModel) -> Vec<Complex<f64>> {
        let (g0, g1, g2, p) = (model.gamma0, model.gamma1, model.gamma2, self.p);
        let [n0, n1, n2] = self.n;
        roots_of_monic(&[1.0, p + g1, p * g1 + g2 + g0 * n2, p * g2 + g0 * n1, g0 * n0])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::control::TustinRealisation;
    use approx::assert_relative_eq;

    pub(crate) const G1: JointModel =
        JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 };
    pub(crate) const G2: JointModel =
        JointModel { gamma0: 0.0003665, gamma1: 0.213, gamma2: 0.04079, min_rad: 0.1745, max_rad: 0.5585 };

    #[test]
    fn gains_equal_the_papers() {
        // docs/src/paper.md section 4, "checked independently"; the printed gains have 6 to 7
        // significant digits, hence the relative tolerance.
        let a = GpiGains::from_design(&G1, 0.9, 6.1).k;
        for (got, want) in a.iter().zip([1384.58, 816.168, 193.682, 21.90275]) {
            assert_relative_eq!(*got, want, max_relative = 5e-6);
        }
        let f = GpiGains::from_design(&G2, 0.9, 10.25).k;
        for (got, want) in f.iter().zip([11038.13, 3875.31, 542.672, 36.687]) {
            assert_relative_eq!(*got, want, max_relative = 5e-6);
        }
    }

    #[test]
    fn continuous_poles_are_the_design_double_pair() {
        for (m, wn, want) in [(G1, 6.1, (-5.49, 2.659)), (G2, 10.25, (-9.225, 4.468))] {
            let law = GpiGains::from_design(&m, 0.9, wn).law(&m);
            let poles = law.continuous_closed_loop_poles(&m);
            assert_eq!(poles.len(), 4);
            for p in poles {
                // A double pole splits by about sqrt(machine epsilon) under rounding.
                assert_relative_eq!(p.re, want.0, epsilon = 1e-3);
                assert_relative_eq!(p.im.abs(), want.1, epsilon = 1e-3);
            }
        }
    }

    /// Largest distance, in z, between the discrete closed-loop poles and the mapped design
    /// poles `exp(p T)`, and the same distance mapped back to the s-plane by `ln(z)/T`.
    fn pole_error(m: &JointModel, wn: f64, period_s: f64) -> (f64, f64) {
        let law = GpiGains::from_design(m, 0.9, wn).law(m);
        let r = TustinRealisation::new(law, period_s, wn);
        let design = Complex::new(-0.9 * wn, wn * (1.0_f64 - 0.81).sqrt());
        let mapped = (design * period_s).exp();
        let poles = r.closed_loop_poles(m, period_s);
        assert_eq!(poles.len(), 4);
        let (mut dz, mut ds) = (0.0_f64, 0.0_f64);
        for z in &poles {
            assert!(z.norm() < 1.0, "unstable pole {z} at T = {period_s}");
            let target = if z.im >= 0.0 { mapped } else { mapped.conj() };
            dz = dz.max((z - target).norm());
            let p = z.ln() / period_s;
            let target_s = if p.im >= 0.0 { design } else { design.conj() };
            ds = ds.max((p - target_s).norm());
        }
        (dz, ds)
    }

    /// The trapezoidal controller and the zero-order hold on the plant perturb the loop by
    /// O(ωn T); a double pole answers an O(ε) perturbation by splitting O(√ε). So the
    /// discrete poles sit within about `ωn √(ωn T)` of the design poles (measured: 1.5 times
    /// that, at every rate here) and converge to them as √T. Both are asserted, with the bound
    /// at twice the scale.
    #[test]
    fn discrete_poles_match_the_mapped_design_poles_at_15_4_and_100_hz() {
        for (m, wn) in [(G1, 6.1), (G2, 10.25)] {
            for period_s in [0.065, 0.01, 0.001] {
                let (dz, ds) = pole_error(&m, wn, period_s);
                let scale = wn * (wn * period_s).sqrt();
                assert!(ds < 2.0 * scale, "T = {period_s}, ωn = {wn}: s-plane error {ds} vs {scale}");
                assert!(dz < 2.0 * scale * period_s, "T = {period_s}: z error {dz}");
            }
            let ratio = pole_error(&m, wn, 0.01).1 / pole_error(&m, wn, 0.001).1;
            assert!((2.5..4.0).contains(&ratio), "√T convergence: ratio {ratio}, want √10");
        }
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use crate::experiment::control::TustinRealisation;
    use proptest::prelude::*;

    /// Plants around the paper's two: γ0 within a decade, γ1, γ2 from near 0 to a few times.
    fn plant() -> impl Strategy<Value = JointModel> {
        (1e-4..5e-3f64, 0.0..1.0f64, 0.0..0.2f64).prop_map(|(gamma0, gamma1, gamma2)| JointModel {
            gamma0,
            gamma1,
            gamma2,
            min_rad: 0.0,
            max_rad: 1.0,
        })
    }

    proptest! {
        /// The gain formulas make the closed loop's characteristic polynomial exactly
        /// (s² + 2ξωn s + ωn²)², whatever the plant: compare all four coefficients.
        #[test]
        fn characteristic_polynomial_is_the_design_square(m in plant(), xi in 0.3..1.5f64, wn in 0.5..20.0f64) {
            let [k0, k1, k2, k3] = GpiGains::from_design(&m, xi, wn).k;
            let got = [k3 + m.gamma1, k2 + k3 * m.gamma1 + m.gamma2, k3 * m.gamma2 + k1, k0];
            let a = 2.0 * xi * wn;
            let b = wn * wn;
            let want = [2.0 * a, a * a + 2.0 * b, 2.0 * a * b, b * b];
            for (g, w) in got.iter().zip(want) {
                prop_assert!((g - w).abs() <= 1e-9 * w.abs().max(1.0), "{got:?} vs {want:?}");
            }
        }

        /// Sampled fast against the design bandwidth (ωn T ≤ 0.15), the trapezoidal GPI on the
        /// zero-order-hold plant is stable for any such plant and design.
        #[test]
        fn fast_sampled_loop_is_stable(m in plant(), xi in 0.5..1.2f64, wn in 0.5..15.0f64, frac in 0.01..0.15f64) {
            let period_s = frac / wn;
            let law = GpiGains::from_design(&m, xi, wn).law(&m);
            let r = TustinRealisation::new(law, period_s, wn);
            for z in r.closed_loop_poles(&m, period_s) {
                prop_assert!(z.norm() < 1.0, "pole {z} at ωn T = {frac}");
            }
        }
    }
}
