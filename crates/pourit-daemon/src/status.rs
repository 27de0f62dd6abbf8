//! The daemon's shared state for the status queryable: counters, bad messages by kind (logged
//! once, then at most every [`BAD_LOG_PERIOD_NS`]), ages and last latencies. Times are the
//! daemon's monotonic clock (ns), injected.

use std::collections::BTreeMap;
use std::sync::Mutex;

use pourit_core::pipeline::Stopwatch;
use pourit_runtime::clock::Monotonic;
use serde_json::{json, Value};

/// A bad-message kind is logged on its first occurrence and then at most this often (5 s).
pub const BAD_LOG_PERIOD_NS: u64 = 5_000_000_000;

#[derive(Debug, Default)]
struct BadKind {
    count: u64,
    logged_count: u64,
    last_log: Option<u64>,
}

/// Latencies of the last processed frame (ns).
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct LastLatency {
    /// Image sample received -> its feedback published (slot wait included).
    pub received_to_published_ns: u64,
    /// Waiting in the latest-frame slot.
    pub slot_wait_ns: u64,
    pub decode_ns: u64,
    pub preprocess_ns: u64,
    pub inference_ns: u64,
    pub pipeline_ns: u64,
    pub encode_ns: u64,
    pub publish_ns: u64,
}

#[derive(Debug, Default)]
struct Inner {
    state: &'static str,
    received: BTreeMap<&'static str, u64>,
    frames_received: u64,
    frames_processed: u64,
    frames_dropped: u64,
    frames_skipped: BTreeMap<String, u64>,
    bad: BTreeMap<String, BadKind>,
    holds_published: u64,
    commands_published: u64,
    last_source_pose: Option<u64>,
    last_target_pose: Option<u64>,
    last_image: Option<u64>,
    last_valid_feedback: Option<u64>,
    last_latency: Option<LastLatency>,
    hold_reason: Option<String>,
    record_dropped: u64,
}

/// Shared status (one mutex; every critical section is a few assignments).
#[derive(Debug)]
pub struct Status {
    clock: Monotonic,
    started: u64,
    robot: String,
    model: Value,
    zenoh_id: String,
    inner: Mutex<Inner>,
    /// The live view, once started: its counters are part of the status.
    viewer: std::sync::OnceLock<std::sync::Arc<pourit_viewer::Viewer>>,
}

impl Status {
    pub fn new(clock: Monotonic, robot: String, model: Value, zenoh_id: String) -> Self {
        Self { clock, started: clock.now_ns(), robot, model, zenoh_id, inner: Mutex::new(Inner { state: "waiting_for_inputs", ..Inner::default() }), viewer: std::sync::OnceLock::new() }
    }

    fn with<R>(&self, f: impl FnOnce(&mut Inner) -> R) -> R {
        let mut g = match self.inner.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        f(&mut g)
    }

    /// Includes the live view's counters (clients, messages sent and dropped, refusals).
    pub fn attach_viewer(&self, viewer: std::sync::Arc<pourit_viewer::Viewer>) {
        let _ = self.viewer.set(viewer);
    }

    pub fn set_state(&self, state: &'static str) {
        self.with(|s| s.state = state);
    }

    /// A valid message arrived on an input key.
    pub fn received(&self, suffix: &'static str) {
        let now = self.clock.now_ns();
        self.with(|s| {
            *s.received.entry(suffix).or_default() += 1;
            match suffix {
                "camera/image" => {
                    s.frames_received += 1;
                    s.last_image = Some(now);
                }
                "pose/source" => s.last_source_pose = Some(now),
                "pose/target" => s.last_target_pose = Some(now),
                _ => {}
            }
        });
    }

    pub fn frame_dropped(&self) {
        self.with(|s| s.frames_dropped += 1);
    }

    pub fn frame_skipped(&self, kind: &str) {
        self.with(|s| *s.frames_skipped.entry(kind.to_string()).or_default() += 1);
    }

    pub fn record_dropped(&self) {
        self.with(|s| s.record_dropped += 1);
    }

    /// Counts a bad message; logs the first of its kind and then at most every [`BAD_LOG_PERIOD_NS`].
    pub fn bad_message(&self, kind: &str, detail: &dyn std::fmt::Display) {
        let now = self.clock.now_ns();
        let log = self.with(|s| {
            let k = s.bad.entry(kind.to_string()).or_default();
            k.count += 1;
            let due = k.last_log.is_none_or(|t| now.saturating_sub(t) >= BAD_LOG_PERIOD_NS);
            if due {
                let since = k.count - k.logged_count;
                k.logged_count = k.count;
                k.last_log = Some(now);
                Some((k.count, since))
            } else {
                None
            }
        });
        if let Some((total, since)) = log {
            tracing::warn!(kind, total, since_last_log = since, "bad message: {detail}");
        }
    }

