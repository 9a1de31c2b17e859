//! From a merged TOML table to a [`Case`]: shape first (serde, unknown and missing keys,
//! types), then every range and cross-check, each error naming its key and origin.

use std::path::Path;

use softtrack_api::{JointModel, JointSpec};
use softtrack_plant::{PlantParams, Preset};
use toml::{Table, Value};

use super::raw::*;
use super::source::Sources;
use super::{BackendPlan, Case, CaseCommon, ConfigError, ControllerLaw, JointPlan, Ros2Settings, Window};
use crate::experiment::control::{Feedforward, GpiGains, JointController, PidGains, TustinRealisation};
use crate::experiment::trajectory::{Harmonic, OutOfRange, Quintic, Recorded, Shape, TopicReference, Trajectory};

/// Validation context: the merged table (to show values), where each key came from, and
/// what earlier cases of the plan already worked out.
struct Ctx<'a> {
    table: &'a Table,
    sources: &'a Sources,
    memo: &'a Memo,
}

/// The costly checks of a case that its plan's other cases share: a sweep's points mostly
/// differ in a gain or two, so each trajectory (on its loop) is scanned for excursions once,
/// each controller's closed-loop poles are found once, and each plant's parameters are made
/// once and shared by the cases that have them, rather than once a point. Keys are the bits
/// of what a trajectory's scan and a controller's poles are computed from, and what a
/// plant's parameters are made from ([`PlantKey`]): no `f64` is spelt out for them.
#[derive(Default)]
pub(super) struct Memo {
    // Behind locks: a sweep's points are validated on every core.
    excursions: std::sync::Mutex<std::collections::HashMap<[u64; 9], Option<(f64, f64)>>>,
    poles: std::sync::Mutex<std::collections::HashMap<[u64; 8], Vec<nalgebra::Complex<f64>>>>,
    plants: std::sync::Mutex<std::collections::HashMap<PlantKey, std::sync::Arc<PlantParams>>>,
}

/// What a plant's parameters are made from ([`PlantParams::preset`] and the user's table over
/// it): the preset, each joint's name and model, the model as bits (taken apart field by
/// field, so that a field added to it cannot be left out), and `[backend.plant]` as text.
#[derive(Clone, Debug, Hash, PartialEq, Eq)]
struct PlantKey {
    preset: String,
    joints: Vec<(String, [u64; 5])>,
    table: Option<String>,
}

impl PlantKey {
    fn new(preset: Preset, robot: &[JointSpec], table: Option<&Table>) -> PlantKey {
        let joints = robot
            .iter()
            .map(|JointSpec { name, model: JointModel { gamma0, gamma1, gamma2, min_rad, max_rad } }| {
                (name.clone(), [*gamma0, *gamma1, *gamma2, *min_rad, *max_rad].map(f64::to_bits))
            })
            .collect();
        PlantKey { preset: format!("{preset:?}"), joints, table: table.map(|t| format!("{t:?}")) }
    }
}

impl Memo {
    fn excursion(&self, trajectory: &Trajectory, period_s: f64, steps: u64) -> Option<(f64, f64)> {
        // A recording's scan costs little next to reading its CSV, and a topic's is of one angle.
        let Some(key) = trajectory.excursion_key(period_s, steps) else {
            return trajectory.first_excursion(period_s, steps);
        };
        if let Some(&found) = lock(&self.excursions).get(&key) {
            return found;
        }
        let found = trajectory.first_excursion(period_s, steps);
        lock(&self.excursions).insert(key, found);
        found
    }

    fn closed_loop_poles(
        &self,
        feedback: &TustinRealisation,
        model: &JointModel,
        period_s: f64,
    ) -> Vec<nalgebra::Complex<f64>> {
        let key = feedback.poles_key(model, period_s);
        if let Some(poles) = lock(&self.poles).get(&key) {
            return poles.clone();
        }
        let poles = feedback.closed_loop_poles(model, period_s);
        lock(&self.poles).insert(key, poles.clone());
        poles
    }
}

/// A memo's map: a panic while it was held leaves nothing half-inserted in it.
fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

type Result<T> = std::result::Result<T, ConfigError>;

impl Ctx<'_> {
    fn lookup(&self, path: &str) -> Option<&Value> {
        let mut cur: Option<&Value> = None;
        let mut table = self.table;
        for part in split_path(path) {
            let v = match part {
                Part::Key(k) => table.get(k)?,
                Part::Index(i) => cur?.as_array()?.get(i)?,
            };
            if let Value::Table(t) = v {
                table = t;
            }
            cur = Some(v);
        }
        cur
    }

    fn show(&self, path: &str) -> Option<String> {
        self.lookup(path).map(|v| match v {
            Value::Table(_) => "{...}".to_string(),
            v => v.to_string(),
        })
    }

    /// An error about the value at `key`.
    fn err(&self, key: impl std::fmt::Display, message: impl Into<String>) -> ConfigError {
        let key = key.to_string();
        ConfigError::at(self.sources.value(&key), &key, self.show(&key), message)
    }

    /// An error about a key that is absent, placed at its table.
    fn missing(&self, table: &str, key: &str, message: impl Into<String>) -> ConfigError {
        let full = join(table, key);
        ConfigError::at(self.sources.key(table), &full, None, message)
    }

    fn finite(&self, key: impl std::fmt::Display, x: f64) -> Result<f64> {
        if x.is_finite() { Ok(x) } else { Err(self.err(key, "must be a finite number")) }
    }

    fn positive(&self, key: impl std::fmt::Display, x: f64) -> Result<f64> {
        if x.is_finite() && x > 0.0 { Ok(x) } else { Err(self.err(key, "must be a finite number > 0")) }
    }

    fn non_negative(&self, key: impl std::fmt::Display, x: f64) -> Result<f64> {
        if x.is_finite() && x >= 0.0 { Ok(x) } else { Err(self.err(key, "must be a finite number >= 0")) }
    }

    fn required<T: Copy>(&self, table: &str, key: &str, v: Option<T>, what: &str) -> Result<T> {
        v.ok_or_else(|| self.missing(table, key, format!("missing key, expected {what}")))
    }

    /// Every key set in the table at `path` must be in `allowed`.
    fn only_keys(&self, path: &str, allowed: &[&str], why: &str) -> Result<()> {
        if let Some(Value::Table(t)) = self.lookup(path) {
            if let Some(k) = t.keys().find(|k| !allowed.contains(&k.as_str())) {
                let key = join(path, k);
                return Err(ConfigError::at(
                    self.sources.key(&key),
                    &key,
                    None,
                    format!("does not apply to {why}; allowed here: {}", allowed.join(", ")),
                ));
            }
        }
        Ok(())
    }
}

