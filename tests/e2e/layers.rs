//! Layers only point down. runner/src has one folder per layer, and a file in one folder may
//! name only modules of its own folder or of the folders below it; no module imports one that
//! imports it, directly or through others. Read off the source: every `crate::<folder>` (or
//! `crate::<folder>::<module>`) outside the file's tests (from its `#[cfg(test)]` on) is an
//! import of that module.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The layers, bottom up. `storage` is a single file beside lib.rs; the rest are folders.
const LAYERS: [&str; 7] = ["storage", "experiment", "trial", "records", "analysis", "running", "cli"];

/// A module of the runner: its layer and, inside a folder, the module's name there (`cli`'s
/// own mod.rs, the dispatch, is the module `cli`).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Module {
    layer: String,
    name: String,
}

impl std::fmt::Display for Module {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.layer == self.name { write!(f, "{}", self.layer) } else { write!(f, "{}::{}", self.layer, self.name) }
    }
}

fn rank(layer: &str) -> Option<usize> {
    LAYERS.iter().position(|l| *l == layer)
}

fn ident(text: &str) -> String {
    text.chars().take_while(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || *c == '_').collect()
}

/// The module a file under runner/src belongs to, from its path (`records/logs.rs`,
/// `cli/commands/run.rs`, `storage.rs`); None for lib.rs and main.rs.
fn module_of(relative: &Path) -> Option<Module> {
    let parts: Vec<String> =
        relative.components().map(|c| c.as_os_str().to_str().unwrap().trim_end_matches(".rs").to_string()).collect();
    match parts.as_slice() {
        [one] if one == "lib" || one == "main" => None,
        [one] => Some(Module { layer: one.clone(), name: one.clone() }),
        [layer, m] if m == "mod" => Some(Module { layer: layer.clone(), name: layer.clone() }),
        [layer, name, ..] => Some(Module { layer: layer.clone(), name: name.clone() }),
        [] => None,
    }
}

/// The modules one file's code (before its tests) names.
fn named_in(code: &str) -> BTreeSet<Module> {
    let code = code.split("#[cfg(test)]").next().unwrap();
    let mut named = BTreeSet::new();
    for (at, _) in code.match_indices("crate::") {
        let rest = &code[at + 7..];
        let layer = ident(rest);
        if layer.is_empty() {
            continue;
        }
        let after = &rest[layer.len()..];
        let name = after.strip_prefix("::").map(ident).filter(|n| !n.is_empty() && rank(&layer).is_some());
        // `crate::records::logs::read` names records::logs; `crate::storage::read` names storage.
        let name = match name {
            Some(n) if layer != "storage" => n,
            _ => layer.clone(),
        };
        named.insert(Module { layer, name });
    }
    named
}

/// Every module of the runner with the modules it names, from (path under runner/src, text).
fn graph_of<'a>(files: impl IntoIterator<Item = (&'a Path, &'a str)>) -> BTreeMap<Module, BTreeSet<Module>> {
    let mut graph: BTreeMap<Module, BTreeSet<Module>> = BTreeMap::new();
    for (relative, text) in files {
        let Some(module) = module_of(relative) else { continue };
        let mut named = named_in(text);
        named.remove(&module);
        graph.entry(module).or_default().extend(named);
    }
    graph
}

fn runner_graph() -> BTreeMap<Module, BTreeSet<Module>> {
    let src = crate::util::root().join("runner/src");
    let mut texts = Vec::new();
    let mut paths = vec![src.clone()];
    while let Some(path) = paths.pop() {
        if path.is_dir() {
            paths.extend(std::fs::read_dir(&path).unwrap().map(|e| e.unwrap().path()));
        } else if path.extension().is_some_and(|e| e == "rs") {
            texts.push((path.strip_prefix(&src).unwrap().to_path_buf(), std::fs::read_to_string(&path).unwrap()));
        }
    }
    graph_of(texts.iter().map(|(p, t)| (p.as_path(), t.as_str())))
}

/// Each import of a module in a higher layer, or of one that is no layer at all.
fn upward(graph: &BTreeMap<Module, BTreeSet<Module>>) -> Vec<String> {
    let mut found = Vec::new();
    for (module, named) in graph {
        let Some(own) = rank(&module.layer) else {
            found.push(format!("{module} is in no layer (runner/src/{}/)", module.layer));
            continue;
        };
        for other in named {
            match rank(&other.layer) {
                Some(r) if r <= own => {}
                Some(_) => found.push(format!("{module} -> {other}")),
                None => found.push(format!("{module} -> {other}, which is in no layer")),
            }
        }
    }
    found
}

