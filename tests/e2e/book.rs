//! The book (docs/src, an mdBook) and README.md say only what the code does: every TOML
//! snippet is checked by `softtrack check`, every `softtrack` command is parsed by softtrack's
//! own argument parser and, unless it needs a rig, a network port or the wall clock, run in a
//! sandbox in the order a reader meets it, and must succeed. What each kind of code block
//! is for, by its info string:
//!
//! - `toml`: an experiment or a part of one. A block whose first line is `# NAME.toml` is
//!   written to the sandbox as NAME.toml, for the commands after it; a block with a top-level
//!   `name` or `extends` is a whole file, written beside the shipped experiments; any other
//!   block is a fragment, checked over `experiments/q1.toml` (it `extends` q1). Each must pass `softtrack check`.
//! - `sh`: commands, one a line (`\` continues one, `&&` chains them, `#` starts a comment).
//!   `softtrack …` and `cargo run --release -- …` are softtrack; `cargo test …` must be the
//!   README's test command; `cc` is run; any other command must name only paths that exist.
//!   A softtrack command on a rig file (one whose backend is the rig), and `probe` of the
//!   ports the book names (`/dev/ttyUSB0` for the IMU, `/dev/ttyACM0` for the board), run
//!   against a fresh `softtrack emulate` of a rig as it ships, with the emulator's ports.
//!   A path `results/<experiment>/<run-id>` (or `RUN`, or a start time) names the newest run
//!   of that experiment the sandbox has made so far.
//! - `text,output`: the stdout of the one softtrack command that ran in the `sh` block just
//!   before it, but for the run id.
//! - `bash`: a shipped script (examples/slurm), shown as it is.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;

use clap::Parser;

use crate::util::{TempDir, root};

/// The chapters in the book's order (SUMMARY.md), each as (file name, text); README.md first.
fn pages() -> Vec<(String, String)> {
    let src = root().join("docs/src");
    let summary = std::fs::read_to_string(src.join("SUMMARY.md")).unwrap();
    let mut names: Vec<String> =
        summary.match_indices("](").map(|(at, _)| summary[at + 2..].split(')').next().unwrap().to_string()).collect();
    let listed: BTreeSet<&String> = names.iter().collect();
    assert_eq!(listed.len(), names.len(), "SUMMARY.md lists a chapter twice");
    for entry in std::fs::read_dir(&src).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if name.ends_with(".md") && name != "SUMMARY.md" {
            assert!(listed.contains(&name), "docs/src/{name} is not in SUMMARY.md, so the book does not show it");
        }
    }
    let mut pages = vec![("README.md".to_string(), std::fs::read_to_string(root().join("README.md")).unwrap())];
    for name in names.drain(..) {
        let text = std::fs::read_to_string(src.join(&name)).unwrap_or_else(|e| panic!("docs/src/{name}: {e}"));
        pages.push((name, text));
    }
    pages
}

/// A fenced code block: its info string, the line its fence is on (from 1), its text.
#[derive(Debug)]
struct Block {
    info: String,
    line: usize,
    text: String,
}

/// Every fenced block of a Markdown page, list-indented ones too (de-indented).
fn blocks(page: &str) -> Vec<Block> {
    let mut found = Vec::new();
    let mut open: Option<(String, usize, usize, Vec<String>)> = None;
    for (n, line) in page.lines().enumerate() {
        let indent = line.len() - line.trim_start().len();
        let trimmed = line.trim_start();
        match &mut open {
            None if trimmed.starts_with("```") => {
                open = Some((trimmed[3..].trim().to_string(), n + 1, indent, Vec::new()));
            }
            None => {}
            Some((info, at, _, lines)) if trimmed == "```" => {
                found.push(Block { info: info.clone(), line: *at, text: lines.join("\n") });
                open = None;
            }
            Some((_, _, fence_indent, lines)) => {
                lines.push(line.get(*fence_indent..).unwrap_or(trimmed).to_string());
            }
        }
    }
    assert!(open.is_none(), "a code block is never closed");
    found
}