    #[cfg(test)]
    pub fn bad_count(&self, kind: &str) -> u64 {
        self.with(|s| s.bad.get(kind).map_or(0, |k| k.count))
    }

    /// A frame was processed; `valid`: its feedback was valid and the command tracks;
    /// `received_at`: its image's arrival (monotonic ns).
    pub fn processed(&self, received_at: u64, valid: bool, hold_reason: Option<String>, latency: LastLatency) {
        self.with(|s| {
            s.frames_processed += 1;
            s.commands_published += 1;
            s.last_latency = Some(latency);
            if valid {
                s.last_valid_feedback = Some(received_at);
                s.state = "running";
                s.hold_reason = None;
            } else {
                s.holds_published += 1;
                s.state = "holding";
                s.hold_reason = hold_reason;
            }
        });
    }

    pub fn watchdog_hold(&self, reason: &str) {
        self.with(|s| {
            s.holds_published += 1;
            if s.state != "stopping" {
                s.state = "holding";
            }
            s.hold_reason = Some(reason.to_string());
        });
    }

    pub fn frames(&self) -> (u64, u64, u64) {
        self.with(|s| (s.frames_received, s.frames_processed, s.frames_dropped))
    }

    /// The status document.
    pub fn to_json(&self) -> Value {
        let now = self.clock.now_ns();
        let viewer = self.viewer.get().map(|v| serde_json::to_value(v.stats()).unwrap_or(Value::Null));
        let age_ms = |t: Option<u64>| t.map(|t| now.saturating_sub(t) as f64 / 1e6);
        self.with(|s| {
            let bad: BTreeMap<&str, u64> = s.bad.iter().map(|(k, v)| (k.as_str(), v.count)).collect();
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
            json!({
                "robot_id": self.robot,
                "state": s.state,
                "uptime_s": now.saturating_sub(self.started) as f64 / 1e9,
                "zenoh_id": self.zenoh_id,
                "model": self.model,
                "frames": {
                    "received": s.frames_received,
                    "processed": s.frames_processed,
                    "dropped": s.frames_dropped,
                    "skipped": s.frames_skipped,
                },
                "messages_received": s.received,
                "bad_messages": bad,
                "commands_published": s.commands_published,
                "holds_published": s.holds_published,
                "pose_age_ms": { "source": age_ms(s.last_source_pose), "target": age_ms(s.last_target_pose) },
                "image_age_ms": age_ms(s.last_image),
                "valid_feedback_age_ms": age_ms(s.last_valid_feedback),
                "last_latency_ms": latency,
                "hold_reason": s.hold_reason,
                "record_dropped": s.record_dropped,
                "viewer": viewer,
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_messages_are_counted_and_logged_rate_limited() {
        let s = Status::new(Monotonic::start(), "r".into(), json!(null), "z".into());
        for _ in 0..1000 {
            s.bad_message("undecodable", &"x");
        }
        s.bad_message("wrong_schema", &"y");
        assert_eq!(s.bad_count("undecodable"), 1000);
        let inner = s.with(|i| (i.bad["undecodable"].logged_count, i.bad["wrong_schema"].logged_count));
        // Only the first occurrence was logged within the period.
        assert_eq!(inner, (1, 1));
        let j = s.to_json();
        assert_eq!(j["bad_messages"]["undecodable"], 1000);
        assert_eq!(j["state"], "waiting_for_inputs");
    }

    #[test]
    fn state_follows_processed_frames_and_holds() {
        let s = Status::new(Monotonic::start(), "r".into(), json!(null), "z".into());
        s.processed(0, true, None, LastLatency::default());
        assert_eq!(s.to_json()["state"], "running");
        assert!(s.to_json()["valid_feedback_age_ms"].as_f64().is_some());
        s.processed(0, false, Some("invalid_feedback:no_liquid".into()), LastLatency::default());
        let j = s.to_json();
        assert_eq!((j["state"].as_str(), j["hold_reason"].as_str(), j["holds_published"].as_u64()), (Some("holding"), Some("invalid_feedback:no_liquid"), Some(1)));
        s.watchdog_hold("stale_feedback");
        assert_eq!(s.to_json()["hold_reason"], "stale_feedback");
    }
}
