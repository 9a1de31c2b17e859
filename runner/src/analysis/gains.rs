//! `softtrack gains`: the GPI gains and closed-loop poles for a joint model and a design
//! (ξ and ωn, or four chosen poles), and, for an experiment file, the peak nominal input
//! `u_d` each trajectory asks for against the PWM limits.

use std::fmt::Write as _;

use nalgebra::Complex;
use softtrack_plant::JointModel;

use crate::experiment::config::{ControllerLaw, Plan};
use crate::experiment::control::{Feedforward, GpiGains, TustinRealisation};

/// How the closed loop is designed.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Design {
    /// The double pair of `(s² + 2 ξ ωn s + ωn²)²` (docs/src/paper.md section 4).
    XiWn { xi: f64, wn: f64 },
    /// Four poles, complex ones as conjugate pairs.
    Poles([Complex<f64>; 4]),
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub(crate) enum GainsError {
    #[error("{0} = {1}: must be a finite number > 0")]
    NotPositive(&'static str, f64),
    #[error("{0} = {1}: must be a finite number >= 0")]
    Negative(&'static str, f64),
    #[error("--poles: {0}")]
    Poles(String),
    #[error("the closed loop is unstable: pole {0:.4}{1:+.4}j is not in the left half-plane")]
    Unstable(f64, f64),
    #[error(
        "the discrete closed loop at {rate_hz} Hz is unstable: pole {re:.4}{im:+.4}j has |z| = {abs:.4} >= 1; choose slower poles or a higher rate"
    )]
    UnstableDiscrete { rate_hz: f64, re: f64, im: f64, abs: f64 },
}

/// `re`, `re+imj` or `re-imj` (a complex pole stands for its conjugate too), comma separated,
/// four poles in all.
pub(crate) fn parse_poles(s: &str) -> Result<[Complex<f64>; 4], GainsError> {
    let bad = |what: String| GainsError::Poles(what);
    let mut poles = Vec::new();
    for item in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let p = if let Some(body) = item.strip_suffix('j') {
            // The sign of the imaginary part is the last + or − that is not the first character.
            let at =
                body[1..].rfind(['+', '-']).map(|i| i + 1).ok_or_else(|| bad(format!("{item:?}: expected RE+IMj")))?;
            let (re, im) = (body[..at].parse::<f64>(), body[at..].parse::<f64>());
            match (re, im) {
                (Ok(re), Ok(im)) => Complex::new(re, im),
                _ => return Err(bad(format!("{item:?}: expected RE+IMj, e.g. -5.49+2.659j"))),
            }
        } else {
            Complex::new(item.parse::<f64>().map_err(|_| bad(format!("{item:?}: expected a number")))?, 0.0)
        };
        if !(p.re.is_finite() && p.im.is_finite()) {
            return Err(bad(format!("{item:?}: not finite")));
        }
        poles.push(p);
        if p.im != 0.0 {
            poles.push(p.conj());
        }
    }
    let n = poles.len();
    <[Complex<f64>; 4]>::try_from(poles)
        .map_err(|_| bad(format!("{n} poles (a complex pole counts with its conjugate); the GPI loop has four")))
}

/// The gains for `model` and `design`, checked: positive γ0, stable continuous poles.
pub(crate) fn gains(model: &JointModel, design: &Design) -> Result<GpiGains, GainsError> {
    let positive = |name, x: f64| if x.is_finite() && x > 0.0 { Ok(()) } else { Err(GainsError::NotPositive(name, x)) };
    let nonneg = |name, x: f64| if x.is_finite() && x >= 0.0 { Ok(()) } else { Err(GainsError::Negative(name, x)) };
    positive("gamma0", model.gamma0)?;
    nonneg("gamma1", model.gamma1)?;
    nonneg("gamma2", model.gamma2)?;
    let g = match design {
        Design::XiWn { xi, wn } => {
            positive("xi", *xi)?;
            positive("wn", *wn)?;
            GpiGains::from_design(model, *xi, *wn)
        }
        Design::Poles(p) => {
            if let Some(bad) = p.iter().find(|p| p.re >= 0.0) {
                return Err(GainsError::Unstable(bad.re, bad.im));
            }
            GpiGains::from_poles(model, p)
        }
    };
    if let Some(bad) = g.law(model).continuous_closed_loop_poles(model).iter().find(|p| p.re >= 0.0) {
        return Err(GainsError::Unstable(bad.re, bad.im));
    }
    Ok(g)
}