/// A block's commands: continuations joined, comments and blank lines dropped, `&&` split.
fn commands(block: &str) -> Vec<String> {
    let mut whole = Vec::new();
    let mut pending = String::new();
    for line in block.lines() {
        let line = line.trim_end();
        if let Some(start) = line.strip_suffix('\\') {
            pending.push_str(start.trim());
            pending.push(' ');
            continue;
        }
        pending.push_str(line.trim_start());
        let command = std::mem::take(&mut pending);
        let command = match command.find(" #") {
            Some(at) => command[..at].to_string(),
            None => command,
        };
        let command = command.trim();
        if command.is_empty() || command.starts_with('#') {
            continue;
        }
        whole.extend(command.split("&&").map(|c| c.trim().to_string()));
    }
    whole
}

/// The sandbox a reader's commands run in: the repository's folders by link, its own
/// `results/`, and the example plugin where the plugin chapter's snippet looks for one.
struct Sandbox {
    dir: TempDir,
    /// Files written from snippets whose backend is the rig: commands on them need a rig.
    rig_files: BTreeSet<String>,
    snippets: usize,
    /// softtrack commands run in the sandbox, run on an emulated rig, and parsed only.
    ran: std::cell::Cell<[usize; 3]>,
}

impl Sandbox {
    fn new() -> Sandbox {
        let dir = TempDir::new("book");
        for entry in REPO_FOLDERS.iter().filter(|f| **f != "experiments") {
            std::os::unix::fs::symlink(root().join(entry), dir.path().join(entry)).unwrap();
        }
        // experiments/ of links, so that a whole-file snippet is written beside the files it
        // extends without writing into the repository.
        std::fs::create_dir(dir.path().join("experiments")).unwrap();
        for entry in std::fs::read_dir(root().join("experiments")).unwrap() {
            let entry = entry.unwrap();
            std::os::unix::fs::symlink(entry.path(), dir.path().join("experiments").join(entry.file_name())).unwrap();
        }
        std::fs::create_dir(dir.path().join("plugins")).unwrap();
        std::os::unix::fs::symlink(crate::plugin::example_plugin(), dir.path().join("plugins/libmy_rig.so")).unwrap();
        Sandbox { dir, rig_files: BTreeSet::new(), snippets: 0, ran: std::cell::Cell::new([0; 3]) }
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// The newest run folder of `experiment` made so far (shards and merges aside).
    fn newest_run(&self, experiment: &str) -> Option<String> {
        let dir = self.path().join("results").join(experiment);
        let mut runs: Vec<String> = std::fs::read_dir(dir)
            .ok()?
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|n| n.len() == 16 && n.ends_with('Z'))
            .collect();
        runs.sort();
        runs.pop().map(|run| format!("results/{experiment}/{run}"))
    }

    /// A path `results/<experiment>/<placeholder or start time>[/…]` with the newest run put in.
    fn resolve(&self, arg: &str, at: &str) -> String {
        let Some(rest) = arg.strip_prefix("results/") else { return arg.to_string() };
        let mut parts: Vec<&str> = rest.splitn(3, '/').collect();
        if parts.len() < 2 {
            return arg.to_string();
        }
        let id = parts[1];
        let placeholder = ["<run-id>", "RUN", "RUN_DIR"].contains(&id)
            || (id.len() == 16 && id.ends_with('Z') && id.as_bytes()[8] == b'T');
        if !placeholder {
            return arg.to_string();
        }
        let run = self
            .newest_run(parts[0])
            .unwrap_or_else(|| panic!("{at}: `{arg}` names a run of {} before any command made one", parts[0]));
        let run = run.strip_prefix("results/").unwrap().to_string();
        let mut whole = run.split('/').map(str::to_string).collect::<Vec<_>>();
        whole.extend(parts.drain(2..).map(str::to_string));
        format!("results/{}", whole.join("/"))
    }

