//! A session's messages into the frame loop: what replay does between its file reader and
//! [`FrameLoop`].
//!
//! * A session without loop events (made by `make-session`, `record`, a simulator, a replay):
//!   every input arrives at its log time, with [`Schedule::EveryFrame`].
//! * A daemon's recording (`pourit.loop` metadata): its `/pourit/loop` events, read in file order,
//!   drive [`Schedule::Recorded`]: each input arrives at the loop-clock time its ARRIVAL event
//!   gives, images go to workers and come back as DISPATCH and PERCEIVED say, and the watchdog
//!   checks where a TICK was recorded. The loop then makes the daemon's decisions again, so the
//!   commands come out the same, the watchdog's HOLDs included.

use pourit_session::inputs::Input;
use pourit_session::proto::{LoopEvent, LoopEventKind};
use pourit_ros2::cell::decode_record;
use pourit_session::reader::RawMessage;
use pourit_ros2::cell::{Released, Ros2Cell};
use pourit_ros2::inputs::own_message_from_input;
use pourit_session::topics;
use pourit_session::writer::OutMessage;

use std::collections::BTreeMap;

use crate::frame_loop::{Arrival, FrameLoop, InputCopy, LoopConfig, LoopError, Schedule, Sink, WatchdogTiming};

/// The metadata record a daemon's recording carries when its `/pourit/loop` events are complete
/// enough to replay: `events` = "1", and the loop's settings.
pub const LOOP_METADATA: &str = "pourit.loop";

/// Keys of [`LOOP_METADATA`].
pub mod loop_keys {
    /// "1": the recording has `/pourit/loop` events.
    pub const EVENTS: &str = "events";
    /// "true" / "false": whether calibration inputs were used.
    pub const ACCEPT_INPUT_CALIBRATION: &str = "accept_input_calibration";
    /// The live loop's worker count.
    pub const JOBS: &str = "jobs";
    /// The watchdog's timing the live loop ran with (ns): replay uses these, not its config's,
    /// so that the recorded HOLDs are due when the recording says.
    pub const TICK_NS: &str = "watchdog_tick_ns";
    pub const HOLD_PERIOD_NS: &str = "watchdog_hold_period_ns";
    pub const TIMEOUT_NS: &str = "watchdog_timeout_ns";
    /// How long each command may act (`control.command_lifetime_ms`, ns); absent in recordings
    /// made before commands carried a deadline (replay then takes robot.toml's).
    pub const COMMAND_LIFETIME_NS: &str = "command_lifetime_ns";
}