fn fmt_poles(poles: &[Complex<f64>]) -> String {
    poles.iter().map(|p| format!("{:.4}{:+.4}j", p.re, p.im)).collect::<Vec<_>>().join(", ")
}

/// The printout for one model and design at `rate_hz`.
pub(crate) fn describe(model: &JointModel, design: &Design, rate_hz: f64) -> Result<String, GainsError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(GainsError::NotPositive("rate_hz", rate_hz));
    }
    let g = gains(model, design)?;
    let law = g.law(model);
    let period = 1.0 / rate_hz;
    let discrete = TustinRealisation::new(law, period, 0.0).closed_loop_poles(model, period);
    if let Some(p) = discrete.iter().find(|p| p.norm() >= 1.0) {
        return Err(GainsError::UnstableDiscrete { rate_hz, re: p.re, im: p.im, abs: p.norm() });
    }
    let mut out = String::new();
    let _ = writeln!(out, "model: gamma0 = {}, gamma1 = {}, gamma2 = {}", model.gamma0, model.gamma1, model.gamma2);
    match design {
        Design::XiWn { xi, wn } => {
            let _ = writeln!(out, "design: (s^2 + 2 xi wn s + wn^2)^2 with xi = {xi}, wn = {wn} rad/s");
        }
        Design::Poles(p) => {
            let _ = writeln!(out, "design: poles {}", fmt_poles(p));
        }
    }
    let [k0, k1, k2, k3] = g.k;
    let _ = writeln!(out, "gains: k0 = {k0:.6}, k1 = {k1:.6}, k2 = {k2:.6}, k3 = {k3:.6}");
    let _ = writeln!(out, "  loop gain k2/gamma0 = {:.4e} % per rad", k2 / model.gamma0);
    let _ = writeln!(out, "closed-loop poles, s: {}", fmt_poles(&law.continuous_closed_loop_poles(model)));
    let _ = writeln!(out, "closed-loop poles, z at {rate_hz} Hz: {}", fmt_poles(&discrete));
    let _ = writeln!(out, "# paste into an experiment file:");
    let _ = writeln!(out, "controller = {{ kind = \"gpi\", k = [{k0}, {k1}, {k2}, {k3}] }}");
    Ok(out)
}

/// The gains and poles of every GPI joint of `plan` designed from ξ and ωn, each under its
/// case and joint, then the nominal input its trajectories ask for.
pub(crate) fn describe_plan(plan: &Plan) -> Result<String, String> {
    let mut out = String::new();
    for case in &plan.cases {
        for j in &case.joints {
            let ControllerLaw::Gpi { xi_wn: Some((xi, wn)), .. } = j.law else { continue };
            let text = describe(&j.model, &Design::XiWn { xi, wn }, 1.0 / case.period_s)
                .map_err(|e| format!("case {} {}: {e}", case.name, j.name.as_str()))?;
            let _ = writeln!(out, "case {} {}:", case.name, j.name.as_str());
            out.extend(text.lines().map(|l| format!("  {l}\n")));
        }
    }
    // A warning, not a failure: such a run is still safe, only saturated.
    out.push_str(&nominal_inputs(plan));
    Ok(out)
}

