//! Layers only point down: no module of the runner imports from a module that imports it,
//! directly or through others. Read off the source: every `crate::<module>` outside the
//! file's tests (from its `#[cfg(test)]` on) is an import of that top-level module.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Each top-level module of runner/src with the modules it names.
fn imports(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut files = vec![src.to_path_buf()];
    while let Some(path) = files.pop() {
        if path.is_dir() {
            files.extend(std::fs::read_dir(&path).unwrap().map(|e| e.unwrap().path()));
            continue;
        }
        if path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let relative = path.strip_prefix(src).unwrap();
        let first = relative.components().next().unwrap().as_os_str().to_str().unwrap();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let code = text.split("#[cfg(test)]").next().unwrap();
        let deps = graph.entry(module.clone()).or_default();
        for (at, _) in code.match_indices("crate::") {
            let name: String = code[at + 7..].chars().take_while(|c| c.is_ascii_lowercase() || *c == '_').collect();
            if !name.is_empty() && name != module {
                deps.insert(name);
            }
        }
    }
    graph
}

/// A cycle through `start`, if there is one, as the modules along it.
fn cycle_from(graph: &BTreeMap<String, BTreeSet<String>>, start: &str) -> Option<Vec<String>> {
    let mut stack = vec![(start.to_string(), vec![start.to_string()])];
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
                longer.push(next.clone());
                stack.push((next.clone(), longer));
            }
        }
    }
    None
}

#[test]
fn no_module_of_the_runner_imports_one_that_imports_it() {
    let graph = imports(&crate::util::root().join("runner/src"));
    assert!(graph.len() > 20, "read {} modules", graph.len());
    let cycles: Vec<String> = graph.keys().filter_map(|m| cycle_from(&graph, m)).map(|c| c.join(" -> ")).collect();
    assert!(cycles.is_empty(), "import cycles:\n{}", cycles.join("\n"));
}

/// The check itself: a cycle put in is found.
#[test]
fn the_layer_check_finds_a_cycle() {
    let mut graph = imports(&crate::util::root().join("runner/src"));
    graph.get_mut("storage").unwrap().insert("run".into());
    assert!(cycle_from(&graph, "storage").is_some());
}

/// The command line only dispatches and prints errors: it names the arguments, the commands
/// and the exit codes, and no library module, so no library work creeps back into it.
#[test]
fn the_command_line_names_only_arguments_commands_and_exit_codes() {
    let graph = imports(&crate::util::root().join("runner/src"));
    let cli: Vec<&String> =
        graph["cli"].iter().filter(|m| !["args", "commands", "exit"].contains(&m.as_str())).collect();
    assert!(cli.is_empty(), "cli.rs imports {cli:?}");
    // Nothing below the commands imports them or the arguments.
    let upward: Vec<String> = graph
        .iter()
        .filter(|(m, _)| !["cli", "commands", "args"].contains(&m.as_str()))
        .flat_map(|(m, deps)| {
            deps.iter().filter(|d| ["cli", "commands"].contains(&d.as_str())).map(move |d| format!("{m} -> {d}"))
        })
        .collect();
    assert!(upward.is_empty(), "library modules import the command line: {upward:?}");
}
