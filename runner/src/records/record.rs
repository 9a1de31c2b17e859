//! One MCAP file per trial, in the MCAP ROS 2 profile by default (`messages` has the types,
//! both encodings and the reasons): the measured angles on `/joint_states`, the rest of each
//! control cycle on `/softtrack/cycle`, events on `/softtrack/events`, loop timing on
//! `/softtrack/loop` (real-time backends only), and the resolved configuration and provenance
//! as a metadata record.
//!
//! Log times are trial time in ns. A chunk is closed at least every second of trial time, so
//! a killed run keeps what it logged up to the last second.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use crate::records::live::{Topic, TrialStream};
use crate::records::mcap_writer::McapWriter;
use crate::records::messages::{
    self, Cycle, Event, JointCycle, JointState, LogCompression, LogEncoding, LoopTiming, MessageType, Real, TfMessage,
    Time,
};
use crate::records::ros2::GraphStream;
use crate::trial::session::{JointCycle as LoopCycle, Observer};

/// The metadata record's name.
pub const METADATA_NAME: &str = "softtrack";

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create {path}: {source}")]
    Create { path: String, source: std::io::Error },
    // The cause is the error's source, which every caller prints as a chain.
    #[error("cannot write {path}")]
    Write { path: String, source: std::io::Error },
}

/// Writes one trial's MCAP as the trial runs.
pub struct TrialWriter {
    path: String,
    writer: McapWriter<BufWriter<File>>,
    encoding: LogEncoding,
    joint_states: u16,
    cycles: u16,
    events: u16,
    /// The `/softtrack/loop` channel, added at the first timing record.
    loop_channel: Option<u16>,
    /// The `/tf` channel, added at the first poses, and its message, kept to reuse.
    tf_channel: Option<u16>,
    tf: TfMessage,
    /// The messages of the cycle being written, kept to reuse their buffers.
    joint_state: JointState,
    cycle: Cycle,
    period_s: f64,
    /// Every how many cycles one is logged (`trial.log`), and the cycles seen so far.
    every: u32,
    cycles_seen: u64,
    sequence: u32,
    next_chunk_s: f64,
    buf: Vec<u8>,
    /// `--live`: where each message goes too, CDR-encoded (into `live_buf` for a JSON log).
    live: Option<TrialStream>,
    live_buf: Vec<u8>,
    /// `--ros2`: where each message goes too, CDR-encoded (into `graph_buf` for a JSON log,
    /// and for `/joint_states`, stamped with the wall clock there).
    graph: Option<GraphStream>,
    graph_buf: Vec<u8>,
    /// The first write error; later writes are skipped and `finish` reports it.
    error: Option<std::io::Error>,
}

impl TrialWriter {
    /// `period_s` is the nominal loop period, against which `/softtrack/loop` flags overruns.
    pub fn create(
        path: &Path,
        joints: &[&str],
        period_s: f64,
        (encoding, compression): (LogEncoding, LogCompression),
        metadata: BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let shown = path.display().to_string();
        let write_err = |source| RecordError::Write { path: shown.clone(), source };
        let file = File::create(path).map_err(|source| RecordError::Create { path: shown.clone(), source })?;
        // Each chunk compressed on its own, as `trial.log_compression` says (its doc comment
        // has the measurements behind the default); rosbag2, Foxglove and rosbags read zstd and
        // LZ4 alike. (logs.rs reads chunks with every length bounded by the file's size.) A
        // chunk closes every second of trial time (about 30 kB at 100 Hz) and is written in
        // one call, past the buffer, which gathers only the small records before the first.
        let mut writer = McapWriter::new(
            BufWriter::with_capacity(16 << 10, file),
            encoding.profile(),
            concat!("softtrack ", env!("CARGO_PKG_VERSION")),
            compression,
        )
        .map_err(write_err)?;
        // The metadata first: it is written outside the chunks, so the schemas and channels
        // after it go in the first chunk, compressed.
        writer.write_metadata(METADATA_NAME, &metadata).map_err(write_err)?;
        let joint_states = add_channel(&mut writer, encoding, &messages::JOINT_STATE, messages::JOINT_STATES_TOPIC);
        let cycles = add_channel(&mut writer, encoding, &messages::CYCLE, messages::CYCLE_TOPIC);
        let events = add_channel(&mut writer, encoding, &messages::EVENT, messages::EVENTS_TOPIC);
        let joint_state = JointState { name: joints.iter().map(|j| j.to_string()).collect(), ..Default::default() };
        Ok(TrialWriter {
            path: shown,
            writer,
            encoding,
            joint_states,
            cycles,
            events,
            loop_channel: None,
            tf_channel: None,
            tf: TfMessage::default(),
            joint_state,
            cycle: Cycle::default(),
            period_s,
            every: 1,
            cycles_seen: 0,
            sequence: 0,
            next_chunk_s: 1.0,
            buf: Vec::with_capacity(256),
            live: None,
            live_buf: Vec::new(),
            graph: None,
            graph_buf: Vec::new(),
            error: None,
        })
    }

