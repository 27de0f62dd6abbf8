//! `--record out.mcap`: inputs as received, the frame loop's events and outputs as published, in
//! the order the loop saw and made them (the session format), written
//! by a thread behind a bounded channel (a full channel drops and counts, never blocks the loop).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use pourit_session::topics::SchemaDef;
use pourit_session::writer::{metadata, OutMessage, SessionWriter};

use crate::status::Status;

/// Messages waiting for the writer thread at most.
const QUEUE: usize = 1024;


/// The sending side (cheap to clone).
#[derive(Clone)]
pub struct RecordTx {
    tx: SyncSender<(OutMessage, Option<SchemaDef>)>,
    status: Arc<Status>,
}

impl RecordTx {
    /// Records a message (at its capture time) with its topic's schema.
    pub fn send(&self, m: OutMessage) {
        self.send_as(m, None)
    }

    /// Records a message with `schema` when it is not the topic's own (a `foxglove.RawImage` on
    /// `/camera/image`).
    pub fn send_as(&self, m: OutMessage, schema: Option<SchemaDef>) {
        match self.tx.try_send((m, schema)) {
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

/// Writes until every sender is gone. At most every `flush` the open chunk is closed and the
/// file flushed, so a crash (SIGKILL, power) loses at most about that much of the recording.
fn write_loop(mut w: SessionWriter<std::io::BufWriter<std::fs::File>>, rx: Receiver<(OutMessage, Option<SchemaDef>)>, path: PathBuf, flush: Duration) -> Result<u64> {
    let mut n = 0u64;
    let mut last_flush = Instant::now();
    let mut dirty = false;
    loop {
        let wait = flush.saturating_sub(last_flush.elapsed());
        match rx.recv_timeout(wait) {
            Ok((m, schema)) => {
                match schema {
                    Some(s) => w.write_raw(m.topic.name(), &s, m.log_time, &m.data),
                    None => w.write(&m),
                }
                .with_context(|| format!("{}: writing", path.display()))?;
                n += 1;
                dirty = true;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if dirty && last_flush.elapsed() >= flush {
            w.flush().with_context(|| format!("{}: flushing", path.display()))?;
            dirty = false;
            last_flush = Instant::now();
        }
    }
    w.finish().with_context(|| format!("{}: finishing", path.display()))?;
    Ok(n)
}

impl Recorder {
    /// Creates the file with the session metadata; returns the writer and its sender.
    /// `loop_meta`: the frame loop's settings, written as the `pourit.loop` record that makes
    /// replay feed the recorded loop events.
    pub fn start(path: &Path, config_text: &str, model_meta: BTreeMap<String, String>, loop_meta: BTreeMap<String, String>, status: Arc<Status>, flush: Duration) -> Result<(Self, RecordTx)> {
        let mut w = SessionWriter::create_session(path, "pourit-daemon", &[]).with_context(|| format!("{}: cannot create the recording", path.display()))?;
        w.config_text(config_text)?;
        w.metadata(metadata::MODEL, model_meta)?;
        w.metadata(pourit_runtime::session_feed::LOOP_METADATA, loop_meta)?;
        let (tx, rx) = sync_channel(QUEUE);
        let p = path.to_path_buf();
        let thread = std::thread::Builder::new().name("recorder".into()).spawn(move || write_loop(w, rx, p, flush)).context("starting the recorder thread")?;
        Ok((Self { path: path.to_path_buf(), thread }, RecordTx { tx, status }))
    }

    /// Waits for the writer (every sender must be dropped first) and finishes the file.
    pub fn finish(self) -> Result<u64> {
        let n = self.thread.join().map_err(|_| anyhow::anyhow!("{}: the recorder thread panicked", self.path.display()))??;
        Ok(n)
    }
}
