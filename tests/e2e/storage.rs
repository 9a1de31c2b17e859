//! The disk as it really fails: a full file system under a run, and files that are not what
//! softtrack expects to read (too large, a FIFO, a device).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util::{TempDir, root, softtrack};

/// Six trials, q1 and q5 of 30 s: about 0.40 and 0.56 MB of log each.
fn protocol(tmp: &TempDir) -> PathBuf {
    let exp = root().join("experiments");
    let text = format!(
        "name = \"full-disk\"\n{}",
        ["q1", "q5"]
            .iter()
            .map(|q| format!(
                "[[entries]]\nfile = \"{}\"\nset = [\"repetitions=3\"]\n",
                exp.join(format!("{q}.toml")).display()
            ))
            .collect::<String>()
    );
    let path = tmp.path().join("full-disk.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn lines(dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("journal.jsonl")).unwrap_or_default();
    let whole = text.rfind('\n').map_or("", |end| &text[..end]);
    whole.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// A run on a 1 MiB tmpfs (in a mount namespace of its own, so no root is needed where user
/// namespaces are allowed) fills it in its third trial. The run must stop starting trials,
/// exit 1 naming the file, the OS error and the resume line, and leave no cut log in trials/;
/// once the file system is grown, `resume` finishes with the tables of an uninterrupted run.
#[test]
fn a_full_disk_stops_the_run_and_resume_after_it_is_grown_gives_the_uninterrupted_tables() {
    let tmp = TempDir::new("full-disk");
    let file = protocol(&tmp);
    let straight = softtrack()
        .args(["run", "--quiet", "--jobs", "2", "--results"])
        .arg(tmp.path().join("straight"))
        .arg(&file)
        .output()
        .unwrap();
    assert!(straight.status.success(), "{}", String::from_utf8_lossy(&straight.stderr));
    let straight_dir = PathBuf::from(String::from_utf8_lossy(&straight.stdout).trim());
    let expected = std::fs::read_to_string(straight_dir.join("summary.json")).unwrap();

    let (disk, out) = (tmp.path().join("disk"), tmp.path().join("out"));
    std::fs::create_dir_all(&disk).unwrap();
    std::fs::create_dir_all(&out).unwrap();
    let script = r#"
        set -u
        mount -t tmpfs -o size=1m softtrack-full "$DISK" || exit 97
        "$BIN" run --quiet --jobs 2 --results "$DISK" "$FILE" >"$OUT/run.stdout" 2>"$OUT/run.stderr"
        echo $? >"$OUT/run.code"
        mkdir "$OUT/full" && cp -a "$DISK/." "$OUT/full/"
        mount -o remount,size=256m "$DISK" || exit 98
        "$BIN" resume --quiet "$DISK"/full-disk/* >"$OUT/resume.stdout" 2>"$OUT/resume.stderr"
        echo $? >"$OUT/resume.code"
        mkdir "$OUT/after" && cp -a "$DISK/." "$OUT/after/"
    "#;
    let status = Command::new("unshare")
        .args(["--mount", "--map-root-user", "sh", "-c", script])
        .env("DISK", &disk)
        .env("OUT", &out)
        .env("FILE", &file)
        .env("BIN", env!("CARGO_BIN_EXE_softtrack"))
        .current_dir(root())
        .status()
        .expect("unshare (util-linux) runs the test in a mount namespace of its own");
    assert!(status.success(), "the mount namespace with a small tmpfs could not be set up: {status}");
    let read = |f: &str| std::fs::read_to_string(out.join(f)).unwrap();

    assert_eq!(read("run.code").trim(), "1", "{}", read("run.stderr"));
    let stderr = read("run.stderr");
    let run_dir = read("run.stdout");
    let run_dir = run_dir.trim();
    assert!(run_dir.is_empty(), "a run that failed prints no folder as if it had results: {run_dir}");
    let dir_name = std::fs::read_dir(out.join("full/full-disk")).unwrap().next().unwrap().unwrap().file_name();
    let dir = disk.join("full-disk").join(&dir_name);
    assert!(stderr.contains("No space left on device"), "{stderr}");
    assert!(stderr.contains(&format!("`softtrack resume {}`", dir.display())), "{stderr}");
    assert!(stderr.contains("no trial started after that"), "{stderr}");

    // No trial started after the error: at most two logs of 0.4 MB fit, the third failed, and
    // one more may have been running beside it on the second worker.
    let full = out.join("full/full-disk").join(&dir_name);
    let journal = lines(&full);
    let started = journal.iter().filter(|l| l["state"] == "started").count();
    assert!(started <= 4, "{started} trials started on a disk that holds two logs: {journal:?}");
    // Every log left in trials/ is one the journal vouches for; the rest are set aside.
    let vouched: Vec<String> = journal
        .iter()
        .filter_map(|l| l["outcome"]["file"].as_str().map(|f| f.trim_start_matches("trials/").to_string()))
        .collect();
    for entry in std::fs::read_dir(full.join("trials")).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(name == "partial" || vouched.contains(&name), "{name} is in trials/ without a finished line");
    }
    assert!(full.join("trials/partial").is_dir(), "the cut log was not set aside");

    assert_eq!(read("resume.code").trim(), "0", "{}", read("resume.stderr"));
    let after = out.join("after/full-disk").join(&dir_name);
    assert_eq!(std::fs::read_to_string(after.join("summary.json")).unwrap(), expected);
}

fn refused(args: &[&str], code: i32, message: &str) {
    let out = softtrack().args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{args:?}: {stderr}");
    assert!(stderr.contains(message), "{args:?}: expected {message:?} in {stderr}");
}

#[test]
fn files_too_large_or_not_regular_are_refused_at_once() {
    let tmp = TempDir::new("bounded");
    let big = tmp.path().join("big.toml");
    std::fs::write(&big, format!("name = \"big\"\n{}", "# padding\n".repeat(500_000))).unwrap();
    refused(
        &["check", big.to_str().unwrap()],
        2,
        "it is 4.8 MiB, more than the 4.0 MiB that an experiment file may be",
    );
    let fifo = tmp.path().join("pipe.toml");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    refused(&["check", fifo.to_str().unwrap()], 2, "it is a FIFO (named pipe), not a regular file");
    refused(&["identify", fifo.to_str().unwrap()], 2, "it is a FIFO (named pipe), not a regular file");
    let log = tmp.path().join("pipe.mcap");
    assert!(Command::new("mkfifo").arg(&log).status().unwrap().success());
    refused(&["identify", log.to_str().unwrap()], 2, "it is a FIFO (named pipe), not a regular file");
    // A run folder whose journal is a FIFO: resume says so instead of waiting for a writer.
    let run = softtrack()
        .args(["run", "experiments/q1.toml", "--quiet", "--set", "repetitions=1", "--results"])
        .arg(tmp.path().join("r"))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let dir = String::from_utf8_lossy(&run.stdout).trim().to_string();
    std::fs::remove_file(Path::new(&dir).join("journal.jsonl")).unwrap();
    assert!(Command::new("mkfifo").arg(Path::new(&dir).join("journal.jsonl")).status().unwrap().success());
    refused(&["resume", &dir], 1, "journal.jsonl: it is a FIFO (named pipe), not a regular file");
}

/// A log damaged on disk is refused as damaged before anything in it is believed.
#[test]
fn a_damaged_or_cut_log_is_refused_as_such() {
    let tmp = TempDir::new("damaged-log");
    let run = softtrack()
        .args(["run", "experiments/q1.toml", "--quiet", "--set", "repetitions=1", "--results"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let log = PathBuf::from(String::from_utf8_lossy(&run.stdout).trim()).join("trials/q1-001.mcap");
    let whole = std::fs::read(&log).unwrap();
    // A byte of the summary section (schemas, channels, indexes: just before the footer).
    let mut flipped = whole.clone();
    let at = whole.len() - 8 - 29 - 40;
    flipped[at] ^= 0x20;
    std::fs::write(&log, &flipped).unwrap();
    refused(&["identify", log.to_str().unwrap()], 2, "the summary section does not match its CRC: the log is damaged");
    std::fs::write(&log, &whole[..whole.len() / 2]).unwrap();
    refused(&["identify", log.to_str().unwrap()], 2, "not a whole MCAP file: it was cut off before it was closed");
}

/// Every trial ran but the tables cannot be written (here: a folder stands where summary.json
/// goes): exit 1 with the resume line, and resume then writes them.
#[test]
fn tables_that_cannot_be_written_are_written_by_resume() {
    let tmp = TempDir::new("unreported");
    let dir = tmp.path().join("q1/fixed");
    std::fs::create_dir_all(dir.join("summary.json")).unwrap();
    let run = softtrack()
        .args(["run", "experiments/q1.toml", "--quiet", "--set", "repetitions=2", "--run-id", "fixed", "--results"])
        .arg(tmp.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(&format!("the trials ran, but the tables or plots could not be written. Once the cause is fixed, `softtrack resume {}` writes them", dir.display())), "{stderr}");
    std::fs::remove_dir(dir.join("summary.json")).unwrap();
    let resumed = softtrack().args(["resume", "--quiet"]).arg(&dir).output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["trials"].as_array().unwrap().len(), 2);
}
