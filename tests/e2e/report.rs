//! `softtrack report` rebuilds the tables from the MCAP logs alone, and the plots and the
//! report page as the run drew them.

use crate::util::{TempDir, run_experiment};

#[test]
fn report_rebuilds_the_tables_from_the_logs_alone_bit_for_bit() {
    rebuilds_the_tables_bit_for_bit("cdr");
}

#[test]
fn report_rebuilds_the_tables_from_json_logs_bit_for_bit() {
    rebuilds_the_tables_bit_for_bit("json");
}

fn rebuilds_the_tables_bit_for_bit(encoding: &str) {
    let tmp = TempDir::new("report");
    // Both joints, noise, and a case of a different kind: q5 and a harmonic case.
    let run = run_experiment("paper.toml", &["repetitions=2", &format!("trial.log_encoding={encoding}")], &tmp);
    let dir = &run.dir;
    let files = ["summary.json", "summary.csv", "summary.md", "report.md", "plots/q5.svg", "plots/harmonic-a.svg"];
    let before: Vec<String> = files.iter().map(|f| std::fs::read_to_string(dir.join(f)).unwrap()).collect();
    let parquet = std::fs::read(dir.join("summary.parquet")).unwrap();
    // Nothing but run.json (the case list) and the logs.
    for f in
        ["summary.json", "summary.csv", "summary.md", "summary.parquet", "report.md", "manifest.json", "journal.jsonl"]
    {
        std::fs::remove_file(dir.join(f)).unwrap();
    }
    std::fs::remove_dir_all(dir.join("plots")).unwrap();
    let out = crate::util::softtrack().arg("report").arg(dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for (f, text) in files.iter().zip(&before) {
        assert_eq!(&std::fs::read_to_string(dir.join(f)).unwrap(), text, "{f} differs");
    }
    assert!(std::fs::read(dir.join("summary.parquet")).unwrap() == parquet, "summary.parquet differs");
    // The plot is the paper's layout: angle, input and error for each of q5's two joints.
    let svg = &before[4];
    for title in ["angle θ1 (AB/AD)", "angle θ2 (F/E)", "control input u, fe", "error e = θ − θd, abad", "true θ"]
    {
        assert!(svg.contains(title), "no {title:?} in q5.svg");
    }
    assert!(svg.contains("q5: mean of 2 completed trial(s)"));
    // The page links every table and shows every case's plot under the paper's figures.
    let page = &before[3];
    for needle in [
        "(summary.md)",
        "(summary.csv)",
        "(summary.json)",
        "![q1](plots/q1.svg)",
        "![teach-n](plots/teach-n.svg)",
        "Fig. gf2",
    ] {
        assert!(page.contains(needle), "report.md lacks {needle}");
    }
}

#[test]
fn report_of_a_folder_that_is_not_a_run_is_an_error() {
    let tmp = TempDir::new("report-none");
    let out = crate::util::softtrack().arg("report").arg(tmp.path()).output().unwrap();
    // A folder that is not a run is a bad command line, for report as for resume.
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let expected = format!("error: {}: not a run folder (cannot read ", tmp.path().display());
    assert!(stderr.starts_with(&expected) && stderr.contains("run.json"), "{stderr}");
}
