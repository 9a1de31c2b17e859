//! Protocol files: experiments/paper.toml runs its entries as one run, each exactly as alone.

use crate::util::{TempDir, run_experiment};

#[test]
fn the_paper_protocol_runs_each_entry_exactly_as_alone() {
    let tmp = TempDir::new("protocol");
    let paper = run_experiment("paper.toml", &[] as &[&str], &tmp);
    let summary = paper.summary();
    let trials = summary["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 60 + 25 + 25, "the end-point, harmonic and teach-and-repeat trials");
    assert!(trials.iter().all(|t| t["status"] == "completed"));
    // Same cases, same seeds, same trials: the protocol's rows for q5 and harmonic-e are the
    // ones each file gives alone, bit for bit.
    for name in ["q5", "harmonic-e", "teach-m"] {
        let alone = run_experiment(&format!("{name}.toml"), &[] as &[&str], &tmp).summary();
        let case = |s: &serde_json::Value| s["cases"].as_array().unwrap().iter().find(|c| c["case"] == name).cloned();
        assert_eq!(case(&summary), case(&alone), "{name}");
        let rows = |s: &serde_json::Value| -> Vec<serde_json::Value> {
            s["trials"].as_array().unwrap().iter().filter(|t| t["case"] == name).cloned().collect()
        };
        assert_eq!(rows(&summary), rows(&alone), "{name}");
    }
}
