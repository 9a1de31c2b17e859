//! An example plugin: the built-in plant model with a different actuator. Each actuator's
//! pressure follows its pump's PWM through a first-order lag, as a bellow that takes time to
//! fill would; with no lag it is the built-in plant exactly, bit for bit, which the host's
//! tests use to check the ABI end to end.
//!
//! `backend.config` keys:
//! - `preset`: "mannequin" (default) or "linear", the built-in plant's parameters;
//! - `actuator_lag_s`: the lag's time constant in s (default 0);
//! - `fail`: `{ at = "create" | "reset" | "read" | "write", after = N, panic = false }`, to make
//!   the N-th such call (counted over the instance's life) fail or panic: fault injection for
//!   the host's tests and for anyone checking their runner against a misbehaving plugin;
//! - `trace`: a file to which each instance appends a line per reset, safe stop and injected
//!   fault, each ending with the trial's seed, so a test can see what the host asked of it.

use serde::Deserialize;
use softtrack_api::{Backend, BackendError, Command, Sample};
use softtrack_plant::{Plant, PlantParams, Preset};
use softtrack_plugin::{CreateRequest, Plugin, export_backend};

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Config {
    #[serde(default)]
    preset: Option<String>,
    #[serde(default)]
    actuator_lag_s: f64,
    fail: Option<Fail>,
    trace: Option<std::path::PathBuf>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "lowercase")]
enum Call {
    Create,
    Reset,
    Read,
    Write,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Fail {
    at: Call,
    #[serde(default)]
    after: u64,
    #[serde(default)]
    panic: bool,
}

pub struct LaggedPlant {
    plant: Plant,
    /// Per period, the share of the gap between PWM and pressure that closes: 1 − e^(−T/τ).
    alpha: f64,
    pressure: Command,
    fail: Option<Fail>,
    calls: u64,
    trace: Option<std::path::PathBuf>,
    /// The trial's seed, which tells apart trials that run at the same time in the trace.
    seed: u64,
}

impl LaggedPlant {
    fn trace(&self, line: &str) {
        if let Some(path) = &self.trace {
            use std::io::Write;
            let file = std::fs::OpenOptions::new().create(true).append(true).open(path);
            // One write per line: trials running at once append to the same file. A trace
            // that cannot be written must not change what the backend does.
            let _ = file.and_then(|mut f| f.write_all(format!("{line} {}\n", self.seed).as_bytes()));
        }
    }

    fn maybe_fail(&mut self, call: Call) -> Result<(), BackendError> {
        let Some(f) = self.fail.filter(|f| f.at == call) else { return Ok(()) };
        self.calls += 1;
        if self.calls > f.after {
            self.trace(&format!("{} {call:?}", if f.panic { "panic" } else { "fail" }));
            if f.panic {
                panic!("injected panic in {call:?} call {}", self.calls);
            }
            let message = format!("injected failure in {call:?} call {}", self.calls);
            return Err(match call {
                Call::Read => BackendError::Sensor(message),
                Call::Write => BackendError::Actuator(message),
                Call::Create | Call::Reset => BackendError::NotReady(message),
            });
        }
        Ok(())
    }
}

impl Plugin for LaggedPlant {
    fn create(request: &CreateRequest<'_>) -> Result<Self, String> {
        let config: Config = toml::from_str(request.config).map_err(|e| format!("backend.config: {e}"))?;
        let preset = match config.preset.as_deref().unwrap_or("mannequin") {
            "mannequin" => Preset::Mannequin,
            "linear" => Preset::Linear,
            other => return Err(format!("backend.config.preset = {other:?}: expected \"mannequin\" or \"linear\"")),
        };
        if !(config.actuator_lag_s.is_finite() && config.actuator_lag_s >= 0.0) {
            return Err(format!("backend.config.actuator_lag_s = {}: expected seconds >= 0", config.actuator_lag_s));
        }
        if let Some(f) = config.fail.filter(|f| f.at == Call::Create) {
            if f.panic {
                panic!("injected panic in create");
            }
            return Err("injected failure in create".into());
        }
        let joints = &request.joints;
        softtrack_plant::check_joints(preset, &PlantParams::preset(preset, joints), joints)
            .map_err(|(_, why)| format!("backend.config.preset: {why}"))?;
        let alpha =
            if config.actuator_lag_s == 0.0 { 1.0 } else { 1.0 - (-request.period_s / config.actuator_lag_s).exp() };
        Ok(LaggedPlant {
            plant: Plant::new(PlantParams::preset(preset, joints), joints, request.period_s),
            alpha,
            pressure: Command::safe(joints.len()),
            fail: config.fail,
            calls: 0,
            trace: config.trace,
            seed: 0,
        })
    }
}

impl Backend for LaggedPlant {
    fn reset(&mut self, initial_angle: &[f64], seed: u64) -> Result<(), BackendError> {
        self.seed = seed;
        self.trace("reset");
        self.maybe_fail(Call::Reset)?;
        self.pressure.pwm_percent.fill(0.0);
        self.plant.reset(initial_angle, seed)
    }

    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        self.maybe_fail(Call::Read)?;
        self.plant.read(sample)
    }

    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        self.maybe_fail(Call::Write)?;
        for (p, &u) in self.pressure.pwm_percent.iter_mut().zip(&command.pwm_percent) {
            // With alpha = 1 this is `*p = u` exactly, so no lag is the built-in plant.
            *p = if self.alpha == 1.0 { u } else { *p + self.alpha * (u - *p) };
        }
        self.plant.write(&self.pressure)
    }

    fn safe_stop(&mut self) -> Result<(), BackendError> {
        self.trace("safe_stop");
        self.pressure.pwm_percent.fill(0.0);
        self.plant.safe_stop()
    }
}

