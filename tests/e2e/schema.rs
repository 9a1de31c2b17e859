//! The experiment format's JSON Schema: the shipped copy is `softtrack schema`'s, every shipped
//! experiment names it and meets it, and bad files fail it at the key that is wrong, as a
//! JSON Schema validator written without softtrack's code (the `jsonschema` crate) sees them.

use crate::util::{root, softtrack};

fn schema() -> serde_json::Value {
    let out = softtrack().arg("schema").output().unwrap();
    assert!(out.status.success());
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Each error of `file` (TOML, read as JSON) against the schema, as (instance path, message).
fn errors(schema: &serde_json::Value, file: &std::path::Path) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(file).unwrap();
    let instance: serde_json::Value = toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    let validator = jsonschema::validator_for(schema).expect("a valid schema");
    validator.iter_errors(&instance).map(|e| (e.instance_path().to_string(), e.to_string())).collect()
}

#[test]
fn the_shipped_schema_is_softtracks() {
    let shipped = std::fs::read_to_string(root().join("experiments/softtrack.schema.json")).unwrap();
    let out = softtrack().arg("schema").output().unwrap();
    assert_eq!(
        shipped,
        String::from_utf8(out.stdout).unwrap(),
        "experiments/softtrack.schema.json is stale: softtrack schema > experiments/softtrack.schema.json"
    );
    assert_eq!(schema()["$schema"], "https://json-schema.org/draft/2020-12/schema");
}

#[test]
fn every_shipped_experiment_names_the_schema_and_meets_it() {
    let schema = schema();
    let mut checked = 0;
    let top = std::fs::read_dir(root().join("experiments")).unwrap();
    let examples = std::fs::read_dir(root().join("experiments/examples")).unwrap();
    for entry in top.chain(examples) {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let schema_line = if path.parent().unwrap().ends_with("examples") {
            "#:schema ../softtrack.schema.json"
        } else {
            "#:schema ./softtrack.schema.json"
        };
        assert_eq!(text.lines().next(), Some(schema_line), "{}", path.display());
        assert_eq!(errors(&schema, &path), [], "{}", path.display());
        checked += 1;
    }
    assert!(checked >= 30, "checked {checked} files");
}

#[test]
fn bad_files_fail_the_schema_at_their_key() {
    let schema = schema();
    let inputs = root().join("tests/cmd/inputs");
    // A rig's [backend.hardware] meets it (its board's `protocol` is the rig's, not a
    // protocol file's), and a board protocol that does not exist does not.
    assert_eq!(errors(&schema, &inputs.join("rig-missing.toml")), []);
    let tmp = crate::util::TempDir::new("schema");
    let bad_board = tmp.path().join("bad-board.toml");
    let text = std::fs::read_to_string(inputs.join("rig-missing.toml")).unwrap();
    std::fs::write(&bad_board, format!("{text}hardware.board.protocol = \"modbus\"\n")).unwrap();
    let found = errors(&schema, &bad_board);
    assert!(found.iter().any(|(p, _)| p == "/backend/hardware/board/protocol"), "{found:?}");
    for (file, path, says) in [
        ("key-for-other-kind.toml", "/joints/abad/controller", "kp"),
        ("negative-wn.toml", "/joints/abad/controller/wn_rad_per_s", "-3.0"),
        ("log-encoding-unknown.toml", "/trial/log_encoding", "yaml"),
        ("unknown-key.toml", "/joints/abad/controller", "'wn' was unexpected"),
        ("pwm-above-100.toml", "/joints/abad/pwm_max", "120.0"),
        ("case-sets-name.toml", "/cases/a", "'name' was unexpected"),
    ] {
        let found = errors(&schema, &inputs.join(file));
        assert!(found.iter().any(|(p, m)| p == path && m.contains(says)), "{file}: {found:?}");
    }
}
