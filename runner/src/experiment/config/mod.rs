//! Experiment files in two stages, as ripgrep does with its flags: `raw` is the file's shape,
//! `validate` turns it into a [`Plan`] that holds built objects (controllers, trajectories,
//! backend parameters). Nothing reaches a backend until the whole plan is valid.

mod protocol;
pub mod raw;
pub(crate) mod schema;
pub mod source;
pub mod sweep;
mod validate;

use std::fmt;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use softtrack_api::{JointModel, JointSpec};
use softtrack_hardware::config::HardwareConfig;
use softtrack_plant::{PlantParams, Preset};
use toml::{Table, Value};

use crate::experiment::control::JointController;
use crate::experiment::trajectory::Trajectory;
pub use raw::{LogCompression, LogEncoding, Logging, TopicMessage};
pub use source::Origin;

/// A configuration error: where, which key, the value found, and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    pub origin: Option<Origin>,
    pub key: String,
    pub value: Option<String>,
    pub message: String,
}

impl ConfigError {
    pub fn at(origin: Origin, key: &str, value: Option<String>, message: impl Into<String>) -> Self {
        ConfigError { origin: Some(origin), key: key.to_string(), value, message: message.into() }
    }

    /// An error whose message already says where (a file that cannot be read).
    pub fn bare(message: String) -> Self {
        ConfigError { origin: None, key: String::new(), value: None, message }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(o) = &self.origin {
            write!(f, "{o}: ")?;
        }
        match (&self.key.is_empty(), &self.value) {
            (false, Some(v)) => write!(f, "{} = {v}: ", self.key)?,
            (false, None) => write!(f, "{}: ", self.key)?,
            _ => {}
        }
        f.write_str(&self.message)
    }
}

impl std::error::Error for ConfigError {}

/// Most cases a run's tables list one by one (summary.md, the terminal): a page's worth. A
/// run of more is large: its tables list the best of them, run.json records a sweep of
/// it as its grid, and its journal is compressed beside the tables.
pub const LISTED_CASES: usize = 50;

/// Whether a run of `cases` cases is large ([`LISTED_CASES`]).
pub fn is_large(cases: usize) -> bool {
    cases > LISTED_CASES
}

/// The validated experiment: everything needed to run it, nothing left to check.
#[derive(Clone, Debug)]
pub struct Plan {
    pub name: String,
    pub description: String,
    pub source: PathBuf,
    pub overrides: Vec<String>,
    pub seed: u64,
    pub cases: Vec<Case>,
    /// Every file the plan was read from, each once: the experiment (or protocol) file, what
    /// it `extends`, its entries, their CSVs.
    pub inputs: Vec<crate::storage::Input>,
}

impl Plan {
    pub fn trials(&self) -> u64 {
        self.cases.iter().map(|c| u64::from(c.repetitions)).sum()
    }
}

/// Add to `inputs` what `more` has that it lacks (a file read twice, as every case of a
/// sweep reads its CSV, is one input).
fn add_inputs<'a>(inputs: &mut Vec<crate::storage::Input>, more: impl IntoIterator<Item = &'a crate::storage::Input>) {
    for input in more {
        if !inputs.contains(input) {
            inputs.push(input.clone());
        }
    }
}

/// What the cases of a plan have alike, made the same allocation: a sweep's points mostly
/// differ in a gain or two, and a plan of 10⁵ of them would otherwise hold each of these 10⁵
/// times. A joint's plan is shared with every equal one before it (a sweep's fastest axis
/// comes back to the same plans over and over); its robot, description, start angles and
/// `[ros2]` settings, and the reference of a joint whose plan is its own, with the case just
/// before.
#[derive(Default)]
struct Sharing {
    /// Each joint plan kept, by [`joint_key`].
    joints: std::collections::HashMap<JointKey, std::sync::Arc<JointPlan>>,
}

/// The SHA-256 of a joint plan's `Debug` text.
type JointKey = [u8; 32];

