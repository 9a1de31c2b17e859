//! Sweeps: a file's `[sweep]` expands each of its cases into one case per point.
//!
//! ```toml
//! [sweep.grid]                 # every combination
//! "joints.abad.controller.wn_rad_per_s" = [4.0, 6.1, 8.0]
//! "joints.abad.controller.xi" = [0.7, 0.9]
//! [sweep.list]                 # side by side: equal lengths, the n-th values together
//! "backend.plant.imu_noise_rad.abad" = [0.0, 4e-5]
//! "backend.plant.imu_vibration_noise_rad" = [0.0, 6e-5]
//! ```
//!
//! A point's values are applied like `--set`, after the file's keys and before the command
//! line's. Its case is named `<case>-<label>=<value>-…`, each key's label being its last
//! part, or as many of its last parts as tell it from the other swept keys
//! (`abad.controller.wn_rad_per_s` beside `fe.controller.wn_rad_per_s`), so each point has its
//! own trials and seeds, the same whichever other points run.

use toml::{Table, Value};

use super::ConfigError;
use super::source::{Sources, override_table};

/// Most cases one sweep may make: a typo in a grid should not plan a billion trials.
pub const MAX_POINTS: usize = 100_000;

/// A swept value as case names (and a case's sweep point) show it: a string without its quotes.
pub fn shown(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        v => v.to_string(),
    }
}

/// One point: the suffix of its case names, and its overrides with their origins.
pub struct Point {
    pub suffix: String,
    /// Each swept key's parts with its value, in order: the point's keys over its case's.
    pub keys: Vec<(std::sync::Arc<[String]>, Value)>,
    pub sources: Sources,
}

fn err(sources: &Sources, key: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::at(sources.value(key), key, None, message)
}

/// A sweep's points, each made when asked for: a sweep of 10⁵ points holds its axes, not
/// its points.
#[derive(Debug)]
pub struct Grid {
    /// Per axis, its entries; per entry, each key's `sweep.<kind>.<key>` path, the value's
    /// index in its list and the value. (A list is one axis of several keys.)
    axes: Vec<Vec<Vec<(String, usize, Value)>>>,
    /// Each key's `sweep.<kind>.<key>` path with its label.
    labels: std::collections::HashMap<String, String>,
    /// Each key's path with the key's parts, which every point of it shares.
    parts: std::collections::HashMap<String, std::sync::Arc<[String]>>,
    /// Per axis and entry, as `axes`: each key dotted with its value as case names show it,
    /// for the tables; a point's are these, shared by every point with that entry.
    cells: Vec<Vec<Vec<(std::sync::Arc<str>, std::sync::Arc<str>)>>>,
    /// Per axis and entry, what it adds to a case's name (`-<label>=<value>` for each of its
    /// keys): made once, not for every point (a tenth of a 10⁵ sweep's planning).
    suffixes: Vec<Vec<String>>,
    len: usize,
    /// The `[sweep]` table it was made from, as written: run.json records a large sweep's
    /// points as it, and [`points`] makes the same grid from it again.
    table: Table,
}

impl PartialEq for Grid {
    /// The same points, in the same order, with the same names: `cells` and `suffixes` follow
    /// from the rest.
    fn eq(&self, other: &Grid) -> bool {
        self.axes == other.axes && self.labels == other.labels && self.parts == other.parts && self.len == other.len
    }
}

/// The parts (none empty) of the key a `sweep.<kind>.<key>` path sweeps, if it is one.
fn swept_key(path: &str) -> Option<std::sync::Arc<[String]>> {
    let key = path.split_once('.').and_then(|(_, rest)| rest.split_once('.')).map_or("", |(_, k)| k);
    let parts: Vec<String> = key.split('.').map(str::to_string).collect();
    (!parts.iter().any(String::is_empty)).then(|| parts.into())
}

