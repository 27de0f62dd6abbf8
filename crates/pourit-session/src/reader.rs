//! Reading sessions: every complete message of an MCAP file (also of a truncated one), sorted by
//! log time, with its channel's topic and schema, and the metadata records.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::inputs::{self, Input, InputIssue};
use crate::integrity::{decompress, split_records, truncated_chunk_records, ChunkProblem, CorruptChunk, Integrity, SectionCrc};
use crate::topics::{SchemaDef, Topic};

/// A channel as read from the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub topic: String,
    pub message_encoding: String,
    pub schema: Option<SchemaDef>,
}

/// One message of a session.
#[derive(Debug, Clone)]
pub struct RawMessage {
    pub channel: Arc<ChannelInfo>,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// Decodes a session record of the own format that is an input (protobuf on a format topic).
/// `Ok(None)`: another topic (the outputs of an earlier replay, say). A rosbag2 recording's
/// records (CDR on the topics `[ros2]` maps) are pourit-ros2's `decode_record`, which calls this
/// for the rest.
pub fn decode_own_record(msg: &RawMessage) -> Result<Option<Input>, InputIssue> {
    let schema = msg.channel.schema.as_ref().map(|s| s.name.as_str()).unwrap_or_default();
    let Some(topic) = Topic::from_name(&msg.channel.topic).filter(|t| t.is_input()) else { return Ok(None) };
    if msg.channel.message_encoding != "protobuf" {
        return Err(InputIssue::WrongSchema { topic, expected: topic.schema_name(), got: format!("{schema} ({})", msg.channel.message_encoding) });
    }
    inputs::decode(topic, schema, &msg.data, msg.log_time)
}

/// What a session file held.
#[derive(Debug, Clone, Default)]
pub struct SessionFile {
    /// Every complete message, stably sorted by log time.
    pub messages: Vec<RawMessage>,
    /// Metadata records by name (a later record of the same name wins).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Why reading stopped early (truncated or corrupt file), if it did.
    pub read_error: Option<String>,
    /// Messages whose log time is before the previous message's in file order.
    pub log_time_regressions: usize,
    /// Whether the file ends with a readable summary and footer (its writer finished it).
    pub finished: bool,
    /// What the CRC checks found (corrupt chunks' messages are not in `messages`).
    pub integrity: Integrity,
}

impl SessionFile {
    /// The `pourit` metadata's `session_format`, if present.
    pub fn session_format(&self) -> Option<&str> {
        self.metadata.get("pourit").and_then(|m| m.get("session_format")).map(String::as_str)
    }
}

/// Most bytes one record or one decompressed chunk may take: a corrupt length field is an error,
/// never an allocation (a mutated zstd chunk once asked for 118 TB).
pub const RECORD_LENGTH_LIMIT: usize = 64 << 20;

/// Messages held back to restore log-time order (files written by live recorders are nearly in
/// order; a message later than this many others is yielded out of order and counted).
pub const REORDER_WINDOW: usize = 256;

/// How much is read from the file at once.
const READ_SIZE: usize = 1 << 20;

/// The data section's CRC starts with the file's start magic.
fn data_section_hasher() -> crc32fast::Hasher {
    let mut h = crc32fast::Hasher::new();
    h.update(mcap::MAGIC);
    h
}

/// A section CRC's state from the stored value and the computed one (`None`: not computed).
fn section_state(verify: bool, saved: u32, calculated: Option<u32>) -> SectionCrc {
    match calculated {
        _ if !verify => SectionCrc::NotChecked,
        _ if saved == 0 => SectionCrc::Unverifiable,
        Some(c) if c == saved => SectionCrc::Ok,
        Some(calculated) => SectionCrc::Mismatch { saved, calculated },
        // A second DataEnd or a footer without one: nothing was hashed for it.
        None => SectionCrc::NotReached,
    }
}

/// Whether a chunk's CRC was checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ChunkCrc {
    Ok,
    Unverifiable,
    NotChecked,
}

/// A chunk record opened: its header, its records (owned) and, if it is not to be used, why.
struct OpenedChunk {
    header: Option<mcap::records::ChunkHeader>,
    records: Vec<mcap::records::Record<'static>>,
    problem: Option<ChunkProblem>,
    crc: ChunkCrc,
    /// Bytes the CRC was computed over.
    hashed: u64,
}

