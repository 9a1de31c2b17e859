//! The experiment format as a JSON Schema (draft 2020-12), for editors: `softtrack schema`
//! prints it, `experiments/softtrack.schema.json` is it (a test keeps the two equal), and
//! every shipped experiment names it with taplo's `#:schema` directive, so that Even Better
//! TOML and other taplo-based editors complete and check keys as they are typed.
//!
//! It is derived from the types the loader reads a file into (`raw`, the plant's
//! parameters, the rig's `[backend.hardware]`), so it names the same keys with the same
//! doc comments. Two things it cannot say, the loader checks after merging: whether a key
//! is missing (any key may come from the file a file extends, a case, a sweep point or
//! `--set`, so none is required here), and the ranges that depend on other keys (a target
//! inside the joint's range, a stable discrete loop).

use serde_json::{Value, json};

use super::raw::{BackendKind, ControllerKind, RawExperiment, TrajectoryKind};

/// The schema, as `softtrack schema` prints it.
pub(crate) fn text() -> String {
    serde_json::to_string_pretty(&schema()).expect("a schema serialises") + "\n"
}

fn schema() -> Value {
    let settings = schemars::generate::SchemaSettings::draft2020_12();
    let root = settings.into_generator().into_root_schema_for::<RawExperiment>();
    let mut experiment = serde_json::to_value(root).expect("a schema serialises");
    strip_required(&mut experiment);
    no_null(&mut experiment);
    let mut defs = experiment.as_object_mut().and_then(|o| o.remove("$defs")).unwrap_or_else(|| json!({}));
    branch(&mut defs["RawController"], ControllerKind::ALL.map(|k| (k.name(), k.keys())));
    branch(&mut defs["RawTrajectory"], TrajectoryKind::ALL.map(|k| (k.name(), k.keys())));
    branch(&mut defs["RawBackend"], BackendKind::ALL.map(|k| (k.name(), k.keys())));
    let obj = experiment.as_object_mut().expect("an object schema");
    for k in ["$schema", "title"] {
        obj.remove(k);
    }
    // A case changes any key of the experiment but its name, its cases and its sweep.
    let mut case = experiment.clone();
    case["properties"].as_object_mut().expect("properties").remove("name");
    case["description"] = json!("The keys this case changes; everything else is the file's.");
    put(&mut defs, "CaseTable", case);
    let props = experiment["properties"].as_object_mut().expect("properties");
    props.insert(
        "extends".into(),
        json!({
            "description": "Another experiment file, relative to this one, whose keys this file starts from: a table here is merged into its table, and a table with another `kind` replaces it whole.",
            "type": "string"
        }),
    );
    props.insert(
        "cases".into(),
        json!({
            "description": "Named cases, each run with its own trials: [cases.<name>] holds the keys that case changes.",
            "type": "object",
            "minProperties": 1,
            "additionalProperties": { "$ref": "#/$defs/CaseTable" }
        }),
    );
    let swept = json!({
        "description": "Dotted keys, each with its values.",
        "type": "object",
        "additionalProperties": { "type": "array", "minItems": 1 }
    });
    props.insert(
        "sweep".into(),
        json!({
            "description": "One case per point: `grid` runs every combination of its keys' values, `list` the n-th values of every key together. Keys are dotted paths, e.g. \"joints.abad.controller.xi\".",
            "type": "object",
            "properties": { "grid": swept, "list": swept },
            "additionalProperties": false
        }),
    );
    let protocol = json!({
        "description": "A protocol: experiment files run as one, into one run folder with one set of tables.",
        "type": "object",
        "properties": {
            "name": { "description": "Names the results folder `results/<name>/`.", "type": "string" },
            "description": { "description": "What the protocol is, for the tables and report.", "type": "string" },
            "seed": { "description": "Set on every entry; otherwise each keeps its own.", "type": "integer", "minimum": 0 },
            "entries": {
                "description": "The experiment files, each run as if alone, in order.",
                "type": "array",
                "minItems": 1,
                "items": {
                    "type": "object",
                    "properties": {
                        "file": { "description": "An experiment file, relative to this one.", "type": "string" },
                        "set": { "description": "Overrides for this entry only, as --set KEY=VALUE.", "type": "array", "items": { "type": "string" } }
                    },
                    "required": ["file"],
                    "additionalProperties": false
                }
            }
        },
        "required": ["entries"],
        "additionalProperties": false
    });
    // One table for both kinds of file, so that a validator reports each error once and an
    // editor completes every key at the top: a file with `entries` is a protocol, as the
    // loader decides, and then takes only a protocol's keys.
    let protocol_keys: Vec<&String> = protocol["properties"].as_object().expect("properties").keys().collect();
    let mut root = experiment;
    root["properties"]["entries"] = protocol["properties"]["entries"].clone();
    root["if"] = json!({ "required": ["entries"] });
    root["then"] = json!({ "title": "a protocol", "propertyNames": { "enum": protocol_keys } });
    root["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    root["title"] = json!("softtrack experiment");
    root["description"] = json!(
        "A softtrack experiment file (TOML), or a protocol of them (a file with `entries`). `softtrack check FILE` checks what a schema cannot: missing keys after merging, and ranges that depend on other keys."
    );
    root["$defs"] = defs;
    root
}

/// Add a definition of our own beside the derived ones, whose names are the types' (the
/// rig's board `Protocol` is one): never over one of them.
fn put(defs: &mut Value, name: &str, def: Value) {
    let defs = defs.as_object_mut().expect("definitions");
    assert!(!defs.contains_key(name), "a derived definition is named {name}");
    defs.insert(name.to_string(), def);
}

/// Remove every `required`: see the module's comment.
fn strip_required(v: &mut Value) {
    match v {
        Value::Object(o) => {
            o.remove("required");
            o.values_mut().for_each(strip_required);
        }
        Value::Array(a) => a.iter_mut().for_each(strip_required),
        _ => {}
    }
}

/// TOML has no null: an optional key is one that is left out, so `null` goes from every
/// type list and every `anyOf`.
fn no_null(v: &mut Value) {
    match v {
        Value::Object(o) => {
            if let Some(Value::Array(types)) = o.get_mut("type") {
                types.retain(|t| t != "null");
                if types.len() == 1 {
                    let only = types[0].clone();
                    o.insert("type".into(), only);
                }
            }
            if let Some(Value::Array(any)) = o.get_mut("anyOf") {
                any.retain(|s| s != &json!({ "type": "null" }));
                if any.len() == 1 {
                    let only = any.remove(0);
                    o.remove("anyOf");
                    if let Value::Object(inner) = only {
                        o.extend(inner);
                    }
                }
            }
            o.values_mut().for_each(no_null);
        }
        Value::Array(a) => a.iter_mut().for_each(no_null),
        _ => {}
    }
}

/// Give a table with a `kind` one branch per kind: with `kind = K` it takes only K's keys,
/// each as the table's own schema says. Without `kind` (a table that changes some keys of
/// one it extends) it takes any of them. If/then rather than oneOf, so that a key of
/// another kind is reported at that table, naming the key.
fn branch<const N: usize>(def: &mut Value, kinds: [(&str, &[&str]); N]) {
    let branches: Vec<Value> = kinds
        .iter()
        .map(|(name, keys)| {
            json!({
                "if": { "properties": { "kind": { "const": name } }, "required": ["kind"] },
                "then": {
                    "title": format!("kind = \"{name}\""),
                    "propertyNames": { "enum": keys }
                }
            })
        })
        .collect();
    def["allOf"] = Value::Array(branches);
}
