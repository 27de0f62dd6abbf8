//! `replay --viewer ADDR`: the replay served live to a Foxglove viewer, paced at `--rate` times
//! the session's own timing. Output files do not depend on it: the viewer gets copies, and the
//! pacing only delays the thread that writes them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use pourit_session::topics::{SchemaDef, Topic};
use pourit_viewer::{Viewer, ViewerSection, STATUS_TOPIC};
use serde_json::json;

use crate::input_error::InputError;

/// How often replay's status goes to `/pourit/status`.
const STATUS_PERIOD: Duration = Duration::from_secs(1);
/// Sleeps are cut into slices this long, so Ctrl-C is seen promptly.
const SLEEP_SLICE: Duration = Duration::from_millis(50);
/// At the end, queued messages get this long to reach the viewer.
const DRAIN_TIMEOUT: Duration = Duration::from_secs(10);
/// After a viewer connects: how long its subscriptions may take at most, and how long they must
/// stay unchanged before the replay starts.
const SUBSCRIBE_WAIT: Duration = Duration::from_secs(3);
const SUBSCRIBE_SETTLE: Duration = Duration::from_millis(300);

/// What `--viewer` asks for.
pub struct ViewRequest<'a> {
    pub addr: &'a str,
    pub allow_remote: bool,
    /// Session time per wall time; 0 = as fast as possible.
    pub rate: f64,
    /// Wait up to this long for a first viewer before starting.
    pub wait: Duration,
    pub section: &'a ViewerSection,
    pub session: String,
}

pub struct LiveView {
    viewer: Viewer,
    // Keeps the server's tasks running; dropped last.
    runtime: tokio::runtime::Runtime,
    rate: f64,
    /// (wall time, log time) of the first paced message.
    origin: Option<(Instant, u64)>,
    interrupted: Arc<AtomicBool>,
    last_status: Instant,
    session: String,
    messages: u64,
    frames: u64,
    last_log: u64,
}

impl LiveView {
    /// Starts the server and waits for a first viewer (up to `wait`, or Ctrl-C).
    pub fn start(req: ViewRequest<'_>, interrupted: Arc<AtomicBool>) -> Result<Self> {
        if !(req.rate.is_finite() && req.rate >= 0.0) {
            return Err(InputError::FlagValue { flag: "--rate", expected: "a finite number >= 0", got: req.rate }.into());
        }
        let o = pourit_shell::viewer::viewer_options(req.section, Some(req.addr), req.allow_remote).map_err(InputError::from)?.unwrap_or_default();
        let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).thread_name("viewer").enable_all().build().context("starting the viewer's runtime")?;
        let viewer = pourit_shell::viewer::start_viewer(o, "pourit-cli replay", [("session".to_string(), req.session.clone())].into(), runtime.handle()).map_err(InputError::from)?;
        let addr = viewer.local_addr();
        eprintln!("viewer: serving ws://{addr} (Foxglove WebSocket protocol, no authentication)");
        // Every channel a replay can send, advertised before it starts, so that a viewer's
        // subscriptions are in place for the first message of each.
        for t in Topic::ALL {
            viewer.advertise(t.name(), &t.schema());
        }
        viewer.advertise(STATUS_TOPIC, &pourit_viewer::status_schema());
        if !req.wait.is_zero() {
            eprintln!("viewer: waiting up to {:.0} s for a viewer to connect (Foxglove: Open connection, Foxglove WebSocket, ws://{addr})", req.wait.as_secs_f64());
            let until = Instant::now() + req.wait;
            while viewer.stats().clients_connected == 0 && Instant::now() < until && !interrupted.load(Ordering::SeqCst) {
                std::thread::sleep(SLEEP_SLICE);
            }
            if viewer.stats().clients_connected == 0 {
                eprintln!("viewer: nobody connected; replaying anyway");
            } else {
                // The viewer subscribes to the channels it was shown: start when its
                // subscriptions have settled, so that it gets the first messages too.
                let until = Instant::now() + SUBSCRIBE_WAIT;
                let (mut seen, mut since) = (viewer.subscriptions(), Instant::now());
                while Instant::now() < until && !interrupted.load(Ordering::SeqCst) && (seen == 0 || since.elapsed() < SUBSCRIBE_SETTLE) {
                    std::thread::sleep(SLEEP_SLICE);
                    let now = viewer.subscriptions();
                    if now != seen {
                        (seen, since) = (now, Instant::now());
                    }
                }
            }
        }
        Ok(Self { viewer, runtime, rate: req.rate, origin: None, interrupted, last_status: Instant::now(), session: req.session, messages: 0, frames: 0, last_log: 0 })
    }

    /// Waits until a message at `log_time` is due.
    pub fn pace(&mut self, log_time: u64) {
        self.last_log = self.last_log.max(log_time);
        if self.last_status.elapsed() >= STATUS_PERIOD {
            self.status();
        }
        if self.rate == 0.0 {
            return;
        }
        let (wall0, log0) = *self.origin.get_or_insert((Instant::now(), log_time));
        let due = wall0 + Duration::from_secs_f64(log_time.saturating_sub(log0) as f64 / 1e9 / self.rate);
        loop {
            let now = Instant::now();
            if now >= due || self.interrupted.load(Ordering::SeqCst) {
                break;
            }
            std::thread::sleep((due - now).min(SLEEP_SLICE));
        }
    }

    pub fn send(&mut self, topic: &str, schema: &SchemaDef, log_time: u64, data: &[u8]) {
        self.viewer.send(topic, schema, log_time, data);
        self.messages += 1;
    }

    pub fn frame_done(&mut self) {
        self.frames += 1;
    }

    fn status(&mut self) {
        self.last_status = Instant::now();
        let doc = json!({ "source": "pourit-cli replay", "session": self.session, "rate": self.rate, "frames": self.frames, "messages": self.messages, "viewer": self.viewer.stats() });
        self.viewer.send(STATUS_TOPIC, &pourit_viewer::status_schema(), self.last_log, doc.to_string().as_bytes());
    }

    /// Lets the queued messages reach the viewers (up to a timeout), then closes them.
    pub fn finish(mut self) {
        self.status();
        let until = Instant::now() + DRAIN_TIMEOUT;
        while self.viewer.queued_bytes() > 0 && Instant::now() < until && !self.interrupted.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(10));
        }
        let s = self.viewer.stats();
        eprintln!("viewer: {} messages sent, {} dropped (slow viewer), {} viewers connected in all", s.messages_sent, s.messages_dropped, s.clients_total);
        self.viewer.shutdown();
        // Give the close frames a moment to go out.
        std::thread::sleep(Duration::from_millis(100));
        drop(self.viewer);
        self.runtime.shutdown_timeout(Duration::from_secs(1));
    }
}
