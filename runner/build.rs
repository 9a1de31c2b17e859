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
    // A new commit moves HEAD (or the branch it names), which is where a rebuild must look.
    if let Some(head) = git(&root, &["rev-parse", "--git-path", "HEAD"]) {
        println!("cargo:rerun-if-changed={}", root.join(head).display());
    }
    if let Some(branch) = git(&root, &["symbolic-ref", "-q", "HEAD"]) {
        if let Some(reference) = git(&root, &["rev-parse", "--git-path", &branch]) {
            println!("cargo:rerun-if-changed={}", root.join(reference).display());
        }
        if let Some(packed) = git(&root, &["rev-parse", "--git-path", "packed-refs"]) {
            println!("cargo:rerun-if-changed={}", root.join(packed).display());
        }
    }
    println!("cargo:rustc-env=SOFTTRACK_COMMIT={commit}");
    println!("cargo:rustc-env=SOFTTRACK_DIRTY={dirty}");
}
