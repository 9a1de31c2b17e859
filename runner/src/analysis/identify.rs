//! Identifying a joint's plant from recorded PWM input and angle output, as the paper did
//! with MATLAB's `tfest`: `G(s) = γ0 / (s² + γ1 s + γ2)` (or `b0 / (s + a1)`), in continuous
//! time.
//!
//! Two stages, as tfest does it:
//! 1. **SRIVC** (simplified refined instrumental variables, continuous time), from the dsmc
//!    crate. Its instruments come from the noise-free output of the current model, so the
//!    estimate stays unbiased with noise on the output, where plain equation-error least
//!    squares (the same method with no IV iterations) is biased.
//! 2. **Output error**: Levenberg–Marquardt on the simulated output over the parameters and
//!    the initial state (angle and velocity). SRIVC assumes the system starts at rest; a
//!    record of the rig starts wherever the arm was, and this stage fits that start instead
//!    of mistaking its transient for dynamics. It was written here because dsmc's
//!    output-error method is for discrete-time models.
//!
//! The model is simulated exactly for an input held over each sample (zero-order hold), the
//! way the runner applies it.

use nalgebra::{DMatrix, DVector, Matrix3};

/// A model of one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Model {
    /// `γ0 / (s² + γ1 s + γ2)`.
    Second { gamma0: f64, gamma1: f64, gamma2: f64 },
    /// `b0 / (s + a1)`.
    First { b0: f64, a1: f64 },
}

impl Model {
    fn params(&self) -> Vec<f64> {
        match *self {
            Model::Second { gamma0, gamma1, gamma2 } => vec![gamma0, gamma1, gamma2],
            Model::First { b0, a1 } => vec![b0, a1],
        }
    }

    fn with_params(&self, p: &[f64]) -> Model {
        match self {
            Model::Second { .. } => Model::Second { gamma0: p[0], gamma1: p[1], gamma2: p[2] },
            Model::First { .. } => Model::First { b0: p[0], a1: p[1] },
        }
    }

    fn order(&self) -> usize {
        match self {
            Model::Second { .. } => 2,
            Model::First { .. } => 1,
        }
    }

    /// Steady-state angle per percent of PWM.
    pub fn dc_gain(&self) -> f64 {
        match *self {
            Model::Second { gamma0, gamma2, .. } => gamma0 / gamma2,
            Model::First { b0, a1 } => b0 / a1,
        }
    }

    /// Whether every pole is in the open left half-plane.
    pub fn is_stable(&self) -> bool {
        match *self {
            Model::Second { gamma1, gamma2, .. } => gamma1 > 0.0 && gamma2 > 0.0,
            Model::First { a1, .. } => a1 > 0.0,
        }
    }

    /// The output for input `u` (held over each sample of `ts`) from initial state `x0`
    /// (angle, and for the second order velocity).
    pub fn simulate(&self, u: &[f64], ts: f64, x0: [f64; 2]) -> Vec<f64> {
        // exp([[A, B], [0, 0]] ts) = [[Φ, Γ], [0, 1]]: the exact ZOH discretisation.
        let (a, b) = match *self {
            Model::Second { gamma0, gamma1, gamma2 } => {
                (nalgebra::Matrix2::new(0.0, 1.0, -gamma2, -gamma1), nalgebra::Vector2::new(0.0, gamma0))
            }
            Model::First { b0, a1 } => (nalgebra::Matrix2::new(-a1, 0.0, 0.0, 0.0), nalgebra::Vector2::new(b0, 0.0)),
        };
        let mut m = Matrix3::zeros();
        m.fixed_view_mut::<2, 2>(0, 0).copy_from(&a);
        m.fixed_view_mut::<2, 1>(0, 2).copy_from(&b);
        let e = (m * ts).exp();
        let (phi, gamma) = (e.fixed_view::<2, 2>(0, 0).into_owned(), e.fixed_view::<2, 1>(0, 2).into_owned());
        let mut x = nalgebra::Vector2::new(x0[0], if self.order() == 2 { x0[1] } else { 0.0 });
        u.iter()
            .map(|&uk| {
                let y = x[0];
                x = phi * x + gamma * uk;
                y
            })
            .collect()
    }
}

