//! The paper's tables as the plant backend produces them, reproduced on every change.
//!
//! results/reference/paper/cells.csv holds every cell of the paper protocol's summary (each
//! metric's mean and SD over trials, per case and joint) to 4 significant digits. The test
//! runs experiments/paper.toml and fails when any cell moves by more than one unit in its
//! 4th significant digit, listing each cell that moved. A change that is meant to move them
//! regenerates the reference, and the committed report beside it, with
//!
//!     SOFTTRACK_BLESS=1 cargo test --profile ci --test e2e paper_tables
//!
//! and the diff of cells.csv and summary.md goes into the commit for review.

use std::fmt::Write as _;
use std::path::Path;

use crate::util::{TempDir, root, run_experiment};

const DIGITS: i32 = 4;

/// Every cell of summary.json as (case, joint, metric, statistic, value).
fn cells(summary: &serde_json::Value) -> Vec<(String, String, String, &'static str, f64)> {
    let mut out = Vec::new();
    for case in summary["cases"].as_array().unwrap() {
        let name = case["case"].as_str().unwrap();
        for (joint, j) in case["joints"].as_object().unwrap() {
            for (metric, stats) in j["metrics"].as_object().unwrap() {
                for stat in ["mean", "sd"] {
                    let v = stats[stat].as_f64().unwrap_or(f64::NAN);
                    out.push((name.to_string(), joint.clone(), metric.clone(), stat, v));
                }
            }
        }
    }
    out
}

/// One unit in the 4th significant digit of `x` (0 for 0).
fn unit(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() { 0.0 } else { 10f64.powi(x.abs().log10().floor() as i32 - (DIGITS - 1)) }
}

fn rounded(x: f64) -> String {
    if x == 0.0 { "0".into() } else { format!("{:.*e}", (DIGITS - 1) as usize, x) }
}

fn bless(run_dir: &Path, reference: &Path, cells_csv: &str) {
    let _ = std::fs::remove_dir_all(reference);
    std::fs::create_dir_all(reference.join("plots")).unwrap();
    std::fs::write(reference.join("cells.csv"), cells_csv).unwrap();
    for f in ["summary.md", "summary.csv", "summary.json", "report.md", "run.json"] {
        std::fs::copy(run_dir.join(f), reference.join(f)).unwrap();
    }
    for plot in std::fs::read_dir(run_dir.join("plots")).unwrap() {
        let plot = plot.unwrap().path();
        std::fs::copy(&plot, reference.join("plots").join(plot.file_name().unwrap())).unwrap();
    }
}

#[test]
fn paper_tables_match_results_reference() {
    let tmp = TempDir::new("reference");
    let run = run_experiment("paper.toml", &[] as &[&str], &tmp);
    let now = cells(&run.summary());
    let mut csv = String::from("case,joint,metric,statistic,value\n");
    for (case, joint, metric, stat, v) in &now {
        let _ = writeln!(csv, "{case},{joint},{metric},{stat},{}", rounded(*v));
    }
    let reference = root().join("results/reference/paper");
    if std::env::var_os("SOFTTRACK_BLESS").is_some() {
        bless(&run.dir, &reference, &csv);
        return;
    }
    let text = std::fs::read_to_string(reference.join("cells.csv"))
        .expect("results/reference/paper/cells.csv (SOFTTRACK_BLESS=1 writes it)");
    let stored: std::collections::BTreeMap<(String, String, String, String), f64> = text
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            ((f[0].into(), f[1].into(), f[2].into(), f[3].into()), f[4].parse::<f64>().unwrap())
        })
        .collect();
    let mut moved = Vec::new();
    for (case, joint, metric, stat, v) in &now {
        let key = (case.clone(), joint.clone(), metric.clone(), stat.to_string());
        match stored.get(&key) {
            None => moved.push(format!("{case} {joint} {metric} {stat}: new cell, {v:e}")),
            // NaN only where a case has no completed trial, which the reference has none of.
            Some(r) if !((v - r).abs() <= unit(*r) * 1.000_001) => {
                moved.push(format!("{case} {joint} {metric} {stat}: reference {}, now {v:e}", rounded(*r)))
            }
            Some(_) => {}
        }
    }
    let gone = stored.len().saturating_sub(now.len());
    assert!(
        moved.is_empty() && gone == 0,
        "{} of {} cells moved beyond {DIGITS} significant digits ({gone} cells gone):\n{}\n\
         If the change is meant to move them: SOFTTRACK_BLESS=1 cargo test --profile ci --test e2e paper_tables",
        moved.len(),
        now.len(),
        moved.join("\n")
    );
    // The committed report is the one this reference came from.
    for f in ["summary.md", "report.md", "plots/q1.svg", "plots/q5.svg", "plots/harmonic-a.svg", "plots/teach-g.svg"] {
        assert!(reference.join(f).exists(), "results/reference/paper/{f} is missing");
    }
}

#[test]
fn a_cell_moved_in_its_fourth_digit_is_caught_and_one_in_its_fifth_is_not() {
    assert_eq!(rounded(1.23456e-7), "1.235e-7");
    let r: f64 = "1.235e-7".parse().unwrap();
    assert!((1.2354e-7 - r).abs() <= unit(r) * 1.000_001);
    assert!((1.2362e-7 - r).abs() > unit(r) * 1.000_001);
    assert_eq!(unit(0.0), 0.0);
}
