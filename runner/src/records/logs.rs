//! Reading a trial's MCAP back: its metadata, every cycle as the loop saw it, and how it
//! ended. `softtrack report` rebuilds the tables from this alone; the numbers are the same
//! f64s the run computed its metrics from (CDR carries them bit for bit; in a JSON log
//! serde_json writes the shortest repr that reads back exactly, and reads with
//! `float_roundtrip`), so the tables are the same bit for bit. A log's channels say its
//! encoding; both are read.

use std::collections::HashMap;
use std::path::Path;

use crate::experiment::config::Window;
use crate::experiment::control::{Output, Reference};
use crate::records::messages::{self, Cycle, Event, JointState, LogCompression, LogEncoding, LoopTiming};
use crate::records::record::METADATA_NAME;
use crate::trial::identity::{Status, TrialOutcome};
use crate::trial::metrics::Trace;
use crate::trial::session::JointCycle;
use crate::trial::supervisor::FaultKind;

use mcap::records::Record;

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error(transparent)]
    Read(#[from] crate::storage::ReadError),
    #[error("{path}: not a readable MCAP: {source}")]
    Mcap { path: String, source: mcap::McapError },
    #[error("{path}: {what}")]
    Content { path: String, what: String },
}

/// One trial as its log tells it.
#[derive(Debug)]
pub struct TrialLog {
    pub experiment: String,
    /// The trial's index in the plan.
    pub trial: usize,
    pub case: String,
    /// Driven joint keys, in order.
    pub joints: Vec<String>,
    /// 0-based.
    pub repetition: u32,
    pub seed: u64,
    pub period_s: f64,
    pub window: Window,
    pub trace: Trace,
    /// `None` when it ran to its end; else the fault's kind, message and time.
    pub fault: Option<(FaultKind, String, f64)>,
    /// Every event in order: its time, kind and message, and how many cycles the log holds
    /// before it.
    pub events: Vec<LoggedEvent>,
    /// The metadata record, as written.
    pub metadata: std::collections::BTreeMap<String, String>,
    /// How its messages are encoded.
    pub encoding: LogEncoding,
    /// How its chunks are compressed (its first chunk's; `None` with no chunk).
    pub compression: LogCompression,
}

/// An event of a log, and where it lies among the cycles.
#[derive(Clone, Debug, PartialEq)]
pub struct LoggedEvent {
    pub time_s: f64,
    pub kind: String,
    pub message: String,
    pub after_cycles: usize,
}

pub fn read(path: &Path) -> Result<TrialLog, LogError> {
    let bytes = crate::storage::read(path, crate::storage::Limit::Log)?;
    parse(&bytes, &path.display().to_string())
}

/// Check that a log is whole and that its summary section matches the footer's CRC, before
/// anything in it is believed: the summary's schemas, channels and indexes are then not
/// taken at their word from a damaged file. (The data section's own CRC cannot be used:
/// mcap 0.26 writes one that does not match its uncompressed, chunked files.) A CRC of 0
/// means the writer did not compute it.
fn check_whole(bytes: &[u8]) -> Result<(), String> {
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    // Footer: opcode 0x02, length 20, summary_start u64, summary_offset_start u64, crc u32.
    const FOOTER: usize = 1 + 8 + 20;
    const DATA_END: usize = 1 + 8 + 4;
    let cut = || "not a whole MCAP file: it was cut off before it was closed".to_string();
    if bytes.len() < 2 * MAGIC.len() + FOOTER + DATA_END || !bytes.ends_with(MAGIC) || !bytes.starts_with(MAGIC) {
        return Err(cut());
    }
    let footer = bytes.len() - MAGIC.len() - FOOTER;
    let u64_at = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
    let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
    if bytes[footer] != 0x02 || u64_at(footer + 1) != 20 {
        return Err(cut());
    }
    let summary_start = u64_at(footer + 9);
    let data_end = match summary_start {
        0 => footer,
        s if s >= (MAGIC.len() + DATA_END) as u64 && s <= footer as u64 => s as usize,
        s => return Err(format!("the footer's summary offset {s} is outside the file: the log is damaged")),
    } - DATA_END;
    if bytes[data_end] != 0x0F || u64_at(data_end + 1) != 4 {
        return Err("no DataEnd record before the summary: the log is damaged".into());
    }
    let summary_crc = u32_at(footer + 25);
    if summary_start != 0
        && summary_crc != 0
        && crc32fast::hash(&bytes[data_end + DATA_END..footer + 25]) != summary_crc
    {
        return Err("the summary section does not match its CRC: the log is damaged".into());
    }
    Ok(())
}

