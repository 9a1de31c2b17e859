//! Where configuration comes from: experiment files, the defaults they extend, and `--set`
//! overrides; merged into one TOML table per case, with the origin of every key kept so that
//! any later error can name the file, line and column it came from.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use toml::{Table, Value};

use super::ConfigError;

/// Where a key or value was written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Origin {
    /// A position in a file: the path as the user would type it, 1-based line and column.
    File { path: PathBuf, line: usize, col: usize },
    /// A `--set key=value` argument.
    Override(String),
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File { path, line, col } => write!(f, "{}:{line}:{col}", path.display()),
            Origin::Override(arg) => write!(f, "--set {arg}"),
        }
    }
}

#[derive(Clone, Debug)]
struct Located {
    key: Origin,
    value: Origin,
}

/// The merged configuration of one experiment file and where each dotted key came from.
///
/// Origins are kept in layers, looked up from the first: a case's are its own over its
/// file's, a sweep point's over those, so that laying one over another (once a point) shares
/// the file's origins rather than copying them.
#[derive(Clone, Debug, Default)]
pub struct Sources {
    /// `(prefix, origins)`: a path `p` is looked up as `prefix + p` in `origins`.
    layers: Vec<(String, Arc<HashMap<String, Located>>)>,
    /// The experiment file itself, for errors with no better place.
    pub root: PathBuf,
    /// Every file read: the experiment file first, then each file it `extends`, in turn.
    pub files: Vec<crate::storage::Input>,
}

impl Sources {
    /// The origin of the value at `path` (`a.b[0].c`), or of its nearest ancestor.
    pub fn value(&self, path: &str) -> Origin {
        self.find(path, |l| &l.value)
    }

    /// The origin of the key at `path`, or of its nearest ancestor.
    pub fn key(&self, path: &str) -> Origin {
        self.find(path, |l| &l.key)
    }

    /// These origins with the keys under `prefix` also known without it, then `top` over all.
    pub fn layered(&self, prefix: &str, top: &Sources) -> Sources {
        let mut layers = top.layers.clone();
        if !prefix.is_empty() {
            layers.extend(self.layers.iter().map(|(q, origins)| (format!("{q}{prefix}"), origins.clone())));
        }
        layers.extend(self.layers.iter().cloned());
        Sources { layers, ..self.clone() }
    }

    /// The origins this holds itself, to add to: only a file's or an override's own, before
    /// anything is laid over them.
    fn own(&mut self) -> &mut HashMap<String, Located> {
        if self.layers.is_empty() {
            self.layers.push((String::new(), Arc::default()));
        }
        debug_assert!(self.layers.len() == 1 && self.layers[0].0.is_empty(), "origins added to layered sources");
        Arc::make_mut(&mut self.layers[0].1)
    }

    fn get(&self, path: &str) -> Option<&Located> {
        self.layers.iter().find_map(|(prefix, origins)| {
            if prefix.is_empty() { origins.get(path) } else { origins.get(&format!("{prefix}{path}")) }
        })
    }

    fn find(&self, path: &str, pick: impl Fn(&Located) -> &Origin) -> Origin {
        let mut p = path;
        loop {
            if let Some(l) = self.get(p) {
                return pick(l).clone();
            }
            match p.rfind(['.', '[']) {
                Some(i) => p = &p[..i],
                None => return Origin::File { path: self.root.clone(), line: 1, col: 1 },
            }
        }
    }
}

/// Read `path` and every file it `extends`, merged base first.
pub fn load(path: &Path) -> Result<(Table, Sources), ConfigError> {
    let mut sources = Sources { root: path.to_path_buf(), ..Sources::default() };
    let mut chain = Vec::new();
    let (text, input) = crate::storage::read_input(path, crate::storage::Limit::Experiment)
        .map_err(|e| ConfigError::bare(format!("{}: cannot read experiment file: {}", path.display(), e.reason())))?;
    sources.files.push(input);
    let table = load_chain(path, &text, &mut chain, &mut sources)?;
    Ok((table, sources))
}