/// What tells a joint's plan from another, if it can be had cheaply: the digest of its
/// `Debug` text, which spells every `f64` so that it reads back exactly (the text itself, some
/// 600 characters, was kept for every distinct plan, 10⁴ of them in a sweep of 10⁵ points, to
/// the end of planning, and for every point of a batch in flight). A recording's would be its
/// samples, and a topic's feed is live, so a joint that follows either is shared only with the
/// case before.
fn joint_key(joint: &JointPlan) -> Option<JointKey> {
    use crate::experiment::trajectory::Shape;
    use sha2::Digest;
    /// The text as it is written, into the digest: no string of it is made.
    struct Digesting(sha2::Sha256);
    impl std::fmt::Write for Digesting {
        fn write_str(&mut self, s: &str) -> std::fmt::Result {
            self.0.update(s.as_bytes());
            Ok(())
        }
    }
    if !matches!(joint.trajectory.shape, Shape::Quintic(_) | Shape::Harmonic(_)) {
        return None;
    }
    #[cfg(test)]
    tests::SPELLED_OUT.with(|n| n.set(n.get() + 1));
    let mut digest = Digesting(sha2::Sha256::new());
    std::fmt::write(&mut digest, format_args!("{joint:?}")).ok()?;
    Some(digest.0.finalize().into())
}

/// How many keyed plans [`joint_keys`] remembers per joint place and thread: a sweep's
/// fastest axis cycles through its values, and a joint that changes with it comes back to one
/// of them every point (10 in the 10⁵ bench's grid). A miss costs a comparison with each.
const KEYS_REMEMBERED: usize = 32;

/// The [`joint_key`]s of a case's joints. A joint equal to one of the last
/// [`KEYS_REMEMBERED`] formula plans keyed in its place on this thread has that one's key: a
/// sweep's points mostly differ in a gain or two, so that a joint's plan comes back from point
/// to point, and spelling a plan out for its key was half of a 10⁵ sweep's planning. (A key
/// only finds a plan to share: [`Sharing::share`] shares it only if it is equal.)
fn joint_keys(joints: &[std::sync::Arc<JointPlan>]) -> Vec<Option<JointKey>> {
    // Copies, not the plans' Arcs: a case's joints must still be its own when it is shared.
    // The most recent first, so that a joint equal to the last point's is found at once.
    thread_local! {
        static RECENT: std::cell::RefCell<Vec<Vec<(JointPlan, JointKey)>>> =
            const { std::cell::RefCell::new(Vec::new()) };
    }
    RECENT.with_borrow_mut(|recent| {
        recent.resize_with(joints.len().max(recent.len()), Vec::new);
        joints
            .iter()
            .zip(recent.iter_mut())
            .map(|(joint, kept)| {
                if let Some(at) = kept.iter().position(|(plan, _)| plan == &**joint) {
                    kept[..=at].rotate_right(1);
                    return Some(kept[0].1);
                }
                // Only a formula's plan has a key; a recording's is not copied to be kept.
                let key = joint_key(joint)?;
                if kept.len() == KEYS_REMEMBERED {
                    kept.pop();
                }
                kept.insert(0, (JointPlan::clone(joint), key));
                Some(key)
            })
            .collect()
    })
}

impl Sharing {
    /// Share what `case` has alike with the cases before it, `before` the last of them; `keys`
    /// are its joints' [`joint_key`]s.
    fn share(&mut self, case: &mut Case, before: Option<&Case>, keys: Vec<Option<JointKey>>) {
        if let Some(before) = before {
            fn alike<T: PartialEq + ?Sized>(ours: &mut std::sync::Arc<T>, theirs: &std::sync::Arc<T>) {
                if ours == theirs {
                    *ours = theirs.clone();
                }
            }
            alike(&mut case.common, &before.common);
            // Not yet shared: the case was just made. Its parts may still be alike.
            if let Some(common) = std::sync::Arc::get_mut(&mut case.common) {
                alike(&mut common.robot, &before.robot);
                alike(&mut common.description, &before.description);
                alike(&mut common.initial_rad, &before.initial_rad);
                alike(&mut common.ros2, &before.ros2);
            }
        }
        for (i, key) in keys.into_iter().enumerate() {
            // Equal digests are equal texts; `==` makes sure of it all the same.
            if let Some(kept) = key.as_ref().and_then(|k| self.joints.get(k)).filter(|k| ***k == *case.joints[i]) {
                case.joints[i] = kept.clone();
                continue;
            }
            let theirs = before.and_then(|b| b.joints.get(i)).map(|j| &j.trajectory);
            // Not yet shared: the case was just made.
            if let (Some(joint), Some(theirs)) = (std::sync::Arc::get_mut(&mut case.joints[i]), theirs) {
                if joint.trajectory == *theirs {
                    joint.trajectory = theirs.clone();
                }
            }
            if let Some(key) = key {
                self.joints.insert(key, case.joints[i].clone());
            }
        }
    }
}