    /// Check a TOML block with `softtrack check`, writing it where a command can use it.
    fn toml(&mut self, block: &Block, at: &str) {
        let table: toml::Table = block.text.parse().unwrap_or_else(|e| panic!("{at}: not TOML: {e}"));
        let first = block.text.lines().next().unwrap_or_default();
        let named = first.strip_prefix("# ").filter(|n| n.ends_with(".toml") && !n.contains(' '));
        let whole = named.is_some() || table.contains_key("name") || table.contains_key("extends");
        // A whole file beside the shipped ones (its `extends` are theirs); a fragment over q1.
        let file = match named {
            Some(name) => name.to_string(),
            None => {
                self.snippets += 1;
                let folder = if whole { "experiments/" } else { "" };
                format!("{folder}book-snippet-{}.toml", self.snippets)
            }
        };
        let text =
            if whole { block.text.clone() } else { format!("extends = \"experiments/q1.toml\"\n{}\n", block.text) };
        std::fs::write(self.path().join(&file), &text).unwrap();
        if table.get("backend").and_then(|b| b.get("kind")).and_then(|k| k.as_str()) == Some("hardware") {
            self.rig_files.insert(file.clone());
        }
        let out = self.softtrack(&["check".into(), file.clone()]);
        assert!(out.status.success(), "{at}: `softtrack check` refuses the snippet:\n{text}\n{}", stderr(&out));
    }

    fn softtrack(&self, args: &[String]) -> std::process::Output {
        Command::new(env!("CARGO_BIN_EXE_softtrack")).args(args).current_dir(self.path()).output().unwrap()
    }