enum Part<'a> {
    Key(&'a str),
    Index(usize),
}

fn split_path(path: &str) -> Vec<Part<'_>> {
    let mut out = Vec::new();
    for seg in path.split('.').filter(|s| !s.is_empty()) {
        let (name, rest) = seg.split_once('[').map_or((seg, ""), |(a, b)| (a, b));
        out.push(Part::Key(name));
        for idx in rest.split('[') {
            if let Ok(i) = idx.trim_end_matches(']').parse() {
                out.push(Part::Index(i));
            }
        }
    }
    out
}

/// A key of a table, `table.name`, spelt out only for an error: a sweep's points are checked
/// key by key, and making each key's text was a tenth of their planning.
#[derive(Clone, Copy)]
struct Key<'a> {
    table: &'a str,
    name: &'a str,
}

impl std::fmt::Display for Key<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}", self.table, self.name)
    }
}

fn join(a: &str, b: &str) -> String {
    if a.is_empty() { b.to_string() } else { format!("{a}.{b}") }
}

/// Deserialize `value` into `T`, turning serde's error into one that names the key.
/// A whole file's table as `T`, with errors at their keys.
pub(super) fn whole<T: serde::de::DeserializeOwned>(table: &Table, sources: &Sources) -> Result<T> {
    shape(&Ctx { table, sources, memo: &Memo::default() }, "", Value::Table(table.clone()))
}

/// An error at `key` of a file's table.
pub(super) fn error_at(table: &Table, sources: &Sources, key: &str, message: impl Into<String>) -> ConfigError {
    Ctx { table, sources, memo: &Memo::default() }.err(key, message)
}

fn shape<T: serde::de::DeserializeOwned>(ctx: &Ctx<'_>, prefix: &str, value: Value) -> Result<T> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        // toml's own path suffix ("\nin `a.b`") repeats what the key already says.
        let full = e.inner().to_string();
        let inner = full.split("\nin `").next().unwrap_or(&full).trim_end().to_string();
        let path = join(prefix, &e.path().to_string().trim_start_matches('.').replace('?', ""));
        let path = path.trim_end_matches('.').to_string();
        if let Some(field) = between(&inner, "unknown field `", "`") {
            let key = if path.ends_with(field) { path.clone() } else { join(&path, field) };
            let expected = inner.split_once(", expected ").map_or(String::new(), |(_, e)| e.to_string());
            let message = if expected.is_empty() {
                "unknown key".to_string()
            } else {
                format!("unknown key, expected {expected}")
            };
            ConfigError::at(ctx.sources.key(&key), &key, None, message)
        } else if let Some(field) = between(&inner, "missing field `", "`") {
            ctx.missing(&path, field, "missing key")
        } else {
            ctx.err(&path, inner)
        }
    })
}

fn between<'s>(s: &'s str, start: &str, end: &str) -> Option<&'s str> {
    let rest = &s[s.find(start)? + start.len()..];
    Some(&rest[..rest.find(end)?])
}

