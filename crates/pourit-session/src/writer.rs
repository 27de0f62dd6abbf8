//! Writing sessions: MCAP with protobuf messages. Every record's log time is given by the caller
//! (the session's capture time), never read from a clock, so the same inputs give the same bytes.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use foxglove::Encode;

use crate::topics::{SchemaDef, Topic};
use crate::SessionError;

/// One encoded message for a topic of the format: what the frame path produces and each shell
/// routes to its sink (an MCAP channel, a Zenoh publisher) by its [`Topic`].
#[derive(Debug, Clone, PartialEq)]
pub struct OutMessage {
    pub topic: Topic,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// Names of the metadata records pourit writes.
pub mod metadata {
    /// `session_format`, `pourit_version`, `producer`, plus producer-specific entries.
    pub const POURIT: &str = "pourit";
    /// `robot.toml`: the configuration text the session was produced with.
    pub const CONFIG: &str = "pourit.config";
    /// The model's `pourit.*` properties and its `file` name.
    pub const MODEL: &str = "pourit.model";
    /// A replay's copy of its input session's `pourit` record.
    pub const INPUT: &str = "pourit.input";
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
    /// Channel id and next sequence number by (topic, schema name): a topic that carries two
    /// schemas (`/camera/image`: compressed and raw) gets a channel for each.
    channels: BTreeMap<(String, String), (u16, u32)>,
    schemas: BTreeMap<(String, String, Vec<u8>), u16>,
}

impl SessionWriter<BufWriter<File>> {
    /// Creates (or replaces) `path`.
    pub fn create(path: &Path) -> Result<Self, SessionError> {
        let f = File::create(path).map_err(|source| SessionError::Io { path: path.to_path_buf(), what: "cannot create", source })?;
        Self::new(BufWriter::with_capacity(1 << 20, f))
    }

    /// Creates (or replaces) the session `path`, its folder included, and writes the `pourit`
    /// metadata record: format, version, `producer`, then `extra` entries.
    pub fn create_session(path: &Path, producer: &str, extra: &[(&str, String)]) -> Result<Self, SessionError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| SessionError::Io { path: dir.to_path_buf(), what: "cannot create folder", source })?;
        }
        let mut w = Self::create(path)?;
        w.session_header(producer, extra)?;
        Ok(w)
    }
}

impl<W: Write + Seek> SessionWriter<W> {
    pub fn new(w: W) -> Result<Self, SessionError> {
        let opts = mcap::WriteOptions::new().compression(None).profile("").library(format!("pourit {}", crate::POURIT_VERSION));
        Ok(Self { inner: opts.create(w)?, channels: BTreeMap::new(), schemas: BTreeMap::new() })
    }

    /// The `pourit` metadata record: format, version, `producer`, then `extra` entries.
    pub fn session_header(&mut self, producer: &str, extra: &[(&str, String)]) -> Result<(), SessionError> {
        let mut meta = BTreeMap::new();
        meta.insert("session_format".to_string(), crate::SESSION_FORMAT.to_string());
        meta.insert("pourit_version".to_string(), crate::POURIT_VERSION.to_string());
        meta.insert("producer".to_string(), producer.to_string());
        for (k, v) in extra {
            meta.insert((*k).to_string(), v.clone());
        }
        self.metadata(metadata::POURIT, meta)
    }

    /// The `pourit.config` record: the robot.toml text the session was produced with.
    pub fn config_text(&mut self, text: &str) -> Result<(), SessionError> {
        self.metadata(metadata::CONFIG, [("robot.toml".to_string(), text.to_string())].into())
    }

    /// A metadata record (string map).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<(), SessionError> {
        self.inner.write_metadata(&mcap::records::Metadata { name: name.into(), metadata: entries })?;
        Ok(())
    }

    /// The channel of (topic, schema) and its next sequence number (advanced), created on first use.
    fn channel(&mut self, topic: &str, schema: &SchemaDef) -> Result<(u16, u32), SessionError> {
        if let Some((id, seq)) = self.channels.iter_mut().find(|((t, s), _)| t == topic && *s == schema.name).map(|(_, c)| c) {
            let next = *seq;
            *seq = seq.wrapping_add(1);
            return Ok((*id, next));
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
        self.channels.insert((topic.into(), schema.name.clone()), (id, 1));
        Ok((id, 0))
    }

    /// Writes already-encoded bytes on `topic` with an explicit schema (copying a session's inputs).
    pub fn write_raw(&mut self, topic: &str, schema: &SchemaDef, log_time: u64, data: &[u8]) -> Result<(), SessionError> {
        let (channel_id, sequence) = self.channel(topic, schema)?;
        let header = mcap::records::MessageHeader { channel_id, sequence, log_time, publish_time: log_time };
        self.inner.write_to_known_channel(&header, data)?;
        Ok(())
    }

    /// Writes an encoded message on a topic of the format (its schema from [`Topic::schema`]).
    pub fn write(&mut self, msg: &OutMessage) -> Result<(), SessionError> {
        self.write_raw(msg.topic.name(), &msg.topic.schema(), msg.log_time, &msg.data)
    }

    /// Encodes and writes a Foxglove message on a topic of the format.
    pub fn write_foxglove<T: Encode>(&mut self, topic: Topic, log_time: u64, msg: &T) -> Result<(), SessionError> {
        let data = encode(msg)?;
        self.write(&OutMessage { topic, log_time, data })
    }

    /// Closes the open chunk and flushes the file: what was written survives a crash (the file
    /// then has no summary; readers recover every message before the cut).
    pub fn flush(&mut self) -> Result<(), SessionError> {
        self.inner.flush()?;
        Ok(())
    }

    /// Writes the summary and footer; the file is complete after this.
    pub fn finish(mut self) -> Result<W, SessionError> {
        self.inner.finish()?;
        let mut w = self.inner.into_inner();
        w.flush().map_err(mcap::McapError::Io)?;
        Ok(w)
    }
}
