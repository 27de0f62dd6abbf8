//! Writing sessions: MCAP with protobuf messages. Every record's log time is given by the caller
//! (the session's capture time), never read from a clock, so the same inputs give the same bytes.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use foxglove::Encode;

use crate::topics::{self, SchemaDef};
use crate::SessionError;

/// One encoded message for a topic of the format.
#[derive(Debug, Clone, PartialEq)]
pub struct OutMessage {
    pub topic: &'static str,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// Encodes a Foxglove message.
pub fn encode<T: Encode>(msg: &T) -> Result<Vec<u8>, SessionError> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
    msg.encode(&mut buf).map_err(|e| SessionError::Encode { what: "message", reason: e.to_string() })?;
    Ok(buf)
}

/// An MCAP session being written.
pub struct SessionWriter<W: Write + Seek> {
    inner: mcap::Writer<W>,
    /// topic -> (channel id, next sequence number)
    channels: BTreeMap<String, (u16, u32)>,
    schemas: BTreeMap<(String, String, Vec<u8>), u16>,
}

impl SessionWriter<BufWriter<File>> {
    /// Creates (or replaces) `path`.
    pub fn create(path: &Path) -> Result<Self, SessionError> {
        let f = File::create(path).map_err(|e| SessionError::File { path: path.display().to_string(), reason: format!("cannot create: {e}") })?;
        Self::new(BufWriter::with_capacity(1 << 20, f))
    }
}

impl<W: Write + Seek> SessionWriter<W> {
    pub fn new(w: W) -> Result<Self, SessionError> {
        let opts = mcap::WriteOptions::new().compression(None).profile("").library(format!("pourit {}", crate::POURIT_VERSION));
        Ok(Self { inner: opts.create(w)?, channels: BTreeMap::new(), schemas: BTreeMap::new() })
    }

    /// A metadata record (string map).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<(), SessionError> {
        self.inner.write_metadata(&mcap::records::Metadata { name: name.into(), metadata: entries })?;
        Ok(())
    }

    fn channel(&mut self, topic: &str, schema: &SchemaDef) -> Result<u16, SessionError> {
        if let Some((id, _)) = self.channels.get(topic) {
            return Ok(*id);
        }
        let key = (schema.name.clone(), schema.encoding.clone(), schema.data.to_vec());
        let schema_id = match self.schemas.get(&key) {
            Some(id) => *id,
            None => {
                let id = self.inner.add_schema(&schema.name, &schema.encoding, &schema.data)?;
                self.schemas.insert(key, id);
                id
            }
        };
        let id = self.inner.add_channel(schema_id, topic, "protobuf", &BTreeMap::new())?;
        self.channels.insert(topic.into(), (id, 0));
        Ok(id)
    }

    /// Writes already-encoded bytes on `topic` with an explicit schema (copying a session's inputs).
    pub fn write_raw(&mut self, topic: &str, schema: &SchemaDef, log_time: u64, data: &[u8]) -> Result<(), SessionError> {
        let channel_id = self.channel(topic, schema)?;
        let seq = self.channels.get_mut(topic).map(|c| {
            let s = c.1;
            c.1 = c.1.wrapping_add(1);
            s
        });
        let header = mcap::records::MessageHeader { channel_id, sequence: seq.unwrap_or(0), log_time, publish_time: log_time };
        self.inner.write_to_known_channel(&header, data)?;
        Ok(())
    }

    /// Writes an encoded message on a topic of the format (its schema from [`topics::schema`]).
    pub fn write(&mut self, msg: &OutMessage) -> Result<(), SessionError> {
        let schema = topics::schema(msg.topic).ok_or_else(|| SessionError::Mcap(format!("topic {} is not part of the session format", msg.topic)))?;
        self.write_raw(msg.topic, &schema, msg.log_time, &msg.data)
    }

    /// Encodes and writes a Foxglove message on a topic of the format.
    pub fn write_foxglove<T: Encode>(&mut self, topic: &'static str, log_time: u64, msg: &T) -> Result<(), SessionError> {
        let data = encode(msg)?;
        self.write(&OutMessage { topic, log_time, data })
    }

    /// Writes the summary and footer; the file is complete after this.
    pub fn finish(mut self) -> Result<W, SessionError> {
        self.inner.finish()?;
        let mut w = self.inner.into_inner();
        w.flush().map_err(|e| SessionError::Mcap(format!("flushing the file: {e}")))?;
        Ok(w)
    }
}
