//! Fixes the commit the binary is built from into it (`SOFTTRACK_COMMIT`, and
//! `SOFTTRACK_DIRTY`: whether the workspace's sources differed from that commit), so that
//! run.json names the code that ran wherever the binary is run from, without a git process at
//! run time. Built outside a git checkout (a crate tarball), both are empty: "unknown".

use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace's sources, as git names them from the workspace root.
const SOURCES: [&str; 5] = ["Cargo.toml", "Cargo.lock", "runner", "backends", "ros2"];

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git").arg("-C").arg(root).args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it")).join("..");
    for source in SOURCES {
        println!("cargo:rerun-if-changed={}", root.join(source).display());
    }
    let commit = git(&root, &["rev-parse", "HEAD"]).unwrap_or_default();
    let dirty = if commit.is_empty() {
        String::new()
    } else {
        let mut args = vec!["status", "--porcelain", "--untracked-files=no", "--"];
        args.extend(SOURCES);
        git(&root, &args).map(|s| (!s.is_empty()).to_string()).unwrap_or_default()
    };
    // A new commit moves HEAD (or the branch it names), which is where a rebuild must look:
    // the folder of its loose ref (a clone's refs start packed, and the first commit writes a
    // loose file there), or packed-refs. Only paths that exist are named, because cargo takes
    // a missing one for changed and would rebuild the crate on every command.
    let mut watched = Vec::new();
    watched.extend(git(&root, &["rev-parse", "--git-path", "HEAD"]).map(|p| root.join(p)));
    if let Some(branch) = git(&root, &["symbolic-ref", "-q", "HEAD"]) {
        let reference = git(&root, &["rev-parse", "--git-path", &branch]).map(|p| root.join(p));
        watched.extend(reference.and_then(|p| p.parent().map(Path::to_path_buf)));
        watched.extend(git(&root, &["rev-parse", "--git-path", "packed-refs"]).map(|p| root.join(p)));
    }
    for path in watched.iter().filter(|p| p.exists()) {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    println!("cargo:rustc-env=SOFTTRACK_COMMIT={commit}");
    println!("cargo:rustc-env=SOFTTRACK_DIRTY={dirty}");
}
