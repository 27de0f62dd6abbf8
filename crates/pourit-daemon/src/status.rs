//! The daemon's status document (the `status` queryable and the live view's `/pourit/status`):
//! the frame loop's run statistics ([`pourit_runtime::stats::RunStats`], the one statistics
//! type) with what only the daemon knows (robot id, model, Zenoh id, uptime, the recorder's and
//! the live view's counters), and the rate-limited log of what was not used.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

use pourit_core::control::CommandMode;
use pourit_core::pipeline::Stopwatch;
use pourit_shell::channels::Channel;
use pourit_runtime::clock::Monotonic;
use pourit_runtime::processor::FrameSkip;
use pourit_runtime::stats::{lock, SharedStats};
use pourit_session::topics::Topic;
use serde_json::{json, Value};

/// A kind of issue is logged on its first occurrence and then at most this often (5 s).
pub const ISSUE_LOG_PERIOD_NS: u64 = 5_000_000_000;

#[derive(Debug, Default)]
struct Logged {
    count: u64,
    logged_count: u64,
    last_log: Option<u64>,
}

/// Logs each kind of issue once, then at most every [`ISSUE_LOG_PERIOD_NS`] with the count since.
#[derive(Debug)]
pub struct IssueLog {
    clock: Monotonic,
    kinds: Mutex<BTreeMap<String, Logged>>,
}

impl IssueLog {
    pub fn new(clock: Monotonic) -> Self {
        Self { clock, kinds: Mutex::new(BTreeMap::new()) }
    }

    pub fn log(&self, kind: &str, detail: &dyn std::fmt::Display) {
        let now = self.clock.now_ns();
        let due = {
            let mut kinds = match self.kinds.lock() {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
            let k = kinds.entry(kind.to_string()).or_default();
            k.count += 1;
            let due = k.last_log.is_none_or(|t| now.saturating_sub(t) >= ISSUE_LOG_PERIOD_NS);
            if due {
                let since = k.count - k.logged_count;
                k.logged_count = k.count;
                k.last_log = Some(now);
                Some((k.count, since))
            } else {
                None
            }
        };
        if let Some((total, since)) = due {
            tracing::warn!(kind, total, since_last_log = since, "not used: {detail}");
        }
    }

    #[cfg(test)]
    fn logged_count(&self, kind: &str) -> u64 {
        self.kinds.lock().map(|k| k.get(kind).map_or(0, |k| k.logged_count)).unwrap_or(0)
    }
}

/// The daemon's own part of the status.
#[derive(Debug)]
pub struct Status {
    clock: Monotonic,
    started: u64,
    robot: String,
    model: Value,
    zenoh_id: String,
    stats: SharedStats,
    stopping: AtomicBool,
    record_dropped: AtomicU64,
    /// The live view, once started: its counters are part of the status.
    viewer: std::sync::OnceLock<std::sync::Arc<pourit_viewer::Viewer>>,
}

/// The key suffix (`camera/image`) of a session topic name (`/camera/image`).
fn key_suffix(topic: &str) -> String {
    Topic::from_name(topic).and_then(Channel::of_topic).map_or_else(|| topic.to_string(), |c| c.key.suffix.to_string())
}

impl Status {
    pub fn new(clock: Monotonic, robot: String, model: Value, zenoh_id: String, stats: SharedStats) -> Self {
        Self { clock, started: clock.now_ns(), robot, model, zenoh_id, stats, stopping: AtomicBool::new(false), record_dropped: AtomicU64::new(0), viewer: std::sync::OnceLock::new() }
    }

    /// Includes the live view's counters (clients, messages sent and dropped, refusals).
    pub fn attach_viewer(&self, viewer: std::sync::Arc<pourit_viewer::Viewer>) {
        let _ = self.viewer.set(viewer);
    }

    pub fn set_stopping(&self) {
        self.stopping.store(true, Ordering::SeqCst);
    }

