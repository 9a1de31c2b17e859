//! run.json's record of the code that ran and of the files the plan was read from, made
//! without starting a process: the binary's commit is fixed into it by the build, and each
//! file's git state is read from `.git` in-process.
//!
//! Needs strace (Debian's package), which .ci/run installs, to see every process the run
//! starts; and git, to make the repository the experiment lies in.

use std::path::Path;
use std::process::Command;

use crate::util::{TempDir, root};

/// A trial of a second, its window the last half.
const SHORT: [&str; 4] = ["--set", "trial.duration_s=1", "--set", "trial.steady_state_window.start_s=0.5"];

fn git(dir: &Path, args: &[&str]) -> String {
    let out = Command::new("git")
        .arg("-C")
        .arg(dir)
        .args(["-c", "user.name=softtrack", "-c", "user.email=softtrack@example.org"])
        .args(args)
        .output()
        .expect("git runs");
    assert!(out.status.success(), "git {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

fn sha256sum(path: &Path) -> String {
    let out = Command::new("sha256sum").arg(path).output().expect("sha256sum runs");
    String::from_utf8(out.stdout).unwrap().split_whitespace().next().unwrap().to_string()
}

#[test]
fn a_copied_binary_starts_no_process_and_records_its_build_commit_and_each_inputs_git_state() {
    if Command::new("strace").arg("-V").output().is_err() {
        eprintln!("skipped: needs strace (apt-get install strace; .ci/run does)");
        return;
    }
    let tmp = TempDir::new("provenance");
    // The binary, copied out of the tree it was built in.
    let bin = tmp.path().join("bin/softtrack");
    std::fs::create_dir_all(bin.parent().unwrap()).unwrap();
    std::fs::copy(env!("CARGO_BIN_EXE_softtrack"), &bin).unwrap();
    // A lab's repository: the experiment committed as it is, what it extends committed and
    // then edited, and between them a file never committed.
    let lab = tmp.path().join("lab");
    std::fs::create_dir_all(&lab).unwrap();
    git(&lab, &["init", "-q"]);
    std::fs::copy(root().join("experiments/defaults.toml"), lab.join("defaults.toml")).unwrap();
    let q5 = std::fs::read_to_string(root().join("experiments/q5.toml")).unwrap();
    std::fs::write(lab.join("exp.toml"), q5.replace("extends = \"defaults.toml\"", "extends = \"mid.toml\"")).unwrap();
    git(&lab, &["add", "defaults.toml", "exp.toml"]);
    git(&lab, &["commit", "-q", "-m", "experiments"]);
    let lab_commit = git(&lab, &["rev-parse", "HEAD"]);
    std::fs::write(lab.join("mid.toml"), "extends = \"defaults.toml\"\nrepetitions = 1\n").unwrap();
    let mut defaults = std::fs::read_to_string(lab.join("defaults.toml")).unwrap();
    defaults.push_str("# edited after the commit\n");
    std::fs::write(lab.join("defaults.toml"), defaults).unwrap();

    let trace = tmp.path().join("strace.txt");
    let out = Command::new("strace")
        .args(["-f", "-qq", "-e", "trace=execve,execveat,fork,vfork,clone,clone3", "-o"])
        .arg(&trace)
        .arg(&bin)
        .args(["run", "--quiet", "--results"])
        .arg(tmp.path().join("results"))
        .args(["exp.toml", "--set", "repetitions=1"])
        .args(SHORT)
        .current_dir(&lab)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // One program was executed, the binary; every clone made a thread, none a process.
    let calls = std::fs::read_to_string(&trace).unwrap();
    let execs: Vec<&str> = calls.lines().filter(|l| l.contains("execve")).collect();
    assert_eq!(execs.len(), 1, "{calls}");
    let processes: Vec<&str> = calls
        .lines()
        .filter(|l| l.contains("fork(") || (l.contains("clone") && !l.contains("CLONE_THREAD")))
        .filter(|l| !l.contains("resumed>"))
        .collect();
    assert!(processes.is_empty(), "processes started: {processes:?}");

    let run_dir = String::from_utf8(out.stdout).unwrap().trim().to_string();
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(Path::new(&run_dir).join("run.json")).unwrap()).unwrap();
    let build = &record["build"];
    assert_eq!(build["softtrack"], env!("CARGO_PKG_VERSION"));
    if root().join(".git").exists() {
        assert_eq!(build["commit"], git(&root(), &["rev-parse", "HEAD"]), "{build}");
        assert!(build["dirty"].is_boolean(), "{build}");
    }
    let inputs = record["inputs"].as_array().unwrap();
    let names: Vec<&str> = inputs.iter().map(|i| i["path"].as_str().unwrap()).collect();
    assert_eq!(names, ["exp.toml", "mid.toml", "defaults.toml"]);
    let lab_dir = std::fs::canonicalize(&lab).unwrap().display().to_string();
    for (input, (file, state)) in
        inputs.iter().zip([("exp.toml", "unmodified"), ("mid.toml", "untracked"), ("defaults.toml", "modified")])
    {
        assert_eq!(input["sha256"], sha256sum(&lab.join(file)), "{input}");
        let git = &input["git"];
        assert_eq!(git["state"], state, "{input}");
        assert_eq!(git["path"], file, "{input}");
        assert_eq!(git["commit"], lab_commit.as_str(), "{input}");
        assert_eq!(git["repository"], lab_dir.as_str(), "{input}");
    }
}

#[test]
fn a_file_outside_any_repository_has_no_git_state() {
    let tmp = TempDir::new("provenance-no-git");
    // The temp dir is not in a repository; GIT_CEILING_DIRECTORIES keeps discovery from
    // finding one above it on a machine whose /tmp is inside one.
    std::fs::copy(root().join("experiments/defaults.toml"), tmp.path().join("defaults.toml")).unwrap();
    std::fs::copy(root().join("experiments/q5.toml"), tmp.path().join("q5.toml")).unwrap();
    let parent = tmp.path().parent().unwrap().display().to_string();
    let out = crate::util::softtrack()
        .current_dir(tmp.path())
        .env("GIT_CEILING_DIRECTORIES", &parent)
        .args(["run", "--quiet", "--results", "results", "q5.toml", "--set", "repetitions=1"])
        .args(SHORT)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let run_dir = tmp.path().join(String::from_utf8(out.stdout).unwrap().trim());
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("run.json")).unwrap()).unwrap();
    for input in record["inputs"].as_array().unwrap() {
        assert!(input["git"].is_null(), "{input}");
        assert_eq!(input["sha256"].as_str().unwrap().len(), 64);
    }
}
