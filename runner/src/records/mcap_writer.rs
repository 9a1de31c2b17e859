//! The MCAP container the trial logs are written in: the records, chunks, indexes and
//! summary of the MCAP specification (mcap.dev/spec), laid out here so that a chunk is
//! compressed the way a log's chunks are best compressed. `logs` reads the files back with the
//! `mcap` crate's reader, and CI reads them with rosbags and the official Python reader.
//!
//! Why not the `mcap` crate's writer, which wrote these logs before: it hands each record to
//! the chunk's compressor in three or four small writes, and its LZ4 frames carry a content
//! checksum (XXH32) that the crate does not let a caller turn off. Each small write is a call
//! into liblz4's frame API, its bound computed and the checksum updated, and writing the log
//! was 81 % of the instructions of `softtrack run experiments/q8.toml`. Here a chunk's records
//! are gathered uncompressed; when the chunk closes, its CRC (MCAP's own, which the LZ4
//! checksum duplicated and which the crate's per-write updates had made too dear to keep) is
//! taken and it is compressed in one call: q8's run went from 376 to 223 million
//! instructions (callgrind), with chunk CRCs that it did not have before.
//!
//! Layout: magic, Header, then the data section: the Metadata record, and Chunks, each
//! followed by its Message Index records, the Schema and Channel records inside the chunk
//! open when each was added (as the mcap crate's writer put them too); then
//! Data End (with the data section's CRC), the summary (Schemas, Channels, Statistics, Chunk
//! Indexes, Metadata Indexes), the Summary Offsets, the Footer (with the summary's CRC) and
//! the magic again. A chunk closes when it passes `CHUNK_BYTES` or at `flush`, so a log cut
//! off by a kill is readable up to its last closed chunk.

use std::collections::BTreeMap;
use std::io::{self, Write};

use crate::records::messages::LogCompression;

// The opcodes and magic are the `mcap` crate's, the reader's.
use mcap::MAGIC;
use mcap::records::op;

/// A chunk past this size is closed before the next message.
const CHUNK_BYTES: usize = 64 << 10;

/// One record's bytes, built field by field in the MCAP's little-endian encoding, its
/// content length filled in by `done`.
struct Record<'a> {
    out: &'a mut Vec<u8>,
    start: usize,
}

