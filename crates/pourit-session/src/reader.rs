//! Reading sessions: every complete message of an MCAP file (also of a truncated one), sorted by
//! log time, with its channel's topic and schema, and the metadata records.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::inputs::{self, Input, InputIssue};
use crate::ros2::inputs::{Ros2Inputs, Ros2Problem};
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

/// Decodes a session record that is an input: of the own format (protobuf on a format topic), or
/// of a rosbag2 recording (CDR on a topic `[ros2]` maps, [`Ros2Inputs`]). Empty: another topic,
/// such as the outputs of an earlier replay, or a TF message without pourit's frames.
pub fn decode_record(msg: &RawMessage, ros2: &Ros2Inputs) -> Result<Vec<Input>, InputIssue> {
    let schema = msg.channel.schema.as_ref().map(|s| s.name.as_str()).unwrap_or_default();
    if let Some(role) = ros2.role(&msg.channel.topic) {
        if msg.channel.message_encoding != crate::ros2::CDR_ENCODING {
            return Err(InputIssue::Ros2 { topic: msg.channel.topic.clone(), problem: Ros2Problem::WrongEncoding { got: msg.channel.message_encoding.clone() } });
        }
        return ros2.decode(role, schema, &msg.data, msg.log_time);
    }
    let Some(topic) = Topic::from_name(&msg.channel.topic).filter(|t| t.is_input()) else { return Ok(Vec::new()) };
    if msg.channel.message_encoding != "protobuf" {
        return Err(InputIssue::WrongSchema { topic, expected: topic.schema_name(), got: format!("{schema} ({})", msg.channel.message_encoding) });
    }
    Ok(inputs::decode(topic, schema, &msg.data, msg.log_time)?.into_iter().collect())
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

/// A message waiting in the reorder window (ordered by log time, then file order).
struct Pending {
    log_time: u64,
    seq: u64,
    msg: RawMessage,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.log_time, self.seq) == (other.log_time, other.seq)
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
        (other.log_time, other.seq).cmp(&(self.log_time, self.seq))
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
}

impl SessionReader<std::io::BufReader<std::fs::File>> {
    /// Opens a session file.
    pub fn open(path: &std::path::Path) -> Result<Self, crate::SessionError> {
        let f = std::fs::File::open(path).map_err(|e| crate::SessionError::File { path: path.display().to_string(), reason: format!("cannot read: {e}") })?;
        Ok(Self::new(std::io::BufReader::with_capacity(READ_SIZE, f)))
    }
}

impl<R: std::io::Read> SessionReader<R> {
    pub fn new(src: R) -> Self {
        let options = mcap::sans_io::linear_reader::LinearReaderOptions::default().with_record_length_limit(RECORD_LENGTH_LIMIT);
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
        }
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
        self.channels.values().any(|c| c.message_encoding == crate::ros2::CDR_ENCODING)
    }

    /// Reads records until one message is added to the window or the file ends.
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
                        Ok(n) => self.reader.notify_read(n),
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
            let record = match mcap::parse_record(opcode, data) {
                Ok(r) => r,
                Err(e) => {
                    self.read_error = Some(e.to_string());
                    self.ended = true;
                    return;
                }
            };
            match record {
                mcap::records::Record::Schema { header, data } => {
                    self.schemas.insert(header.id, SchemaDef { name: header.name, encoding: header.encoding, data: data.into_owned().into() });
                }
                mcap::records::Record::Channel(c) => {
                    let schema = self.schemas.get(&c.schema_id).cloned();
                    self.channels.insert(c.id, Arc::new(ChannelInfo { topic: c.topic, message_encoding: c.message_encoding, schema }));
                }
                mcap::records::Record::Metadata(md) => {
                    self.metadata.insert(md.name, md.metadata);
                }
                mcap::records::Record::Footer(_) => self.finished = true,
                mcap::records::Record::DataEnd(_) => self.data_end_seen = true,
                mcap::records::Record::Message { header, data } => {
                    let Some(channel) = self.channels.get(&header.channel_id).cloned() else {
                        self.read_error = Some(format!("message on channel {} before its channel record", header.channel_id));
                        self.ended = true;
                        return;
                    };
                    if header.log_time < self.last_file_log_time {
                        self.log_time_regressions += 1;
                    }
                    self.last_file_log_time = header.log_time;
                    self.seq += 1;
                    let msg = RawMessage { channel, log_time: header.log_time, data: data.into_owned() };
                    self.window.push(Pending { log_time: header.log_time, seq: self.seq, msg });
                    return;
                }
                _ => {}
            }
        }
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
    SessionFile { messages, metadata: r.metadata, read_error: r.read_error, log_time_regressions: r.log_time_regressions, finished: r.finished }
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