/// Validate one case of an experiment. Returns the experiment's (name, description, seed)
/// and the case.
pub(super) fn case(
    case_name: Option<&str>,
    merged: Table,
    sources: &Sources,
    memo: &Memo,
) -> Result<((String, String, u64), Case)> {
    let ctx = Ctx { table: &merged, sources, memo };
    // The whole but its joints, which `robot` reads from `merged` one by one: their tables
    // are most of a case, and copying them for the whole's shape too was a sixth of a sweep
    // point's planning. A `joints` that is not a table is refused here, as the whole's shape
    // refuses it, before any other check.
    let whole_but_joints = merged.iter().filter(|(key, _)| *key != "joints");
    let raw: RawExperiment =
        shape(&ctx, "", Value::Table(whole_but_joints.map(|(k, v)| (k.clone(), v.clone())).collect()))?;
    let joints = match merged.get("joints") {
        Some(Value::Table(joints)) => Some(joints),
        Some(other) => {
            shape::<Table>(&ctx, "joints", other.clone())?;
            None
        }
        None => None,
    };

    if raw.name.is_empty() || !raw.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(
            ctx.err("name", "must be a non-empty name of letters, digits, `-` and `_` (it names the results folder)")
        );
    }
    if raw.repetitions == 0 {
        return Err(ctx.err("repetitions", "must be at least 1"));
    }

    // Trial timing.
    let rate = raw.trial.rate_hz;
    if !(rate.is_finite() && rate > 0.0 && rate <= 10_000.0) {
        return Err(ctx.err("trial.rate_hz", "must be a loop rate in Hz, > 0 and <= 10000"));
    }
    let period_s = 1.0 / rate;
    let duration = ctx.positive("trial.duration_s", raw.trial.duration_s)?;
    let steps = (duration * rate).round() as u64;
    if steps < 2 {
        return Err(
            ctx.err("trial.duration_s", format!("must last at least two loop periods ({:.4} s)", 2.0 * period_s))
        );
    }
    // A plotted case's trials are kept in memory (about 100 bytes a cycle and joint), and
    // `softtrack report` reads a log whole.
    const MAX_STEPS: u64 = 10_000_000;
    if steps > MAX_STEPS {
        return Err(ctx.err(
            "trial.duration_s",
            format!(
                "must be at most {MAX_STEPS} loop periods ({:.0} s at {rate} Hz); split a long session into trials",
                MAX_STEPS as f64 * period_s
            ),
        ));
    }
    let w = &raw.trial.steady_state_window;
    let start_s = ctx.non_negative("trial.steady_state_window.start_s", w.start_s)?;
    let end_s = match w.end_s {
        Some(e) => ctx.finite("trial.steady_state_window.end_s", e)?,
        None => duration,
    };
    if start_s >= duration {
        return Err(
            ctx.err("trial.steady_state_window.start_s", format!("must be before the end of the trial ({duration} s)"))
        );
    }
    if end_s <= start_s || end_s > duration {
        return Err(ctx.err(
            "trial.steady_state_window.end_s",
            format!("must be after start_s ({start_s} s) and at most duration_s ({duration} s)"),
        ));
    }

    // The robot: every declared joint, in the file's order.
    let (robot, initial_rad, raw_joints) = robot(&ctx, joints)?;
    let ros2 = ros2(&ctx, raw.ros2.as_ref())?;

    // The driven joints: those `actuators` names (default all), in the file's order.
    let driven: Vec<usize> = match &raw.actuators {
        None => (0..robot.len()).collect(),
        Some(names) => {
            if names.is_empty() {
                return Err(
                    ctx.err("actuators", "must name at least one declared joint (or leave it out to drive them all)")
                );
            }
            let mut driven = Vec::new();
            for (i, a) in names.iter().enumerate() {
                let key = format!("actuators[{i}]");
                let index = robot.iter().position(|j| &j.name == a).ok_or_else(|| {
                    let declared: Vec<&str> = robot.iter().map(|j| j.name.as_str()).collect();
                    ctx.err(&key, format!("is not a declared joint; the joints are {}", declared.join(", ")))
                })?;
                if driven.contains(&index) {
                    return Err(ctx.err(&key, "is listed twice"));
                }
                driven.push(index);
            }
            driven.sort_unstable();
            driven
        }
    };

    // A plan holds one of these per case: no room to spare (a pushed-to Vec keeps four). Made
    // as Arcs here: mapped into them later, the Vec would keep the plans' room (collecting
    // in place reuses the allocation), 344 B a joint for every case of a sweep.
    let mut joints = Vec::with_capacity(driven.len());
    for index in driven {
        let name = &robot[index].name;
        let prefix = format!("joints.{name}");
        joints.push(std::sync::Arc::new(joint_plan(
            &ctx,
            &prefix,
            (name, index),
            &raw_joints[index],
            robot[index].model,
            initial_rad[index],
            (period_s, steps),
            &ros2.namespace,
        )?));
    }

    // One topic is one type in the ROS 2 graph.
    for (i, a) in joints.iter().enumerate() {
        let Shape::Topic(ta) = &a.trajectory.shape else { continue };
        let clash = joints[..i].iter().find_map(|b| match &b.trajectory.shape {
            Shape::Topic(tb) if tb.topic == ta.topic && tb.message != ta.message => Some(&b.name),
            _ => None,
        });
        if let Some(other) = clash {
            let key = format!("joints.{}.trajectory.topic", a.name);
            return Err(ctx.err(
                &key,
                format!("is {other}'s reference topic too, with another message type: one topic has one type"),
            ));
        }
    }

    let backend = backend(&ctx, &raw.backend, &robot)?;
    if let BackendPlan::Plugin { library, config } = &backend {
        // A plugin checks its own config in create: make one instance now, so that a bad
        // config is an error with its place in the file before anything runs. A real-time
        // plugin may own hardware, so it is only created when the run opens it.
        if !library.is_real_time() {
            let key = if raw.backend.config.is_some() { "backend.config" } else { "backend.path" };
            library.create(period_s, &robot, config).map_err(|e| ctx.err(key, e.to_string()))?;
        } else {
            // A real-time plugin is not created until the run opens it, but the ABI's joint
            // set is known now.
            library.check_joints(&robot).map_err(|e| ctx.err("backend.path", e.to_string()))?;
        }
    }

    let name = case_name.map_or_else(|| raw.name.clone(), str::to_string);
    let common = CaseCommon {
        description: raw.description.as_str().into(),
        period_s,
        steps,
        max_missed_cycles: raw.trial.max_missed_cycles.unwrap_or((steps / 20).max(10)),
        log_encoding: raw.trial.log_encoding,
        // The defaults the `log_size` and `throughput` benches chose: on a rig the loop waits
        // on the clock, so the smaller zstd; elsewhere a log's cost is the run's, so LZ4, at
        // about half zstd's CPU (docs/src/logs.md has the numbers).
        log_compression: raw.trial.log_compression.unwrap_or(match (raw.trial.log_encoding, raw.backend.kind) {
            (LogEncoding::Json, _) => LogCompression::None,
            (LogEncoding::Cdr, BackendKind::Hardware) => LogCompression::Zstd,
            (LogEncoding::Cdr, BackendKind::Plant | BackendKind::Plugin) => LogCompression::Lz4,
        }),
        log: raw.trial.log,
        window: Window { start_s, end_s },
        backend,
        robot: robot.into(),
        initial_rad: initial_rad.into(),
        ros2: ros2.into(),
    };
    let case = Case {
        name: name.into(),
        seed: raw.seed,
        repetitions: raw.repetitions,
        joints,
        resolved: Table::new().into(),
        common: common.into(),
    };
    // The table as run, moved in once nothing borrows it any more.
    let case = Case { resolved: merged.into(), ..case };
    Ok(((raw.name, raw.description, raw.seed), case))
}