/// Each of `keys` (dotted) by its label: its last part, or its last parts as far back as they
/// differ from every other key's, so that no two keys share a label.
pub fn labels(keys: &[&str]) -> Vec<String> {
    let parts: Vec<Vec<&str>> = keys.iter().map(|k| k.split('.').collect()).collect();
    fn ends<'a>(p: &'a [&'a str], n: usize) -> &'a [&'a str] {
        &p[p.len().saturating_sub(n)..]
    }
    parts
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let n = (1..=p.len())
                .find(|&n| parts.iter().enumerate().all(|(j, q)| j == i || ends(q, n) != ends(p, n)))
                .unwrap_or(p.len());
            ends(p, n).join(".")
        })
        .collect()
}

impl Grid {
    pub fn len(&self) -> usize {
        self.len
    }

    /// The `[sweep]` table it was made from.
    pub fn table(&self) -> &Table {
        &self.table
    }

    /// What point `i`'s case name adds to its case's: `-<label>=<value>` for each key.
    pub fn suffix(&self, i: usize) -> String {
        self.places(i).map(|(axis, entry)| self.suffixes[axis][entry].as_str()).collect()
    }

    /// Point `i`'s entry of each axis, by its place: every combination of one entry per
    /// axis, the first axis slowest.
    fn places(&self, i: usize) -> impl Iterator<Item = (usize, usize)> {
        let mut rest = i;
        let mut picks = vec![0; self.axes.len()];
        for (pick, axis) in picks.iter_mut().zip(&self.axes).rev() {
            *pick = rest % axis.len();
            rest /= axis.len();
        }
        picks.into_iter().enumerate()
    }

    /// Point `i`'s entry of each axis.
    fn picks(&self, i: usize) -> impl Iterator<Item = &Vec<(String, usize, Value)>> {
        self.places(i).map(|(axis, entry)| &self.axes[axis][entry])
    }

    /// Point `i`'s keys, dotted, each with its value as the case names show it, of a grid
    /// whose points were made once (which checked the keys).
    pub fn cells(&self, i: usize) -> impl Iterator<Item = &(std::sync::Arc<str>, std::sync::Arc<str>)> {
        self.places(i).flat_map(|(axis, entry)| &self.cells[axis][entry])
    }

    /// Point `i`'s keys (parts and value), as [`point`](Grid::point) gives them, of a grid
    /// whose points were made once (which checked the keys).
    pub fn keys(&self, i: usize) -> Vec<(std::sync::Arc<[String]>, Value)> {
        self.picks(i)
            .flatten()
            .filter_map(|(path, _, value)| Some((std::sync::Arc::clone(self.parts.get(path)?), value.clone())))
            .collect()
    }

    /// Point `i` (< `len`): every combination of one entry per axis, the first axis slowest.
    pub fn point(&self, i: usize, sources: &Sources) -> Result<Point, ConfigError> {
        let mut point = Point { suffix: String::new(), keys: Vec::new(), sources: Sources::default() };
        for entry in self.picks(i) {
            for (path, index, value) in entry {
                let Some(parts) = self.parts.get(path) else {
                    return Err(err(sources, path, "expected a dotted key, e.g. \"joints.abad.controller.xi\""));
                };
                let origin = sources.value(&format!("{path}[{index}]"));
                override_table(parts, Value::Boolean(false), origin, &mut point.sources);
                point.keys.push((std::sync::Arc::clone(parts), value.clone()));
            }
        }
        point.suffix = self.suffix(i);
        Ok(point)
    }
}

/// The grid of a `[sweep]` table as [`Grid::table`] gives it (run.json records a large
/// sweep's points so): the same points, made by the same rules.
pub fn grid(table: Table) -> Result<Grid, ConfigError> {
    points(Some(Value::Table(table)), &Sources::default())
}