export_backend!(LaggedPlant);

#[cfg(test)]
mod tests {
    use super::*;
    use softtrack_api::JointSpec;
    use softtrack_plugin::abi;

    const G: [abi::JointModel; 2] = [
        abi::JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 },
        abi::JointModel { gamma0: 0.0003665, gamma1: 0.213, gamma2: 0.04079, min_rad: 0.1745, max_rad: 0.5585 },
    ];

    fn shoulder() -> Vec<JointSpec> {
        G.iter().zip(softtrack_api::SHOULDER).map(|(m, name)| JointSpec { name: name.into(), model: *m }).collect()
    }

    fn request(config: &str) -> CreateRequest<'_> {
        CreateRequest { period_s: 0.01, joints: shoulder(), config }
    }

    /// Drive both with the same commands; the angles they report after each step.
    fn angles(b: &mut dyn Backend) -> Vec<[f64; 2]> {
        b.reset(&[0.2, 0.2], 7).unwrap();
        let mut s = Sample::new(2);
        (0..500)
            .map(|k| {
                b.read(&mut s).unwrap();
                b.write(&Command { pwm_percent: vec![60.0 * f64::from(k % 3 != 0), 40.0] }).unwrap();
                [s.joints[0].angle, s.joints[1].angle]
            })
            .collect()
    }

    #[test]
    fn without_lag_it_is_the_builtin_plant_bit_for_bit_and_with_lag_it_is_slower() {
        let joints = shoulder();
        let mut builtin = Plant::new(PlantParams::preset(Preset::Mannequin, &joints), &joints, 0.01);
        let mut plugin = LaggedPlant::create(&request("")).unwrap();
        assert_eq!(angles(&mut plugin), angles(&mut builtin));
        let mut lagged = LaggedPlant::create(&request("actuator_lag_s = 0.5")).unwrap();
        let (fast, slow) = (angles(&mut builtin), angles(&mut lagged));
        // The pressure lags the pump, so the arm rises later.
        assert!(slow[100][0] < fast[100][0], "{:?} vs {:?}", slow[100], fast[100]);
    }

    #[test]
    fn a_bad_config_is_refused_with_its_key() {
        let err = LaggedPlant::create(&request("actuator_lag_s = -1.0")).err().unwrap();
        assert!(err.contains("backend.config.actuator_lag_s"), "{err}");
        let err = LaggedPlant::create(&request("stiffness = 2")).err().unwrap();
        assert!(err.contains("unknown field `stiffness`"), "{err}");
        // The mannequin is the shoulder; the linear plant takes any joints.
        let knee = vec![JointSpec { name: "knee".into(), model: G[0] }];
        let err = LaggedPlant::create(&CreateRequest { joints: knee.clone(), ..request("") }).err().unwrap();
        assert!(err.starts_with("backend.config.preset: "), "{err}");
        LaggedPlant::create(&CreateRequest { joints: knee, ..request("preset = \"linear\"") }).unwrap();
    }
}