/// Parses, decompresses and (with `verify`) checks a chunk record's body before any of its
/// records is used. A chunk that fails keeps the records that could be parsed, for the report.
fn open_chunk(body: &[u8], verify: bool) -> OpenedChunk {
    let unreadable = |header, reason: String| OpenedChunk { header, records: Vec::new(), problem: Some(ChunkProblem::Unreadable { reason }), crc: ChunkCrc::NotChecked, hashed: 0 };
    let (header, compressed) = match mcap::parse_record(mcap::records::op::CHUNK, body) {
        Ok(mcap::records::Record::Chunk { header, data }) => (header, data),
        Ok(_) => return unreadable(None, "not a chunk".into()),
        Err(e) => return unreadable(None, format!("chunk header: {e}")),
    };
    let records = match decompress(&header.compression, &compressed, header.uncompressed_size, RECORD_LENGTH_LIMIT) {
        Ok(r) => r,
        Err(reason) => return unreadable(Some(header), reason),
    };
    let hashed = if verify && header.uncompressed_crc != 0 { records.len() as u64 } else { 0 };
    let (mut problem, crc) = match header.uncompressed_crc {
        _ if !verify => (None, ChunkCrc::NotChecked),
        0 => (None, ChunkCrc::Unverifiable),
        saved => {
            let calculated = crc32fast::hash(&records);
            if calculated == saved {
                (None, ChunkCrc::Ok)
            } else {
                (Some(ChunkProblem::CrcMismatch { saved, calculated }), ChunkCrc::NotChecked)
            }
        }
    };
    let (parts, split_error) = match split_records(&records) {
        Ok(p) => (p, None),
        Err(e) => (Vec::new(), Some(e)),
    };
    let mut parsed = Vec::with_capacity(parts.len());
    for (opcode, data) in parts {
        match mcap::parse_record(opcode, data) {
            Ok(r) => parsed.push(r.into_owned()),
            Err(e) => {
                problem.get_or_insert(ChunkProblem::Unreadable { reason: format!("record (opcode {opcode:#04x}): {e}") });
                break;
            }
        }
    }
    if let Some(reason) = split_error {
        problem.get_or_insert(ChunkProblem::Unreadable { reason });
    }
    OpenedChunk { header: Some(header), records: parsed, problem, crc, hashed }
}

/// A message waiting in the reorder window (ordered by log time, then file order).
struct Pending {
    /// What orders the window: the log time, or 0 to keep file order.
    key: u64,
    log_time: u64,
    seq: u64,
    msg: RawMessage,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.key, self.seq) == (other.key, other.seq)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // Reversed: BinaryHeap is a max-heap, the earliest message comes out first.
        (other.key, other.seq).cmp(&(self.key, self.seq))
    }
}

/// A session read as a stream: memory is bounded by [`RECORD_LENGTH_LIMIT`] and
/// [`REORDER_WINDOW`], whatever the file's length. Messages come out in log-time order (within
/// the window); schemas, channels and metadata are gathered as they pass. A file that is not
/// MCAP fails on its first 8 bytes; a truncated or corrupt one ends with `read_error` set after
/// the messages before the damage.
pub struct SessionReader<R: std::io::Read> {
    src: R,
    reader: mcap::sans_io::linear_reader::LinearReader,
    schemas: BTreeMap<u16, SchemaDef>,
    channels: BTreeMap<u16, Arc<ChannelInfo>>,
    window: std::collections::BinaryHeap<Pending>,
    seq: u64,
    last_file_log_time: u64,
    last_yielded: Option<u64>,
    ended: bool,
    data_end_seen: bool,
    /// Metadata records seen so far, by name (a later record of the same name wins).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Why reading stopped early, if it did.
    pub read_error: Option<String>,
    /// Messages whose log time is before the previous message's in file order.
    pub log_time_regressions: usize,
    /// Messages yielded before an earlier-yielded one (out of order beyond the window).
    pub yielded_out_of_order: usize,
    /// Whether the footer was read (the writer finished the file).
    pub finished: bool,
    /// Messages held back to restore log-time order ([`REORDER_WINDOW`]; 1: file order).
    window_size: usize,
    /// What the CRC checks found so far (complete once the iterator is exhausted).
    pub integrity: Integrity,
    /// Whether CRCs are verified ([`Self::without_crc_checks`] turns it off).
    verify: bool,
    /// Byte offset of the next record in the file.
    offset: u64,
    /// The running CRC of the current section (data, then summary).
    section_hasher: Option<crc32fast::Hasher>,
    /// The bytes read but not yet yielded as records (from `tail_start`): what is left of a
    /// chunk the file's end cuts off.
    tail: Vec<u8>,
    tail_start: usize,
}

