//! The MCAP logs read back with the mcap crate's reader: the ROS 2 profile by default, JSON
//! on request. (What ROS 2's own tools make of them is tests/ros2/read_logs.py, which
//! .ci/run runs with Python's rosbags and the official mcap reader.)

use std::collections::HashMap;

use softtrack::records::messages::{Cycle, Event, JointState, LogEncoding};

use crate::util::{TempDir, run_experiment};

/// Every message of a log as (topic, message), with the checks every log passes: each channel
/// has a schema of the file's encoding, and every message decodes as its topic's type.
fn messages(path: &std::path::Path, encoding: LogEncoding) -> (Vec<(String, Vec<u8>)>, mcap::read::Summary) {
    let bytes = std::fs::read(path).unwrap();
    let mut all = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap_or_else(|| panic!("{} has no schema", m.channel.topic));
        assert_eq!(schema.encoding, encoding.schema_encoding(), "{}", m.channel.topic);
        assert_eq!(m.channel.message_encoding, encoding.message_encoding(), "{}", m.channel.topic);
        all.push((m.channel.topic.clone(), m.data.to_vec()));
    }
    let summary = mcap::read::Summary::read(&bytes).unwrap().expect("summary section");
    (all, summary)
}

#[test]
fn logs_follow_the_ros2_profile_every_message_decodes_and_counts_match() {
    let tmp = TempDir::new("mcap");
    let run = run_experiment("q5.toml", &[] as &[&str], &tmp);
    let heartbeat: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.dir.join("heartbeat.json")).unwrap()).unwrap();
    assert_eq!((heartbeat["state"].as_str(), heartbeat["trials_done"].as_u64()), (Some("finished"), Some(8)));
    let mut files: Vec<_> = std::fs::read_dir(run.dir.join("trials")).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    assert_eq!(files.len(), 8, "{files:?}");
    let steps = 3000; // 30 s at 100 Hz
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        let header = mcap::read::LinearReader::new(&bytes).unwrap().next().unwrap().unwrap();
        assert!(matches!(header, mcap::records::Record::Header(ref h) if h.profile == "ros2"), "{header:?}");
        // rosbag2 plays a topic back with the QoS it was offered with.
        let (all, summary) = messages(f, LogEncoding::Cdr);
        for channel in summary.channels.values() {
            assert!(channel.metadata["offered_qos_profiles"].contains("reliability: 1"), "{}", channel.topic);
        }
        let mut counts: HashMap<&str, usize> = HashMap::new();
        let mut events = Vec::new();
        for (topic, data) in &all {
            match topic.as_str() {
                "/joint_states" => {
                    let s: JointState = LogEncoding::Cdr.decode(data).unwrap();
                    assert_eq!(s.name, ["abad", "fe"]);
                    assert!(s.velocity.is_empty() && s.effort.is_empty());
                }
                "/softtrack/cycle" => {
                    let c: Cycle = LogEncoding::Cdr.decode(data).unwrap();
                    assert!(c.truth_known, "the plant knows the true state");
                    assert_eq!(c.joints.len(), 2);
                }
                "/softtrack/events" => events.push(LogEncoding::Cdr.decode::<Event>(data).unwrap().kind),
                other => panic!("unexpected topic {other}"),
            }
            *counts.entry(topic).or_default() += 1;
        }
        assert_eq!(counts.get("/joint_states"), Some(&steps), "{}", f.display());
        assert_eq!(counts.get("/softtrack/cycle"), Some(&steps), "{}", f.display());
        assert_eq!(events, ["start", "stop"]);
        // rosbag2 and Foxglove read the message counts from the summary's statistics.
        let stats = summary.stats.as_ref().expect("statistics");
        assert_eq!(stats.message_count, all.len() as u64);
        assert_eq!(summary.metadata_indexes.len(), 1);
        let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
        assert_eq!(meta.name, "softtrack");
        let config: toml::Table = toml::from_str(&meta.metadata["resolved_config"]).unwrap();
        assert_eq!(config["name"].as_str(), Some("q5"));
        assert!(meta.metadata.contains_key("seed") && meta.metadata.contains_key("softtrack_commit"));
        // One chunk at least per second of trial time.
        let chunks = summary.chunk_indexes.len();
        assert!(chunks >= 30, "{chunks} chunks for a 30 s trial");
        assert!(summary.chunk_indexes.iter().all(|c| c.compression == "lz4"), "CDR logs are LZ4-compressed");
        // The size docs/src/logs.md promises for a 30 s two-joint trial (0.56 MB when written).
        assert!(bytes.len() <= 800_000, "{}: {} bytes", f.display(), bytes.len());
    }
}