impl<'a> Record<'a> {
    fn new(out: &'a mut Vec<u8>, opcode: u8) -> Self {
        out.push(opcode);
        let start = out.len();
        out.extend_from_slice(&[0; 8]);
        Record { out, start }
    }
    fn u8(self, v: u8) -> Self {
        self.out.push(v);
        self
    }
    fn u16(self, v: u16) -> Self {
        self.out.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u32(self, v: u32) -> Self {
        self.out.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u64(self, v: u64) -> Self {
        self.out.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn raw(self, bytes: &[u8]) -> Self {
        self.out.extend_from_slice(bytes);
        self
    }
    /// A string or a byte array with a 32-bit length.
    fn bytes(self, bytes: &[u8]) -> Self {
        self.u32(bytes.len() as u32).raw(bytes)
    }
    /// A map of strings, its byte length first.
    fn strings(self, map: &BTreeMap<String, String>) -> Self {
        let len: usize = map.iter().map(|(k, v)| 8 + k.len() + v.len()).sum();
        map.iter().fold(self.u32(len as u32), |r, (k, v)| r.bytes(k.as_bytes()).bytes(v.as_bytes()))
    }
    /// A map of channel ids to `u64`, its byte length first.
    fn ids(self, map: &BTreeMap<u16, u64>) -> Self {
        map.iter().fold(self.u32(10 * map.len() as u32), |r, (&k, &v)| r.u16(k).u64(v))
    }
    /// Ends the record; its length with opcode and length prefix.
    fn done(self) -> u64 {
        let len = (self.out.len() - self.start - 8) as u64;
        self.out[self.start..self.start + 8].copy_from_slice(&len.to_le_bytes());
        len + 9
    }
}

/// A `u64` map of what was written for each channel.
type PerChannel = BTreeMap<u16, u64>;

/// An MCAP file being written to `out`, its chunks compressed as `compression` says.
pub(crate) struct McapWriter<W: Write> {
    out: W,
    /// Bytes written to `out` so far, and their CRC up to the data section's end.
    position: u64,
    data_crc: crc32fast::Hasher,
    compression: LogCompression,
    zstd: Option<zstd::bulk::Compressor<'static>>,
    /// The records of the chunk being gathered, uncompressed, the log times of its messages,
    /// and each channel's message index entries in it (log time, offset in the chunk; a
    /// channel's list is kept, emptied, for the next chunk).
    chunk: Vec<u8>,
    chunk_times: Option<(u64, u64)>,
    chunk_index: BTreeMap<u16, Vec<(u64, u64)>>,
    /// Scratch: a record, or a chunk's with its indexes, on its way to `out`.
    scratch: Vec<u8>,
    /// The summary's records as the file goes: schemas, channels, chunk and metadata indexes.
    schemas: Vec<u8>,
    channels: Vec<u8>,
    chunk_indexes: Vec<u8>,
    metadata_indexes: Vec<u8>,
    schema_count: u16,
    channel_count: u16,
    chunk_count: u32,
    metadata_count: u32,
    /// Each channel's messages and the log times of all, counted as each chunk closes.
    messages: PerChannel,
    times: Option<(u64, u64)>,
}

/// `times` widened to take in `(first, last)`.
fn widen(times: Option<(u64, u64)>, (first, last): (u64, u64)) -> Option<(u64, u64)> {
    Some(times.map_or((first, last), |(a, b)| (a.min(first), b.max(last))))
}

impl<W: Write> McapWriter<W> {
    /// Starts the file: magic and Header.
    pub(crate) fn new(out: W, profile: &str, library: &str, compression: LogCompression) -> io::Result<Self> {
        let zstd = match compression {
            // Level 1: zstd's fastest standard level, already smaller than LZ4's. One
            // context for the whole log, as its chunks are compressed one after the other.
            LogCompression::Zstd => Some(zstd::bulk::Compressor::new(1)?),
            LogCompression::Lz4 | LogCompression::None => None,
        };
        let mut w = McapWriter {
            out,
            position: 0,
            data_crc: crc32fast::Hasher::new(),
            compression,
            zstd,
            chunk: Vec::with_capacity(CHUNK_BYTES + 1024),
            chunk_times: None,
            chunk_index: BTreeMap::new(),
            scratch: Vec::new(),
            schemas: Vec::new(),
            channels: Vec::new(),
            chunk_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            schema_count: 0,
            channel_count: 0,
            chunk_count: 0,
            metadata_count: 0,
            messages: BTreeMap::new(),
            times: None,
        };
        let mut header = MAGIC.to_vec();
        Record::new(&mut header, op::HEADER).bytes(profile.as_bytes()).bytes(library.as_bytes()).done();
        w.put(&header)?;
        Ok(w)
    }

    /// Writes `bytes` to the data section.
    fn put(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.out.write_all(bytes)?;
        self.data_crc.update(bytes);
        self.position += bytes.len() as u64;
        Ok(())
    }

    /// Writes the record in `scratch` to the data section.
    fn put_scratch(&mut self) -> io::Result<()> {
        let bytes = std::mem::take(&mut self.scratch);
        let written = self.put(&bytes);
        self.scratch = bytes;
        written
    }

    /// Adds a schema (ids from 1), in the open chunk: compressed with the messages after it
    /// (a log's schemas and channels are 3 kB, which written uncompressed before the chunks
    /// made a 2 s trial's log 5 % larger). The summary repeats it.
    pub(crate) fn add_schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> u16 {
        self.schema_count += 1;
        let id = self.schema_count;
        let start = self.chunk.len();
        Record::new(&mut self.chunk, op::SCHEMA)
            .u16(id)
            .bytes(name.as_bytes())
            .bytes(encoding.as_bytes())
            .bytes(data)
            .done();
        self.schemas.extend_from_slice(&self.chunk[start..]);
        id
    }

    /// Adds a channel (ids from 0) of schema `schema_id`, in the open chunk, as a schema is.
    pub(crate) fn add_channel(
        &mut self,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> u16 {
        let id = self.channel_count;
        self.channel_count += 1;
        let start = self.chunk.len();
        Record::new(&mut self.chunk, op::CHANNEL)
            .u16(id)
            .u16(schema_id)
            .bytes(topic.as_bytes())
            .bytes(message_encoding.as_bytes())
            .strings(metadata)
            .done();
        self.channels.extend_from_slice(&self.chunk[start..]);
        id
    }

    /// Writes a Metadata record (outside any chunk, as the specification has it) and indexes
    /// it. It closes the open chunk: written before the first schema, it leaves the schemas
    /// and channels in the first chunk with the first messages.
    pub(crate) fn write_metadata(&mut self, name: &str, metadata: &BTreeMap<String, String>) -> io::Result<()> {
        self.close_chunk()?;
        let offset = self.position;
        self.scratch.clear();
        let length = Record::new(&mut self.scratch, op::METADATA).bytes(name.as_bytes()).strings(metadata).done();
        self.put_scratch()?;
        Record::new(&mut self.metadata_indexes, op::METADATA_INDEX)
            .u64(offset)
            .u64(length)
            .bytes(name.as_bytes())
            .done();
        self.metadata_count += 1;
        Ok(())
    }

    /// Adds a message to the open chunk. `channel` must be one this writer added.
    pub(crate) fn write_message(&mut self, channel: u16, sequence: u32, log_time: u64, data: &[u8]) -> io::Result<()> {
        debug_assert!(channel < self.channel_count, "channel {channel} was never added");
        if self.chunk.len() > CHUNK_BYTES {
            self.close_chunk()?;
        }
        let offset = self.chunk.len() as u64;
        Record::new(&mut self.chunk, op::MESSAGE)
            .u16(channel)
            .u32(sequence)
            .u64(log_time)
            .u64(log_time)
            .raw(data)
            .done();
        self.chunk_index.entry(channel).or_default().push((log_time, offset));
        self.chunk_times = widen(self.chunk_times, (log_time, log_time));
        Ok(())
    }

    /// Closes the open chunk and hands everything written so far to `out`'s destination:
    /// a reader of the file as it stands then reads up to here.
    pub(crate) fn flush(&mut self) -> io::Result<()> {
        self.close_chunk()?;
        self.out.flush()
    }

    /// Closes the open chunk, if it holds anything: the Chunk record, compressed, then its
    /// Message Index records, and its Chunk Index kept for the summary.
    fn close_chunk(&mut self) -> io::Result<()> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let chunk = std::mem::take(&mut self.chunk);
        let crc = crc32fast::hash(&chunk);
        let name = match self.compression {
            LogCompression::None => "",
            LogCompression::Lz4 => "lz4",
            LogCompression::Zstd => "zstd",
        };
        let times = self.chunk_times.take();
        let (start, end) = times.unwrap_or((0, 0));
        // The Chunk record and its Message Indexes are made in `scratch` and written at once,
        // the chunk compressed straight into its place in the record.
        let mut out = std::mem::take(&mut self.scratch);
        out.clear();
        let record = Record::new(&mut out, op::CHUNK).u64(start).u64(end).u64(chunk.len() as u64).u32(crc);
        let record = record.bytes(name.as_bytes()).u64(0);
        let body_start = record.out.len();
        match self.compression {
            LogCompression::None => record.out.extend_from_slice(&chunk),
            LogCompression::Lz4 => {
                // An LZ4 frame without the content checksum that the chunk's CRC already
                // gives, liblz4's defaults otherwise (level 0, linked 64 KiB blocks).
                let mut encoder = lz4::EncoderBuilder::new()
                    .block_checksum(lz4::liblz4::BlockChecksum::NoBlockChecksum)
                    .checksum(lz4::liblz4::ContentChecksum::NoChecksum)
                    .build(&mut *record.out)?;
                encoder.write_all(&chunk)?;
                encoder.finish().1?;
            }
            LogCompression::Zstd => {
                let zstd = self.zstd.as_mut().expect("a zstd log has its context");
                record.out.extend_from_slice(&zstd.compress(&chunk)?);
            }
        }
        let compressed_size = (record.out.len() - body_start) as u64;
        record.out[body_start - 8..body_start].copy_from_slice(&compressed_size.to_le_bytes());
        let chunk_length = record.done();
        let chunk_start = self.position;
        let mut offsets = PerChannel::new();
        for (&channel, entries) in self.chunk_index.iter().filter(|(_, e)| !e.is_empty()) {
            offsets.insert(channel, chunk_start + out.len() as u64);
            *self.messages.entry(channel).or_insert(0) += entries.len() as u64;
            let r = Record::new(&mut out, op::MESSAGE_INDEX).u16(channel).u32(16 * entries.len() as u32);
            entries.iter().fold(r, |r, &(time, offset)| r.u64(time).u64(offset)).done();
        }
        let index_length = out.len() as u64 - chunk_length;
        self.scratch = out;
        self.put_scratch()?;
        Record::new(&mut self.chunk_indexes, op::CHUNK_INDEX)
            .u64(start)
            .u64(end)
            .u64(chunk_start)
            .u64(chunk_length)
            .ids(&offsets)
            .u64(index_length)
            .bytes(name.as_bytes())
            .u64(compressed_size)
            .u64(chunk.len() as u64)
            .done();
        self.chunk_count += 1;
        if let Some(times) = times {
            self.times = widen(self.times, times);
        }
        self.chunk_index.values_mut().for_each(Vec::clear);
        let mut chunk = chunk;
        chunk.clear();
        self.chunk = chunk;
        Ok(())
    }

    /// Closes the last chunk and writes Data End, the summary, the Summary Offsets, the Footer
    /// and the closing magic; hands back `out`, flushed.
    pub(crate) fn finish(mut self) -> io::Result<W> {
        self.close_chunk()?;
        let mut tail = Vec::new();
        Record::new(&mut tail, op::DATA_END).u32(self.data_crc.finalize()).done();
        let summary_start = self.position + tail.len() as u64;
        let mut summary = Vec::new();
        let mut groups = Vec::new();
        let (start, end) = self.times.unwrap_or((0, 0));
        let mut statistics = Vec::new();
        Record::new(&mut statistics, op::STATISTICS)
            .u64(self.messages.values().sum())
            .u16(self.schema_count)
            .u32(u32::from(self.channel_count))
            .u32(0)
            .u32(self.metadata_count)
            .u32(self.chunk_count)
            .u64(start)
            .u64(end)
            .ids(&self.messages)
            .done();
        for (opcode, group) in [
            (op::SCHEMA, &self.schemas),
            (op::CHANNEL, &self.channels),
            (op::STATISTICS, &statistics),
            (op::CHUNK_INDEX, &self.chunk_indexes),
            (op::METADATA_INDEX, &self.metadata_indexes),
        ] {
            if !group.is_empty() {
                groups.push((opcode, summary_start + summary.len() as u64, group.len() as u64));
                summary.extend_from_slice(group);
            }
        }
        let offsets_start = summary_start + summary.len() as u64;
        for (opcode, start, length) in groups {
            Record::new(&mut summary, op::SUMMARY_OFFSET).u8(opcode).u64(start).u64(length).done();
        }
        // The summary's CRC runs from its start through the Footer's fields before the CRC.
        let footer = summary.len();
        Record::new(&mut summary, op::FOOTER).u64(summary_start).u64(offsets_start).u32(0).done();
        let crc = crc32fast::hash(&summary[..summary.len() - 4]);
        let at = summary.len() - 4;
        summary[at..].copy_from_slice(&crc.to_le_bytes());
        debug_assert_eq!(summary[footer], op::FOOTER);
        summary.extend_from_slice(MAGIC);
        self.out.write_all(&tail)?;
        self.out.write_all(&summary)?;
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A log of every kind of record, read back by the `mcap` crate's reader, which was
    /// written without this code: its summary, indexes and CRCs must be what it expects.
    fn written(compression: LogCompression) -> Vec<u8> {
        let mut w = McapWriter::new(Vec::new(), "ros2", "softtrack test", compression).unwrap();
        let mut meta = BTreeMap::new();
        meta.insert("key".to_string(), "value".to_string());
        w.write_metadata("softtrack", &meta).unwrap();
        let schema = w.add_schema("std_msgs/msg/String", "ros2msg", b"string data");
        let mut qos = BTreeMap::new();
        qos.insert("offered_qos_profiles".to_string(), "- history: 3".to_string());
        let a = w.add_channel(schema, "/a", "cdr", &qos);
        // Past one chunk's size, with a channel added in the middle of a chunk and a chunk
        // closed by hand.
        let mut b = None;
        for i in 0..5000u32 {
            if i == 2000 {
                b = Some(w.add_channel(schema, "/b", "json", &BTreeMap::new()));
            }
            if i == 3000 {
                w.flush().unwrap();
            }
            let data = format!("message {i} {}", i.wrapping_mul(2_654_435_761));
            w.write_message(a, i, u64::from(i) * 10_000_000, data.as_bytes()).unwrap();
            if let Some(b) = b {
                w.write_message(b, i, u64::from(i) * 10_000_000 + 1, b"{}").unwrap();
            }
        }
        w.finish().unwrap()
    }

    #[test]
    fn the_mcap_crates_reader_reads_every_record_back_in_every_compression() {
        for compression in [LogCompression::None, LogCompression::Lz4, LogCompression::Zstd] {
            let bytes = written(compression);
            let summary = mcap::read::Summary::read(&bytes).unwrap().expect("a summary");
            let stats = summary.stats.as_ref().unwrap();
            assert_eq!((stats.message_count, stats.channel_count, stats.schema_count), (8000, 2, 1), "{compression:?}");
            assert_eq!(stats.message_end_time, 4999 * 10_000_000 + 1);
            assert!(summary.chunk_indexes.len() > 3, "{compression:?}: {} chunks", summary.chunk_indexes.len());
            assert_eq!(summary.channels[&0].metadata["offered_qos_profiles"], "- history: 3");
            let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
            assert_eq!(meta.metadata["key"], "value");
            // Every chunk's message indexes, read through the chunk index, point at its messages.
            let mut indexed = 0;
            for chunk in &summary.chunk_indexes {
                for (_, entries) in summary.read_message_indexes(&bytes, chunk).unwrap() {
                    for e in &entries {
                        let m = summary.seek_message(&bytes, chunk, e).unwrap();
                        assert_eq!(m.log_time, e.log_time);
                        indexed += 1;
                    }
                }
            }
            assert_eq!(indexed, 8000, "{compression:?}");
            // Read linearly, with every CRC checked: the messages in order, bit for bit.
            let mut n = 0u32;
            for_each_checked(&bytes, |record| {
                if let mcap::records::Record::Message { header, data } = record
                    && header.channel_id == 0
                {
                    let expected = format!("message {n} {}", n.wrapping_mul(2_654_435_761));
                    assert_eq!(&*data, expected.as_bytes());
                    assert_eq!(header.sequence, n);
                    n += 1;
                }
            })
            .unwrap();
            assert_eq!(n, 5000, "{compression:?}");
        }
    }

    /// Every record of `bytes`, chunks opened, with the chunks', data section's and summary's
    /// CRCs checked.
    fn for_each_checked(bytes: &[u8], mut f: impl FnMut(mcap::records::Record<'_>)) -> mcap::McapResult<()> {
        use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_validate_chunk_crcs(true)
                .with_validate_data_section_crc(true)
                .with_validate_summary_section_crc(true),
        );
        let mut rest = bytes;
        while let Some(event) = reader.next_event() {
            match event? {
                LinearReadEvent::ReadRequest(wanted) => {
                    let n = wanted.min(rest.len());
                    reader.insert(n).copy_from_slice(&rest[..n]);
                    reader.notify_read(n);
                    rest = &rest[n..];
                }
                LinearReadEvent::Record { data, opcode } => f(mcap::parse_record(opcode, data)?),
            }
        }
        Ok(())
    }

    /// The data section's own records, not opening the chunks: each one's opcode.
    fn data_section_opcodes(bytes: &[u8]) -> Vec<u8> {
        let mut at = MAGIC.len();
        let mut opcodes = Vec::new();
        while bytes[at] != op::DATA_END {
            opcodes.push(bytes[at]);
            let length = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap());
            at += 9 + length as usize;
        }
        opcodes
    }

    /// The first version wrote each schema and channel before the chunks, uncompressed: 3 kB,
    /// 1.5 kB more than in a chunk, 5 % of the log of each of a sweep's 2 s trials.
    #[test]
    fn regression_schemas_and_channels_are_in_the_chunks_not_before_them() {
        let opcodes = data_section_opcodes(&written(LogCompression::Lz4));
        assert_eq!(opcodes[..2], [op::HEADER, op::METADATA]);
        assert!(opcodes[2..].iter().all(|&o| o == op::CHUNK || o == op::MESSAGE_INDEX), "{opcodes:?}");
        // The reader finds them all the same: in the summary, and in the chunks.
        let mut found = (0, 0);
        for_each_checked(&written(LogCompression::Lz4), |record| match record {
            mcap::records::Record::Schema { .. } => found.0 += 1,
            mcap::records::Record::Channel(_) => found.1 += 1,
            _ => {}
        })
        .unwrap();
        assert_eq!(found, (2, 4), "the chunks' and the summary's");
    }

    #[test]
    fn a_damaged_chunk_fails_its_crc() {
        let mut bytes = written(LogCompression::None);
        let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
        let chunk = &summary.chunk_indexes[1];
        // A byte inside the chunk's records, well past its header.
        let at = (chunk.chunk_start_offset + chunk.chunk_length - 20) as usize;
        bytes[at] ^= 0x40;
        let err = for_each_checked(&bytes, |_| {}).unwrap_err();
        assert!(matches!(err, mcap::McapError::BadChunkCrc { .. }), "{err}");
    }
}