/// One case: a set of trials with the same configuration. What is not its own is in its
/// [`CaseCommon`], which it reads through as if it were its own fields.
#[derive(Clone, Debug)]
pub struct Case {
    /// Shared with the record of the case the tables keep.
    pub name: std::sync::Arc<str>,
    /// The seed of the file the case comes from: with the case name and the repetition it
    /// seeds each trial, so a case gives the same trials alone or inside a protocol.
    pub seed: u64,
    pub repetitions: u32,
    /// The driven joints, in the file's order. Each shared by the cases that have it alike.
    pub joints: Vec<std::sync::Arc<JointPlan>>,
    /// The fully merged configuration of this case, as run (for the logs and run.json).
    pub resolved: Resolved,
    /// Shared with the case before when they are equal, as a sweep's points mostly are: a
    /// sweep of 10⁵ points over gains holds one.
    pub common: std::sync::Arc<CaseCommon>,
}

/// What a case has that a sweep's points mostly have alike: everything but its name, seed,
/// repetitions, joints and configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct CaseCommon {
    pub description: std::sync::Arc<str>,
    pub period_s: f64,
    /// Control cycles per trial.
    pub steps: u64,
    /// Sensor samples a real-time trial may skip before it aborts.
    pub max_missed_cycles: u64,
    pub log_encoding: LogEncoding,
    pub log_compression: LogCompression,
    /// What each trial logs: every cycle, every N-th, or nothing.
    pub log: Logging,
    pub window: Window,
    pub backend: BackendPlan,
    /// The robot: every declared joint, driven or not, in the file's order. The backend is
    /// opened with these (the plant simulates every one of them). Shared by the cases that
    /// have the same robot, as a sweep's points mostly do.
    pub robot: std::sync::Arc<[JointSpec]>,
    /// Where each joint of `robot` is when a trial starts, rad.
    pub initial_rad: std::sync::Arc<[f64]>,
    /// How the run's ROS 2 node appears in the graph (`[ros2]`).
    pub ros2: std::sync::Arc<Ros2Settings>,
}

impl std::ops::Deref for Case {
    type Target = CaseCommon;
    fn deref(&self) -> &CaseCommon {
        &self.common
    }
}

/// A case's merged configuration, kept as its parts: its file case's table, then the tables
/// laid over it in order (its sweep point's keys, the command line's). A sweep's cases share
/// the first and their grid, so a plan of many points does not hold a whole table, nor its
/// point's keys, for each: a point's keys are made from the grid when asked for.
#[derive(Clone, Debug)]
pub struct Resolved {
    base: std::sync::Arc<Table>,
    /// The sweep's grid and the point's index in it; `None` outside a sweep.
    point: Option<(std::sync::Arc<sweep::Grid>, usize)>,
    /// The command line's tables, laid over the point's keys.
    overrides: std::sync::Arc<Vec<Table>>,
}

/// `base` with each of `keys` set, then each of `overrides` merged in, in that order.
fn laid_over<P: AsRef<str>>(mut base: Table, keys: &[(impl AsRef<[P]>, Value)], overrides: &[Table]) -> Table {
    for (parts, value) in keys {
        source::merge(&mut base, source::nested(parts.as_ref(), value.clone()));
    }
    for o in overrides {
        source::merge(&mut base, o.clone());
    }
    base
}

impl Resolved {
    /// The merged table itself.
    pub fn table(&self) -> Table {
        laid_over((*self.base).clone(), &self.point(), &self.overrides)
    }

    /// What this case's point is laid over, shared by every point of its sweep.
    pub(crate) fn base(&self) -> &std::sync::Arc<Table> {
        &self.base
    }

    /// Whether the case is a point of a sweep.
    /// The grid this case is a point of, and which point, in a sweep.
    pub(crate) fn grid_point(&self) -> Option<(&std::sync::Arc<sweep::Grid>, usize)> {
        self.point.as_ref().map(|(grid, i)| (grid, *i))
    }

    pub(crate) fn in_sweep(&self) -> bool {
        self.point.is_some()
    }

    /// The tables laid over the point's keys: the command line's `--set`s, and in a
    /// protocol its `seed` and the entry's `set` before them. Every case of a file has the
    /// same.
    pub(crate) fn overrides(&self) -> &[Table] {
        &self.overrides
    }

    /// The sweep point's keys (parts and value); empty outside a sweep.
    pub(crate) fn point(&self) -> Vec<(std::sync::Arc<[String]>, Value)> {
        self.point.as_ref().map(|(grid, i)| grid.keys(*i)).unwrap_or_default()
    }
}

