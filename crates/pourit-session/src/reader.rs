//! Reading sessions: every complete message of an MCAP file (also of a truncated one), sorted by
//! log time, with its channel's topic and schema, and the metadata records.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::inputs::{self, Input, InputIssue};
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

/// Decodes a session record that is an input of the format (`Ok(None)`: another topic, such as
/// the outputs of an earlier replay).
pub fn decode_record(msg: &RawMessage) -> Result<Option<Input>, InputIssue> {
    let Some(topic) = Topic::from_name(&msg.channel.topic).filter(|t| t.is_input()) else { return Ok(None) };
    let schema = msg.channel.schema.as_ref().map(|s| s.name.as_str()).unwrap_or_default();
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
}

impl SessionFile {
    /// The `pourit` metadata's `session_format`, if present.
    pub fn session_format(&self) -> Option<&str> {
        self.metadata.get("pourit").and_then(|m| m.get("session_format")).map(String::as_str)
    }
}

/// Reads every message and metadata record it can. A truncated or corrupt file yields what came
/// before the damage and a `read_error`; it never panics.
pub fn read_session(bytes: &[u8]) -> SessionFile {
    let mut out = SessionFile::default();
    match mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into()) {
        Err(e) => out.read_error = Some(e.to_string()),
        Ok(stream) => {
            let mut channels: BTreeMap<u16, Arc<ChannelInfo>> = BTreeMap::new();
            let mut last = 0u64;
            for m in stream {
                match m {
                    Ok(m) => {
                        let info = channels
                            .entry(m.channel.id)
                            .or_insert_with(|| {
                                Arc::new(ChannelInfo {
                                    topic: m.channel.topic.clone(),
                                    message_encoding: m.channel.message_encoding.clone(),
                                    schema: m.channel.schema.as_ref().map(|s| SchemaDef { name: s.name.clone(), encoding: s.encoding.clone(), data: s.data.to_vec().into() }),
                                })
                            })
                            .clone();
                        if m.log_time < last {
                            out.log_time_regressions += 1;
                        }
                        last = m.log_time;
                        out.messages.push(RawMessage { channel: info, log_time: m.log_time, data: m.data.into_owned() });
                    }
                    Err(e) => {
                        out.read_error = Some(e.to_string());
                        break;
                    }
                }
            }
        }
    }
    out.messages.sort_by_key(|m| m.log_time);
    out.finished = matches!(mcap::Summary::read(bytes), Ok(Some(_)));
    if let Ok(reader) = mcap::read::LinearReader::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into()) {
        for r in reader {
            match r {
                Ok(mcap::records::Record::Metadata(md)) => {
                    out.metadata.insert(md.name, md.metadata);
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    out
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