    /// One command of an `sh` block; the stdout of a softtrack command that ran.
    fn command(&self, command: &str, at: &str) -> Option<String> {
        let (command, redirect) = match command.split_once(" > ") {
            Some((c, file)) => (c.trim(), Some(file.trim())),
            None => (command, None),
        };
        let command = command.trim_end_matches('&').trim();
        let words = shlex::split(command).unwrap_or_else(|| panic!("{at}: `{command}` does not split into words"));
        let args: Vec<String> = match words.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
            ["softtrack", ..] => words[1..].to_vec(),
            ["cargo", "run", "--release", "--", ..] => words[4..].to_vec(),
            ["cargo", "test", ..] => {
                assert_eq!(command, TEST_COMMAND, "{at}: a test command that is not the README's");
                return None;
            }
            ["cc", ..] => {
                let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
                let out = Command::new(cc).args(&words[1..]).current_dir(self.path()).output().unwrap();
                assert!(out.status.success(), "{at}: `{command}` failed: {}", stderr(&out));
                return None;
            }
            _ => {
                other_command(&words, at);
                return None;
            }
        };
        let args: Vec<String> = args.iter().map(|a| self.resolve(a, at)).collect();
        let mut parsed = vec!["softtrack".to_string()];
        parsed.extend(args.iter().cloned());
        if let Err(e) = softtrack::cli::args::Cli::try_parse_from(&parsed) {
            panic!("{at}: `{command}` is not a softtrack command line: {e}");
        }
        let needs = self.needs(&args);
        let mut ran = self.ran.get();
        ran[needs as usize] += 1;
        self.ran.set(ran);
        let (out, ports, log) = match needs {
            Needs::Sandbox => (self.softtrack(&args), Vec::new(), String::new()),
            Needs::Rig => self.on_an_emulated_rig(&args),
            Needs::More => return None,
        };
        assert!(out.status.success(), "{at}: `{command}` failed ({:?}):\n{}{log}", out.status.code(), stderr(&out));
        let mut stdout = String::from_utf8(out.stdout).unwrap();
        // What the book calls the ports, where the emulator's stood.
        for (book, emulated) in ports {
            stdout = stdout.replace(&emulated, book);
        }
        if let Some(file) = redirect {
            std::fs::write(self.path().join(file), &stdout).unwrap();
        }
        Some(stdout)
    }

    /// Where a command can run. A command on a rig file (a run, `teach`) and `probe` of the
    /// ports the book names run against `softtrack emulate`, a rig as it comes out of the box
    /// (a factory WitMotion, an Uno that resets as its port opens). A command that serves a
    /// port (`--live`), joins a ROS 2 graph (`--ros2`), keeps to the wall clock (`--realtime`), scans the machine's ports
    /// (`probe` alone) or a network (`--natnet`), is the emulator, or names ports of its own
    /// is parsed, not run: the rig's tests run its like (tests/e2e/hardware.rs, live.rs, mocap.rs,
    /// and tests/ros2/ in .ci/run).
    fn needs(&self, args: &[String]) -> Needs {
        let first = args.first().map(String::as_str).unwrap_or_default();
        let more = args.iter().any(|a| {
            a == "--live"
                || a == "--ros2"
                || a == "--realtime"
                || a == "--natnet"
                || a.contains("backend.kind=hardware")
        }) || first == "emulate"
            || (first == "probe" && args.len() == 1);
        let rig = (first == "probe" && args.iter().all(|a| a == "probe" || BOOK_PORTS.iter().any(|(p, _)| p == a)))
            || (first != "check" && args.iter().any(|a| self.rig_files.contains(a)));
        if more {
            Needs::More
        } else if rig {
            Needs::Rig
        } else if args.iter().any(|a| a.starts_with("/dev/")) {
            Needs::More
        } else {
            Needs::Sandbox
        }
    }

    /// Run `args` against a fresh emulated rig: the book's ports are the emulator's, and a
    /// run or `teach` on a rig file gets the emulator's ports with `--set`. Also gives the
    /// (book's, emulator's) port names, to read the output as the book shows it, and the
    /// emulator's log, for a failure.
    fn on_an_emulated_rig(&self, args: &[String]) -> (std::process::Output, Vec<(&'static str, String)>, String) {
        let file = args.iter().find(|a| self.rig_files.contains(*a)).cloned().unwrap_or("experiments/q1.toml".into());
        let file = self.path().join(file);
        // A person's hand moves the limp arm while `teach` records.
        let switches: &[&str] = if args[0] == "teach" { &["--imu-factory", "--hand"] } else { &["--imu-factory"] };
        let emulator = crate::util::Emulated::start(file.to_str().unwrap(), &[] as &[&str], switches);
        let port = |table: &str| emulator.ports.iter().find(|(t, _)| t == table).unwrap().1.clone();
        let ports: Vec<(&'static str, String)> = BOOK_PORTS.iter().map(|(book, table)| (*book, port(table))).collect();
        let mut run: Vec<String> =
            args.iter().map(|a| ports.iter().find(|(b, _)| b == a).map_or(a.clone(), |(_, p)| p.clone())).collect();
        if args[0] != "probe" {
            for (table, path) in &emulator.ports {
                run.extend(["--set".into(), format!("backend.hardware.{table}.port={path}")]);
            }
            // A loaded machine may starve the emulator for longer than the default 100 ms.
            run.extend(["--set".into(), "backend.hardware.imu.silence_ms=1000".into()]);
        }
        let out = self.softtrack(&run);
        (out, ports, format!("the emulated rig:\n{}", emulator.log()))
    }
}

#[derive(Clone, Copy)]
enum Needs {
    Sandbox = 0,
    Rig = 1,
    More = 2,
}

/// The repository's top-level folders, as a reader at its root sees them.
const REPO_FOLDERS: [&str; 9] =
    ["experiments", "examples", "backends", "firmware", "ros2", "fuzz", "runner", "tests", "docs"];

/// The serial ports the book names, and which of the emulator's tables each is.
const BOOK_PORTS: [(&str, &str); 2] = [("/dev/ttyUSB0", "imu"), ("/dev/ttyACM0", "board")];

const TEST_COMMAND: &str = "cargo test --workspace --profile ci --locked --all-targets";

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A command of another tool: every repository path it names exists, and a fuzz target it
/// runs is one of fuzz/Cargo.toml's.
fn other_command(words: &[String], at: &str) {
    for word in words {
        let path = word.trim_end_matches(['/', ')', ';', '"', '\'']);
        if REPO_FOLDERS.iter().any(|t| path == *t || path.starts_with(&format!("{t}/"))) {
            assert!(root().join(path).exists(), "{at}: `{}` names {path}, which does not exist", words.join(" "));
        }
    }
    if let Some(run) = words.windows(3).position(|w| w[0] == "cargo" && w[1] == "fuzz" && w[2] == "run") {
        let target = &words[run + 3];
        let manifest = std::fs::read_to_string(root().join("fuzz/Cargo.toml")).unwrap();
        assert!(manifest.contains(&format!("name = \"{target}\"")), "{at}: no fuzz target {target}");
    }
}

/// Every block of the README and of every chapter, in the book's order, in one sandbox.
#[test]
fn every_command_and_snippet_of_the_book_does_what_it_says() {
    let mut sandbox = Sandbox::new();
    let mut counts = (0, 0, 0);
    for (page, text) in pages() {
        let mut last_output: Option<String> = None;
        for block in blocks(&text) {
            let at = format!("{page}:{}", block.line);
            let language = block.info.split(',').next().unwrap_or_default().to_string();
            let output = std::mem::take(&mut last_output);
            match (language.as_str(), block.info.as_str()) {
                ("toml", _) => {
                    sandbox.toml(&block, &at);
                    counts.0 += 1;
                }
                ("sh", _) => {
                    let commands = commands(&block.text);
                    assert!(!commands.is_empty(), "{at}: an sh block with no command");
                    let mut outputs: Vec<Option<String>> = Vec::new();
                    for command in &commands {
                        outputs.push(sandbox.command(command, &at));
                        counts.1 += 1;
                    }
                    let ran: Vec<String> = outputs.into_iter().flatten().collect();
                    if let [one] = ran.as_slice() {
                        last_output = Some(one.clone());
                    }
                }
                (_, "text,output") => {
                    let shown = output.unwrap_or_else(|| panic!("{at}: output shown for no command run just before"));
                    assert_eq!(
                        without_run_ids(&block.text),
                        without_run_ids(&shown),
                        "{at}: the output shown is not the command's"
                    );
                    counts.2 += 1;
                }
                ("bash", _) => {
                    let shipped = ["sweep.sh", "merge.sh"].iter().any(|s| {
                        std::fs::read_to_string(root().join("examples/slurm").join(s)).unwrap().trim_end()
                            == block.text.trim_end()
                    });
                    assert!(shipped, "{at}: a script that is not examples/slurm's as it is");
                }
                _ => {}
            }
        }
    }
    let (snippets, commands, outputs) = counts;
    let [sandbox, rig, parsed] = sandbox.ran.get();
    eprintln!(
        "book: {snippets} TOML snippets checked, {commands} commands ({sandbox} softtrack commands run, {rig} on an \
         emulated rig, {parsed} parsed only), {outputs} outputs compared"
    );
    assert!(rig >= 3, "the rig chapter's commands no longer run on the emulated rig");
    assert!(snippets >= 8 && commands >= 40 && outputs >= 1, "{counts:?}: the book lost its examples?");
}

fn without_run_ids(text: &str) -> String {
    text.trim_end()
        .lines()
        .map(|l| {
            let mut line = l.to_string();
            while let Some(at) = line.find("Z").filter(|&z| z >= 15 && line.as_bytes()[z - 7] == b'T') {
                line.replace_range(at - 15..=at, "<run-id>");
            }
            line
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The README fits on a screen, shows a run's plot, keeps the two commands, and links to every
/// chapter of the book.
#[test]
fn the_readme_is_short_shows_a_plot_and_links_every_chapter() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let lines = readme.lines().count();
    assert!(lines <= 160, "README.md has {lines} lines; the rest belongs in the book");
    for command in ["cargo run --release -- experiments/q5.toml", TEST_COMMAND] {
        assert!(readme.lines().any(|l| l.trim_start().starts_with(command)), "README.md lost `{command}`");
    }
    let image = readme.split("](").filter_map(|s| s.split(')').next()).find(|l| l.ends_with(".svg"));
    let image = image.expect("README.md shows no plot");
    assert!(root().join(image).exists(), "README.md shows {image}, which does not exist");
    for (page, _) in pages().into_iter().skip(1) {
        assert!(readme.contains(&format!("docs/src/{page}")), "README.md does not link docs/src/{page}");
    }
    let ci = std::fs::read_to_string(root().join(".ci/run")).unwrap();
    assert!(ci.lines().any(|l| l == TEST_COMMAND), ".ci/run does not run the README's test command as it is");
}

/// The plot the book shows is the reference run's, so it cannot drift from what a run draws.
#[test]
fn the_books_plot_is_the_reference_runs() {
    let shown = std::fs::read(root().join("docs/src/images/q5.svg")).unwrap();
    let reference = std::fs::read(root().join("results/reference/paper/plots/q5.svg")).unwrap();
    assert!(shown == reference, "docs/src/images/q5.svg is not results/reference/paper/plots/q5.svg: copy it over");
}

/// The format reference is generated from `softtrack schema`: every key of the format, its
/// type, default, range and description. `SOFTTRACK_BLESS=1` rewrites it.
#[test]
fn the_format_reference_is_the_schemas() {
    let out = Command::new(env!("CARGO_BIN_EXE_softtrack")).arg("schema").output().unwrap();
    assert!(out.status.success());
    let schema: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let page = format_reference(&schema);
    let path = root().join("docs/src/format-reference.md");
    if std::env::var_os("SOFTTRACK_BLESS").is_some() {
        std::fs::write(&path, &page).unwrap();
    }
    let shipped = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        shipped == page,
        "docs/src/format-reference.md is not what the schema gives; regenerate it with\n  SOFTTRACK_BLESS=1 cargo test --profile ci --test e2e the_format_reference_is_the_schemas"
    );
}

/// The reference page: one table per table of the format, in the order a file has them.
fn format_reference(schema: &serde_json::Value) -> String {
    let mut page = String::from(
        "# Format reference\n\n\
         Every key of an experiment file, generated from `softtrack schema` (the JSON Schema that\n\
         editors use, made from the loader's own types). No key is required here: any key may come\n\
         from a file that this one `extends`, a case, a sweep point or `--set`, and `softtrack\n\
         check` says what is missing once they are merged. `<joint>` stands for a joint's name,\n\
         `<case>` for a case's. Where a table has a `kind`, the last column says which kinds take\n\
         the key.\n",
    );
    let mut seen = BTreeSet::new();
    let mut queue = vec![(String::new(), schema.clone())];
    while let Some((path, node)) = queue.pop() {
        let node = resolve(schema, &node);
        let Some(properties) = node.get("properties").and_then(|p| p.as_object()) else { continue };
        let kinds = kinds_of(&node);
        let title = if path.is_empty() { "The top level".to_string() } else { format!("`[{path}]`") };
        page.push_str(&format!("\n## {title}\n\n"));
        if let Some(d) = node.get("description").and_then(|d| d.as_str()).filter(|_| !path.is_empty()) {
            page.push_str(&format!("{}\n\n", one_line(d)));
        }
        page.push_str(if kinds.is_empty() {
            "| key | type | default | description |\n|---|---|---|---|\n"
        } else {
            "| key | type | default | description | kinds |\n|---|---|---|---|---|\n"
        });
        let mut nested = Vec::new();
        for (key, value) in properties {
            let full = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
            let target = resolve(schema, value);
            let reference = value.get("$ref").and_then(|r| r.as_str()).map(str::to_string);
            let description =
                value.get("description").or(target.get("description")).and_then(|d| d.as_str()).unwrap_or("");
            let mut row =
                format!("| `{key}` | {} | {} | {}", type_of(schema, value), default_of(value), one_line(description));
            if !kinds.is_empty() {
                let allowed: Vec<String> =
                    kinds.iter().filter(|(_, keys)| keys.contains(key)).map(|(k, _)| format!("`{k}`")).collect();
                row.push_str(&format!(" | {}", allowed.join(", ")));
            }
            page.push_str(&row);
            page.push_str(" |\n");
            // A table of tables of one shape (the joints, the cases) is one `<name>`.
            let member = target.get("additionalProperties").filter(|a| a.is_object()).cloned().or_else(|| {
                let members: Vec<&serde_json::Value> = target.get("properties")?.as_object()?.values().collect();
                let first = members.first()?.get("$ref")?;
                members.iter().all(|m| m.get("$ref") == Some(first)).then(|| (*members[0]).clone())
            });
            let placeholder = match key.as_str() {
                "joints" => "<joint>",
                "cases" => "<case>",
                _ => "",
            };
            match (member, placeholder) {
                (Some(member), p) if !p.is_empty() => {
                    let shape = member.get("$ref").and_then(|r| r.as_str()).map(str::to_string);
                    if shape.is_none_or(|r| seen.insert(r)) {
                        nested.push((format!("{full}.{p}"), member));
                    }
                }
                _ if target.get("properties").is_some() => {
                    if reference.as_ref().is_none_or(|r| seen.insert(r.clone())) {
                        nested.push((full, value.clone()));
                    }
                }
                _ => {}
            }
        }
        queue.extend(nested.into_iter().rev());
    }
    page
}

fn resolve(schema: &serde_json::Value, node: &serde_json::Value) -> serde_json::Value {
    match node.get("$ref").and_then(|r| r.as_str()).and_then(|r| r.strip_prefix("#/$defs/")) {
        Some(name) => resolve(schema, &schema["$defs"][name]),
        None => node.clone(),
    }
}

/// A table's kinds and the keys each takes, from its `allOf` of if/then.
fn kinds_of(node: &serde_json::Value) -> Vec<(String, Vec<String>)> {
    let Some(all) = node.get("allOf").and_then(|a| a.as_array()) else { return Vec::new() };
    all.iter()
        .filter_map(|branch| {
            let kind = branch["if"]["properties"]["kind"]["const"].as_str()?;
            let keys = branch["then"]["propertyNames"]["enum"].as_array()?;
            Some((kind.to_string(), keys.iter().filter_map(|k| k.as_str().map(str::to_string)).collect()))
        })
        .collect()
}

fn type_of(schema: &serde_json::Value, value: &serde_json::Value) -> String {
    let target = resolve(schema, value);
    if let Some(values) = target.get("enum").and_then(|e| e.as_array()) {
        return values.iter().map(|v| format!("`{v}`")).collect::<Vec<_>>().join(", ");
    }
    if let Some(options) = target.get("oneOf").and_then(|e| e.as_array())
        && options.iter().all(|o| o.get("const").is_some())
    {
        return options.iter().map(|o| format!("`{}`", o["const"])).collect::<Vec<_>>().join(", ");
    }
    let kind = match &target["type"] {
        serde_json::Value::String(s) => s.clone(),
        serde_json::Value::Array(a) => a.iter().filter_map(|t| t.as_str()).collect::<Vec<_>>().join(" or "),
        _ if target.get("properties").is_some() => "table".into(),
        _ => "any".into(),
    };
    let kind = if kind == "object" { "table".to_string() } else { kind };
    let mut range = Vec::new();
    for (key, shown) in [("minimum", "≥"), ("exclusiveMinimum", ">"), ("maximum", "≤"), ("exclusiveMaximum", "<")] {
        if let Some(v) = target.get(key) {
            range.push(format!("{shown} {v}"));
        }
    }
    if let (Some(min), Some(max)) = (target.get("minItems"), target.get("maxItems")) {
        range.push(if min == max { format!("{min} items") } else { format!("{min} to {max} items") });
    }
    if range.is_empty() { kind } else { format!("{kind}, {}", range.join(", ")) }
}

fn default_of(value: &serde_json::Value) -> String {
    value.get("default").map(|d| format!("`{d}`")).unwrap_or_default()
}

/// A description as one table cell: on one line, `|` escaped, and outside code spans `[`, `]`
/// and `<` escaped so that Markdown takes them as text, not as a link or an HTML tag.
fn one_line(text: &str) -> String {
    let line = text.split_whitespace().collect::<Vec<_>>().join(" ").replace('|', "\\|");
    line.split('`')
        .enumerate()
        .map(|(i, part)| {
            if i % 2 == 1 {
                part.to_string()
            } else {
                part.replace('[', "\\[").replace(']', "\\]").replace('<', "&lt;")
            }
        })
        .collect::<Vec<_>>()
        .join("`")
}

/// The block reader and the command splitter, on a page made for them.
#[test]
fn the_book_check_reads_blocks_and_commands_as_a_reader_would() {
    let page = "text\n```sh\nsofttrack a \\\n  --b c   # note\n# only a comment\nx && y\n```\n1. item\n\n   ```toml\n   k = 1\n   ```\n";
    let found = blocks(page);
    assert_eq!(found.len(), 2);
    assert_eq!((found[0].info.as_str(), found[0].line), ("sh", 2));
    assert_eq!(commands(&found[0].text), ["softtrack a --b c", "x", "y"]);
    assert_eq!((found[1].info.as_str(), found[1].text.as_str()), ("toml", "k = 1"));
    assert_eq!(without_run_ids("results/q5/20261217T190524Z\n"), "results/q5/<run-id>");
}

/// The id mdBook gives a heading: lower case, spaces to `-`, only letters, digits, `-`, `_`.
fn anchor_of(heading: &str) -> String {
    heading
        .trim()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c.to_ascii_lowercase()),
            _ => None,
        })
        .collect()
}

