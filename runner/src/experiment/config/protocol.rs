//! Protocol files: experiment files run as one, into one run folder with one set of tables.
//! `experiments/paper.toml` is the paper's whole protocol.
//!
//! ```toml
//! name = "paper"
//! seed = 2024                  # optional: set on every entry; otherwise each keeps its own
//! [[entries]]
//! file = "q1.toml"             # relative to this file
//! set = ["repetitions=2"]      # optional, like --set, applied to this entry only
//! ```
//!
//! Each entry is loaded as if run alone, its `set` after its own keys and the command line's
//! `--set` after those, so a case gives the same trials alone or in a protocol.

use std::path::Path;

use serde::Deserialize;
use toml::Table;

use super::source::Sources;
use super::validate::{error_at, whole};
use super::{BackendPlan, ConfigError, Plan};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProtocol {
    name: String,
    #[serde(default)]
    description: String,
    seed: Option<u64>,
    entries: Vec<RawEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEntry {
    file: String,
    #[serde(default)]
    set: Vec<String>,
}

pub(super) fn load(path: &Path, table: Table, sources: &Sources, overrides: &[String]) -> Result<Plan, ConfigError> {
    let raw: RawProtocol = whole(&table, sources)?;
    if raw.entries.is_empty() {
        return Err(error_at(&table, sources, "entries", "must list at least one experiment file"));
    }
    let base = path.parent().unwrap_or(Path::new(""));
    let mut cases = Vec::new();
    // Each case's name with the entry it came from.
    let mut entry_of: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
    let mut inputs = sources.files.clone();
    for (i, entry) in raw.entries.iter().enumerate() {
        let key = format!("entries[{i}].file");
        let file = base.join(&entry.file);
        let (entry_table, entry_sources) = super::source::load(&file).map_err(|e| match e.origin {
            // A file that cannot be read is reported at the entry that names it.
            None => error_at(&table, sources, &key, e.message.clone()),
            Some(_) => e,
        })?;
        if entry_table.contains_key("entries") {
            return Err(error_at(&table, sources, &key, "is a protocol; a protocol's entries are experiment files"));
        }
        let mut sets: Vec<String> = raw.seed.map(|s| format!("seed={s}")).into_iter().collect();
        sets.extend(entry.set.iter().cloned());
        sets.extend(overrides.iter().cloned());
        let plan = super::experiment(&file, entry_table, &entry_sources, &sets)?;
        super::add_inputs(&mut inputs, &plan.inputs);
        for case in plan.cases {
            if let Some(earlier) = entry_of.insert(case.name.to_string(), i) {
                return Err(error_at(
                    &table,
                    sources,
                    &key,
                    format!("has a case `{}`, which an earlier entry has too (entry {earlier})", case.name),
                ));
            }
            cases.push(case);
        }
    }
    // A run drives at most one rig, as within a file.
    let mut rigs = cases.iter().filter(|c| {
        matches!(&c.backend, BackendPlan::Hardware(_))
            || matches!(&c.backend, BackendPlan::Plugin { library, .. } if library.is_real_time())
    });
    if let Some(first) = rigs.next()
        && let Some(other) = rigs.find(|c| c.backend != first.backend)
    {
        return Err(error_at(
            &table,
            sources,
            "entries",
            format!("cases {} and {} drive different rigs: a run drives one rig, opened once", first.name, other.name),
        ));
    }
    let seed = raw.seed.unwrap_or_else(|| cases[0].seed);
    Ok(Plan {
        name: raw.name,
        description: raw.description,
        source: path.to_path_buf(),
        overrides: overrides.to_vec(),
        seed,
        cases,
        inputs,
    })
}