impl SessionReader<std::io::BufReader<std::fs::File>> {
    /// Opens a session file.
    pub fn open(path: &std::path::Path) -> Result<Self, crate::SessionError> {
        let f = std::fs::File::open(path).map_err(|source| crate::SessionError::Io { path: path.to_path_buf(), what: "cannot read", source })?;
        Ok(Self::new(std::io::BufReader::with_capacity(READ_SIZE, f)))
    }
}

impl<R: std::io::Read> SessionReader<R> {
    pub fn new(src: R) -> Self {
        // Whole chunk records: the reader verifies each chunk's CRC before using any of its
        // records, and skips a corrupt chunk instead of stopping ([`open_chunk`]).
        let options = mcap::sans_io::linear_reader::LinearReaderOptions::default().with_record_length_limit(RECORD_LENGTH_LIMIT).with_emit_chunks(true);
        Self {
            src,
            reader: mcap::sans_io::linear_reader::LinearReader::new_with_options(options),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            window: std::collections::BinaryHeap::new(),
            seq: 0,
            last_file_log_time: 0,
            last_yielded: None,
            ended: false,
            data_end_seen: false,
            metadata: BTreeMap::new(),
            read_error: None,
            log_time_regressions: 0,
            yielded_out_of_order: 0,
            finished: false,
            window_size: REORDER_WINDOW,
            integrity: Integrity { verified: true, ..Default::default() },
            verify: true,
            offset: mcap::MAGIC.len() as u64,
            section_hasher: Some(data_section_hasher()),
            tail: Vec::new(),
            // The start magic is read without a record event.
            tail_start: mcap::MAGIC.len(),
        }
    }

    /// Reads without verifying CRCs: every chunk that can be parsed is used, damaged or not (as
    /// before verification existed; for measuring its cost). Call before reading.
    pub fn without_crc_checks(mut self) -> Self {
        self.verify = false;
        self.section_hasher = None;
        self.integrity.verified = false;
        self
    }

    /// Yields the messages in the order they are in the file (a daemon's recording: the order
    /// its frame loop saw and made them), not sorted by log time.
    pub fn in_file_order(mut self) -> Self {
        self.window_size = 1;
        self
    }

    /// The `pourit` metadata's `session_format`, if seen.
    pub fn session_format(&self) -> Option<&str> {
        self.metadata.get("pourit").and_then(|m| m.get("session_format")).map(String::as_str)
    }

    /// Whether a channel seen so far carries ROS 2 CDR messages (a rosbag2 recording).
    pub fn has_cdr_channel(&self) -> bool {
        self.channels.values().any(|c| c.message_encoding == crate::rosbag2::CDR_ENCODING)
    }

