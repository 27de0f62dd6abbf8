//! Where the daemon's frame loop puts its outputs: the Zenoh publishers (feedback, its JSON
//! mirror, command, overlay; with `[ros2]` also their ROS 2 topics), and through the [`Tap`] the recorder and the live view. Inputs
//! and loop events go to the tap only; a publish error is counted, never fatal.

use std::sync::Arc;

use pourit_core::control::Command;
use pourit_runtime::frame_loop::{FrameDone, InputCopy, Sink, SinkError};
use pourit_runtime::stats::{lock, SharedStats};
use pourit_session::proto::LoopEvent;
use pourit_session::topics::Topic;
use pourit_session::writer::OutMessage;
use pourit_transport::Publisher;
use serde_json::json;

use crate::status::IssueLog;
use crate::tap::Tap;

/// The daemon's output publishers.
pub struct Outputs {
    pub feedback: Publisher,
    pub feedback_json: Option<Publisher>,
    pub command: Publisher,
    pub overlay: Publisher,
    /// The ROS 2 node (`[ros2] enabled`): the same outputs as ROS 2 topics.
    pub ros2: Option<crate::ros2_node::Ros2Node>,
}

impl Outputs {
    /// The publisher of a typed output (`None`: not published live, e.g. the scene).
    fn publisher(&self, topic: Topic) -> Option<&Publisher> {
        match topic {
            Topic::Feedback => Some(&self.feedback),
            Topic::Command => Some(&self.command),
            Topic::Overlay => Some(&self.overlay),
            _ => None,
        }
    }
}

/// The live sink.
pub struct LiveSink {
    pub outputs: Arc<Outputs>,
    pub tap: Tap,
    pub log: Arc<IssueLog>,
    pub stats: SharedStats,
    /// The latest capture stamp copied: the log time of loop events in the recording.
    last_stamp: u64,
}

impl LiveSink {
    pub fn new(outputs: Arc<Outputs>, tap: Tap, log: Arc<IssueLog>, stats: SharedStats) -> Self {
        Self { outputs, tap, log, stats, last_stamp: 0 }
    }

    fn put(&self, p: &Publisher, data: Vec<u8>) {
        if let Err(e) = p.put_blocking(data) {
            lock(&self.stats).issue("publish_error");
            self.log.log("publish_error", &e);
        }
    }

    /// Publishes a typed output on its key and copies it to the tap.
    fn route(&self, m: &OutMessage) {
        if let Some(p) = self.outputs.publisher(m.topic) {
            self.put(p, m.data.clone());
        }
        if let Some(node) = &self.outputs.ros2 {
            for e in node.publish(m) {
                lock(&self.stats).issue("ros2_publish_error");
                self.log.log("ros2_publish_error", &e);
            }
        }
    }
}

impl Sink for LiveSink {
    fn input(&mut self, copy: &InputCopy) -> Result<(), SinkError> {
        self.last_stamp = self.last_stamp.max(copy.message.log_time);
        self.tap.send_as(copy.message.clone(), copy.schema.clone());
        Ok(())
    }

    fn loop_event(&mut self, event: &LoopEvent) -> Result<(), SinkError> {
        self.tap.record(OutMessage { topic: Topic::Loop, log_time: self.last_stamp, data: prost::Message::encode_to_vec(event) });
        Ok(())
    }

    fn frame(&mut self, f: FrameDone) -> Result<(), SinkError> {
        let p = &f.processed;
        for m in &p.messages {
            self.route(m);
        }
        if let Some(j) = &self.outputs.feedback_json {
            let mut line = p.feedback_json();
            line["daemon_latency_ns"] = json!(f.received_to_sink_ns);
            self.put(j, line.to_string().into_bytes());
        }
        for m in &p.messages {
            self.tap.send(m);
        }
        Ok(())
    }

    fn hold(&mut self, _command: &Command, message: &OutMessage) -> Result<(), SinkError> {
        self.route(message);
        self.tap.send(message);
        Ok(())
    }

    fn issue(&mut self, kind: &str, detail: &dyn std::fmt::Display) {
        self.log.log(kind, detail);
    }
}
