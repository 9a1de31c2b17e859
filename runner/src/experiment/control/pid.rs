//! A plain PID with a filtered derivative, for comparison with the GPI on the same trials.

use super::IntegratingLaw;

/// `C(s) = kp + ki/s + kd N s / (s + N)` in PWM percent per rad.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// The derivative filter's corner N in rad/s.
    pub filter_rad_per_s: f64,
}

impl PidGains {
    /// Over the common denominator `s (s + N)` the PID is an [`IntegratingLaw`]:
    /// `((kp + kd N) s² + (kp N + ki) s + ki N) / (s (s + N))`.
    pub(crate) fn law(&self) -> IntegratingLaw {
        let n = self.filter_rad_per_s;
        IntegratingLaw { n: [self.ki * n, self.kp * n + self.ki, self.kp + self.kd * n], p: n }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn law_equals_the_parallel_form_at_any_frequency() {
        let g = PidGains { kp: 3.0, ki: 2.0, kd: 0.5, filter_rad_per_s: 40.0 };
        let law = g.law();
        for w in [0.1, 1.0, 10.0, 100.0] {
            let s = nalgebra::Complex::new(0.0, w);
            let parallel = g.kp + g.ki / s + g.kd * g.filter_rad_per_s * s / (s + g.filter_rad_per_s);
            let [n0, n1, n2] = law.n;
            let combined = (n2 * s * s + n1 * s + n0) / (s * (s + law.p));
            assert_relative_eq!(parallel.re, combined.re, max_relative = 1e-12);
            assert_relative_eq!(parallel.im, combined.im, max_relative = 1e-12);
        }
    }
}