    /// Log only cycles 0, `n`, 2`n`, … from now on (and their loop timing and poses); every
    /// event is still logged.
    pub fn log_every(&mut self, n: u32) {
        self.every = n.max(1);
    }

    /// Whether cycle `k` (from 0) is logged.
    fn logs_cycle(&self, k: u64) -> bool {
        k % u64::from(self.every) == 0
    }

    /// Also send every message to a live view, from now on.
    pub fn show(&mut self, live: TrialStream) {
        self.live = Some(live);
    }

    /// Also publish every message in the ROS 2 graph, from now on.
    pub fn publish(&mut self, graph: GraphStream) {
        self.graph = Some(graph);
    }

    fn put<T: serde::Serialize>(&mut self, channel: u16, topic: Topic, time_s: f64, message: &T) {
        let sequence = self.sequence;
        self.sequence = self.sequence.wrapping_add(1);
        self.put_numbered(channel, topic, time_s, sequence, message);
    }

    /// `put` with the MCAP message's sequence number given.
    fn put_numbered<T: serde::Serialize>(
        &mut self,
        channel: u16,
        topic: Topic,
        time_s: f64,
        sequence: u32,
        message: &T,
    ) {
        if self.error.is_some() {
            return;
        }
        self.buf.clear();
        self.encoding.encode(message, &mut self.buf);
        if let Some(live) = &self.live {
            match self.encoding {
                LogEncoding::Cdr => live.send(topic, &self.buf),
                LogEncoding::Json if live.wanted(topic) => {
                    self.live_buf.clear();
                    LogEncoding::Cdr.encode(message, &mut self.live_buf);
                    live.send(topic, &self.live_buf);
                }
                LogEncoding::Json => {}
            }
        }
        // `/joint_states` goes to the graph from `cycle`, with its own stamp.
        if let Some(graph) = self.graph.as_mut().filter(|_| topic != Topic::JointStates) {
            match self.encoding {
                LogEncoding::Cdr => graph.send(topic, &self.buf),
                LogEncoding::Json => {
                    self.graph_buf.clear();
                    LogEncoding::Cdr.encode(message, &mut self.graph_buf);
                    graph.send(topic, &self.graph_buf);
                }
            }
        }
        if let Err(e) = self.writer.write_message(channel, sequence, messages::ns(time_s), &self.buf) {
            self.error = Some(e);
        }
    }

    /// Close the log and hand back its file, not yet synced: the journal syncs it with its
    /// group before it says the trial finished. Reports the first error met while writing.
    pub fn finish(mut self) -> Result<File, RecordError> {
        let path = self.path.clone();
        let write_err = |source| RecordError::Write { path: path.clone(), source };
        if let Some(e) = self.error.take() {
            return Err(write_err(e));
        }
        let file = self.writer.finish().map_err(write_err)?;
        file.into_inner().map_err(|e| write_err(e.into_error()))
    }
}

/// A channel of `ty` on `topic`, with the QoS rosbag2 needs to play it back.
fn add_channel(writer: &mut McapWriter<BufWriter<File>>, encoding: LogEncoding, ty: &MessageType, topic: &str) -> u16 {
    let schema = writer.add_schema(ty.name, encoding.schema_encoding(), encoding.schema(ty).as_bytes());
    let mut metadata = BTreeMap::new();
    if encoding == LogEncoding::Cdr {
        metadata.insert("offered_qos_profiles".to_string(), messages::OFFERED_QOS_PROFILES.to_string());
    }
    writer.add_channel(schema, topic, encoding.message_encoding(), &metadata)
}

