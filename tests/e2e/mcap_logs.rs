//! The MCAP logs read back with the mcap crate's reader.

use std::collections::HashMap;

use crate::util::{TempDir, run_experiment};

/// Check `msg` against one of our flat JSON Schemas: an object with exactly the required
/// properties, each of its declared type. (Our schemas use only this subset.)
fn conforms(schema: &serde_json::Value, msg: &serde_json::Value) -> Result<(), String> {
    let obj = msg.as_object().ok_or("message is not an object")?;
    let props = schema["properties"].as_object().ok_or("schema has no properties")?;
    for req in schema["required"].as_array().ok_or("schema has no required")? {
        let k = req.as_str().unwrap();
        if !obj.contains_key(k) {
            return Err(format!("missing {k}"));
        }
    }
    for (k, v) in obj {
        let ty = props.get(k).ok_or(format!("field {k} not in schema"))?["type"].as_str().unwrap();
        let ok = match ty {
            "number" => v.is_number(),
            "boolean" => v.is_boolean(),
            "string" => v.is_string(),
            other => return Err(format!("unexpected schema type {other}")),
        };
        if !ok {
            return Err(format!("{k} = {v} is not a {ty}"));
        }
    }
    Ok(())
}

#[test]
fn every_channel_has_a_schema_every_message_parses_and_counts_match() {
    let tmp = TempDir::new("mcap");
    let run = run_experiment("q5.toml", &[] as &[&str], &tmp);
    let heartbeat: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.dir.join("heartbeat.json")).unwrap()).unwrap();
    assert_eq!((heartbeat["state"].as_str(), heartbeat["trials_done"].as_u64()), (Some("finished"), Some(8)));
    let mut files: Vec<_> = std::fs::read_dir(run.dir.join("trials")).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    assert_eq!(files.len(), 8, "{files:?}");
    let steps = 3000; // 30 s at 100 Hz
    for f in files {
        let bytes = std::fs::read(&f).unwrap();
        let mut counts: HashMap<String, usize> = HashMap::new();
        let mut events = Vec::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().unwrap_or_else(|| panic!("{} has no schema", m.channel.topic));
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(m.channel.message_encoding, "json");
            let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
            let msg: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            conforms(&schema, &msg).unwrap_or_else(|e| panic!("{}: {e}", m.channel.topic));
            if m.channel.topic == "/events" {
                events.push(msg["kind"].as_str().unwrap().to_string());
            }
            *counts.entry(m.channel.topic.clone()).or_default() += 1;
        }
        for j in ["abad", "fe"] {
            for kind in ["reference", "measured", "truth", "command"] {
                assert_eq!(counts.get(&format!("/{j}/{kind}")), Some(&steps), "{} /{j}/{kind}", f.display());
            }
        }
        assert_eq!(events, ["start", "stop"]);
        let summary = mcap::read::Summary::read(&bytes).unwrap().expect("summary section");
        assert_eq!(summary.metadata_indexes.len(), 1);
        let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
        assert_eq!(meta.name, "softtrack");
        let config: toml::Table = toml::from_str(&meta.metadata["resolved_config"]).unwrap();
        assert_eq!(config["name"].as_str(), Some("q5"));
        assert!(meta.metadata.contains_key("seed") && meta.metadata.contains_key("git_commit"));
        // One chunk at least per second of trial time.
        let chunks = summary.chunk_indexes.len();
        assert!(chunks >= 30, "{chunks} chunks for a 30 s trial");
    }
}
