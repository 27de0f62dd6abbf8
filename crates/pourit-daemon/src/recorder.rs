//! `--record out.mcap`: inputs as received and outputs as published, in the session format, written
//! by a thread behind a bounded channel (a full channel drops and counts, never blocks the loop).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;

use anyhow::{Context, Result};
use pourit_session::topics::{self, SchemaDef};
use pourit_session::writer::SessionWriter;

use crate::status::Status;

/// Messages waiting for the writer thread at most.
const QUEUE: usize = 1024;

/// One message to record.
struct Record {
    topic: &'static str,
    schema: SchemaDef,
    log_time: u64,
    data: Vec<u8>,
}

/// The sending side (cheap to clone).
#[derive(Clone)]
pub struct RecordTx {
    tx: SyncSender<Record>,
    status: Arc<Status>,
}

impl RecordTx {
    /// Records `data` on a session-format `topic` at `log_time` (capture time).
    pub fn send(&self, topic: &'static str, log_time: u64, data: Vec<u8>) {
        let Some(schema) = topics::schema(topic) else { return };
        match self.tx.try_send(Record { topic, schema, log_time, data }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => self.status.record_dropped(),
        }
    }
}

/// The writer thread.
pub struct Recorder {
    path: PathBuf,
    thread: JoinHandle<Result<u64>>,
}

fn write_loop(mut w: SessionWriter<std::io::BufWriter<std::fs::File>>, rx: Receiver<Record>, path: PathBuf) -> Result<u64> {
    let mut n = 0u64;
    for r in rx {
        w.write_raw(r.topic, &r.schema, r.log_time, &r.data).with_context(|| format!("{}: writing", path.display()))?;
        n += 1;
    }
    w.finish().with_context(|| format!("{}: finishing", path.display()))?;
    Ok(n)
}

impl Recorder {
    /// Creates the file with the session metadata; returns the writer and its sender.
    pub fn start(path: &Path, config_text: &str, model_meta: BTreeMap<String, String>, status: Arc<Status>) -> Result<(Self, RecordTx)> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create folder", dir.display()))?;
        }
        let mut w = SessionWriter::create(path).with_context(|| format!("{}: cannot create the recording", path.display()))?;
        let mut meta = BTreeMap::new();
        meta.insert("session_format".to_string(), pourit_session::SESSION_FORMAT.to_string());
        meta.insert("pourit_version".to_string(), pourit_session::POURIT_VERSION.to_string());
        meta.insert("producer".to_string(), "pourit-daemon".to_string());
        w.metadata("pourit", meta)?;
        w.metadata("pourit.config", [("robot.toml".to_string(), config_text.to_string())].into())?;
        w.metadata("pourit.model", model_meta)?;
        let (tx, rx) = sync_channel(QUEUE);
        let p = path.to_path_buf();
        let thread = std::thread::Builder::new().name("recorder".into()).spawn(move || write_loop(w, rx, p)).context("starting the recorder thread")?;
        Ok((Self { path: path.to_path_buf(), thread }, RecordTx { tx, status }))
    }

    /// Waits for the writer (every sender must be dropped first) and finishes the file.
    pub fn finish(self) -> Result<u64> {
        let n = self.thread.join().map_err(|_| anyhow::anyhow!("{}: the recorder thread panicked", self.path.display()))??;
        Ok(n)
    }
}