/// Check `msg` against the subset of JSON Schema our schemas use: objects with exactly their
/// required properties, arrays of one item type, and the types number, integer, boolean,
/// string and null.
fn conforms(schema: &serde_json::Value, msg: &serde_json::Value, at: &str) -> Result<(), String> {
    let types: Vec<&str> = match &schema["type"] {
        serde_json::Value::String(t) => vec![t.as_str()],
        serde_json::Value::Array(ts) => ts.iter().map(|t| t.as_str().unwrap()).collect(),
        other => return Err(format!("{at}: schema type {other}")),
    };
    let ok = types.iter().any(|t| match *t {
        "number" => msg.is_number(),
        "integer" => msg.is_u64() || msg.is_i64(),
        "boolean" => msg.is_boolean(),
        "string" => msg.is_string(),
        "null" => msg.is_null(),
        "array" | "object" => true,
        _ => false,
    });
    if !ok {
        return Err(format!("{at} = {msg} is not {types:?}"));
    }
    if types == ["array"] {
        for (i, item) in msg.as_array().ok_or(format!("{at} is not an array"))?.iter().enumerate() {
            conforms(&schema["items"], item, &format!("{at}[{i}]"))?;
        }
    }
    if types == ["object"] {
        let obj = msg.as_object().ok_or(format!("{at} is not an object"))?;
        let props = schema["properties"].as_object().ok_or("schema has no properties")?;
        let required: Vec<&str> = schema["required"].as_array().unwrap().iter().map(|r| r.as_str().unwrap()).collect();
        let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
        let mut want = required.clone();
        keys.sort();
        want.sort();
        if keys != want {
            return Err(format!("{at} has fields {keys:?}, the schema {want:?}"));
        }
        for (k, v) in obj {
            conforms(&props[k], v, &format!("{at}.{k}"))?;
        }
    }
    Ok(())
}

#[test]
fn json_logs_have_a_json_schema_per_channel_that_every_message_meets() {
    let tmp = TempDir::new("mcap-json");
    let run = run_experiment("q5.toml", &["repetitions=1", "trial.log_encoding=json"], &tmp);
    let path = run.dir.join("trials/q5-001.mcap");
    let bytes = std::fs::read(&path).unwrap();
    let mut schemas: HashMap<String, serde_json::Value> = HashMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        let schema =
            schemas.entry(m.channel.topic.clone()).or_insert_with(|| serde_json::from_slice(&schema.data).unwrap());
        let msg: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        conforms(schema, &msg, &m.channel.topic).unwrap();
    }
    let mut topics: Vec<&String> = schemas.keys().collect();
    topics.sort();
    assert_eq!(topics, ["/joint_states", "/softtrack/cycle", "/softtrack/events"]);
    // Uncompressed, so the text can be found in the file itself.
    let needle = br#""kind":"stop","message":"completed""#;
    assert!(bytes.windows(needle.len()).any(|w| w == needle), "the stop event is not in the file as text");
    let (all, _) = messages(&path, LogEncoding::Json);
    assert_eq!(all.iter().filter(|(t, _)| t == "/joint_states").count(), 3000);
}

/// Every single byte of a real (LZ4-compressed) log flipped, one at a time, three ways:
/// reading it back is an error or a log, never a panic or an abort. (The fuzzer found a
/// flipped byte in an LZ4 chunk that made mcap's `MessageStream` abort on a 2.6 EB
/// allocation; logs.rs now bounds every length it reads.)
#[test]
fn regression_any_flipped_byte_of_a_log_is_an_error_not_a_panic() {
    let tmp = TempDir::new("mcap-flips");
    let run = run_experiment(
        "q1.toml",
        &["repetitions=1", "trial.duration_s=0.05", "trial.steady_state_window.start_s=0.02"],
        &tmp,
    );
    let log = std::fs::read(run.dir.join("trials/q1-001.mcap")).unwrap();
    let mut panicked = Vec::new();
    for at in 0..log.len() {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut bytes = log.clone();
            bytes[at] ^= flip;
            if std::panic::catch_unwind(|| softtrack::records::logs::parse(&bytes, "flipped.mcap").is_ok()).is_err() {
                panicked.push((at, flip));
            }
        }
    }
    assert!(panicked.is_empty(), "reading panicked at (byte, xor) {panicked:?} of {} bytes", log.len());
}
