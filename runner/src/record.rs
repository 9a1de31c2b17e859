//! One MCAP file per trial: JSON messages with a JSON Schema per channel, so Foxglove plots
//! every field by path; events on `/events`; the resolved configuration and provenance as a
//! metadata record.
//!
//! Channels, per driven joint `<j>` (`abad`, `fe`):
//! - `/<j>/reference`: `angle_rad`, `velocity_rad_per_s`, `acceleration_rad_per_s2`
//! - `/<j>/measured`: `angle_rad`, as the controller saw it
//! - `/<j>/truth`: `angle_rad`, `velocity_rad_per_s`, where the backend knows them
//! - `/<j>/command`: `u_percent`, `u_unsat_percent`, `u_d_percent`, `saturated`
//! - `/events`: `time_s`, `kind`, `message`
//! - `/loop` (real-time backends only): `period_s` since the previous sample, `compute_s`
//!   from sample to command, `missed` samples skipped, `overrun` (period over 1.5 loop periods)
//!
//! Log times are trial time in ns. A chunk is closed at least every second of trial time, so
//! a killed run keeps what it logged up to the last second.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::{MessageHeader, Metadata};

use crate::session::{JointCycle, Observer};

/// The metadata record's name.
pub const METADATA_NAME: &str = "softtrack";

/// A message type: its fields with their JSON Schema types, in order.
struct Schema {
    name: &'static str,
    fields: &'static [(&'static str, &'static str)],
}

const REFERENCE: Schema = Schema {
    name: "softtrack.Reference",
    fields: &[("angle_rad", "number"), ("velocity_rad_per_s", "number"), ("acceleration_rad_per_s2", "number")],
};
// `time_s` is the sample's own time, exact; a log time is that rounded to the ns, and
// `softtrack report` needs the exact one to put a sample on the right side of a window edge.
const MEASURED: Schema =
    Schema { name: "softtrack.Measured", fields: &[("time_s", "number"), ("angle_rad", "number")] };
const TRUTH: Schema =
    Schema { name: "softtrack.Truth", fields: &[("angle_rad", "number"), ("velocity_rad_per_s", "number")] };
const COMMAND: Schema = Schema {
    name: "softtrack.Command",
    fields: &[
        ("u_percent", "number"),
        ("u_unsat_percent", "number"),
        ("u_d_percent", "number"),
        ("saturated", "boolean"),
    ],
};
const LOOP: Schema = Schema {
    name: "softtrack.Loop",
    fields: &[("period_s", "number"), ("compute_s", "number"), ("missed", "number"), ("overrun", "boolean")],
};
const EVENT: Schema =
    Schema { name: "softtrack.Event", fields: &[("time_s", "number"), ("kind", "string"), ("message", "string")] };

impl Schema {
    fn json(&self) -> String {
        let props: serde_json::Map<String, serde_json::Value> =
            self.fields.iter().map(|(n, t)| (n.to_string(), serde_json::json!({ "type": t }))).collect();
        let required: Vec<&str> = self.fields.iter().map(|(n, _)| *n).collect();
        serde_json::json!({
            "title": self.name,
            "type": "object",
            "properties": props,
            "required": required,
            "additionalProperties": false,
        })
        .to_string()
    }
}

/// One field value of a message, in the order of its schema's fields.
enum Field<'a> {
    Num(f64),
    Bool(bool),
    Str(&'a str),
}