/// The most joints an experiment may declare: far more than any soft robot has pumps for,
/// and few enough that a typo in a generated file is not a million-joint plan.
const MAX_JOINTS: usize = 256;

/// Every declared joint in the file's order: its spec, initial angle and table as written.
fn robot(ctx: &Ctx<'_>, tables: Option<&Table>) -> Result<(Vec<JointSpec>, Vec<f64>, Vec<RawJoint>)> {
    let empty = Table::new();
    let tables = tables.unwrap_or(&empty);
    if tables.is_empty() {
        return Err(ctx.missing(
            "",
            "joints",
            "no joints: declare at least one, e.g. [joints.knee] with its model, range, controller and trajectory",
        ));
    }
    if tables.len() > MAX_JOINTS {
        return Err(ctx.err("joints", format!("declares {} joints; at most {MAX_JOINTS}", tables.len())));
    }
    let (mut robot, mut initial_rad, mut raw) = (Vec::new(), Vec::new(), Vec::new());
    for (name, value) in tables {
        let prefix = format!("joints.{name}");
        softtrack_api::check_joint_name(name).map_err(|why| {
            ConfigError::at(
                ctx.sources.key(&prefix),
                &prefix,
                None,
                format!("`{name}` cannot name a joint: it {why} (a name is a ROS 2 JointState entry, a CSV column and a file name)"),
            )
        })?;
        // Two names that differ only in case are one file name on macOS and Windows (each
        // joint names its columns and plots), and most often one joint spelt twice, e.g.
        // a file that extends another and means to change its joint.
        if let Some(other) = robot.iter().find(|j: &&JointSpec| j.name.eq_ignore_ascii_case(name)) {
            let first = format!("joints.{}", other.name);
            return Err(ConfigError::at(
                ctx.sources.key(&prefix),
                &prefix,
                None,
                format!(
                    "declares joint `{}` a second time (first at {}): joint names must differ in more than case",
                    other.name,
                    ctx.sources.key(&first)
                ),
            ));
        }
        let Value::Table(_) = value else {
            return Err(ctx.err(&prefix, "must be a table: the joint's model, range, controller and trajectory"));
        };
        let j: RawJoint = shape(ctx, &prefix, value.clone())?;
        let (model, init) = joint_model(ctx, &prefix, &j)?;
        robot.push(JointSpec { name: name.clone(), model });
        initial_rad.push(init);
        raw.push(j);
    }
    Ok((robot, initial_rad, raw))
}

fn joint_model(ctx: &Ctx<'_>, prefix: &str, j: &RawJoint) -> Result<(JointModel, f64)> {
    let k = |name| Key { table: prefix, name };
    let gamma0 = ctx.positive(&k("gamma0"), j.gamma0)?;
    let gamma1 = ctx.finite(&k("gamma1"), j.gamma1)?;
    let gamma2 = ctx.finite(&k("gamma2"), j.gamma2)?;
    let min_rad = ctx.finite(&k("min_rad"), j.min_rad)?;
    let max_rad = ctx.finite(&k("max_rad"), j.max_rad)?;
    if max_rad <= min_rad {
        return Err(ctx.err(&k("max_rad"), format!("must be greater than min_rad ({min_rad})")));
    }
    let init = ctx.finite(&k("initial_rad"), j.initial_rad)?;
    if !(min_rad..=max_rad).contains(&init) {
        return Err(ctx.err(&k("initial_rad"), format!("must be inside the joint range [{min_rad}, {max_rad}] rad")));
    }
    Ok((JointModel { gamma0, gamma1, gamma2, min_rad, max_rad }, init))
}

#[allow(clippy::too_many_arguments)]
fn joint_plan(
    ctx: &Ctx<'_>,
    prefix: &str,
    (name, index): (&str, usize),
    j: &RawJoint,
    model: JointModel,
    initial_rad: f64,
    (period_s, steps): (f64, u64),
    namespace: &str,
) -> Result<JointPlan> {
    let k = |name| Key { table: prefix, name };
    let pwm_min = ctx.finite(&k("pwm_min"), j.pwm_min)?;
    let pwm_max = ctx.finite(&k("pwm_max"), j.pwm_max)?;
    if !(0.0..100.0).contains(&pwm_min) {
        return Err(ctx.err(&k("pwm_min"), "must be in [0, 100) percent"));
    }
    if pwm_max <= pwm_min || pwm_max > 100.0 {
        return Err(ctx.err(&k("pwm_max"), format!("must be greater than pwm_min ({pwm_min}) and at most 100 percent")));
    }
    let abort_margin_rad = ctx.non_negative(&k("abort_margin_rad"), j.abort_margin_rad)?;

    let (controller, law) =
        controller(ctx, &k("controller").to_string(), &j.controller, &model, pwm_min, pwm_max, period_s)?;
    let traj_key = k("trajectory").to_string();
    let raw_traj = j.trajectory.as_ref().ok_or_else(|| {
        ctx.missing(
            prefix,
            "trajectory",
            format!("missing table: {name} is driven (see `actuators`), so it needs a trajectory"),
        )
    })?;
    let trajectory = trajectory(ctx, &traj_key, raw_traj, name, &model, initial_rad, (period_s, steps), namespace)?;
    Ok(JointPlan {
        name: name.to_string(),
        index,
        model,
        controller,
        law,
        trajectory: std::sync::Arc::new(trajectory),
        abort_margin_rad,
    })
}