/// The [`LOOP_METADATA`] record of a live loop's recording.
pub fn loop_metadata(cfg: &LoopConfig) -> BTreeMap<String, String> {
    [
        (loop_keys::EVENTS, "1".to_string()),
        (loop_keys::ACCEPT_INPUT_CALIBRATION, cfg.accept_input_calibration.to_string()),
        (loop_keys::JOBS, cfg.jobs.to_string()),
        (loop_keys::TICK_NS, cfg.watchdog.tick_ns.to_string()),
        (loop_keys::HOLD_PERIOD_NS, cfg.watchdog.hold_period_ns.to_string()),
        (loop_keys::TIMEOUT_NS, cfg.watchdog.timeout_ns.to_string()),
        (loop_keys::COMMAND_LIFETIME_NS, cfg.watchdog.command_lifetime_ns.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// A [`LOOP_METADATA`] value that is not what its key needs.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("metadata {LOOP_METADATA}.{key}: {value:?} is not {expected}")]
pub struct LoopMetadataError {
    pub key: &'static str,
    pub value: String,
    pub expected: &'static str,
}

/// The watchdog timing a recording's loop ran with (`None`: a recording from before these keys,
/// which ran with the defaults of its configuration). A recording from before commands carried
/// a deadline has no lifetime: `default_lifetime_ns` (robot.toml's) fills it.
pub fn recorded_timing(meta: &BTreeMap<String, String>, default_lifetime_ns: u64) -> Result<Option<WatchdogTiming>, LoopMetadataError> {
    let get = |key: &'static str, min: u64| -> Result<Option<u64>, LoopMetadataError> {
        match meta.get(key) {
            None => Ok(None),
            Some(v) => match v.parse::<u64>() {
                Ok(n) if n >= min => Ok(Some(n)),
                _ => Err(LoopMetadataError { key, value: v.clone(), expected: if min > 0 { "a positive integer (ns)" } else { "an integer (ns)" } }),
            },
        }
    };
    let command_lifetime_ns = get(loop_keys::COMMAND_LIFETIME_NS, 1)?.unwrap_or(default_lifetime_ns);
    match (get(loop_keys::TICK_NS, 1)?, get(loop_keys::HOLD_PERIOD_NS, 1)?, get(loop_keys::TIMEOUT_NS, 0)?) {
        (Some(tick_ns), Some(hold_period_ns), Some(timeout_ns)) => Ok(Some(WatchdogTiming { tick_ns, hold_period_ns, timeout_ns, command_lifetime_ns })),
        _ => Ok(None),
    }
}

/// An ARRIVAL event waiting for the input it announces.
#[derive(Debug, Clone)]
struct Announced {
    topic: String,
    stamp_ns: u64,
    clock_ns: u64,
}

/// Feeds one session's messages to a loop.
#[derive(Debug)]
pub struct SessionFeed {
    schedule: Schedule,
    ros2: Ros2Cell,
    announced: Option<Announced>,
    next_index: Option<u64>,
}

impl SessionFeed {
    /// `schedule`: [`Schedule::Recorded`] for a recording with loop events (read in file order),
    /// else [`Schedule::EveryFrame`] (messages in log-time order). `ros2`: a rosbag2 recording's
    /// topic mapping and tf buffer (`[ros2]`).
    pub fn new(schedule: Schedule, ros2: Ros2Cell) -> Self {
        Self { schedule, ros2, announced: None, next_index: None }
    }

    /// Feeds one message.
    pub fn message(&mut self, msg: &RawMessage, frame_loop: &mut FrameLoop, sink: &mut dyn Sink) -> Result<(), LoopError> {
        if msg.channel.topic == topics::LOOP {
            return match self.schedule {
                Schedule::Recorded => self.loop_event(msg, frame_loop, sink),
                _ => Ok(()),
            };
        }
        let ros = msg.channel.message_encoding == pourit_session::rosbag2::CDR_ENCODING;
        let released = decode_record(msg, &mut self.ros2);
        self.take(released, msg, ros, frame_loop, sink)
    }

    /// Feeds what a rosbag2 recording's tf buffer still holds at its end (images waiting for
    /// transforms that never came: they go out without them, the lookups' errors counted).
    pub fn finish(&mut self, last_log_time: u64, frame_loop: &mut FrameLoop, sink: &mut dyn Sink) -> Result<(), LoopError> {
        let released = self.ros2.finish();
        for issue in &released.issues {
            frame_loop.bad_input(issue, sink);
        }
        for input in released.inputs {
            let copy = own_message_from_input(&input, last_log_time).map(|(message, schema)| InputCopy { message, schema });
            frame_loop.arrive(last_log_time, Arrival { input, copy }, sink)?;
        }
        Ok(())
    }

    fn take(&mut self, released: Released, msg: &RawMessage, ros: bool, frame_loop: &mut FrameLoop, sink: &mut dyn Sink) -> Result<(), LoopError> {
        for issue in &released.issues {
            frame_loop.bad_input(issue, sink);
        }
        for input in released.inputs {
            // ROS 2 inputs are kept in the own format (the output is a pourit session).
            let copy = if ros {
                own_message_from_input(&input, msg.log_time).map(|(message, schema)| InputCopy { message, schema })
            } else {
                msg.channel.schema.clone().map(|schema| InputCopy { message: OutMessage { topic: input.topic(), log_time: msg.log_time, data: msg.data.clone() }, schema: Some(schema) })
            };
            let at_ns = match self.schedule {
                Schedule::Recorded => match self.announced.take() {
                    Some(a) if a.topic == msg.channel.topic && Some(a.stamp_ns) == announced_stamp(&input) => a.clock_ns,
                    other => {
                        let what = match other {
                            Some(a) => format!("{} at {} ns follows the ARRIVAL of {} at {} ns", msg.channel.topic, input.stamp_ns().unwrap_or(0), a.topic, a.stamp_ns),
                            None => format!("{} at {} ns has no ARRIVAL event before it (the recorder lost it)", msg.channel.topic, input.stamp_ns().unwrap_or(0)),
                        };
                        frame_loop.divergence(&what, sink);
                        continue;
                    }
                },
                _ => msg.log_time,
            };
            frame_loop.arrive(at_ns, Arrival { input, copy }, sink)?;
        }
        Ok(())
    }

    fn loop_event(&mut self, msg: &RawMessage, frame_loop: &mut FrameLoop, sink: &mut dyn Sink) -> Result<(), LoopError> {
        let e: LoopEvent = match prost::Message::decode(msg.data.as_slice()) {
            Ok(e) => e,
            Err(err) => {
                frame_loop.divergence(&format!("/pourit/loop message at log time {} ns does not decode: {err}", msg.log_time), sink);
                return Ok(());
            }
        };
        if let Some(expected) = self.next_index {
            if e.index != expected {
                frame_loop.recording_gap(expected, e.index, sink);
            }
        }
        self.next_index = Some(e.index + 1);
        if let Some(a) = self.announced.take() {
            frame_loop.divergence(&format!("the ARRIVAL of {} at {} ns is not followed by its input", a.topic, a.stamp_ns), sink);
        }
        match LoopEventKind::try_from(e.kind).unwrap_or(LoopEventKind::Unspecified) {
            LoopEventKind::Arrival => {
                self.announced = Some(Announced { topic: e.topic, stamp_ns: e.stamp_ns, clock_ns: e.clock_ns });
                Ok(())
            }
            LoopEventKind::Dispatch => frame_loop.dispatch(e.clock_ns, Some(e.stamp_ns), sink),
            LoopEventKind::Perceived => frame_loop.perceived(e.clock_ns, e.frame, sink),
            LoopEventKind::Tick => frame_loop.tick(e.clock_ns, sink),
            LoopEventKind::Unspecified => {
                frame_loop.divergence(&format!("loop event {} has an unknown kind {}", e.index, e.kind), sink);
                Ok(())
            }
        }
    }
}

/// The stamp an ARRIVAL event gives for an input (0 for inputs without one).
fn announced_stamp(input: &Input) -> Option<u64> {
    Some(input.stamp_ns().unwrap_or(0))
}

/// Whether a session's metadata says it is a recording to replay event by event.
pub fn has_loop_events(metadata: &BTreeMap<String, BTreeMap<String, String>>) -> bool {
    metadata.get(LOOP_METADATA).and_then(|m| m.get(loop_keys::EVENTS)).is_some_and(|v| v == "1")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame_loop::Schedule;

    #[test]
    fn a_recording_carries_the_watchdog_timing_its_loop_ran_with() {
        let cfg = LoopConfig { schedule: Schedule::Live, jobs: 2, watchdog: WatchdogTiming::from_ms(10, 50, 200, 150), accept_input_calibration: false, intake_capacity: 8 };
        let meta = loop_metadata(&cfg);
        assert_eq!(meta.get(loop_keys::EVENTS).map(String::as_str), Some("1"));
        assert_eq!(meta.get(loop_keys::JOBS).map(String::as_str), Some("2"));
        assert_eq!(meta.get(loop_keys::ACCEPT_INPUT_CALIBRATION).map(String::as_str), Some("false"));
        // 10 ms ticks, 50 ms HOLD period, stale after 200 ms less one tick, 150 ms lifetime.
        let recorded = WatchdogTiming { tick_ns: 10_000_000, hold_period_ns: 50_000_000, timeout_ns: 190_000_000, command_lifetime_ns: 150_000_000 };
        assert_eq!(recorded_timing(&meta, 1), Ok(Some(recorded)));
        // Before commands had a deadline: the caller's lifetime.
        let mut no_lifetime = meta.clone();
        no_lifetime.remove(loop_keys::COMMAND_LIFETIME_NS);
        assert_eq!(recorded_timing(&no_lifetime, 7), Ok(Some(WatchdogTiming { command_lifetime_ns: 7, ..recorded })));
        let mut old = meta.clone();
        old.remove(loop_keys::TIMEOUT_NS);
        assert_eq!(recorded_timing(&old, 1), Ok(None));
        let mut bad = meta;
        bad.insert(loop_keys::TICK_NS.into(), "0".into());
        let e = recorded_timing(&bad, 1).unwrap_err();
        assert_eq!(e.key, loop_keys::TICK_NS);
        assert!(e.to_string().contains("pourit.loop.watchdog_tick_ns"), "{e}");
    }
}