/// A sweep point's merged configuration from its parts as run.json records them: its base,
/// its keys (dotted: a swept key is written dotted in `[sweep]`, so no part holds a dot) and
/// the tables laid over them (the `--set`s), in that order, as [`Resolved::table`] lays them.
pub fn point_table(base: Table, keys: &[(&str, Value)], overrides: &[Table]) -> Table {
    let keys: Vec<(Vec<&str>, Value)> =
        keys.iter().map(|(key, value)| (key.split('.').collect(), value.clone())).collect();
    laid_over(base, &keys, overrides)
}

/// `--set key=value` arguments as the tables they lay over a configuration.
pub fn parse_overrides(overrides: &[String]) -> Result<Vec<Table>, ConfigError> {
    let mut sources = source::Sources::default();
    overrides.iter().map(|arg| source::parse_override(arg, &mut sources)).collect()
}

impl From<Table> for Resolved {
    fn from(table: Table) -> Resolved {
        Resolved { base: std::sync::Arc::new(table), point: None, overrides: Default::default() }
    }
}

impl Case {
    /// The sweep point this case is, as (dotted key, value as the case name shows it); empty
    /// outside a sweep. Its grid's, which hold each once for every point.
    pub fn sweep(&self) -> Vec<(std::sync::Arc<str>, std::sync::Arc<str>)> {
        self.resolved.grid_point().map(|(grid, i)| grid.cells(i).cloned().collect()).unwrap_or_default()
    }

    pub fn duration_s(&self) -> f64 {
        self.steps as f64 * self.period_s
    }

    /// The files this case read itself: the CSVs of its recorded trajectories.
    pub fn inputs(&self) -> impl Iterator<Item = &crate::storage::Input> {
        self.joints.iter().filter_map(|j| match &j.trajectory.shape {
            crate::experiment::trajectory::Shape::Recorded(r) => Some(&r.source),
            _ => None,
        })
    }

    /// The joints whose references come from a topic, with them, in joint order: a case
    /// with any is not deterministic (what it tracks is what another node sends), and it runs
    /// in real time.
    pub fn reference_topics(&self) -> impl Iterator<Item = (&str, &crate::experiment::trajectory::TopicReference)> {
        self.joints.iter().filter_map(|j| match &j.trajectory.shape {
            crate::experiment::trajectory::Shape::Topic(t) => Some((j.name.as_str(), t)),
            _ => None,
        })
    }
}

/// `[ros2]`: the node a run starts in the ROS 2 graph with `--ros2`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ros2Settings {
    /// The DDS domain; `None`: `ROS_DOMAIN_ID`, else 0.
    pub domain_id: Option<u16>,
    pub node: String,
    pub namespace: String,
}

impl Default for Ros2Settings {
    fn default() -> Self {
        Ros2Settings { domain_id: None, node: "softtrack".into(), namespace: "/".into() }
    }
}

/// The highest DDS domain id: RTPS numbers a participant's ports 7400 + 250 · domain + …,
/// which must stay below 65536.
pub const MAX_DOMAIN_ID: u32 = 232;

/// A domain id, as `[ros2] domain_id` or `ROS_DOMAIN_ID` gives it.
pub fn check_domain_id(id: u32) -> Result<u16, String> {
    if id <= MAX_DOMAIN_ID {
        Ok(id as u16)
    } else {
        Err(format!(
            "must be a DDS domain id from 0 to {MAX_DOMAIN_ID} (0 to 101 on Linux for ROS 2's default port range); got {id}"
        ))
    }
}

/// The steady-state window over which the metrics are taken, in s from the trial start.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Window {
    pub start_s: f64,
    pub end_s: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub enum BackendPlan {
    Plant {
        preset: Preset,
        /// Shared by the cases that have the same: a sweep's points mostly differ elsewhere.
        params: std::sync::Arc<PlantParams>,
    },
    /// Boxed: a case holds its backend inline, and a rig's description is several times the
    /// size of the rest of a case, which a sweep of 10⁵ plant cases would pay for each.
    Hardware(Box<HardwareConfig>),
    /// A loaded, checked plugin library and its `backend.config` as TOML text.
    Plugin { library: softtrack_plugin::Library, config: String },
}

#[derive(Clone, Debug, PartialEq)]
pub struct JointPlan {
    /// Its name in the file.
    pub name: String,
    /// Its place in [`CaseCommon::robot`], and so in every per-joint array of the Backend contract.
    pub index: usize,
    pub model: JointModel,
    pub controller: JointController,
    pub law: ControllerLaw,
    /// Shared by the cases that track the same reference, as a sweep's points mostly do.
    pub trajectory: std::sync::Arc<Trajectory>,
    pub abort_margin_rad: f64,
}