/// For every case and GPI joint of `plan`: the peak nominal input over its trajectory,
/// sampled at the loop rate, and a warning where it leaves the PWM limits.
pub(crate) fn nominal_inputs(plan: &Plan) -> String {
    let mut out = String::new();
    for case in &plan.cases {
        for j in &case.joints {
            if !matches!(j.law, ControllerLaw::Gpi { .. }) {
                continue;
            }
            let ff = Feedforward::new(&j.model);
            let (mut lo, mut hi) = ((f64::INFINITY, 0.0), (f64::NEG_INFINITY, 0.0));
            for k in 0..case.steps {
                let t = k as f64 * case.period_s;
                let u = ff.at(j.trajectory.at(t));
                if u < lo.0 {
                    lo = (u, t);
                }
                if u > hi.0 {
                    hi = (u, t);
                }
            }
            let (min, max) = (j.controller.pwm_min, j.controller.pwm_max);
            let _ = writeln!(
                out,
                "case {} {}: nominal input u_d from {:.2} % (t = {:.2} s) to {:.2} % (t = {:.2} s)",
                case.name,
                j.name.as_str(),
                lo.0,
                lo.1,
                hi.0,
                hi.1
            );
            if hi.0 > max || lo.0 < min {
                let _ = writeln!(
                    out,
                    "  warning: the trajectory asks for more than the actuator has (limits {min}..{max} %): it cannot be followed there, and the loop will saturate"
                );
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g1() -> JointModel {
        JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 }
    }

    #[test]
    fn spec_gains_and_poles_for_the_paper_s_design() {
        let text = describe(&g1(), &Design::XiWn { xi: 0.9, wn: 6.1 }, 100.0).unwrap();
        // docs/src/paper.md section 4: k0 = 1384.58, k1 = 816.168, k2 = 193.682, k3 = 21.90275; poles −5.49 ± 2.659j.
        assert!(text.contains("gains: k0 = 1384.584100, k1 = 816.167879, k2 = 193.682468, k3 = 21.902750"), "{text}");
        let k = gains(&g1(), &Design::XiWn { xi: 0.9, wn: 6.1 }).unwrap().k;
        for (got, spec) in k.iter().zip([1384.58, 816.168, 193.682, 21.90275]) {
            approx::assert_relative_eq!(*got, spec, max_relative = 1e-5);
        }
        assert!(
            text.contains("closed-loop poles, s: -5.4900-2.6589j, -5.4900+2.6589j, -5.4900-2.6589j, -5.4900+2.6589j"),
            "{text}"
        );
        // F/E: k0 = 11038.13, k1 = 3875.31, k2 = 542.672, k3 = 36.687; poles −9.225 ± 4.468j.
        let fe = JointModel { gamma0: 0.0003665, gamma1: 0.213, gamma2: 0.04079, min_rad: 0.1745, max_rad: 0.5585 };
        let k = gains(&fe, &Design::XiWn { xi: 0.9, wn: 10.25 }).unwrap().k;
        for (got, spec) in k.iter().zip([11038.13, 3875.31, 542.672, 36.687]) {
            approx::assert_relative_eq!(*got, spec, max_relative = 1e-5);
        }
        assert!(describe(&fe, &Design::XiWn { xi: 0.9, wn: 10.25 }, 100.0).unwrap().contains("-9.2250+4.4679j"));
    }

    #[test]
    fn poles_give_back_the_design_they_come_from() {
        let p = parse_poles("-5.49+2.6589j, -5.49+2.6589j").unwrap();
        let from_poles = gains(&g1(), &Design::Poles(p)).unwrap().k;
        let wn = 6.1f64;
        let exact = [Complex::new(-0.9 * wn, wn * (1.0f64 - 0.81).sqrt()); 2];
        let exact = [exact[0], exact[0].conj(), exact[1], exact[1].conj()];
        let design = gains(&g1(), &Design::Poles(exact)).unwrap().k;
        let xiwn = GpiGains::from_design(&g1(), 0.9, 6.1).k;
        for i in 0..4 {
            approx::assert_relative_eq!(design[i], xiwn[i], max_relative = 1e-12);
            approx::assert_relative_eq!(from_poles[i], xiwn[i], max_relative = 1e-3);
        }
    }

    #[test]
    fn unstable_and_impossible_inputs_are_errors() {
        let e = |d: Design| gains(&g1(), &d).unwrap_err().to_string();
        assert_eq!(e(Design::XiWn { xi: -0.9, wn: 6.1 }), "xi = -0.9: must be a finite number > 0");
        assert_eq!(e(Design::XiWn { xi: 0.9, wn: 0.0 }), "wn = 0: must be a finite number > 0");
        let right = parse_poles("1,-2,-3,-4").unwrap();
        assert_eq!(
            e(Design::Poles(right)),
            "the closed loop is unstable: pole 1.0000+0.0000j is not in the left half-plane"
        );
        let mut m = g1();
        m.gamma0 = 0.0;
        assert_eq!(
            gains(&m, &Design::XiWn { xi: 0.9, wn: 6.1 }).unwrap_err().to_string(),
            "gamma0 = 0: must be a finite number > 0"
        );
        assert_eq!(
            parse_poles("-1,-2").unwrap_err().to_string(),
            "--poles: 2 poles (a complex pole counts with its conjugate); the GPI loop has four"
        );
        assert!(parse_poles("-1,-2,x,-3").is_err());
        // Poles far too fast for the loop rate.
        let fast = describe(&g1(), &Design::XiWn { xi: 0.9, wn: 400.0 }, 100.0).unwrap_err().to_string();
        assert!(fast.starts_with("the discrete closed loop at 100 Hz is unstable"), "{fast}");
    }
}