    /// Reads records until at least one message is added to the window or the file ends.
    fn pull(&mut self) {
        use mcap::sans_io::linear_reader::LinearReadEvent;
        while !self.ended {
            let event = match self.reader.next_event() {
                None => {
                    self.ended = true;
                    return;
                }
                Some(Err(e)) => {
                    // Damage after the data section (in the summary) loses no message: the file
                    // is then only unfinished. Finished means footer and end magic both read.
                    if !self.data_end_seen {
                        self.read_error = Some(e.to_string());
                        self.salvage_truncated_chunk();
                    }
                    self.finished = false;
                    self.ended = true;
                    return;
                }
                Some(Ok(ev)) => ev,
            };
            let (opcode, data) = match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = self.reader.insert(need.clamp(1, READ_SIZE));
                    match self.src.read(buf) {
                        Ok(n) => {
                            self.tail.extend_from_slice(&buf[..n]);
                            self.reader.notify_read(n);
                        }
                        Err(e) => {
                            self.read_error = Some(format!("reading: {e}"));
                            self.ended = true;
                            return;
                        }
                    }
                    continue;
                }
                LinearReadEvent::Record { opcode, data } => (opcode, data),
            };
            let offset = self.offset;
            self.offset += (9 + data.len()) as u64;
            self.tail_start = (self.tail_start + 9 + data.len()).min(self.tail.len());
            if self.tail_start > self.tail.len() / 2 {
                self.tail.drain(..self.tail_start);
                self.tail_start = 0;
            }
            // The section CRCs: over every record's bytes (opcode, length, body) from the start
            // magic to DataEnd, and from there up to the footer's CRC field.
            if self.verify {
                if let Some(h) = self.section_hasher.as_mut() {
                    let covered = if opcode == mcap::records::op::FOOTER { data.get(..16).unwrap_or(data) } else { data };
                    if opcode != mcap::records::op::DATA_END {
                        h.update(&[opcode]);
                        h.update(&(data.len() as u64).to_le_bytes());
                        h.update(covered);
                        self.integrity.verified_bytes += 9 + covered.len() as u64;
                    }
                }
            }
            if opcode == mcap::records::op::CHUNK {
                let index = self.integrity.chunks;
                self.integrity.chunks += 1;
                let opened = open_chunk(data, self.verify);
                if self.add_chunk(opened, index, offset) {
                    return;
                }
                continue;
            }
            let record = match mcap::parse_record(opcode, data) {
                Ok(r) => r.into_owned(),
                Err(mcap::McapError::BadAttachmentCrc { .. }) if opcode == mcap::records::op::ATTACHMENT => {
                    self.integrity.corrupt_attachments.push(format!("at byte {offset}"));
                    continue;
                }
                Err(e) => {
                    self.read_error = Some(e.to_string());
                    self.ended = true;
                    return;
                }
            };
            match &record {
                mcap::records::Record::DataEnd(end) => {
                    let calculated = self.section_hasher.take().map(|h| h.finalize());
                    self.integrity.data_section = section_state(self.verify, end.data_section_crc, calculated);
                    if self.verify {
                        self.section_hasher = Some(crc32fast::Hasher::new());
                    }
                }
                mcap::records::Record::Footer(footer) => {
                    let calculated = self.section_hasher.take().map(|h| h.finalize());
                    self.integrity.summary_section = section_state(self.verify, footer.summary_crc, calculated);
                }
                _ => {}
            }
            if self.take(record, true) {
                return;
            }
        }
    }

    /// A file cut inside an uncompressed chunk: its complete messages are used, unverified (the
    /// CRC covers the whole chunk), as a truncated file's messages before the cut always were.
    fn salvage_truncated_chunk(&mut self) {
        let pending = self.tail.get(self.tail_start..).unwrap_or_default();
        if pending.first() != Some(&mcap::records::op::CHUNK) {
            return;
        }
        let parsed: Vec<mcap::records::Record<'static>> = truncated_chunk_records(pending.get(9..).unwrap_or_default()).into_iter().map_while(|(op, data)| mcap::parse_record(op, data).ok().map(|r| r.into_owned())).collect();
        for r in parsed {
            let is_message = matches!(r, mcap::records::Record::Message { .. });
            if self.take(r, true) && is_message {
                self.integrity.unverified_truncated_chunk_messages += 1;
            }
            if self.ended {
                break;
            }
        }
    }

    /// Uses a chunk's records, or reports it and uses only the schema and channel records it
    /// defines that are not known yet (so that the rest of the file stays readable). Returns
    /// whether a message was added to the window.
    fn add_chunk(&mut self, opened: OpenedChunk, index: usize, offset: u64) -> bool {
        self.integrity.verified_bytes += opened.hashed;
        let (start_ns, end_ns) = opened.header.as_ref().map_or((0, 0), |h| (h.message_start_time, h.message_end_time));
        match opened.crc {
            ChunkCrc::Ok => self.integrity.chunks_ok += 1,
            ChunkCrc::Unverifiable => self.integrity.unverifiable_chunks.push(index),
            ChunkCrc::NotChecked => {}
        }
        let Some(problem) = opened.problem else {
            let mut added = false;
            for r in opened.records {
                added |= self.take(r, true);
                if self.ended {
                    break;
                }
            }
            return added;
        };
        let mut by_topic: BTreeMap<String, usize> = BTreeMap::new();
        let mut messages = 0;
        for r in opened.records {
            if let mcap::records::Record::Message { header, .. } = &r {
                messages += 1;
                let topic = self.channels.get(&header.channel_id).map_or_else(|| format!("channel {}", header.channel_id), |c| c.topic.clone());
                *by_topic.entry(topic).or_default() += 1;
            } else {
                self.take(r, false);
            }
        }
        self.integrity.corrupt_chunks.push(CorruptChunk { index, offset, start_ns, end_ns, messages, by_topic, problem });
        false
    }

    /// Uses one record. `trusted`: false for the records of a corrupt chunk (only schemas and
    /// channels not known yet are taken from it). Returns whether a message was added.
    fn take(&mut self, record: mcap::records::Record<'_>, trusted: bool) -> bool {
        match record {
            mcap::records::Record::Schema { header, data } if trusted || !self.schemas.contains_key(&header.id) => {
                self.schemas.insert(header.id, SchemaDef { name: header.name, encoding: header.encoding, data: data.into_owned().into() });
            }
            mcap::records::Record::Channel(c) if trusted || !self.channels.contains_key(&c.id) => {
                let schema = self.schemas.get(&c.schema_id).cloned();
                self.channels.insert(c.id, Arc::new(ChannelInfo { topic: c.topic, message_encoding: c.message_encoding, schema }));
            }
            _ if !trusted => {}
            mcap::records::Record::Metadata(md) => {
                self.metadata.insert(md.name, md.metadata);
            }
            mcap::records::Record::Footer(_) => self.finished = true,
            mcap::records::Record::DataEnd(_) => self.data_end_seen = true,
            mcap::records::Record::Message { header, data } => {
                let Some(channel) = self.channels.get(&header.channel_id).cloned() else {
                    self.read_error = Some(format!("message on channel {} before its channel record", header.channel_id));
                    self.ended = true;
                    return false;
                };
                if header.log_time < self.last_file_log_time {
                    self.log_time_regressions += 1;
                }
                self.last_file_log_time = header.log_time;
                self.seq += 1;
                let msg = RawMessage { channel, log_time: header.log_time, data: data.into_owned() };
                // File order: the sequence number alone orders the window.
                let key = if self.window_size == 1 { 0 } else { header.log_time };
                self.window.push(Pending { key, log_time: header.log_time, seq: self.seq, msg });
                return true;
            }
            _ => {}
        }
        false
    }

    /// Whether a message is waiting to be yielded.
    pub fn has_pending(&self) -> bool {
        !self.window.is_empty()
    }

    /// Reads on until the first message is waiting (or the file ends): the metadata records
    /// written before the messages (pourit writes its own there) are then in [`Self::metadata`].
    pub fn peek_start(&mut self) {
        if self.window.is_empty() {
            self.pull();
        }
    }
}