/// The points of `sweep` (the file's `[sweep]` table), or one empty point without one.
pub fn points(sweep: Option<Value>, sources: &Sources) -> Result<Grid, ConfigError> {
    let Some(sweep) = sweep else {
        return Ok(Grid {
            axes: Vec::new(),
            labels: Default::default(),
            parts: Default::default(),
            cells: Vec::new(),
            suffixes: Vec::new(),
            len: 1,
            table: Table::new(),
        });
    };
    let Value::Table(mut sweep) = sweep else {
        return Err(err(sources, "sweep", "must be a table with [sweep.grid] and/or [sweep.list]"));
    };
    let table = sweep.clone();
    let mut axes: Vec<Vec<Vec<(String, usize, Value)>>> = Vec::new();
    let take = |sweep: &mut Table, kind: &str| -> Result<Vec<(String, Vec<Value>)>, ConfigError> {
        let table = format!("sweep.{kind}");
        match sweep.remove(kind) {
            None => Ok(Vec::new()),
            Some(Value::Table(t)) => t
                .into_iter()
                .map(|(key, v)| match v {
                    Value::Array(values) if !values.is_empty() => Ok((key, values)),
                    _ => Err(err(sources, &format!("{table}.{key}"), "must be a non-empty list of values")),
                })
                .collect(),
            Some(_) => Err(err(sources, &table, "must be a table of \"dotted.key\" = [values]")),
        }
    };
    let grid = take(&mut sweep, "grid")?;
    let list = take(&mut sweep, "list")?;
    if let Some(other) = sweep.keys().next() {
        return Err(err(sources, &format!("sweep.{other}"), "unknown key, expected `grid` or `list`"));
    }
    for (key, values) in &grid {
        axes.push(values.iter().enumerate().map(|(i, v)| vec![(format!("sweep.grid.{key}"), i, v.clone())]).collect());
    }
    if let Some((first, values)) = list.first() {
        for (key, other) in &list[1..] {
            if other.len() != values.len() {
                return Err(err(
                    sources,
                    &format!("sweep.list.{key}"),
                    format!(
                        "has {} values, but sweep.list.{first} has {}: a list sweeps its keys side by side",
                        other.len(),
                        values.len()
                    ),
                ));
            }
        }
        axes.push(
            (0..values.len())
                .map(|i| list.iter().map(|(key, vs)| (format!("sweep.list.{key}"), i, vs[i].clone())).collect())
                .collect(),
        );
    }
    let paths: Vec<String> = grid
        .iter()
        .map(|(k, _)| format!("sweep.grid.{k}"))
        .chain(list.iter().map(|(k, _)| format!("sweep.list.{k}")))
        .collect();
    let keys: Vec<&str> = grid.iter().chain(&list).map(|(k, _)| k.as_str()).collect();
    if let Some((key, _)) = list.iter().find(|(key, _)| grid.iter().any(|(k, _)| k == key)) {
        return Err(err(sources, &format!("sweep.list.{key}"), "is swept in sweep.grid too: sweep a key once"));
    }
    let parts: std::collections::HashMap<String, std::sync::Arc<[String]>> =
        paths.iter().filter_map(|p| Some((p.clone(), swept_key(p)?))).collect();
    let labels: std::collections::HashMap<String, String> = paths.into_iter().zip(labels(&keys)).collect();
    let count = axes.iter().try_fold(1usize, |n, a| n.checked_mul(a.len())).unwrap_or(usize::MAX);
    if count > MAX_POINTS {
        return Err(err(sources, "sweep", format!("makes {count} cases, more than {MAX_POINTS}")));
    }
    let cells = axes
        .iter()
        .map(|axis| {
            axis.iter()
                .map(|entry| {
                    entry
                        .iter()
                        .filter_map(|(path, _, value)| {
                            let parts: &std::sync::Arc<[String]> = parts.get(path)?;
                            Some((parts.join(".").into(), shown(value).into()))
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    let suffixes = axes
        .iter()
        .map(|axis| {
            axis.iter()
                .map(|entry| {
                    let mut suffix = String::new();
                    for (path, _, value) in entry {
                        if let Some(label) = labels.get(path) {
                            suffix += &format!("-{label}={}", shown(value));
                        }
                    }
                    suffix
                })
                .collect()
        })
        .collect();
    Ok(Grid { axes, labels, parts, cells, suffixes, len: count, table })
}