impl Observer for TrialWriter {
    fn cycle(&mut self, time_s: f64, joints: &[LoopCycle]) {
        self.cycles_seen += 1;
        if !self.logs_cycle(self.cycles_seen - 1) {
            return;
        }
        if time_s >= self.next_chunk_s {
            if let Err(e) = self.writer.flush() {
                self.error.get_or_insert(e);
            }
            self.next_chunk_s = time_s.floor() + 1.0;
        }
        let mut state = std::mem::take(&mut self.joint_state);
        state.header.stamp = Time::of(time_s);
        state.position.clear();
        state.position.extend(joints.iter().map(|c| Real(c.measured)));
        self.put(self.joint_states, Topic::JointStates, time_s, &state);
        if let Some(graph) = &mut self.graph {
            // In the graph a stamp is the wall clock's, which tf and RViz go by.
            state.header.stamp = graph.stamp(time_s);
            self.graph_buf.clear();
            LogEncoding::Cdr.encode(&state, &mut self.graph_buf);
            graph.send(Topic::JointStates, &self.graph_buf);
        }
        self.joint_state = state;

        let mut cycle = std::mem::take(&mut self.cycle);
        cycle.time_s = Real(time_s);
        // The true state goes in when the backend knows all of it; a real rig knows none.
        cycle.truth_known = joints.iter().all(|c| c.true_angle.is_some() && c.true_velocity.is_some());
        cycle.joints.clear();
        cycle.joints.extend(joints.iter().map(|c| JointCycle {
            reference_rad: Real(c.reference.angle),
            reference_velocity_rad_per_s: Real(c.reference.velocity),
            reference_acceleration_rad_per_s2: Real(c.reference.acceleration),
            command_percent: Real(c.output.u),
            command_unsaturated_percent: Real(c.output.u_unsat),
            feedforward_percent: Real(c.output.u_d),
            true_rad: Real(c.true_angle.filter(|_| cycle.truth_known).unwrap_or(0.0)),
            true_velocity_rad_per_s: Real(c.true_velocity.filter(|_| cycle.truth_known).unwrap_or(0.0)),
        }));
        self.put(self.cycles, Topic::Cycle, time_s, &cycle);
        self.cycle = cycle;
    }

    fn timing(&mut self, time_s: f64, period_s: f64, compute_s: f64, missed: u32) {
        // The loop reports a cycle's timing just before the cycle itself.
        if !self.logs_cycle(self.cycles_seen) {
            return;
        }
        let id = match self.loop_channel {
            Some(id) => id,
            None => *self.loop_channel.insert(add_channel(
                &mut self.writer,
                self.encoding,
                &messages::LOOP_TIMING,
                messages::LOOP_TOPIC,
            )),
        };
        let overrun = period_s > 1.5 * self.period_s;
        self.put(
            id,
            Topic::Loop,
            time_s,
            &LoopTiming { period_s: Real(period_s), compute_s: Real(compute_s), missed, overrun },
        );
    }

    fn poses(&mut self, time_s: f64, frame: u32, bodies: &[String], poses: &[softtrack_api::BodyPose]) {
        // The poses of a cycle come just after it.
        if !self.logs_cycle(self.cycles_seen.saturating_sub(1)) {
            return;
        }
        let id = match self.tf_channel {
            Some(id) => id,
            None => *self.tf_channel.insert(add_channel(
                &mut self.writer,
                self.encoding,
                &messages::TF_MESSAGE,
                messages::TF_TOPIC,
            )),
        };
        let mut tf = std::mem::take(&mut self.tf);
        tf.transforms.resize_with(poses.len(), Default::default);
        for (t, p) in tf.transforms.iter_mut().zip(poses) {
            t.header.stamp = Time::of(time_s);
            if t.header.frame_id != messages::WORLD_FRAME {
                t.header.frame_id = messages::WORLD_FRAME.into();
            }
            t.child_frame_id.clone_from(&bodies[p.body]);
            let [x, y, z] = p.position.map(Real);
            let [qx, qy, qz, qw] = p.orientation.map(Real);
            t.transform = messages::Transform {
                translation: messages::Vector3 { x, y, z },
                rotation: messages::Quaternion { x: qx, y: qy, z: qz, w: qw },
            };
        }
        // The MCAP sequence number of a pose message is the motion capture's frame number.
        self.put_numbered(id, Topic::Tf, time_s, frame, &tf);
        self.tf = tf;
    }

    fn failure(&self) -> Option<String> {
        self.error.as_ref().map(|e| format!("writing {}: {e}", self.path))
    }

    fn event(&mut self, time_s: f64, kind: &str, message: &str) {
        let event = Event { time_s: Real(time_s), kind: kind.to_string(), message: message.to_string() };
        self.put(self.events, Topic::Events, time_s, &event);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Writing and reading a whole log is tested with the reader, in logs.rs.
    #[test]
    fn a_log_that_cannot_be_created_is_an_error_naming_it() {
        let path = Path::new("/nonexistent/softtrack/q1-001.mcap");
        let err = TrialWriter::create(path, &["abad"], 0.01, (LogEncoding::Cdr, LogCompression::Zstd), BTreeMap::new())
            .err()
            .unwrap();
        assert!(err.to_string().contains("/nonexistent/softtrack/q1-001.mcap"), "{err}");
    }
}