/// What was fitted, and how well.
#[derive(Clone, Debug)]
pub struct Fit {
    pub model: Model,
    /// Estimated initial state (angle and velocity) of the model's own output, without the
    /// offset.
    pub initial: [f64; 2],
    /// A constant on the output, in rad: `-offset_rad / dc_gain` percent of input are lost to
    /// a load.
    pub offset_rad: f64,
    /// 100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖) of the simulated output ŷ, as MATLAB's `compare`.
    pub fit_percent: f64,
    pub residuals: Residuals,
    /// The SRIVC estimate the output-error stage started from, and its iterations.
    pub srivc: Model,
    pub srivc_iterations: usize,
    pub oe_iterations: usize,
}

/// Residual checks on e = y − ŷ, at lags 1..=`lags`: its normalised autocorrelation (white
/// residuals: the model explains the dynamics) and its cross-correlation with the input (no
/// input left unexplained), each against the 99 % band ±2.58/√N of a white sequence.
#[derive(Clone, Debug)]
pub struct Residuals {
    pub lags: usize,
    pub band: f64,
    pub max_autocorrelation: f64,
    pub max_cross_correlation: f64,
    pub rms: f64,
}

impl Residuals {
    fn of(e: &[f64], u: &[f64], lags: usize) -> Residuals {
        let n = e.len();
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        let (me, mu) = (mean(e), mean(u));
        let e: Vec<f64> = e.iter().map(|x| x - me).collect();
        let u: Vec<f64> = u.iter().map(|x| x - mu).collect();
        let dot = |a: &[f64], b: &[f64], lag: usize| a[lag..].iter().zip(b).map(|(x, y)| x * y).sum::<f64>() / n as f64;
        let (ree, ruu) = (dot(&e, &e, 0), dot(&u, &u, 0));
        let auto = (1..=lags).map(|l| (dot(&e, &e, l) / ree).abs()).fold(0.0, f64::max);
        // e now against u earlier: what of the input the model did not explain.
        let cross = (0..=lags).map(|l| (dot(&e, &u, l) / (ree * ruu).sqrt()).abs()).fold(0.0, f64::max);
        Residuals {
            lags,
            band: 2.58 / (n as f64).sqrt(),
            max_autocorrelation: auto,
            max_cross_correlation: cross,
            rms: ree.sqrt(),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IdentifyError {
    #[error("{0} samples: too few to identify {1} parameters and the initial state")]
    TooFew(usize, usize),
    #[error("the input does not vary: a constant input cannot reveal the dynamics")]
    ConstantInput,
    #[error("SRIVC failed: {0}")]
    Srivc(String),
    #[error("the fit diverged (non-finite parameters)")]
    Diverged,
}

/// MATLAB's fit percent of `y_hat` against `y`.
pub fn fit_percent(y: &[f64], y_hat: &[f64]) -> f64 {
    let mean = y.iter().sum::<f64>() / y.len() as f64;
    let num = y.iter().zip(y_hat).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
    let den = y.iter().map(|a| (a - mean).powi(2)).sum::<f64>().sqrt();
    100.0 * (1.0 - num / den)
}

/// Which method, for the comparison the tests make.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Continuous-time equation-error least squares through a state-variable filter: SRIVC's
    /// own first step, with no IV iterations. Biased with output noise.
    EquationError,
    /// SRIVC alone, no output-error refinement: for data that starts at rest.
    Srivc,
}

/// A model of `order` (1 or 2) from `u`, `y` sampled every `ts`, by `method`, from rest.
pub fn estimate(u: &[f64], y: &[f64], ts: f64, order: usize, method: Method) -> Result<(Model, usize), IdentifyError> {
    use dsmc::system_identification::iv::srivc::{Initialization, SrivcOptions, identify};
    let opts = SrivcOptions {
        max_iterations: if method == Method::EquationError { 0 } else { 50 },
        tolerance: 1e-10,
        ..SrivcOptions::default()
    };
    // The state-variable filter's pole, a little above the band the data excites: the
    // Nyquist rate's small fraction, which suits the slow pneumatic joints (0.2–0.6 rad/s).
    let lambda = (0.1 * std::f64::consts::PI / ts).min(2.0);
    let r = identify(u, y, ts, order, 0, &Initialization::StateVariableFilter(lambda), &opts)
        .map_err(|e| IdentifyError::Srivc(e.to_string()))?;
    let p = r.parameter.as_slice();
    let model = match order {
        2 => Model::Second { gamma0: p[2], gamma1: p[0], gamma2: p[1] },
        _ => Model::First { b0: p[1], a1: p[0] },
    };
    Ok((model, r.iterations))
}

/// Fit `order` (1 or 2) to `u`, `y` sampled every `ts`: SRIVC, then output error with the
/// initial state.
pub fn identify(u: &[f64], y: &[f64], ts: f64, order: usize) -> Result<Fit, IdentifyError> {
    let n_params = order + 1 + order + 1;
    if u.len() < 10 * n_params {
        return Err(IdentifyError::TooFew(u.len(), order + 1));
    }
    if u.iter().all(|&x| x == u[0]) {
        return Err(IdentifyError::ConstantInput);
    }
    // SRIVC from rest: the offset of a record that does not start at zero comes out as a
    // wrong start, which the output-error stage corrects.
    let y0 = y[0];
    let (srivc, srivc_iterations) = estimate(u, y, ts, order, Method::Srivc)?;
    let start = if srivc.is_stable() && srivc.params().iter().all(|p| p.is_finite()) {
        srivc
    } else {
        let (ee, _) = estimate(u, y, ts, order, Method::EquationError)?;
        ee
    };
    // Output error over [model parameters, initial angle, (initial velocity), offset]. The
    // offset is a constant on the output: what a constant load on the input (the forearm's
    // weight against F/E) comes to once its start is in the initial state.
    let mut p: Vec<f64> = start.params();
    p.push(y0);
    if order == 2 {
        p.push(0.0);
    }
    p.push(0.0);
    let offset_at = p.len() - 1;
    let simulate = |p: &[f64]| {
        let model = start.with_params(&p[..order + 1]);
        let x0 = [p[order + 1], if order == 2 { p[order + 2] } else { 0.0 }];
        let c = p[offset_at];
        let mut y = model.simulate(u, ts, x0);
        y.iter_mut().for_each(|v| *v += c);
        y
    };
    let cost = |p: &[f64]| simulate(p).iter().zip(y).map(|(a, b)| (b - a).powi(2)).sum::<f64>();
    let mut current = cost(&p);
    let mut lambda = 1e-3;
    let mut oe_iterations = 0;
    for _ in 0..200 {
        oe_iterations += 1;
        let base = simulate(&p);
        let r = DVector::from_iterator(y.len(), y.iter().zip(&base).map(|(a, b)| a - b));
        // Jacobian of the simulated output by central differences, each step relative to
        // its parameter (they span five orders of magnitude).
        let mut j = DMatrix::zeros(y.len(), p.len());
        for (i, pi) in p.iter().enumerate() {
            let h = 1e-6 * pi.abs().max(1e-6);
            let mut up = p.clone();
            up[i] += h;
            let mut down = p.clone();
            down[i] -= h;
            let (a, b) = (simulate(&up), simulate(&down));
            for k in 0..y.len() {
                j[(k, i)] = (a[k] - b[k]) / (2.0 * h);
            }
        }
        let jtj = j.transpose() * &j;
        let jtr = j.transpose() * &r;
        let mut improved = false;
        for _ in 0..20 {
            let mut damped = jtj.clone();
            for d in 0..p.len() {
                damped[(d, d)] += lambda * jtj[(d, d)].max(1e-300);
            }
            let Some(step) = damped.lu().solve(&jtr) else {
                lambda *= 10.0;
                continue;
            };
            let next: Vec<f64> = p.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            let c = cost(&next);
            if c.is_finite() && c < current {
                let done = (current - c) <= 1e-14 * current;
                p = next;
                current = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    if !p.iter().all(|x| x.is_finite()) {
        return Err(IdentifyError::Diverged);
    }
    let model = start.with_params(&p[..order + 1]);
    let initial = [p[order + 1], if order == 2 { p[order + 2] } else { 0.0 }];
    let offset_rad = p[offset_at];
    let y_hat = simulate(&p);
    let e: Vec<f64> = y.iter().zip(&y_hat).map(|(a, b)| a - b).collect();
    Ok(Fit {
        model,
        initial,
        offset_rad,
        fit_percent: fit_percent(y, &y_hat),
        residuals: Residuals::of(&e, u, 25),
        srivc,
        srivc_iterations,
        oe_iterations,
    })
}

/// `n` samples of the open-loop input the runner's `open_loop` controller applies: a
/// maximum-length PRBS (`control::Prbs`), `low` or `high`, each bit held `hold` samples.
pub fn prbs(n: usize, hold: usize, low: f64, high: f64) -> Vec<f64> {
    (0..n).map(|k| if crate::experiment::control::Prbs::bit(k / hold.max(1)) { high } else { low }).collect()
}

/// A record to identify from: the input and the output, sampled every `ts`.
#[derive(Clone, Debug)]
pub struct Record {
    pub u: Vec<f64>,
    pub y: Vec<f64>,
    pub ts: f64,
    /// The joint, where the record says.
    pub joint: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Read(#[from] crate::storage::ReadError),
    #[error("{path}:{line}: {what}")]
    Csv { path: String, line: usize, what: String },
    #[error("{0}")]
    Log(#[from] crate::records::logs::LogError),
    #[error("{path}: {what}")]
    Content { path: String, what: String },
}

impl Record {
    /// A CSV with a header naming `time_s`, `u_percent` and `angle_rad` (any order, other
    /// columns ignored); `#` lines are comments.
    pub fn from_csv(path: &std::path::Path) -> Result<Record, RecordError> {
        let shown = path.display().to_string();
        let text = crate::storage::read_text(path, crate::storage::Limit::Csv)?;
        let err = |line: usize, what: String| RecordError::Csv { path: shown.clone(), line, what };
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
        let (hl, header) =
            lines.next().ok_or_else(|| err(1, "empty: expected a header time_s,u_percent,angle_rad".into()))?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let col = |name: &str| {
            names.iter().position(|n| *n == name).ok_or_else(|| {
                err(hl + 1, format!("the header has no `{name}` column; expected time_s, u_percent and angle_rad"))
            })
        };
        let (t, u, y) = (col("time_s")?, col("u_percent")?, col("angle_rad")?);
        let (mut time, mut us, mut ys) = (Vec::new(), Vec::new(), Vec::new());
        for (i, line) in lines {
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            let get = |c: usize, name: &str| -> Result<f64, RecordError> {
                let v = f.get(c).ok_or_else(|| err(i + 1, format!("no `{name}` value")))?;
                v.parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| err(i + 1, format!("{name} = {v:?}: expected a finite number")))
            };
            time.push(get(t, "time_s")?);
            us.push(get(u, "u_percent")?);
            ys.push(get(y, "angle_rad")?);
        }
        let ts = uniform_step(&time).map_err(|what| RecordError::Content { path: shown, what })?;
        Ok(Record { u: us, y: ys, ts, joint: None })
    }

    /// A trial's MCAP: each cycle's `command_percent` (`/softtrack/cycle`) and measured angle
    /// (`/joint_states`).
    /// `joint` may be left out when the log drives one joint.
    pub fn from_mcap(path: &std::path::Path, joint: Option<&str>) -> Result<Record, RecordError> {
        let shown = path.display().to_string();
        let log = crate::records::logs::read(path)?;
        let content = |what: String| RecordError::Content { path: shown.clone(), what };
        let j = match joint {
            Some(key) => log
                .joints
                .iter()
                .position(|k| k == key)
                .ok_or_else(|| content(format!("no joint {key}; the log drives {}", log.joints.join(", "))))?,
            None if log.joints.len() == 1 => 0,
            None => {
                return Err(content(format!("the log drives {}: say which with --joint", log.joints.join(" and "))));
            }
        };
        let n = log.joints.len();
        let cycles: Vec<_> = log.trace.cycles.iter().skip(j).step_by(n).collect();
        let ts = uniform_step(&log.trace.time_s).map_err(content)?;
        Ok(Record {
            u: cycles.iter().map(|c| c.output.u).collect(),
            y: cycles.iter().map(|c| c.measured).collect(),
            ts,
            joint: Some(log.joints[j].clone()),
        })
    }
}

/// The sampling step of `time`, which must be uniform to 1 %.
fn uniform_step(time: &[f64]) -> Result<f64, String> {
    if time.len() < 2 {
        return Err(format!("{} samples: too few", time.len()));
    }
    let ts = (time[time.len() - 1] - time[0]) / (time.len() - 1) as f64;
    if !(ts > 0.0) {
        return Err("time_s does not increase".into());
    }
    if let Some(k) = time.windows(2).position(|w| ((w[1] - w[0]) - ts).abs() > 0.01 * ts) {
        return Err(format!(
            "samples are not evenly spaced: {} s between samples {} and {}, against {ts} s on average (resample the record first)",
            time[k + 1] - time[k],
            k + 1,
            k + 2
        ));
    }
    Ok(ts)
}

/// The printout of a fit, ending with the TOML to paste.
pub fn describe(source: &str, joint: &str, record: &Record, fit: &Fit) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let order = fit.model.order();
    let _ = writeln!(
        out,
        "identify {source} (joint {joint}): {} samples at {:.6} s, {} order",
        record.u.len(),
        record.ts,
        if order == 2 { "second" } else { "first" }
    );
    let params = |m: &Model| match *m {
        Model::Second { gamma0, gamma1, gamma2 } => {
            format!("gamma0 = {gamma0:.6e}, gamma1 = {gamma1:.6}, gamma2 = {gamma2:.6}")
        }
        Model::First { b0, a1 } => format!("b0 = {b0:.6e}, a1 = {a1:.6}"),
    };
    let _ = writeln!(out, "  SRIVC ({} iterations): {}", fit.srivc_iterations, params(&fit.srivc));
    let _ = writeln!(
        out,
        "  output error ({} iterations): {}; starting at {:.4} rad, {:.4} rad/s",
        fit.oe_iterations,
        params(&fit.model),
        fit.initial[0] + fit.offset_rad,
        fit.initial[1]
    );
    let _ = writeln!(
        out,
        "  offset {:.4} rad on the output: a constant load of {:.2} % PWM on the input",
        fit.offset_rad,
        -fit.offset_rad / fit.model.dc_gain()
    );
    let _ = writeln!(out, "  fit {:.2} % (100 (1 - |y - y_sim| / |y - mean y|), as MATLAB's compare)", fit.fit_percent);
    let _ = writeln!(out, "  DC gain {:.5} rad per % PWM", fit.model.dc_gain());
    let r = &fit.residuals;
    let spread = {
        let m = record.y.iter().sum::<f64>() / record.y.len() as f64;
        (record.y.iter().map(|y| (y - m).powi(2)).sum::<f64>() / record.y.len() as f64).sqrt()
    };
    if r.rms <= 1e-9 * spread {
        // Correlations of rounding errors say nothing.
        let _ = writeln!(
            out,
            "  residuals: none to speak of (rms {:.1e} rad): the model reproduces the record exactly",
            r.rms
        );
    } else {
        let verdict = |x: f64| if x <= r.band { "within" } else { "OUTSIDE" };
        let _ = writeln!(
            out,
            "  residuals: rms {:.3} mrad; autocorrelation at lags 1..{} at most {:.3}, {} the 99 % band ±{:.3}; \
             cross-correlation with the input at most {:.3}, {} it",
            r.rms * 1e3,
            r.lags,
            r.max_autocorrelation,
            verdict(r.max_autocorrelation),
            r.band,
            r.max_cross_correlation,
            verdict(r.max_cross_correlation)
        );
        if r.max_autocorrelation > r.band {
            let _ = writeln!(
                out,
                "  note: the residuals are not white: dynamics, disturbances or feedback the model does not explain \
                 (a closed-loop record, for one: identify from an open-loop one)"
            );
        }
    }
    if !fit.model.is_stable() {
        let _ = writeln!(out, "  warning: the model is unstable; the GPI design assumes a stable plant");
    }
    match fit.model {
        Model::Second { gamma0, gamma1, gamma2 } => {
            let _ = writeln!(out, "# paste into an experiment file (fit {:.1} %):", fit.fit_percent);
            let _ =
                writeln!(out, "[joints.{joint}]\ngamma0 = {gamma0:.6e}\ngamma1 = {gamma1:.6}\ngamma2 = {gamma2:.6}");
        }
        Model::First { b0, a1 } => {
            let _ = writeln!(
                out,
                "# the runner's model is second order; this first-order fit, b0 / (s + a1), is for comparison:\n# b0 = {b0:.6e}, a1 = {a1:.6}"
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// docs/src/paper.md section 3.
    const G1: Model = Model::Second { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044 };
    const G2: Model = Model::Second { gamma0: 0.0003665, gamma1: 0.213, gamma2: 0.04079 };
    /// As the paper identified: 700 samples at 0.065 s.
    const N: usize = 700;
    const TS: f64 = 0.065;
    /// Output noise SDs in rad: 0.1, 1, 10 and 50 mrad against an output swing of about 0.5 rad.
    const NOISE_LEVELS: [f64; 4] = [1e-4, 1e-3, 1e-2, 5e-2];

    /// The noise-free response to a PRBS between 20 % and 60 % PWM (bits of 1.3 s), from
    /// rest, and the same with white noise of SD `noise_rad` on the output.
    fn data(g: Model, noise_rad: f64, seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let u = prbs(N, 20, 20.0, 60.0);
        let clean = g.simulate(&u, TS, [0.0, 0.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let normal = Normal::new(0.0, noise_rad).unwrap();
        let noisy = clean.iter().map(|y| y + normal.sample(&mut rng)).collect();
        (u, clean, noisy)
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    fn errors(m: Model, truth: Model) -> [f64; 3] {
        let (p, t) = (m.params(), truth.params());
        [rel(p[0], t[0]), rel(p[1], t[1]), rel(p[2], t[2])]
    }

    #[test]
    fn prbs_is_maximum_length() {
        let bits = prbs(511 * 2, 1, 0.0, 1.0);
        assert_eq!(bits[..511], bits[511..]);
        // A maximal sequence of 9 bits has 256 ones and 255 zeros per period.
        assert_eq!(bits[..511].iter().filter(|&&b| b == 1.0).count(), 256);
    }

    #[test]
    fn the_exact_simulation_has_the_model_s_dc_gain() {
        let y = G1.simulate(&vec![50.0; 20_000], 0.065, [0.0, 0.0]);
        approx::assert_relative_eq!(y[y.len() - 1], 50.0 * G1.dc_gain(), max_relative = 1e-6);
    }

    /// Tolerances at low noise (SD 0.1 mrad, about 0.05 % of the output's swing): every γ
    /// within 1 %, fit above 99 %.
    #[test]
    fn identify_recovers_g1_and_g2_at_low_noise() {
        for (name, g) in [("G1", G1), ("G2", G2)] {
            for seed in 1..=3 {
                let (u, _, y) = data(g, 1e-4, seed);
                let fit = identify(&u, &y, TS, 2).unwrap();
                let e = errors(fit.model, g);
                assert!(e.iter().all(|&x| x < 0.01), "{name} seed {seed}: {:?} vs {g:?}: {e:?}", fit.model);
                assert!(fit.fit_percent > 99.0, "{name}: fit {}", fit.fit_percent);
                assert!(fit.residuals.max_autocorrelation < 3.0 * fit.residuals.band, "{:?}", fit.residuals);
            }
        }
    }

    /// At several noise levels the fit percent falls as the noise rises, and stays close to
    /// the best any model can do (that of the true model against the noisy data).
    #[test]
    fn fit_percent_tracks_the_noise_level() {
        let mut last = 100.0;
        for noise in NOISE_LEVELS {
            let (u, clean, y) = data(G1, noise, 7);
            let fit = identify(&u, &y, TS, 2).unwrap();
            let best = fit_percent(&y, &clean);
            assert!(fit.fit_percent < last, "noise {noise}: {} after {last}", fit.fit_percent);
            assert!(
                (fit.fit_percent - best).abs() < 1.0,
                "noise {noise}: fit {} but the truth fits {best}",
                fit.fit_percent
            );
            last = fit.fit_percent;
        }
    }

    /// At the highest noise level (SD 50 mrad: the true model fits the noisy record by about
    /// 85 %, near the paper's 89 % and 91 %), over ten noise draws: equation-error least
    /// squares is biased (its mean γ1, the damping, is off by a third, far beyond its spread),
    /// SRIVC is not (its mean error is within its own spread).
    #[test]
    fn equation_error_is_biased_at_high_noise_where_srivc_is_not() {
        let noise = NOISE_LEVELS[NOISE_LEVELS.len() - 1];
        let (mut ee, mut iv, mut full) = (Vec::new(), Vec::new(), Vec::new());
        for seed in 0..10 {
            let (u, _, y) = data(G1, noise, 100 + seed);
            let gamma1 = |m: Model| m.params()[1];
            ee.push(gamma1(estimate(&u, &y, TS, 2, Method::EquationError).unwrap().0));
            iv.push(gamma1(estimate(&u, &y, TS, 2, Method::Srivc).unwrap().0));
            full.push(gamma1(identify(&u, &y, TS, 2).unwrap().model));
        }
        let stats = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
            (m, sd / (v.len() as f64).sqrt())
        };
        let truth = G1.params()[1];
        let ((ee_mean, ee_se), (iv_mean, iv_se), (full_mean, full_se)) = (stats(&ee), stats(&iv), stats(&full));
        // Bias beyond 4 standard errors and beyond 20 % of γ1 for least squares...
        assert!((ee_mean - truth).abs() > 4.0 * ee_se && rel(ee_mean, truth) > 0.2, "EE {ee_mean} ± {ee_se}");
        // ...and within 3 standard errors for SRIVC.
        assert!((iv_mean - truth).abs() < 3.0 * iv_se.max(1e-4 * truth), "SRIVC {iv_mean} ± {iv_se}, truth {truth}");
        // ...and for what `identify` reports, SRIVC refined by output error.
        assert!((full_mean - truth).abs() < 3.0 * full_se.max(1e-4 * truth), "identify {full_mean} ± {full_se}");
    }

    #[test]
    fn a_record_that_does_not_start_at_rest_is_fitted_with_its_start() {
        // The rig's arm at 0.2 rad and moving when the record starts.
        let u = prbs(N, 20, 20.0, 60.0);
        let y = G2.simulate(&u, TS, [0.2, 0.05]);
        let fit = identify(&u, &y, TS, 2).unwrap();
        let e = errors(fit.model, G2);
        assert!(e.iter().all(|&x| x < 1e-3), "{:?}: {e:?}", fit.model);
        approx::assert_relative_eq!(fit.initial[0] + fit.offset_rad, 0.2, max_relative = 1e-3);
        approx::assert_relative_eq!(fit.initial[1], 0.05, max_relative = 1e-2);
        assert!(fit.fit_percent > 99.9);
    }

    #[test]
    fn a_first_order_model_is_fitted_too() {
        let g = Model::First { b0: 0.02, a1: 0.5 };
        let u = prbs(N, 10, 10.0, 50.0);
        let y = g.simulate(&u, TS, [0.1, 0.0]);
        let fit = identify(&u, &y, TS, 1).unwrap();
        let p = fit.model.params();
        assert!(rel(p[0], 0.02) < 1e-4 && rel(p[1], 0.5) < 1e-4, "{:?}", fit.model);
    }

    #[test]
    fn a_constant_input_is_an_error() {
        assert_eq!(identify(&[30.0; 700], &[0.3; 700], TS, 2).unwrap_err(), IdentifyError::ConstantInput);
    }
}