fn controller(
    ctx: &Ctx<'_>,
    prefix: &str,
    c: &RawController,
    model: &JointModel,
    pwm_min: f64,
    pwm_max: f64,
    period_s: f64,
) -> Result<(JointController, ControllerLaw)> {
    let k = |name| Key { table: prefix, name };
    if c.kind == ControllerKind::OpenLoop {
        ctx.only_keys(prefix, ControllerKind::OpenLoop.keys(), "kind = \"open_loop\"")?;
        let level = |name: &'static str, v: Option<f64>| -> Result<f64> {
            let v = ctx.finite(&k(name), ctx.required(prefix, name, v, "a PWM level in percent")?)?;
            if !(pwm_min..=pwm_max).contains(&v) {
                return Err(ctx.err(&k(name), format!("must be within the joint's PWM limits [{pwm_min}, {pwm_max}]")));
            }
            Ok(v)
        };
        let (low, high) = (level("low_percent", c.low_percent)?, level("high_percent", c.high_percent)?);
        if !(low < high) {
            return Err(ctx.err(&k("high_percent"), format!("must be above low_percent = {low}")));
        }
        let bit_s =
            ctx.positive(&k("bit_s"), ctx.required(prefix, "bit_s", c.bit_s, "how long each bit is held, in s")?)?;
        if bit_s < period_s {
            return Err(ctx.err(&k("bit_s"), format!("must be at least one loop period ({period_s} s)")));
        }
        let prbs = crate::experiment::control::Prbs { low, high, bit_s };
        // The feedback law is never used; a zero one keeps the struct whole.
        let zero = crate::experiment::control::IntegratingLaw { n: [0.0; 3], p: 0.0 };
        let feedback = TustinRealisation::new(zero, period_s, 0.0);
        let controller = JointController { feedback, feedforward: None, pwm_min, pwm_max, open_loop: Some(prbs) };
        return Ok((controller, ControllerLaw::OpenLoop(prbs)));
    }
    let (law, controller_law, default_aw, feedforward) = match c.kind {
        ControllerKind::Gpi => {
            ctx.only_keys(prefix, ControllerKind::Gpi.keys(), "kind = \"gpi\"")?;
            let (gains, xi_wn) = match (&c.k, c.xi, c.wn_rad_per_s) {
                (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
                    return Err(ctx.err(&k("k"), "give either k or (xi, wn_rad_per_s), not both"));
                }
                (Some(kv), None, None) => {
                    if kv.len() != 4 {
                        return Err(ctx.err(&k("k"), "must be the four gains [k0, k1, k2, k3]"));
                    }
                    let mut g = [0.0; 4];
                    for (i, x) in kv.iter().enumerate() {
                        g[i] = ctx.finite(&format!("{}[{i}]", k("k")), *x)?;
                    }
                    (GpiGains { k: g }, None)
                }
                (None, xi, wn) => {
                    let xi = ctx.positive(
                        &k("xi"),
                        ctx.required(prefix, "xi", xi, "the damping ratio ξ > 0 (or explicit k)")?,
                    )?;
                    let wn = ctx.positive(
                        &k("wn_rad_per_s"),
                        ctx.required(prefix, "wn_rad_per_s", wn, "the natural frequency ωn in rad/s (or explicit k)")?,
                    )?;
                    (GpiGains::from_design(model, xi, wn), Some((xi, wn)))
                }
            };
            // For explicit gains, k0 = ωn⁴ recovers the design frequency.
            let aw = xi_wn.map_or(gains.k[0].abs().sqrt().sqrt(), |(_, wn)| wn);
            let ff = Feedforward::new(model);
            (gains.law(model), ControllerLaw::Gpi { k: gains.k, xi_wn }, aw, Some(ff))
        }
        ControllerKind::Pid => {
            ctx.only_keys(prefix, ControllerKind::Pid.keys(), "kind = \"pid\"")?;
            let kp =
                ctx.non_negative(&k("kp"), ctx.required(prefix, "kp", c.kp, "the proportional gain in percent/rad")?)?;
            let ki =
                ctx.non_negative(&k("ki"), ctx.required(prefix, "ki", c.ki, "the integral gain in percent/(rad s)")?)?;
            let kd = ctx.non_negative(&k("kd"), c.kd.unwrap_or(0.0))?;
            let filter = ctx.positive(
                &k("derivative_filter_rad_per_s"),
                ctx.required(
                    prefix,
                    "derivative_filter_rad_per_s",
                    c.derivative_filter_rad_per_s,
                    "the derivative filter corner in rad/s",
                )?,
            )?;
            let gains = PidGains { kp, ki, kd, filter_rad_per_s: filter };
            // Back-calculation at the integral corner ki/kp, the classical tracking time.
            let aw = if kp > 0.0 && ki > 0.0 { ki / kp } else { 1.0 };
            let ff = c.feedforward.unwrap_or(false).then_some(Feedforward::new(model));
            (gains.law(), ControllerLaw::Pid { kp, ki, kd, filter_rad_per_s: filter }, aw, ff)
        }
        ControllerKind::OpenLoop => unreachable!("returned above"),
    };
    let aw = match c.anti_windup_rad_per_s {
        Some(a) => ctx.non_negative(&k("anti_windup_rad_per_s"), a)?,
        None => default_aw,
    };
    let feedback = TustinRealisation::new(law, period_s, aw);
    let poles = ctx.memo.closed_loop_poles(&feedback, model, period_s);
    let worst = poles.iter().map(|z| z.norm()).fold(0.0, f64::max);
    if !(worst < 1.0) {
        let list: Vec<String> = poles.iter().map(|z| format!("{:.4}", z.norm())).collect();
        return Err(ConfigError::at(
            ctx.sources.key(prefix),
            prefix,
            None,
            format!(
                "these gains do not give a stable discrete closed loop at {:.4} Hz: pole magnitudes |z| = {} (all must be < 1); \
                 lower the gains or raise trial.rate_hz",
                1.0 / period_s,
                list.join(", ")
            ),
        ));
    }
    Ok((JointController { feedback, feedforward, pwm_min, pwm_max, open_loop: None }, controller_law))
}