/// Parse `text`, the contents of `path`, and merge it over every file it `extends`.
fn load_chain(path: &Path, text: &str, chain: &mut Vec<PathBuf>, sources: &mut Sources) -> Result<Table, ConfigError> {
    let canonical = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    if chain.contains(&canonical) {
        let cycle: Vec<String> = chain.iter().map(|p| p.display().to_string()).collect();
        return Err(ConfigError::bare(format!(
            "{}: `extends` forms a cycle: {} -> {}",
            path.display(),
            cycle.join(" -> "),
            path.display()
        )));
    }
    chain.push(canonical);
    let mut table: Table = toml::from_str(text).map_err(|e| {
        let origin = match e.span() {
            Some(span) => file_origin(path, text, span.start),
            None => Origin::File { path: path.to_path_buf(), line: 1, col: 1 },
        };
        ConfigError::at(origin, "", None, format!("invalid TOML: {}", e.message().trim()))
    })?;
    let mut own = HashMap::new();
    if let Ok(doc) = toml::de::DeTable::parse(text) {
        record_spans(path, text, "", doc.get_ref(), &mut own);
    }

    let base = match table.remove("extends") {
        None => None,
        Some(Value::String(rel)) => {
            let target = path.parent().unwrap_or(Path::new(".")).join(&rel);
            // A file that cannot be read is reported at the key that names it.
            let (text, input) =
                crate::storage::read_input(&target, crate::storage::Limit::Experiment).map_err(|e| ConfigError {
                    origin: own.get("extends").map(|l: &Located| l.value.clone()),
                    key: "extends".into(),
                    value: Some(format!("{rel:?}")),
                    message: if e.is_not_found() {
                        format!("no such file {}", target.display())
                    } else {
                        e.to_string()
                    },
                })?;
            sources.files.push(input);
            Some(load_chain(&target, &text, chain, sources)?)
        }
        Some(other) => {
            return Err(ConfigError::at(
                own.get("extends").map(|l| l.value.clone()).unwrap_or_else(|| sources.value("")),
                "extends",
                Some(other.to_string()),
                "must be a string: the path of the file this one extends, relative to it",
            ));
        }
    };
    chain.pop();
    // The file's own keys win over those of the file it extends.
    sources.own().extend(own);
    Ok(match base {
        Some(mut base) => {
            merge(&mut base, table);
            base
        }
        None => table,
    })
}

/// Deep-merge `top` over `base`: tables merge key by key, anything else is replaced. A table
/// with a `kind` that differs from the base's replaces it whole, so switching a controller
/// from `gpi` to `pid` does not inherit the GPI's keys.
pub fn merge(base: &mut Table, top: Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(Value::Table(b)), Value::Table(t)) if same_kind(b, &t) => merge(b, t),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn same_kind(base: &Table, top: &Table) -> bool {
    match (base.get("kind"), top.get("kind")) {
        (Some(a), Some(b)) => a == b,
        _ => true,
    }
}

/// Parse `key=value` into a one-key nested table and record its origin. The value is read as
/// a TOML value; if that fails it is taken as a string, so `--set backend.preset=linear`
/// works without quotes.
pub fn parse_override(arg: &str, sources: &mut Sources) -> Result<Table, ConfigError> {
    let origin = Origin::Override(arg.to_string());
    let Some((key, raw)) = arg.split_once('=') else {
        return Err(ConfigError::at(origin, arg, None, "expected key=value, e.g. --set repetitions=3"));
    };
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty() || !p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')) {
        return Err(ConfigError::at(origin, key, None, "expected a dotted key of letters, digits, `_` and `-`"));
    }
    let raw = raw.trim();
    let value = toml::from_str::<Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| Value::String(raw.to_string()));
    Ok(override_table(&parts, value, origin, sources))
}

/// The table that sets the dotted key `parts` to `value`, with `origin` recorded for it and
/// each of its parents: how `--set` and a sweep point change a file.
pub fn override_table<S: AsRef<str>>(parts: &[S], value: Value, origin: Origin, sources: &mut Sources) -> Table {
    let mut prefix = String::new();
    for p in parts {
        if !prefix.is_empty() {
            prefix.push('.');
        }
        prefix.push_str(p.as_ref());
        sources.own().insert(prefix.clone(), Located { key: origin.clone(), value: origin.clone() });
    }
    nested(parts, value)
}

/// The table that sets the dotted key `parts` to `value`, e.g. `{ a = { b = value } }`.
pub fn nested<S: AsRef<str>>(parts: &[S], value: Value) -> Table {
    let mut table = Table::new();
    table.insert(parts[parts.len() - 1].as_ref().to_string(), value);
    for p in parts[..parts.len() - 1].iter().rev() {
        let mut outer = Table::new();
        outer.insert(p.as_ref().to_string(), Value::Table(table));
        table = outer;
    }
    table
}

fn file_origin(path: &Path, text: &str, offset: usize) -> Origin {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    Origin::File { path: path.to_path_buf(), line, col }
}

fn record_spans(
    path: &Path,
    text: &str,
    prefix: &str,
    table: &toml::de::DeTable<'_>,
    out: &mut HashMap<String, Located>,
) {
    for (k, v) in table {
        let name = if prefix.is_empty() { k.get_ref().to_string() } else { format!("{prefix}.{}", k.get_ref()) };
        record_value(path, text, name, k.span().start, v, out);
    }
}

fn record_value(
    path: &Path,
    text: &str,
    name: String,
    key_at: usize,
    v: &toml::Spanned<toml::de::DeValue<'_>>,
    out: &mut HashMap<String, Located>,
) {
    let located = Located { key: file_origin(path, text, key_at), value: file_origin(path, text, v.span().start) };
    out.insert(name.clone(), located);
    match v.get_ref() {
        toml::de::DeValue::Table(t) => record_spans(path, text, &name, t, out),
        toml::de::DeValue::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                record_value(path, text, format!("{name}[{i}]"), item.span().start, item, out);
            }
        }
        _ => {}
    }
}