enum ScanError {
    Mcap(mcap::McapError),
    Content(LogError),
}

impl From<LogError> for ScanError {
    fn from(e: LogError) -> Self {
        ScanError::Content(e)
    }
}

/// Every record of a log's data section in file order, the records inside its chunks
/// included, to `f`. No length in the file is taken at its word beyond what the file could
/// hold: a record (a chunk's decompressed records too) may claim at most 255 times the file's
/// size, LZ4's largest possible expansion (a log's zstd chunks expand about 2.3 times). (mcap's
/// own `MessageStream` sets no such bound
/// inside compressed chunks, and a flipped bit there made it allocate 2.6 EB.)
fn for_each_record(bytes: &[u8], mut f: impl FnMut(Record<'_>) -> Result<(), LogError>) -> Result<(), ScanError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    const LZ4_MAX_EXPANSION: usize = 255;
    let mut reader = LinearReader::new_with_options(
        // Chunk CRCs are checked where a log has them (0, in logs written before softtrack
        // wrote its own MCAP, means none). The data section's CRC is not: the mcap crate's
        // writer, which wrote the logs before, wrote a wrong one (the official Python reader
        // rejects it too), and those logs must still read.
        LinearReaderOptions::default()
            .with_record_length_limit(bytes.len().saturating_mul(LZ4_MAX_EXPANSION))
            .with_validate_chunk_crcs(true),
    );
    let mut rest = bytes;
    while let Some(event) = reader.next_event() {
        match event.map_err(ScanError::Mcap)? {
            LinearReadEvent::ReadRequest(wanted) => {
                let n = wanted.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { data, opcode } => {
                f(mcap::parse_record(opcode, data).map_err(ScanError::Mcap)?)?;
            }
        }
    }
    Ok(())
}

/// [`read`] of a log's bytes, `shown` naming it in errors.
pub fn parse(bytes: &[u8], shown: &str) -> Result<TrialLog, LogError> {
    let shown = shown.to_string();
    let mcap_err = |source| LogError::Mcap { path: shown.clone(), source };
    let content = |what: String| LogError::Content { path: shown.clone(), what };
    check_whole(bytes).map_err(content)?;
    let summary = mcap::read::Summary::read(bytes)
        .map_err(mcap_err)?
        .ok_or_else(|| content("no summary section: the log was cut off before it was closed".into()))?;
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == METADATA_NAME)
        .ok_or_else(|| content(format!("no `{METADATA_NAME}` metadata record")))?;
    let meta = mcap::read::metadata(bytes, index).map_err(mcap_err)?.metadata;
    let compression = match summary.chunk_indexes.first().map(|c| c.compression.as_str()) {
        Some("zstd") => LogCompression::Zstd,
        Some("lz4") => LogCompression::Lz4,
        Some("") | None => LogCompression::None,
        Some(other) => return Err(content(format!("chunks compressed as `{other}`, which is neither zstd nor lz4"))),
    };
    let get = |key: &str| meta.get(key).ok_or_else(|| content(format!("metadata has no `{key}`")));
    let num = |key: &str| -> Result<f64, LogError> {
        get(key)?.parse::<f64>().map_err(|e| content(format!("metadata `{key}`: {e}")))
    };
    let int = |key: &str| -> Result<u64, LogError> {
        get(key)?.parse::<u64>().map_err(|e| content(format!("metadata `{key}`: {e}")))
    };
    let joints: Vec<String> = get("joints")?.split(',').filter(|s| !s.is_empty()).map(String::from).collect();
    let mut measured: Vec<JointState> = Vec::new();
    let mut cycles: Vec<Cycle> = Vec::new();
    let mut timing = Vec::new();
    let mut events = Vec::new();
    let mut channels: HashMap<u16, (String, LogEncoding)> = HashMap::new();
    let mut cycle_encoding = None;
    for_each_record(bytes, |record| {
        let (channel, data) = match record {
            Record::Channel(c) => {
                let encoding = LogEncoding::of_message_encoding(&c.message_encoding).ok_or_else(|| {
                    content(format!("{}: message encoding `{}` is neither cdr nor json", c.topic, c.message_encoding))
                })?;
                channels.insert(c.id, (c.topic, encoding));
                return Ok(());
            }
            Record::Message { header, data } => (header.channel_id, data),
            _ => return Ok(()),
        };
        let (topic, encoding) = channels.get(&channel).ok_or_else(|| {
            content(format!("a message on channel {channel}, which no Channel record defines before it"))
        })?;
        let (topic, encoding) = (topic.as_str(), *encoding);
        let bad = |e: String| content(format!("a message on {topic}: {e}"));
        match topic {
            messages::JOINT_STATES_TOPIC => {
                let state: JointState = encoding.decode(&data).map_err(bad)?;
                if state.name != joints || state.position.len() != joints.len() {
                    return Err(bad(format!(
                        "joints {:?} with {} positions, but the trial drove {joints:?}",
                        state.name,
                        state.position.len()
                    )));
                }
                measured.push(state);
            }
            messages::CYCLE_TOPIC => {
                let cycle: Cycle = encoding.decode(&data).map_err(bad)?;
                cycle_encoding.get_or_insert(encoding);
                if cycle.joints.len() != joints.len() {
                    return Err(bad(format!("{} joints, but the trial drove {}", cycle.joints.len(), joints.len())));
                }
                cycles.push(cycle);
            }
            messages::EVENTS_TOPIC => {
                let e: Event = encoding.decode(&data).map_err(bad)?;
                events.push(LoggedEvent {
                    time_s: e.time_s.0,
                    kind: e.kind,
                    message: e.message,
                    after_cycles: cycles.len(),
                });
            }
            messages::LOOP_TOPIC => {
                let l: LoopTiming = encoding.decode(&data).map_err(bad)?;
                timing.push((l.period_s.0, l.compute_s.0, l.missed));
            }
            _ => {}
        }
        Ok(())
    })
    .map_err(|e| match e {
        ScanError::Mcap(source) => mcap_err(source),
        ScanError::Content(e) => e,
    })?;
    // Every cycle logs its joint state, then the rest; a log cut off between the two has one
    // more joint state, which does not make a cycle.
    let count = measured.len().min(cycles.len());
    let mut trace = Trace::with_capacity(count as u64, joints.len());
    trace.joints = joints.len();
    trace.timing = timing;
    for (state, cycle) in measured.iter().zip(&cycles) {
        trace.time_s.push(cycle.time_s.0);
        for (angle, c) in state.position.iter().zip(&cycle.joints) {
            let truth = |x: messages::Real| cycle.truth_known.then_some(x.0);
            trace.cycles.push(JointCycle {
                reference: Reference {
                    angle: c.reference_rad.0,
                    velocity: c.reference_velocity_rad_per_s.0,
                    acceleration: c.reference_acceleration_rad_per_s2.0,
                },
                measured: angle.0,
                true_angle: truth(c.true_rad),
                true_velocity: truth(c.true_velocity_rad_per_s),
                output: Output {
                    u: c.command_percent.0,
                    u_unsat: c.command_unsaturated_percent.0,
                    u_d: c.feedforward_percent.0,
                },
            });
        }
    }
    let fault = if events.iter().any(|e| e.kind == "stop") {
        None
    } else {
        match events.iter().rev().find(|e| e.kind != "start") {
            Some(e) => {
                let kind = FaultKind::parse(&e.kind).ok_or_else(|| {
                    content(format!("an event of kind `{}`, which is neither start, stop nor a fault's kind", e.kind))
                })?;
                Some((kind, e.message.clone(), e.time_s))
            }
            None => Some((FaultKind::CutOff, "the log ends without a stop event".into(), f64::NAN)),
        }
    };
    Ok(TrialLog {
        experiment: get("experiment")?.clone(),
        trial: int("trial")? as usize,
        case: get("case")?.clone(),
        joints,
        repetition: (int("repetition")? as u32).saturating_sub(1),
        seed: int("seed")?,
        period_s: num("period_s")?,
        window: Window { start_s: num("window_start_s")?, end_s: num("window_end_s")? },
        trace,
        fault,
        events,
        encoding: cycle_encoding.unwrap_or(LogEncoding::Cdr),
        compression,
        metadata: meta.into_iter().collect(),
    })
}

impl TrialLog {
    /// The trial's outcome, computed as the run computed it.
    pub fn outcome(&self, file: String) -> TrialOutcome {
        let fault = self.fault.clone().map(|(kind, message, t)| (kind, message, Some(t).filter(|t| t.is_finite())));
        let tally = crate::trial::metrics::Tally::of(&self.trace, self.window, self.period_s);
        TrialOutcome::started(self.trial, &self.case, self.repetition, self.seed, file).ended(
            &tally,
            &self.joints,
            fault,
        )
    }
}

/// Every trial's outcome in plan order, computed from its log in `trials/`, each log handed
/// to `each` with its outcome as it is read (for the plots, for export), so that no log is
/// read twice. A trial without a log (it never started) is `skipped`. Logs are read in
/// parallel; the order is the plan's.
pub fn outcomes(
    run_dir: &Path,
    cases: &[crate::trial::identity::CaseInfo],
    each: impl Fn(&TrialLog, &TrialOutcome) + Sync,
) -> Result<Vec<TrialOutcome>, LogError> {
    use rayon::prelude::*;
    let trials: Vec<(usize, &crate::trial::identity::CaseInfo, u32)> = cases
        .iter()
        .flat_map(|c| (0..c.repetitions).map(move |r| (c, r)))
        .enumerate()
        .map(|(i, (c, r))| (i, c, r))
        .collect();
    trials
        .par_iter()
        .map(|&(trial, case, repetition)| {
            let name = crate::trial::identity::trial_file_name(&case.name, repetition);
            let path = run_dir.join("trials").join(&name);
            if !path.exists() {
                return Ok(TrialOutcome {
                    trial,
                    case: case.name.to_string(),
                    repetition,
                    seed: 0,
                    file: String::new(),
                    status: Status::Skipped,
                    fault_kind: Some(FaultKind::NoLog),
                    fault: Some(format!("not started: no trials/{name}")),
                    fault_time_s: None,
                    metrics: Default::default(),
                    loop_timing: None,
                });
            }
            let log = read(&path)?;
            if log.trial != trial || *log.case != *case.name {
                return Err(LogError::Content {
                    path: path.display().to_string(),
                    what: format!(
                        "is trial {} of case {}, but run.json puts trial {trial} of case {} here",
                        log.trial, log.case, case.name
                    ),
                });
            }
            let outcome = log.outcome(format!("trials/{name}"));
            each(&log, &outcome);
            Ok(outcome)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::control::{Output, Reference};
    use crate::records::record::TrialWriter;
    use crate::trial::session::Observer;

    /// A log of `cycles` cycles of q5's first trial with `events` after them, parsed back.
    fn round_trip(
        (encoding, compression): (LogEncoding, LogCompression),
        cycles: usize,
        events: &[&str],
    ) -> (Vec<Vec<JointCycle>>, Result<TrialLog, LogError>) {
        let plan = crate::experiment::config::load(Path::new("../experiments/q5.toml"), &[]).unwrap();
        let spec = &crate::trial::identity::TrialList::of(&plan).get(1);
        let metadata = crate::records::provenance::Provenance::now().trial_metadata(spec);
        let keys: Vec<&str> = spec.case.joints.iter().map(|j| j.name.as_str()).collect();
        let path = std::env::temp_dir().join(format!(
            "softtrack-logs-{}-{encoding:?}-{compression:?}-{}.mcap",
            std::process::id(),
            events.join("-")
        ));
        let mut writer =
            TrialWriter::create(&path, &keys, spec.case.period_s, (encoding, compression), metadata).unwrap();
        writer.event(0.0, "start", "case q5");
        let mut written = Vec::new();
        for k in 0..cycles {
            let t = k as f64 * spec.case.period_s;
            let joints: Vec<JointCycle> = (0..keys.len())
                .map(|j| JointCycle {
                    reference: Reference { angle: (t + j as f64).sin(), velocity: t.cos(), acceleration: -t.sin() },
                    measured: (t * 1.1 + j as f64).sin() / 3.0,
                    true_angle: Some(t / 7.0),
                    true_velocity: Some(0.1 + t),
                    output: Output { u: 30.0 + t, u_unsat: 31.0 + t, u_d: 29.5 },
                })
                .collect();
            writer.cycle(t, &joints);
            written.push(joints);
        }
        for kind in events {
            writer.event(cycles as f64 * spec.case.period_s, kind, "why");
        }
        writer.finish().unwrap();
        let back = read(&path);
        std::fs::remove_file(&path).unwrap();
        (written, back)
    }

    #[test]
    fn a_log_reads_back_bit_for_bit_in_both_encodings_and_every_compression() {
        for compression in [LogCompression::Lz4, LogCompression::Zstd, LogCompression::None] {
            for encoding in [LogEncoding::Cdr, LogEncoding::Json] {
                let (written, back) = round_trip((encoding, compression), 25, &["stop"]);
                let log = back.unwrap();
                assert_eq!((log.encoding, log.compression), (encoding, compression));
                assert_eq!((log.trial, log.case.as_str(), log.repetition), (1, "q5", 1));
                assert_eq!(log.fault, None);
                assert_eq!(log.trace.time_s.len(), 25);
                let read: Vec<&JointCycle> = log.trace.cycles.iter().collect();
                let flat: Vec<&JointCycle> = written.iter().flatten().collect();
                assert_eq!(read.len(), flat.len());
                for (a, b) in read.iter().zip(&flat) {
                    let bits = |c: &JointCycle| {
                        [c.reference.angle, c.reference.velocity, c.reference.acceleration, c.measured, c.output.u]
                            .map(f64::to_bits)
                    };
                    assert_eq!(bits(a), bits(b), "{encoding:?} {compression:?}");
                    assert_eq!(a.true_angle.map(f64::to_bits), b.true_angle.map(f64::to_bits));
                }
            }
        }
    }

    #[test]
    fn the_last_event_of_a_log_without_stop_is_its_fault() {
        let (_, back) = round_trip((LogEncoding::Cdr, LogCompression::Lz4), 3, &["sensor"]);
        let (kind, message, _) = back.unwrap().fault.unwrap();
        assert_eq!((kind, message.as_str()), (FaultKind::Sensor, "why"));
        let (_, back) = round_trip((LogEncoding::Cdr, LogCompression::Lz4), 3, &[]);
        assert_eq!(back.unwrap().fault.unwrap().0, FaultKind::CutOff);
        let (_, back) = round_trip((LogEncoding::Cdr, LogCompression::Lz4), 3, &["melted"]);
        let err = back.unwrap_err().to_string();
        assert!(err.contains("an event of kind `melted`"), "{err}");
    }
}