#[allow(clippy::too_many_arguments)]
fn trajectory(
    ctx: &Ctx<'_>,
    prefix: &str,
    t: &RawTrajectory,
    joint: &str,
    model: &JointModel,
    initial_rad: f64,
    (period_s, steps): (f64, u64),
    namespace: &str,
) -> Result<Trajectory> {
    let k = |name| Key { table: prefix, name };
    let range = (model.min_rad, model.max_rad);
    let in_range = |key: Key<'_>, x: f64| -> Result<f64> {
        let x = ctx.finite(key, x)?;
        if (range.0..=range.1).contains(&x) {
            Ok(x)
        } else {
            Err(ctx.err(key, format!("must be inside the joint range [{}, {}] rad", range.0, range.1)))
        }
    };
    let shape = match t.kind {
        TrajectoryKind::Quintic => {
            ctx.only_keys(prefix, TrajectoryKind::Quintic.keys(), "kind = \"quintic\"")?;
            let start_rad = in_range(k("start_rad"), t.start_rad.unwrap_or(initial_rad))?;
            let target_rad = in_range(
                k("target_rad"),
                ctx.required(prefix, "target_rad", t.target_rad, "the end-point angle in rad")?,
            )?;
            let move_s =
                ctx.positive(&k("move_s"), ctx.required(prefix, "move_s", t.move_s, "the duration of the move in s")?)?;
            let delay_s = ctx.non_negative(&k("delay_s"), t.delay_s.unwrap_or(0.0))?;
            Shape::Quintic(Quintic { start_rad, target_rad, delay_s, move_s })
        }
        TrajectoryKind::Harmonic => {
            ctx.only_keys(prefix, TrajectoryKind::Harmonic.keys(), "kind = \"harmonic\"")?;
            let amplitude_rad =
                ctx.positive(&k("amplitude_rad"), ctx.required(prefix, "amplitude_rad", t.amplitude_rad, "A in rad")?)?;
            let frequency_rad_per_s = ctx.positive(
                &k("frequency_rad_per_s"),
                ctx.required(prefix, "frequency_rad_per_s", t.frequency_rad_per_s, "f in rad/s")?,
            )?;
            let phase_rad = ctx.finite(&k("phase_rad"), t.phase_rad.unwrap_or(0.0))?;
            Shape::Harmonic(Harmonic { amplitude_rad, frequency_rad_per_s, phase_rad })
        }
        TrajectoryKind::Recorded => {
            ctx.only_keys(prefix, TrajectoryKind::Recorded.keys(), "kind = \"recorded\"")?;
            let file = t
                .file
                .as_ref()
                .ok_or_else(|| ctx.missing(prefix, "file", "missing key, expected the CSV of the demonstration"))?;
            let smoothing = ctx.non_negative(&k("smoothing_s"), t.smoothing_s.unwrap_or(0.1))?;
            // Relative to the file that names it.
            let base = match ctx.sources.value(&k("file").to_string()) {
                super::Origin::File { path, .. } => path.parent().map(Path::to_path_buf).unwrap_or_default(),
                super::Origin::Override(_) => Default::default(),
            };
            let column = t.column.clone().unwrap_or_else(|| joint.to_string());
            let rec = Recorded::from_csv(&base.join(file), &column, smoothing)
                .map_err(|e| ctx.err(&k("file"), e.to_string()))?;
            Shape::Recorded(rec)
        }
        TrajectoryKind::Topic => {
            ctx.only_keys(prefix, TrajectoryKind::Topic.keys(), "kind = \"topic\"")?;
            let name = t.topic.as_deref().ok_or_else(|| {
                ctx.missing(
                    prefix,
                    "topic",
                    "missing key, expected the ROS 2 topic θd comes from, e.g. \"/abad_target\"",
                )
            })?;
            let topic = topic_name(name, namespace).map_err(|why| ctx.err(&k("topic"), why))?;
            let message = t.message.unwrap_or_default();
            let index = match (message, t.index) {
                (TopicMessage::Float64, Some(_)) => {
                    return Err(ctx.err(&k("index"), "applies to message = \"joint_trajectory_point\" only"));
                }
                (_, index) => index.unwrap_or(0) as usize,
            };
            Shape::Topic(TopicReference {
                topic,
                message,
                index,
                timeout_s: ctx.positive(&k("timeout_s"), t.timeout_s.unwrap_or(0.5))?,
                max_velocity_rad_per_s: ctx
                    .positive(&k("max_velocity_rad_per_s"), t.max_velocity_rad_per_s.unwrap_or(0.5))?,
                start_rad: in_range(k("start_rad"), t.start_rad.unwrap_or(initial_rad))?,
                feed: Default::default(),
            })
        }
    };
    let out_of_range = match t.out_of_range.unwrap_or(RawOutOfRange::Reject) {
        RawOutOfRange::Reject => OutOfRange::Reject,
        RawOutOfRange::Clamp => OutOfRange::Clamp,
    };
    let traj = Trajectory { shape, out_of_range, range };
    if out_of_range == OutOfRange::Reject {
        if let Some((at, angle)) = ctx.memo.excursion(&traj, period_s, steps) {
            return Err(ConfigError::at(
                ctx.sources.key(prefix),
                prefix,
                None,
                format!(
                    "leaves the joint range [{}, {}] rad at t = {at:.2} s (θd = {angle:.4} rad); \
                     keep it inside or set out_of_range = \"clamp\" to hold θd at the limits",
                    range.0, range.1
                ),
            ));
        }
    }
    Ok(traj)
}