    pub fn record_dropped(&self) {
        self.record_dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// (images received, processed, dropped).
    pub fn frames(&self) -> (u64, u64, u64) {
        let s = lock(&self.stats);
        (s.images, s.processed, s.dropped())
    }

    /// The status document.
    pub fn to_json(&self) -> Value {
        let now = self.clock.now_ns();
        let viewer = self.viewer.get().map(|v| serde_json::to_value(v.stats()).unwrap_or(Value::Null));
        let age_ms = |t: Option<u64>| t.map(|t| now.saturating_sub(t) as f64 / 1e6);
        let s = lock(&self.stats);
        let state = if self.stopping.load(Ordering::SeqCst) {
            "stopping"
        } else {
            match s.last_command.map(|c| c.mode) {
                None => "waiting_for_inputs",
                Some(CommandMode::Track) => "running",
                Some(CommandMode::Hold) => "holding",
            }
        };
        let hold_reason = s.last_command.and_then(|c| c.hold_reason).map(|r| r.name());
        let received: BTreeMap<String, u64> = s.received.iter().map(|(k, v)| (key_suffix(k), *v)).collect();
        let mut bad: BTreeMap<&str, u64> = s.issues.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        for (k, v) in &s.skipped {
            if k != FrameSkip::DROPPED {
                *bad.entry(k.as_str()).or_default() += v;
            }
        }
        let ms = |ns: u64| ns as f64 / 1e6;
        let latency = s.last_latency.map(|l| {
            json!({
                "received_to_published": ms(l.received_to_published_ns),
                "slot_wait": ms(l.slot_wait_ns),
                "decode": ms(l.decode_ns),
                "preprocess": ms(l.preprocess_ns),
                "inference": ms(l.inference_ns),
                "pipeline": ms(l.pipeline_ns),
                "encode": ms(l.encode_ns),
                "publish": ms(l.publish_ns),
            })
        });
        let frame_holds: u64 = s.holds.values().sum();
        let watchdog_holds: u64 = s.watchdog_holds.values().sum();
        let skipped: BTreeMap<&str, u64> = s.skipped.iter().filter(|(k, _)| *k != FrameSkip::DROPPED).map(|(k, v)| (k.as_str(), *v)).collect();
        json!({
            "robot_id": self.robot,
            "state": state,
            "uptime_s": now.saturating_sub(self.started) as f64 / 1e9,
            "zenoh_id": self.zenoh_id,
            "model": self.model,
            "frames": {
                "received": s.images,
                "processed": s.processed,
                "dropped": s.dropped(),
                "skipped": skipped,
            },
            "messages_received": received,
            "bad_messages": bad,
            "commands_published": s.processed + watchdog_holds,
            "holds_published": frame_holds + watchdog_holds,
            "watchdog_holds": s.watchdog_holds,
            "pose_age_ms": { "source": age_ms(s.last_arrival_ns.get(Topic::SourcePose.name()).copied()), "target": age_ms(s.last_arrival_ns.get(Topic::TargetPose.name()).copied()) },
            "image_age_ms": age_ms(s.last_arrival_ns.get(Topic::Image.name()).copied()),
            "valid_feedback_age_ms": age_ms(s.last_valid_at_ns),
            "last_latency_ms": latency,
            "hold_reason": hold_reason,
            "record_dropped": self.record_dropped.load(Ordering::Relaxed),
            "viewer": viewer,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pourit_core::control::{Command, HoldReason};

    #[test]
    fn issues_are_logged_rate_limited() {
        let log = IssueLog::new(Monotonic::start());
        for _ in 0..1000 {
            log.log("undecodable", &"x");
        }
        log.log("wrong_schema", &"y");
        // Only the first occurrence was logged within the period.
        assert_eq!((log.logged_count("undecodable"), log.logged_count("wrong_schema")), (1, 1));
    }

    #[test]
    fn the_document_reads_the_loop_statistics() {
        let stats = SharedStats::default();
        let clock = Monotonic::start();
        let s = Status::new(clock, "r".into(), json!(null), "z".into(), stats.clone());
        assert_eq!(s.to_json()["state"], "waiting_for_inputs");
        {
            let mut st = lock(&stats);
            st.issue("undecodable");
            st.skip("wrong_image_size");
            st.skip(FrameSkip::DROPPED);
            st.arrival("/camera/image", clock.now_ns(), Some(7));
            st.arrival("/pose/camera_from_source", clock.now_ns(), None);
            st.watchdog_hold(&Command::hold(1, 200_000_000, HoldReason::StaleFeedback, Some(0)));
        }
        let j = s.to_json();
        assert_eq!((j["state"].as_str(), j["hold_reason"].as_str()), (Some("holding"), Some("stale_feedback")));
        assert_eq!(j["bad_messages"], json!({ "undecodable": 1, "wrong_image_size": 1 }));
        assert_eq!(j["frames"]["received"], 1);
        assert_eq!(j["frames"]["dropped"], 1);
        assert_eq!(j["messages_received"], json!({ "camera/image": 1, "pose/source": 1 }));
        assert!(j["pose_age_ms"]["source"].as_f64().is_some() && j["pose_age_ms"]["target"].is_null());
        s.set_stopping();
        assert_eq!(s.to_json()["state"], "stopping");
    }
}