impl<R: std::io::Read> Iterator for SessionReader<R> {
    type Item = RawMessage;

    fn next(&mut self) -> Option<RawMessage> {
        while !self.ended && self.window.len() < self.window_size {
            self.pull();
        }
        let p = self.window.pop()?;
        if self.window_size > 1 && self.last_yielded.is_some_and(|t| p.log_time < t) {
            self.yielded_out_of_order += 1;
        }
        self.last_yielded = Some(p.log_time);
        Some(p.msg)
    }
}

/// Reads every message and metadata record it can from bytes in memory (tests and small files;
/// the commands stream with [`SessionReader`]). A truncated or corrupt file yields what came
/// before the damage and a `read_error`; it never panics.
pub fn read_session(bytes: &[u8]) -> SessionFile {
    let mut r = SessionReader::new(bytes);
    let mut messages: Vec<RawMessage> = r.by_ref().collect();
    messages.sort_by_key(|m| m.log_time);
    SessionFile { messages, metadata: r.metadata, read_error: r.read_error, log_time_regressions: r.log_time_regressions, finished: r.finished, integrity: r.integrity }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::writer::{OutMessage, SessionWriter};

    fn sample() -> Vec<u8> {
        let mut w = SessionWriter::new(std::io::Cursor::new(Vec::new())).unwrap();
        w.metadata("pourit", [("session_format".to_string(), "1".to_string())].into()).unwrap();
        for k in 0..200u64 {
            let fb = crate::proto::Feedback { stamp_ns: k, ..Default::default() };
            let data = prost::Message::encode_to_vec(&fb);
            w.write(&OutMessage { topic: Topic::Feedback, log_time: 1000 - k, data }).unwrap();
        }
        w.finish().unwrap().into_inner()
    }

    #[test]
    fn reads_back_sorted_with_metadata() {
        let s = read_session(&sample());
        assert!(s.read_error.is_none(), "{:?}", s.read_error);
        assert!(s.finished);
        assert_eq!(s.messages.len(), 200);
        assert_eq!(s.log_time_regressions, 199);
        assert!(s.messages.windows(2).all(|w| w[0].log_time <= w[1].log_time));
        assert_eq!(s.session_format(), Some("1"));
        assert_eq!(s.messages[0].channel.schema.as_ref().unwrap().name, "pourit.v1.Feedback");
    }

    #[test]
    fn file_order_is_kept_when_asked() {
        let bytes = sample();
        let stamps: Vec<u64> = SessionReader::new(bytes.as_slice()).in_file_order().map(|m| m.log_time).collect();
        assert_eq!(stamps, (0..200u64).map(|k| 1000 - k).collect::<Vec<_>>());
        let sorted: Vec<u64> = SessionReader::new(bytes.as_slice()).map(|m| m.log_time).collect();
        // 200 messages fit the reorder window: sorted completely.
        assert_eq!(sorted, (801..=1000u64).collect::<Vec<_>>());
    }

    /// Feedback messages in chunks of about 1 kB (several chunks), with or without CRCs.
    fn chunked(crcs: bool) -> Vec<u8> {
        let opts = mcap::WriteOptions::new().compression(None).chunk_size(Some(1024)).calculate_chunk_crcs(crcs).calculate_data_section_crc(crcs).calculate_summary_section_crc(crcs);
        let mut w = opts.create(std::io::Cursor::new(Vec::new())).unwrap();
        let s = Topic::Feedback.schema();
        let sid = w.add_schema(&s.name, &s.encoding, &s.data).unwrap();
        let ch = w.add_channel(sid, Topic::Feedback.name(), "protobuf", &BTreeMap::new()).unwrap();
        for k in 0..100u64 {
            let fb = crate::proto::Feedback { stamp_ns: k, ..Default::default() };
            let header = mcap::records::MessageHeader { channel_id: ch, sequence: k as u32, log_time: k * 1000, publish_time: k * 1000 };
            w.write_to_known_channel(&header, &[prost::Message::encode_to_vec(&fb), vec![0x55; 40]].concat()).unwrap();
        }
        w.finish().unwrap();
        w.into_inner().into_inner()
    }

    /// Where the `k`-th message's data starts (`needle`: its unique 8-byte log time).
    fn find(bytes: &[u8], needle: &[u8]) -> usize {
        bytes.windows(needle.len()).position(|w| w == needle).unwrap()
    }

    #[test]
    fn a_flipped_bit_in_a_message_skips_its_chunk_and_reads_on() {
        let good = chunked(true);
        let s = read_session(&good);
        assert_eq!(s.messages.len(), 100);
        assert!(s.integrity.chunks > 3 && s.integrity.chunks_ok == s.integrity.chunks, "{:?}", s.integrity);
        assert!(!s.integrity.is_corrupt() && !s.integrity.has_unverifiable());
        assert_eq!((s.integrity.data_section, s.integrity.summary_section), (SectionCrc::Ok, SectionCrc::Ok));
        // Message 50's padding: log time 50000, then the header's publish time, then data.
        let mut bad = good.clone();
        let at = find(&bad, &50_000u64.to_le_bytes()) + 30;
        bad[at] ^= 0x10;
        let s = read_session(&bad);
        assert!(s.read_error.is_none() && s.finished, "{:?}", s.read_error);
        assert_eq!(s.integrity.corrupt_chunks.len(), 1, "{:?}", s.integrity);
        let c = &s.integrity.corrupt_chunks[0];
        assert!(matches!(c.problem, ChunkProblem::CrcMismatch { .. }), "{c:?}");
        assert!(c.start_ns <= 50_000 && 50_000 <= c.end_ns, "{c:?}");
        assert_eq!(s.messages.len() + c.messages, 100);
        assert_eq!(c.by_topic.get(Topic::Feedback.name()), Some(&c.messages));
        assert!(!s.messages.iter().any(|m| (c.start_ns..=c.end_ns).contains(&m.log_time)));
        // The messages after the chunk are read.
        assert_eq!(s.messages.last().unwrap().log_time, 99_000);
        assert!(matches!(s.integrity.data_section, SectionCrc::Mismatch { .. }));
        assert!(s.integrity.is_corrupt());
        assert_eq!(s.integrity.messages_lost(), c.messages);
        assert!(c.describe().starts_with("CORRUPT chunk"), "{}", c.describe());
        // Without verification, the damaged message is used as it is.
        let unchecked: Vec<RawMessage> = SessionReader::new(bad.as_slice()).without_crc_checks().collect();
        assert_eq!(unchecked.len(), 100);
    }

    #[test]
    fn a_flipped_bit_in_a_chunk_header_or_outside_chunks_is_reported() {
        let good = chunked(true);
        // The first chunk record: opcode 0x06, then its length; its header's start time follows.
        let chunk = (8..good.len()).find(|&i| good[i] == 0x06 && good[i + 1..i + 9] != [0; 8] && read_session(&good[..i]).messages.is_empty() && good[i + 9..i + 17] == 0u64.to_le_bytes()).unwrap();
        let mut bad = good.clone();
        bad[chunk + 9 + 8] ^= 0x01; // message_end_time: covered by the data-section CRC only
        let s = read_session(&bad);
        assert_eq!(s.messages.len(), 100);
        assert!(s.integrity.corrupt_chunks.is_empty());
        assert!(matches!(s.integrity.data_section, SectionCrc::Mismatch { .. }) && s.integrity.is_corrupt(), "{:?}", s.integrity);
        let mut bad = good.clone();
        bad[chunk + 9 + 24] ^= 0x01; // uncompressed_crc
        let s = read_session(&bad);
        assert_eq!(s.integrity.corrupt_chunks.len(), 1, "{:?}", s.integrity);
        assert_eq!(s.integrity.corrupt_chunks[0].index, 0);
        assert_eq!(s.messages.len() + s.integrity.messages_lost(), 100);
    }

    #[test]
    fn a_file_without_crcs_is_unverifiable_not_bad() {
        let mut bytes = chunked(false);
        let s = read_session(&bytes);
        assert_eq!(s.messages.len(), 100);
        assert!(!s.integrity.is_corrupt());
        assert_eq!(s.integrity.unverifiable_chunks.len(), s.integrity.chunks);
        assert_eq!((s.integrity.data_section, s.integrity.summary_section), (SectionCrc::Unverifiable, SectionCrc::Unverifiable));
        assert!(s.integrity.has_unverifiable());
        // A flipped bit there goes unnoticed: nothing to check it against.
        let at = find(&bytes, &50_000u64.to_le_bytes()) + 30;
        bytes[at] ^= 0x10;
        assert_eq!(read_session(&bytes).messages.len(), 100);
    }

    #[test]
    fn own_writer_writes_crcs() {
        let s = read_session(&sample());
        assert!(s.integrity.chunks > 0 && s.integrity.chunks_ok == s.integrity.chunks && s.integrity.unverifiable_chunks.is_empty(), "{:?}", s.integrity);
        assert_eq!((s.integrity.data_section, s.integrity.summary_section), (SectionCrc::Ok, SectionCrc::Ok));
    }

    /// Cutting the file anywhere gives a prefix of the messages and never panics.
    #[test]
    fn truncated_at_every_offset_gives_a_prefix() {
        let bytes = sample();
        let full = read_session(&bytes).messages.len();
        for cut in 0..bytes.len() {
            let s = read_session(&bytes[..cut]);
            assert!(s.messages.len() <= full, "cut {cut}");
            assert!(!s.finished, "cut {cut}");
            if cut < bytes.len() / 2 {
                assert!(s.read_error.is_some() || s.messages.len() < full, "cut {cut}");
            }
        }
        // Garbage is an error, not a panic.
        assert!(read_session(b"definitely not an mcap file").read_error.is_some());
    }
}