/// Append the flat JSON object `{"<field>": value, …}` of `schema`. The keys are the schema's
/// own (plain ASCII, nothing to escape), so message and schema cannot drift apart; the values
/// go through serde_json.
fn encode(buf: &mut Vec<u8>, schema: &Schema, values: &[Field<'_>]) {
    debug_assert_eq!(schema.fields.len(), values.len(), "{}", schema.name);
    buf.push(b'{');
    for (i, ((name, _), value)) in schema.fields.iter().zip(values).enumerate() {
        if i > 0 {
            buf.push(b',');
        }
        buf.push(b'"');
        buf.extend_from_slice(name.as_bytes());
        buf.extend_from_slice(b"\":");
        let written = match value {
            Field::Num(x) => serde_json::to_writer(&mut *buf, x),
            Field::Bool(b) => serde_json::to_writer(&mut *buf, b),
            Field::Str(s) => serde_json::to_writer(&mut *buf, s),
        };
        written.expect("writing to a Vec cannot fail");
    }
    buf.push(b'}');
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create {path}: {source}")]
    Create { path: String, source: std::io::Error },
    // The cause is the error's source, which every caller prints as a chain.
    #[error("cannot write {path}")]
    Mcap { path: String, source: mcap::McapError },
}

struct JointChannels {
    key: &'static str,
    reference: u16,
    measured: u16,
    command: u16,
    truth: Option<u16>,
}

/// Writes one trial's MCAP as the trial runs.
pub struct TrialWriter {
    path: String,
    writer: mcap::Writer<BufWriter<File>>,
    joints: Vec<JointChannels>,
    truth_schema: Option<u16>,
    /// The `/loop` channel, added at the first timing record.
    loop_channel: Option<u16>,
    period_s: f64,
    events: u16,
    sequence: u32,
    next_chunk_s: f64,
    buf: Vec<u8>,
    /// The first write error; later writes are skipped and `finish` reports it.
    error: Option<mcap::McapError>,
}

fn ns(time_s: f64) -> u64 {
    (time_s * 1e9).round().max(0.0) as u64
}

impl TrialWriter {
    /// `period_s` is the nominal loop period, against which `/loop` flags overruns.
    pub fn create(
        path: &Path,
        joints: &[&'static str],
        period_s: f64,
        metadata: BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let shown = path.display().to_string();
        let mcap_err = |source| RecordError::Mcap { path: shown.clone(), source };
        let file = File::create(path).map_err(|source| RecordError::Create { path: shown.clone(), source })?;
        // Uncompressed (LZ4 made q1..q8 1.7 times slower end to end) and without per-chunk
        // CRCs: the writer updates a chunk CRC on every small record write, which cost 12 % of
        // the run. The data-section CRC still covers every byte of a finished file.
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .calculate_chunk_crcs(false)
            .profile("")
            .library(concat!("softtrack ", env!("CARGO_PKG_VERSION")));
        // Uncompressed chunks are written straight through to this buffer, record by record.
        let mut writer = opts.create(BufWriter::with_capacity(1 << 20, file)).map_err(mcap_err)?;
        let add = |w: &mut mcap::Writer<_>, s: &Schema| w.add_schema(s.name, "jsonschema", s.json().as_bytes());
        let ids = [&REFERENCE, &MEASURED, &COMMAND, &EVENT].map(|s| add(&mut writer, s));
        let [reference, measured, command, event] = ids;
        let (reference, measured, command, event) = (
            reference.map_err(mcap_err)?,
            measured.map_err(mcap_err)?,
            command.map_err(mcap_err)?,
            event.map_err(mcap_err)?,
        );
        let none = BTreeMap::new();
        let mut channels = Vec::new();
        for key in joints {
            let mut ch = |kind: &str, schema| writer.add_channel(schema, &format!("/{key}/{kind}"), "json", &none);
            channels.push(JointChannels {
                key,
                reference: ch("reference", reference).map_err(mcap_err)?,
                measured: ch("measured", measured).map_err(mcap_err)?,
                command: ch("command", command).map_err(mcap_err)?,
                truth: None,
            });
        }
        let events = writer.add_channel(event, "/events", "json", &none).map_err(mcap_err)?;
        writer.write_metadata(&Metadata { name: METADATA_NAME.to_string(), metadata }).map_err(mcap_err)?;
        Ok(TrialWriter {
            path: shown,
            writer,
            joints: channels,
            truth_schema: None,
            loop_channel: None,
            period_s,
            events,
            sequence: 0,
            next_chunk_s: 1.0,
            buf: Vec::with_capacity(256),
            error: None,
        })
    }

    fn put(&mut self, channel: u16, time_s: f64, schema: &Schema, values: &[Field<'_>]) {
        if self.error.is_some() {
            return;
        }
        self.buf.clear();
        encode(&mut self.buf, schema, values);
        let t = ns(time_s);
        let header = MessageHeader { channel_id: channel, sequence: self.sequence, log_time: t, publish_time: t };
        self.sequence = self.sequence.wrapping_add(1);
        if let Err(e) = self.writer.write_to_known_channel(&header, &self.buf) {
            self.error = Some(e);
        }
    }

    /// The truth channel of driven joint `joint`, added at its first message: only backends
    /// that know the true state have one.
    fn truth_channel(&mut self, joint: usize) -> Option<u16> {
        if let Some(id) = self.joints[joint].truth {
            return Some(id);
        }
        let added = match self.truth_schema {
            Some(s) => Ok(s),
            None => self.writer.add_schema(TRUTH.name, "jsonschema", TRUTH.json().as_bytes()),
        }
        .and_then(|schema| {
            self.truth_schema = Some(schema);
            let topic = format!("/{}/truth", self.joints[joint].key);
            self.writer.add_channel(schema, &topic, "json", &BTreeMap::new())
        });
        match added {
            Ok(id) => {
                self.joints[joint].truth = Some(id);
                Some(id)
            }
            Err(e) => {
                self.error.get_or_insert(e);
                None
            }
        }
    }

    /// Close the log and hand back its file, not yet synced: the journal syncs it with its
    /// group before it says the trial finished. Reports the first error met while writing.
    pub fn finish(mut self) -> Result<File, RecordError> {
        let path = self.path.clone();
        let mcap_err = |source| RecordError::Mcap { path: path.clone(), source };
        if let Some(e) = self.error.take() {
            return Err(mcap_err(e));
        }
        self.writer.finish().map_err(mcap_err)?;
        self.writer.into_inner().into_inner().map_err(|e| mcap_err(mcap::McapError::Io(e.into_error())))
    }
}

impl Observer for TrialWriter {
    fn cycle(&mut self, time_s: f64, joints: &[JointCycle]) {
        if time_s >= self.next_chunk_s {
            if let Err(e) = self.writer.flush() {
                self.error.get_or_insert(e);
            }
            self.next_chunk_s = time_s.floor() + 1.0;
        }
        use Field::{Bool, Num};
        for (i, c) in joints.iter().enumerate() {
            let ch = &self.joints[i];
            let (reference, measured, command) = (ch.reference, ch.measured, ch.command);
            let r = c.reference;
            self.put(reference, time_s, &REFERENCE, &[Num(r.angle), Num(r.velocity), Num(r.acceleration)]);
            self.put(measured, time_s, &MEASURED, &[Num(time_s), Num(c.measured)]);
            if let (Some(a), Some(v)) = (c.true_angle, c.true_velocity) {
                if let Some(id) = self.truth_channel(i) {
                    self.put(id, time_s, &TRUTH, &[Num(a), Num(v)]);
                }
            }
            let o = c.output;
            self.put(command, time_s, &COMMAND, &[Num(o.u), Num(o.u_unsat), Num(o.u_d), Bool(o.saturated())]);
        }
    }

    fn timing(&mut self, time_s: f64, period_s: f64, compute_s: f64, missed: u32) {
        let id = match self.loop_channel {
            Some(id) => id,
            None => {
                let added = self
                    .writer
                    .add_schema(LOOP.name, "jsonschema", LOOP.json().as_bytes())
                    .and_then(|schema| self.writer.add_channel(schema, "/loop", "json", &BTreeMap::new()));
                match added {
                    Ok(id) => *self.loop_channel.insert(id),
                    Err(e) => {
                        self.error.get_or_insert(e);
                        return;
                    }
                }
            }
        };
        let overrun = period_s > 1.5 * self.period_s;
        let values = [Field::Num(period_s), Field::Num(compute_s), Field::Num(f64::from(missed)), Field::Bool(overrun)];
        self.put(id, time_s, &LOOP, &values);
    }

    fn failure(&self) -> Option<String> {
        self.error.as_ref().map(|e| format!("writing {}: {e}", self.path))
    }

    fn event(&mut self, time_s: f64, kind: &str, message: &str) {
        let events = self.events;
        self.put(events, time_s, &EVENT, &[Field::Num(time_s), Field::Str(kind), Field::Str(message)]);
    }
}