/// What the controller is, for the plan printout and the logs.
#[derive(Clone, Debug, PartialEq)]
pub enum ControllerLaw {
    Gpi { k: [f64; 4], xi_wn: Option<(f64, f64)> },
    Pid { kp: f64, ki: f64, kd: f64, filter_rad_per_s: f64 },
    OpenLoop(crate::experiment::control::Prbs),
}

/// Load, merge and validate an experiment file with `--set` overrides applied last. A file
/// with `entries` is a protocol: see the `protocol` module.
pub fn load(path: &Path, overrides: &[String]) -> Result<Plan, ConfigError> {
    let (table, sources) = source::load(path)?;
    if table.contains_key("entries") {
        return protocol::load(path, table, &sources, overrides);
    }
    experiment(path, table, &sources, overrides)
}

/// A case again from its resolved configuration (as run.json records it): what ran, whatever
/// the experiment file says now.
pub fn resolved_case(resolved: Table) -> Result<Case, ConfigError> {
    validate::case(None, resolved, &source::Sources::default(), &validate::Memo::default()).map(|(_, case)| case)
}

/// An experiment file's plan, from its table as read and merged with what it extends.
fn experiment(
    path: &Path,
    mut table: Table,
    sources: &source::Sources,
    overrides: &[String],
) -> Result<Plan, ConfigError> {
    let mut override_sources = source::Sources::default();
    let mut override_tables = Vec::new();
    for arg in overrides {
        override_tables.push(source::parse_override(arg, &mut override_sources)?);
    }
    let override_tables = std::sync::Arc::new(override_tables);
    let cases = match table.remove("cases") {
        None => vec![(None, Table::new())],
        Some(Value::Table(cases)) if !cases.is_empty() => {
            let mut out = Vec::new();
            for (name, v) in cases {
                match v {
                    // `name` is the experiment's (its results folder): a case's name is its
                    // table's. Before, a case's `name` silently renamed the whole run.
                    Value::Table(t) if t.contains_key("name") => {
                        let key = format!("cases.{name}.name");
                        return Err(ConfigError::at(
                            sources.value(&key),
                            &key,
                            t.get("name").map(Value::to_string),
                            format!("names the experiment, not a case: this case is named by its table, `{name}`"),
                        ));
                    }
                    Value::Table(t) => out.push((Some(name), t)),
                    other => {
                        let key = format!("cases.{name}");
                        return Err(ConfigError::at(
                            sources.value(&key),
                            &key,
                            Some(other.to_string()),
                            "must be a table of keys that this case changes",
                        ));
                    }
                }
            }
            out
        }
        Some(other) => {
            return Err(ConfigError::at(
                sources.value("cases"),
                "cases",
                Some(other.to_string()),
                "must be a non-empty table of named cases, e.g. [cases.gpi]",
            ));
        }
    };
    let points = std::sync::Arc::new(sweep::points(table.remove("sweep"), &sources)?);
    let mut plan_cases = Vec::with_capacity(cases.len() * points.len());
    let mut header = None;
    let mut inputs = sources.files.clone();
    // The first case that drives a rig, and its backend: every other must drive the same.
    let mut first_rig: Option<(String, BackendPlan)> = None;
    let memo = validate::Memo::default();
    let mut sharing = Sharing::default();
    for (case_name, case_table) in &cases {
        // What every point of this case starts from, merged once.
        let mut base = table.clone();
        source::merge(&mut base, case_table.clone());
        let base = std::sync::Arc::new(base);
        // The points are validated side by side, each on its own (a sweep of 10⁵ spends
        // seconds here), a thousand at a time; what they share is then worked out in their
        // order, so the plan and the first error reported are the same as one by one, and an
        // error in the first points is reported without validating the rest.
        let build = |i: usize| {
            let point = points.point(i, sources)?;
            let in_sweep = !point.keys.is_empty();
            let point_ref = in_sweep.then(|| (points.clone(), i));
            let resolved = Resolved { base: base.clone(), point: point_ref, overrides: override_tables.clone() };
            let merged = resolved.table();
            // Keys inside a case were written under `cases.<name>.`; errors in the merged
            // table name them by their plain path, so the case's origins are laid over the
            // file's, then the sweep point's, then the command line's.
            let prefix = case_name.as_ref().map(|n| format!("cases.{n}.")).unwrap_or_default();
            let case_sources = sources.layered(&prefix, &point.sources.layered("", &override_sources));
            let (raw_header, mut case) = validate::case(case_name.as_deref(), merged, &case_sources, &memo)?;
            let keys = joint_keys(&case.joints);
            if !point.suffix.is_empty() {
                case.name = format!("{}{}", case.name, point.suffix).into();
            }
            case.resolved = resolved;
            // A run opens the rig once and runs its trials one after the other on it.
            let drives_rig = match &case.backend {
                BackendPlan::Hardware(_) => true,
                BackendPlan::Plugin { library, .. } => library.is_real_time(),
                BackendPlan::Plant { .. } => false,
            };
            let rig = drives_rig.then(|| case_sources.key("backend"));
            Ok((raw_header, case, rig, keys))
        };
        const CHUNK: usize = 1024;
        for chunk in (0..points.len()).step_by(CHUNK) {
            let built: Vec<Result<_, ConfigError>> =
                (chunk..points.len().min(chunk + CHUNK)).into_par_iter().map(&build).collect();
            for result in built {
                let (raw_header, mut case, rig, keys) = result?;
                sharing.share(&mut case, plan_cases.last(), keys);
                header.get_or_insert(raw_header);
                match (&first_rig, rig) {
                    (Some((first, theirs)), Some(origin)) if case.backend != *theirs => {
                        return Err(ConfigError::at(
                            origin,
                            "backend",
                            None,
                            format!(
                                "must be the same as case {first}'s: a run drives one rig (or real-time plugin), opened once"
                            ),
                        ));
                    }
                    (None, Some(_)) => first_rig = Some((case.name.to_string(), case.backend.clone())),
                    _ => {}
                }
                add_inputs(&mut inputs, case.inputs());
                plan_cases.push(case);
            }
        }
    }
    let (name, description, seed) = header.expect("at least one case");
    Ok(Plan {
        name,
        description,
        source: path.to_path_buf(),
        overrides: overrides.to_vec(),
        seed,
        cases: plan_cases,
        inputs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    thread_local! {
        /// How many plans [`joint_key`] has spelled out on this thread.
        pub(super) static SPELLED_OUT: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
    }

    #[test]
    fn a_joint_plan_seen_a_few_points_back_is_keyed_without_being_spelled_out_again() {
        let plan = load(&experiments().join("q5.toml"), &[]).unwrap();
        // On a thread of its own, which has keyed nothing yet.
        std::thread::spawn(move || seen_a_few_points_back(&plan.cases[0].joints)).join().unwrap();
    }

    fn seen_a_few_points_back(first: &[std::sync::Arc<JointPlan>]) {
        // Three F/E plans that come back in turn, as a sweep's fastest axis does, and one
        // AB/AD plan throughout.
        let fe: Vec<std::sync::Arc<JointPlan>> = (0..3)
            .map(|k| {
                let mut joint = JointPlan::clone(&first[1]);
                joint.abort_margin_rad += f64::from(k) * 1e-3;
                std::sync::Arc::new(joint)
            })
            .collect();
        let before = SPELLED_OUT.get();
        let mut keys = Vec::new();
        for point in 0..12 {
            keys.push(joint_keys(&[first[0].clone(), fe[point % 3].clone()]));
        }
        assert_eq!(SPELLED_OUT.get() - before, 4, "one AB/AD plan and three F/E plans");
        for (point, k) in keys.iter().enumerate() {
            assert_eq!(k[0], joint_key(&first[0]));
            assert_eq!(k[1], joint_key(&fe[point % 3]));
        }
        assert_ne!(keys[0][1], keys[1][1]);
        // Past what is remembered, a plan is spelled out again, and still gets its own key.
        let many: Vec<std::sync::Arc<JointPlan>> = (0..=KEYS_REMEMBERED)
            .map(|k| {
                let mut joint = JointPlan::clone(&first[1]);
                joint.abort_margin_rad = 0.5 + k as f64 * 1e-3;
                std::sync::Arc::new(joint)
            })
            .collect();
        for joint in many.iter().chain(&many[..1]) {
            joint_keys(&[first[0].clone(), joint.clone()]);
        }
        let before = SPELLED_OUT.get();
        assert_eq!(joint_keys(&[first[0].clone(), many[1].clone()])[1], joint_key(&many[1]));
        assert_eq!(SPELLED_OUT.get() - before, 2, "many[1] was forgotten, then spelled out once more by the check");
    }

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("softtrack-config-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn experiments() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments")
    }

    /// Each joint of a sweep's cases is one allocation per distinct plan: shared exactly when
    /// equal, whichever cases they are.
    #[test]
    fn a_sweeps_cases_share_each_joint_plan_they_have_alike() {
        let plan = load(&experiments().join("sweep-gains.toml"), &[]).unwrap();
        assert_eq!(plan.cases.len(), 12);
        for j in 0..plan.cases[0].joints.len() {
            let plans: Vec<&std::sync::Arc<JointPlan>> = plan.cases.iter().map(|c| &c.joints[j]).collect();
            for a in &plans {
                for b in &plans {
                    assert_eq!(std::sync::Arc::ptr_eq(a, b), ***a == ***b, "joint {j}");
                }
            }
        }
        for case in &plan.cases {
            let first = &plan.cases[0];
            assert!(std::sync::Arc::ptr_eq(&case.robot, &first.robot));
            assert!(std::sync::Arc::ptr_eq(&case.description, &first.description));
            assert!(std::sync::Arc::ptr_eq(&case.initial_rad, &first.initial_rad));
            assert!(std::sync::Arc::ptr_eq(&case.ros2, &first.ros2));
        }
        // AB/AD's plan is its (wn, xi): six for the twelve points, each with and without noise.
        let mut abad: Vec<*const JointPlan> = plan.cases.iter().map(|c| std::sync::Arc::as_ptr(&c.joints[0])).collect();
        abad.sort();
        abad.dedup();
        assert_eq!(abad.len(), 6);
    }

    #[test]
    fn every_shipped_experiment_validates() {
        let top = std::fs::read_dir(experiments()).unwrap();
        let examples = std::fs::read_dir(experiments().join("examples")).unwrap();
        for entry in top.chain(examples) {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") && path.file_name() != Some("defaults.toml".as_ref()) {
                load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            }
        }
    }

    #[test]
    fn paper_trial_counts() {
        let count = |f: &str| load(&experiments().join(f), &[]).unwrap().trials();
        let q: u64 = (1..=8).map(|i| count(&format!("q{i}.toml"))).sum();
        assert_eq!(q, 60);
        let h: u64 = "abcdef".chars().map(|c| count(&format!("harmonic-{c}.toml"))).sum();
        assert_eq!(h, 25);
    }

    #[test]
    fn a_case_that_switches_controller_kind_does_not_inherit_the_old_keys() {
        let plan = load(&experiments().join("gpi-vs-pid.toml"), &[]).unwrap();
        assert_eq!(plan.cases.len(), 2);
        assert!(matches!(plan.cases[0].joints[0].law, ControllerLaw::Gpi { .. }));
        assert!(matches!(plan.cases[1].joints[0].law, ControllerLaw::Pid { .. }));
        assert_eq!(&*plan.cases[1].name, "pid");
    }

    #[test]
    fn extends_cycle_is_an_error_not_a_stack_overflow() {
        let d = dir("cycle");
        std::fs::write(d.join("a.toml"), "extends = \"b.toml\"\n").unwrap();
        std::fs::write(d.join("b.toml"), "extends = \"a.toml\"\n").unwrap();
        let e = load(&d.join("a.toml"), &[]).unwrap_err().to_string();
        assert!(e.contains("`extends` forms a cycle"), "{e}");
    }

    #[test]
    fn error_in_a_case_points_into_the_case_table() {
        let d = dir("case-error");
        let defaults = experiments().join("defaults.toml");
        let text = format!(
            "extends = {:?}\nname = \"x\"\nactuators = [\"abad\"]\njoints.abad.trajectory = {{ kind = \"quintic\", target_rad = 0.5, move_s = 20.0 }}\n\n[cases.slow.joints.abad.controller]\nwn_rad_per_s = -1.0\n",
            defaults.display().to_string()
        );
        std::fs::write(d.join("x.toml"), text).unwrap();
        let e = load(&d.join("x.toml"), &[]).unwrap_err();
        assert_eq!(e.key, "joints.abad.controller.wn_rad_per_s");
        assert!(matches!(e.origin, Some(Origin::File { line: 7, col: 16, .. })), "{e}");
    }

    /// The points are validated side by side, in chunks: the error reported must still be the
    /// first point's in the sweep's order, here two bad values past the first chunk.
    #[test]
    fn a_sweep_reports_its_first_bad_point_in_order() {
        let d = dir("first-bad-point");
        let mut xi: Vec<String> = (0..1200).map(|i| format!("{:.4}", 0.6 + i as f64 * 1e-4)).collect();
        xi[1100] = "-2.0".into();
        xi[1150] = "-3.0".into();
        let text = format!(
            "extends = {:?}\nname = \"x\"\n[sweep.grid]\n\"joints.abad.controller.xi\" = [{}]\n",
            experiments().join("q1.toml").display().to_string(),
            xi.join(", ")
        );
        std::fs::write(d.join("x.toml"), text).unwrap();
        let e = load(&d.join("x.toml"), &[]).unwrap_err();
        assert_eq!((e.key.as_str(), e.value.as_deref()), ("joints.abad.controller.xi", Some("-2.0")), "{e}");
    }

    #[test]
    fn set_cases_and_sweeps_reach_a_joint_of_any_name() {
        let d = dir("any-name");
        let gripper = experiments().join("examples/gripper.toml");
        let text = format!(
            "extends = {:?}\n[cases.soft]\njoints.index.controller.wn_rad_per_s = 5.0\n[cases.firm]\n\
             [sweep.grid]\n\"joints.thumb.controller.xi\" = [0.8, 1.0]\n",
            gripper.display().to_string()
        );
        std::fs::write(d.join("g.toml"), text).unwrap();
        let plan = load(
            &d.join("g.toml"),
            &["joints.middle.controller.kp=120".into(), "actuators=[\"thumb\", \"middle\"]".into()],
        )
        .unwrap();
        assert_eq!(plan.cases.len(), 4, "2 cases x 2 sweep points");
        for case in &plan.cases {
            let names: Vec<&str> = case.robot.iter().map(|j| j.name.as_str()).collect();
            assert_eq!(names, ["thumb", "index", "middle"], "the file's order");
            let driven: Vec<(&str, usize)> = case.joints.iter().map(|j| (j.name.as_str(), j.index)).collect();
            assert_eq!(driven, [("thumb", 0), ("middle", 2)]);
            assert!(matches!(case.joints[1].law, ControllerLaw::Pid { kp, .. } if kp == 120.0));
            let ControllerLaw::Gpi { xi_wn: Some((xi, _)), .. } = case.joints[0].law else {
                panic!("{:?}", case.joints[0].law)
            };
            assert!(xi == 0.8 || xi == 1.0);
        }
        assert_eq!(plan.cases.iter().map(|c| c.sweep().len()).collect::<Vec<_>>(), [1, 1, 1, 1]);
    }

    #[test]
    fn two_joints_swept_in_the_same_gain_are_told_apart_in_case_names() {
        let d = dir("same-leaf");
        let text = format!(
            "extends = {:?}\n[sweep.grid]\n\"joints.abad.controller.wn_rad_per_s\" = [5.0, 6.0]\n\
             \"joints.abad.controller.xi\" = [0.8]\n\"joints.fe.controller.wn_rad_per_s\" = [6.0, 5.0]\n",
            experiments().join("q5.toml").display().to_string()
        );
        std::fs::write(d.join("s.toml"), text).unwrap();
        let plan = load(&d.join("s.toml"), &[]).unwrap();
        let names: Vec<&str> = plan.cases.iter().map(|c| &*c.name).collect();
        let name =
            |a: &str, f: &str| format!("q5-abad.controller.wn_rad_per_s={a}-xi=0.8-fe.controller.wn_rad_per_s={f}");
        assert_eq!(names, [name("5.0", "6.0"), name("5.0", "5.0"), name("6.0", "6.0"), name("6.0", "5.0")]);
        // One key swept both ways is refused, naming where.
        let text = format!(
            "extends = {:?}\n[sweep.grid]\n\"joints.abad.controller.xi\" = [0.8]\n\
             [sweep.list]\n\"joints.abad.controller.xi\" = [0.9]\n",
            experiments().join("q5.toml").display().to_string()
        );
        std::fs::write(d.join("twice.toml"), text).unwrap();
        let err = load(&d.join("twice.toml"), &[]).err().expect("refused").to_string();
        assert!(err.contains("sweep.list.joints.abad.controller.xi") && err.contains("sweep a key once"), "{err}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_sweep_labels_each_key_by_as_few_last_parts_as_tell_it_apart() {
        let keys =
            ["joints.abad.controller.wn_rad_per_s", "joints.abad.controller.xi", "joints.fe.controller.wn_rad_per_s"];
        assert_eq!(sweep::labels(&keys), ["abad.controller.wn_rad_per_s", "xi", "fe.controller.wn_rad_per_s"]);
        assert_eq!(sweep::labels(&["a.b.c", "b.c", "x.c"]), ["a.b.c", "b.c", "x.c"]);
        assert_eq!(sweep::labels(&["backend.plant.imu_noise_rad.abad"]), ["abad"]);
    }

    #[test]
    fn override_wins_over_file_and_case() {
        let plan = load(&experiments().join("gpi-vs-pid.toml"), &["repetitions=2".into()]).unwrap();
        assert!(plan.cases.iter().all(|c| c.repetitions == 2));
    }
}