/// `[ros2]`, checked: names as ROS 2 allows them, a domain DDS can number ports for.
fn ros2(ctx: &Ctx<'_>, r: Option<&RawRos2>) -> Result<Ros2Settings> {
    let Some(r) = r else { return Ok(Ros2Settings::default()) };
    let mut settings = Ros2Settings::default();
    if let Some(id) = r.domain_id {
        settings.domain_id = Some(super::check_domain_id(id).map_err(|why| ctx.err("ros2.domain_id", why))?);
    }
    if let Some(node) = &r.node {
        if !is_ros_token(node) {
            return Err(ctx.err("ros2.node", "must be a ROS 2 node name: a letter or `_`, then letters, digits or `_`"));
        }
        settings.node.clone_from(node);
    }
    if let Some(ns) = &r.namespace {
        let ok = ns == "/" || (ns.starts_with('/') && ns[1..].split('/').all(is_ros_token));
        if !ok {
            return Err(ctx.err(
                "ros2.namespace",
                "must be a ROS 2 namespace: `/`, or `/` then names of letters, digits and `_` separated by `/`",
            ));
        }
        settings.namespace.clone_from(ns);
    }
    Ok(settings)
}

/// A ROS 2 name token: a letter or `_`, then letters, digits or `_`.
fn is_ros_token(s: &str) -> bool {
    let mut chars = s.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A topic name as ROS 2 resolves it: absolute as written, or relative to `namespace`.
fn topic_name(name: &str, namespace: &str) -> std::result::Result<String, String> {
    let relative = name.strip_prefix('/').unwrap_or(name);
    if relative.is_empty() || !relative.split('/').all(is_ros_token) {
        return Err(format!(
            "{name:?} is not a ROS 2 topic name: names of letters, digits and `_` (not starting with a digit) \
             separated by `/`"
        ));
    }
    Ok(if name.starts_with('/') {
        name.to_string()
    } else if namespace == "/" {
        format!("/{name}")
    } else {
        format!("{namespace}/{name}")
    })
}

fn backend(ctx: &Ctx<'_>, b: &RawBackend, robot: &[JointSpec]) -> Result<BackendPlan> {
    let present = [
        ("preset", b.preset.is_some()),
        ("plant", b.plant.is_some()),
        ("hardware", b.hardware.is_some()),
        ("path", b.path.is_some()),
        ("config", b.config.is_some()),
    ];
    for (key, present) in present {
        if present && !b.kind.keys().contains(&key) {
            let key = format!("backend.{key}");
            return Err(ConfigError::at(
                ctx.sources.key(&key),
                &key,
                None,
                format!("does not apply to kind = \"{}\"", b.kind.name()),
            ));
        }
    }
    match b.kind {
        BackendKind::Plant => {
            let preset = b.preset.unwrap_or(Preset::Mannequin);
            let key = PlantKey::new(preset, robot, b.plant.as_ref());
            if let Some(params) = lock(&ctx.memo.plants).get(&key) {
                return Ok(BackendPlan::Plant { preset, params: std::sync::Arc::clone(params) });
            }
            let mut params =
                toml::Table::try_from(PlantParams::preset(preset, robot)).expect("plant parameters serialise");
            if let Some(user) = &b.plant {
                super::source::merge(&mut params, user.clone());
            }
            let params: PlantParams = shape(ctx, "backend.plant", Value::Table(params))?;
            // The preset first: the mannequin's own tables name the shoulder's joints.
            softtrack_plant::check_joints(preset, &params, robot).map_err(|(field, why)| match field {
                Some(field) => ctx.err(&format!("backend.plant.{field}"), why),
                // The preset may be the default, written nowhere: then the backend table.
                None if b.preset.is_some() => ctx.err("backend.preset", why),
                None => ctx.missing("backend", "preset", format!("{why} (the default preset is \"mannequin\")")),
            })?;
            params
                .check(robot)
                .map_err(|(field, allowed)| ctx.err(&format!("backend.plant.{field}"), format!("must be {allowed}")))?;
            let params = std::sync::Arc::new(params);
            lock(&ctx.memo.plants).insert(key, std::sync::Arc::clone(&params));
            Ok(BackendPlan::Plant { preset, params })
        }
        BackendKind::Hardware => {
            let table = b.hardware.clone().ok_or_else(|| {
                ctx.missing(
                    "backend",
                    "hardware",
                    "missing table: kind = \"hardware\" needs [backend.hardware] with imu.port and board.port",
                )
            })?;
            let hw: softtrack_hardware::config::HardwareConfig = shape(ctx, "backend.hardware", Value::Table(table))?;
            hw.check().map_err(|(field, allowed)| {
                ctx.err(&format!("backend.hardware.{field}"), format!("must be {allowed}"))
            })?;
            hw.check_joints(robot).map_err(|(key, why)| ctx.err(&format!("backend.hardware.{key}"), why))?;
            Ok(BackendPlan::Hardware(Box::new(hw)))
        }
        BackendKind::Plugin => {
            let path = b.path.as_ref().ok_or_else(|| {
                ctx.missing("backend", "path", "missing key: kind = \"plugin\" needs the shared library's path")
            })?;
            // Relative to the file that names it.
            let base = match ctx.sources.value("backend.path") {
                super::Origin::File { path, .. } => path.parent().map(Path::to_path_buf).unwrap_or_default(),
                super::Origin::Override(_) => Default::default(),
            };
            let library = softtrack_plugin::Library::load(&base.join(path))
                .map_err(|e| ctx.err("backend.path", format!("cannot use this plugin: {e}")))?;
            let config = toml::to_string(&b.config.clone().unwrap_or_default()).expect("a table serialises");
            Ok(BackendPlan::Plugin { library, config })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plant_key_changes_exactly_with_what_the_parameters_are_made_from() {
        let model = JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 };
        let robot = |model: JointModel| vec![JointSpec { name: "abad".into(), model }];
        let key = |preset, robot: &[JointSpec], table: Option<&Table>| PlantKey::new(preset, robot, table);
        let base = key(Preset::Linear, &robot(model), None);
        assert_eq!(key(Preset::Linear, &robot(model), None), base);
        let table: Table = toml::from_str("imu_quantum_rad = 0.001").unwrap();
        let mut moved = vec![
            key(Preset::Mannequin, &robot(model), None),
            key(Preset::Linear, &[JointSpec { name: "fe".into(), model }], None),
            key(Preset::Linear, &robot(model), Some(&table)),
            key(Preset::Linear, &[robot(model), robot(model)].concat(), None),
        ];
        for field in 0..5 {
            let mut m = model;
            *[&mut m.gamma0, &mut m.gamma1, &mut m.gamma2, &mut m.min_rad, &mut m.max_rad][field] += 1e-9;
            moved.push(key(Preset::Linear, &robot(m), None));
        }
        assert!(moved.iter().all(|k| *k != base), "every input moves the key");
    }

    /// The error `--set`ting `sets` on q1 gives: its key and message.
    fn error(sets: &[&str]) -> (String, String) {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let e = crate::experiment::config::load(std::path::Path::new("../experiments/q1.toml"), &sets).unwrap_err();
        (e.key, e.message)
    }

    #[test]
    fn paths_split_into_keys_and_indices() {
        let parts: Vec<String> = split_path("cases[2].joints.abad[0][1]")
            .into_iter()
            .map(|p| match p {
                Part::Key(k) => k.to_string(),
                Part::Index(i) => format!("#{i}"),
            })
            .collect();
        assert_eq!(parts, ["cases", "#2", "joints", "abad", "#0", "#1"]);
        assert_eq!(join("", "a"), "a");
        assert_eq!(join("a.b", "c"), "a.b.c");
        assert_eq!(between("unknown field `xi`, expected one of", "field `", "`"), Some("xi"));
        assert_eq!(between("nothing here", "field `", "`"), None);
    }

    #[test]
    fn an_unstable_discrete_loop_is_refused_at_the_controller() {
        // 6.1 rad/s is fine at 100 Hz; at 2 Hz the Tustin loop with these gains is not.
        let (key, message) = error(&["joints.abad.controller.wn_rad_per_s=60", "trial.rate_hz=2"]);
        assert_eq!(key, "joints.abad.controller");
        assert!(message.starts_with("these gains do not give a stable discrete closed loop at 2.0000 Hz"), "{message}");
    }

    #[test]
    fn an_open_loop_prbs_must_be_inside_the_pwm_limits_and_bits_a_period_long() {
        let open = ["joints.abad.controller.kind=\"open_loop\"", "joints.abad.controller.low_percent=10"];
        let (key, message) =
            error(&[open[0], open[1], "joints.abad.controller.high_percent=120", "joints.abad.controller.bit_s=1"]);
        assert_eq!(key, "joints.abad.controller.high_percent");
        assert!(message.contains("within the joint's PWM limits [0, 100]"), "{message}");
        let (key, message) =
            error(&[open[0], open[1], "joints.abad.controller.high_percent=5", "joints.abad.controller.bit_s=1"]);
        assert_eq!(
            (key.as_str(), message.as_str()),
            ("joints.abad.controller.high_percent", "must be above low_percent = 10")
        );
        let (key, message) =
            error(&[open[0], open[1], "joints.abad.controller.high_percent=50", "joints.abad.controller.bit_s=0.001"]);
        assert_eq!(key, "joints.abad.controller.bit_s");
        assert!(message.starts_with("must be at least one loop period"), "{message}");
    }
}
