//! `softtrack export`: the CSV's columns are what the log holds, bit for bit, in both log
//! encodings; and the shell completions complete.

use crate::util::{TempDir, run_experiment, softtrack};

/// The CSV as a header and rows of cells.
fn read_csv(path: &std::path::Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    (header, lines.map(|l| l.split(',').map(String::from).collect()).collect())
}

/// A cell as the f64 it says, NaN for an empty one.
fn number(cell: &str) -> f64 {
    if cell.is_empty() { f64::NAN } else { cell.parse().unwrap_or_else(|e| panic!("{cell:?}: {e}")) }
}

#[test]
fn export_round_trip_the_csv_columns_equal_what_the_log_holds() {
    let tmp = TempDir::new("export");
    let short = ["repetitions=2", "trial.duration_s=3", "trial.steady_state_window.start_s=2"];
    for encoding in ["cdr", "json"] {
        let sets: Vec<String> =
            short.iter().map(|s| s.to_string()).chain([format!("trial.log_encoding={encoding}")]).collect();
        let run = run_experiment("q5.toml", &sets, &tmp);
        let out = softtrack().arg("export").arg(&run.dir).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let written: Vec<String> = String::from_utf8(out.stdout).unwrap().lines().map(String::from).collect();
        assert_eq!(written.len(), 3, "{written:?}");
        for rep in 1..=2 {
            let csv = run.dir.join(format!("csv/q5-00{rep}.csv"));
            assert!(written.contains(&csv.display().to_string()));
            let log = softtrack::records::logs::read(&run.dir.join(format!("trials/q5-00{rep}.mcap"))).unwrap();
            let (header, rows) = read_csv(&csv);
            let mut want = vec!["time_s".to_string()];
            for j in ["abad", "fe"] {
                for c in [
                    "reference_rad",
                    "reference_velocity_rad_per_s",
                    "reference_acceleration_rad_per_s2",
                    "angle_rad",
                    "true_angle_rad",
                    "true_velocity_rad_per_s",
                    "u_percent",
                    "u_unsaturated_percent",
                    "u_feedforward_percent",
                ] {
                    want.push(format!("{j}_{c}"));
                }
            }
            assert_eq!(header, want);
            assert_eq!(rows.len(), log.trace.time_s.len());
            assert_eq!(rows.len(), 300);
            for (k, row) in rows.iter().enumerate() {
                assert_eq!(row.len(), header.len());
                assert_eq!(number(&row[0]).to_bits(), log.trace.time_s[k].to_bits());
                for j in 0..2 {
                    let c = &log.trace.cycles[k * 2 + j];
                    let held = [
                        c.reference.angle,
                        c.reference.velocity,
                        c.reference.acceleration,
                        c.measured,
                        c.true_angle.unwrap_or(f64::NAN),
                        c.true_velocity.unwrap_or(f64::NAN),
                        c.output.u,
                        c.output.u_unsat,
                        c.output.u_d,
                    ];
                    for (i, v) in held.iter().enumerate() {
                        let cell = number(&row[1 + 9 * j + i]);
                        assert!(
                            cell.to_bits() == v.to_bits() || (cell.is_nan() && v.is_nan()),
                            "{} row {k}",
                            header[1 + 9 * j + i]
                        );
                    }
                }
            }
        }
        // trials.csv: a row per trial, joint and metric, the manifest's numbers.
        let (header, rows) = read_csv(&run.dir.join("csv/trials.csv"));
        assert_eq!(header, ["case", "repetition", "status", "joint", "metric", "value"]);
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.dir.join("manifest.json")).unwrap()).unwrap();
        for t in manifest["trials"].as_array().unwrap() {
            for joint in ["abad", "fe"] {
                let want = t["metrics"][joint]["measured"]["mse_rad2"].as_f64().unwrap();
                let rep = t["repetition"].to_string();
                let row = rows
                    .iter()
                    .find(|r| r[1] == rep && r[3] == joint && r[4] == "mse_rad2")
                    .unwrap_or_else(|| panic!("no mse_rad2 row for repetition {rep} {joint}"));
                assert_eq!(number(&row[5]).to_bits(), want.to_bits());
            }
        }
    }
}

#[test]
fn export_of_what_is_neither_a_log_nor_a_run_folder_is_a_usage_error() {
    let tmp = TempDir::new("export-bad");
    let file = tmp.path().join("notes.txt");
    std::fs::write(&file, "x").unwrap();
    let out = softtrack().arg("export").arg(&file).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr, format!("error: {}: expected a trial's .mcap log or a run folder\n", file.display()));
}

#[test]
fn bash_completes_a_subcommand_and_a_flag() {
    let tmp = TempDir::new("completions");
    let out = softtrack().args(["completions", "bash"]).output().unwrap();
    assert!(out.status.success());
    let script = tmp.path().join("softtrack.bash");
    std::fs::write(&script, out.stdout).unwrap();
    // As bash calls a completion function: the words so far, the index of the one being
    // completed, and the function's arguments (command, current word, previous word).
    let complete = |words: &[&str]| -> Vec<String> {
        let cword = words.len() - 1;
        let line = format!(
            "source {}; COMP_WORDS=({}); COMP_CWORD={cword}; COMP_LINE=\"{}\"; COMP_POINT=${{#COMP_LINE}}; \
             _softtrack softtrack '{}' '{}'; printf '%s\\n' \"${{COMPREPLY[@]}}\"",
            script.display(),
            words.join(" "),
            words.join(" "),
            words[cword],
            words[cword - 1]
        );
        let out = std::process::Command::new("bash").arg("-c").arg(line).output().expect("bash runs");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap().lines().map(String::from).collect()
    };
    let subcommands = complete(&["softtrack", "re"]);
    assert!(
        subcommands.contains(&"resume".to_string()) && subcommands.contains(&"report".to_string()),
        "{subcommands:?}"
    );
    assert!(!subcommands.contains(&"run".to_string()), "{subcommands:?}");
    assert_eq!(complete(&["softtrack", "run", "--fail"]), ["--fail-fast"]);
    let man = softtrack().arg("man").output().unwrap();
    assert!(man.status.success() && String::from_utf8_lossy(&man.stdout).starts_with(".ie"), "a roff page");
}