fn anchors(page: &str) -> BTreeSet<String> {
    let mut fenced = false;
    page.lines()
        .filter(|l| {
            if l.trim_start().starts_with("```") {
                fenced = !fenced;
            }
            !fenced && l.starts_with('#')
        })
        .map(|l| anchor_of(l.trim_start_matches('#')))
        .collect()
}

/// Every link of the book and the README to a page goes to one that exists, and to a heading
/// that page has (mdbook-linkcheck2 checks the files; it does not check the headings).
#[test]
fn every_link_goes_to_a_page_and_a_heading_that_exist() {
    let src = root().join("docs/src");
    let mut checked = 0;
    for (page, text) in pages() {
        let base = if page == "README.md" { root() } else { src.clone() };
        for (at, _) in text.match_indices("](") {
            let target = text[at + 2..].split(')').next().unwrap();
            if target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let (file, anchor) = target.split_once('#').unwrap_or((target, ""));
            let path = if file.is_empty() { base.join(&page) } else { base.join(file) };
            assert!(path.exists(), "{page}: a link to {target}, which does not exist");
            if !anchor.is_empty() {
                let there = std::fs::read_to_string(&path).unwrap();
                assert!(anchors(&there).contains(anchor), "{page}: a link to {target}: {file} has no such heading");
            }
            checked += 1;
        }
    }
    assert!(checked > 40, "{checked} links");
    assert_eq!(
        anchor_of("The line-board firmware (`firmware/line-board/`)"),
        "the-line-board-firmware-firmwareline-board"
    );
    assert_eq!(
        anchor_of("9. Where the paper contradicts itself, and what softtrack does"),
        "9-where-the-paper-contradicts-itself-and-what-softtrack-does"
    );
}