/// A cycle through `start`, if there is one, as the modules along it.
fn cycle_from(graph: &BTreeMap<Module, BTreeSet<Module>>, start: &Module) -> Option<Vec<String>> {
    let mut stack = vec![(start.clone(), vec![start.to_string()])];
    let mut seen = BTreeSet::new();
    while let Some((at, path)) = stack.pop() {
        for next in graph.get(&at).into_iter().flatten() {
            if next == start {
                let mut cycle = path.clone();
                cycle.push(start.to_string());
                return Some(cycle);
            }
            if seen.insert(next.clone()) {
                let mut longer = path.clone();
                longer.push(next.to_string());
                stack.push((next.clone(), longer));
            }
        }
    }
    None
}

fn m(layer: &str, name: &str) -> Module {
    Module { layer: layer.into(), name: name.into() }
}

#[test]
fn every_file_of_the_runner_names_only_its_own_layer_and_the_layers_below() {
    let graph = runner_graph();
    assert!(graph.len() > 30, "read {} modules", graph.len());
    for layer in LAYERS {
        assert!(graph.keys().any(|m| m.layer == layer), "no module in layer {layer}");
    }
    let found = upward(&graph);
    assert!(found.is_empty(), "imports that point up:\n{}", found.join("\n"));
}

#[test]
fn no_module_of_the_runner_imports_one_that_imports_it() {
    let graph = runner_graph();
    let cycles: Vec<String> = graph.keys().filter_map(|m| cycle_from(&graph, m)).map(|c| c.join(" -> ")).collect();
    assert!(cycles.is_empty(), "import cycles:\n{}", cycles.join("\n"));
}

/// The check itself: a file of a lower folder that names a higher one is found, and so is a
/// file in a folder that is no layer; a cycle put in is found.
#[test]
fn the_layer_check_finds_an_upward_import_a_stray_folder_and_a_cycle() {
    let files = [
        (Path::new("trial/session.rs"), "use crate::records::logs::read;\nuse crate::experiment::config::Plan;"),
        (Path::new("records/logs.rs"), "use crate::trial::session::Observer;\n#[cfg(test)]\nuse crate::running::run;"),
        (Path::new("storage.rs"), "//! nothing"),
        (Path::new("helpers/misc.rs"), "use crate::storage::read;"),
    ];
    let graph = graph_of(files);
    assert_eq!(graph[&m("trial", "session")], BTreeSet::from([m("records", "logs"), m("experiment", "config")]));
    // What the tests of a file use is not an import of the file.
    assert_eq!(graph[&m("records", "logs")], BTreeSet::from([m("trial", "session")]));
    assert_eq!(
        upward(&graph),
        ["helpers::misc is in no layer (runner/src/helpers/)", "trial::session -> records::logs"]
    );
    assert!(cycle_from(&graph, &m("trial", "session")).is_some());

    let mut runner = runner_graph();
    runner.get_mut(&m("storage", "storage")).unwrap().insert(m("running", "run"));
    assert_eq!(upward(&runner), ["storage -> running::run"]);
}

/// The command line only dispatches and prints errors: cli/mod.rs names the arguments, the
/// commands and the exit codes (`running::exit`), and no library module, so no library work creeps back into
/// it; nothing below the command line names any part of it.
#[test]
fn the_command_line_names_only_arguments_commands_and_exit_codes() {
    let graph = runner_graph();
    let allowed = [m("cli", "args"), m("cli", "commands"), m("running", "exit")];
    let cli: Vec<String> =
        graph[&m("cli", "cli")].iter().filter(|d| !allowed.contains(d)).map(|d| d.to_string()).collect();
    assert!(cli.is_empty(), "cli/mod.rs imports {cli:?}");
}

/// Each folder's module doc says what it may use, and says it truly: its "May use:" line names
/// exactly the layers below it.
#[test]
fn each_folders_module_doc_names_the_layers_it_may_use() {
    let src = crate::util::root().join("runner/src");
    for (at, layer) in LAYERS.iter().enumerate().skip(1) {
        let doc = std::fs::read_to_string(src.join(layer).join("mod.rs")).unwrap();
        let line: String = doc
            .lines()
            .take_while(|l| l.starts_with("//!"))
            .map(|l| l.trim_start_matches("//!").trim())
            .collect::<Vec<_>>()
            .join(" ");
        let may = line.split("May use:").nth(1).unwrap_or_else(|| panic!("{layer}/mod.rs: no \"May use:\" in its doc"));
        let may = may.split('.').next().unwrap();
        if *layer == "cli" {
            assert!(may.contains("every layer below"), "cli/mod.rs: {may}");
            continue;
        }
        let named: BTreeSet<&str> = may.split('`').skip(1).step_by(2).collect();
        let below: BTreeSet<&str> = LAYERS[..at].iter().copied().collect();
        assert_eq!(named, below, "{layer}/mod.rs says it may use {may}");
    }
}
