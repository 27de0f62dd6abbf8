//! The Zenoh callbacks' side of the frame loop: each sample decoded by its key's channel, its
//! schema and its bytes (or, for `[ros2]` topics, through the ROS cell and its tf buffer) and handed
//! to the loop's intake, which never blocks.

use std::sync::{Arc, Mutex};

use pourit_runtime::clock::SimClock;
use pourit_runtime::frame_loop::{Arrival, InputCopy, Intake};
use pourit_ros2::cell::{Released, Ros2Cell};
use pourit_ros2::inputs::{own_message_from_input, RosInput};
use pourit_session::inputs::{decode, InputIssue};
use pourit_session::writer::OutMessage;
use pourit_shell::channels::Channel;
use pourit_transport::keys::Keys;

use crate::status::IssueLog;
use crate::{ros2_node, sim_clock};

/// The Zenoh callback's side of the frame loop: decodes each sample by its key's channel, its
/// schema and its bytes, and hands it to the loop's intake.
pub(crate) struct ZenohIntake {
    keys: Keys,
    intake: Intake,
    log: Arc<IssueLog>,
    /// The latest capture stamp seen: the stamp of messages that carry none (calibration).
    last_stamp: Mutex<u64>,
    /// Whether the recorder or the live view want the inputs' bytes.
    copy_inputs: bool,
    /// `--clock sim`: the simulated clock the `clock` key sets.
    sim_clock: Option<SimClock>,
    clock_key: String,
    /// `[ros2]`'s input topics and the tf buffer their images wait in (samples come through
    /// [`ZenohIntake::on_ros2_sample`]).
    ros2: Mutex<Ros2Cell>,
    /// The clock the tf wait is measured on (monotonic; the wait is about arrival, not capture).
    started: std::time::Instant,
}

impl ZenohIntake {
    pub(crate) fn new(keys: &Keys, intake: Intake, log: Arc<IssueLog>, copy_inputs: bool, sim_clock: Option<SimClock>, ros2: &pourit_ros2::section::Ros2Section) -> Self {
        Self {
            keys: keys.clone(),
            intake,
            log,
            last_stamp: Mutex::new(0),
            copy_inputs,
            sim_clock,
            clock_key: keys.clock(),
            ros2: Mutex::new(Ros2Cell::new(ros2)),
            started: std::time::Instant::now(),
        }
    }

    fn bad(&self, kind: &str, detail: &dyn std::fmt::Display) {
        self.intake.bad_input(kind);
        self.log.log(kind, detail);
    }

    pub(crate) fn on_sample(&self, r: pourit_transport::Received) {
        if r.key == self.clock_key {
            if let Err(issue) = sim_clock::take(self.sim_clock.as_ref(), &r.encoding, &r.schema, &r.payload) {
                self.bad(issue.kind(), &issue);
            }
            return;
        }
        let Some(def) = self.keys.def_of(&r.key) else {
            if !self.keys.is_service(&r.key) {
                self.bad("unknown_key", &r.key);
            }
            return;
        };
        // Our own outputs come back through the wildcard subscriber.
        let Some(topic) = Channel::of_key(def).filter(|_| def.input).and_then(|c| c.topic) else { return };
        let mut last_stamp = match self.last_stamp.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let decoded = if r.encoding == "application/protobuf" {
            decode(topic, &r.schema, &r.payload, *last_stamp)
        } else {
            Err(InputIssue::WrongSchema { topic, expected: topic.schema_name(), got: format!("{} ({})", r.schema, r.encoding) })
        };
        let input = match decoded {
            Ok(Some(i)) => i,
            Ok(None) => return,
            Err(issue) => {
                drop(last_stamp);
                self.bad(issue.kind(), &issue);
                return;
            }
        };
        let stamp = input.stamp_ns();
        if let Some(s) = stamp {
            *last_stamp = (*last_stamp).max(s);
        }
        let log_time = stamp.unwrap_or(*last_stamp);
        drop(last_stamp);
        let copy = self.copy_inputs.then(|| InputCopy { schema: topic.other_schema(&r.schema), message: OutMessage { topic, log_time, data: r.payload } });
        self.arrive(Arrival { input, copy });
    }

    fn arrive(&self, a: Arrival) {
        if !self.intake.send(a) {
            self.log.log("input_queue_full", &"the frame loop's intake is full: input dropped");
        }
    }

    /// A sample of a `[ros2]` input topic: checked (attachment, type, hash), decoded by the same
    /// decoder as rosbag2 replay, through the same tf buffer, and kept in the own format for the
    /// recorder and the viewer.
    pub(crate) fn on_ros2_sample(&self, role: RosInput, r: pourit_transport::Received) {
        let mut cell = match self.ros2.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        if let Err(problem) = ros2_node::check_sample(role, &r) {
            let issue = problem.on(cell.inputs().topic(role));
            drop(cell);
            self.bad(issue.kind(), &issue);
            return;
        }
        let last = *self.last_stamp.lock().unwrap_or_else(|p| p.into_inner());
        let released = cell.message(role, role.type_name(), &r.payload, last, self.now_ns());
        drop(cell);
        self.take_ros2(released);
    }

    fn now_ns(&self) -> u64 {
        u64::try_from(self.started.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    /// Releases the images whose tf wait is over although no ROS message came (a silent /tf).
    pub(crate) fn expire_ros2(&self) {
        let mut cell = match self.ros2.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        if cell.waiting() == 0 {
            return;
        }
        let released = cell.expire(self.now_ns());
        drop(cell);
        self.take_ros2(released);
    }

    fn take_ros2(&self, released: Released) {
        for issue in &released.issues {
            self.bad(issue.kind(), issue);
        }
        let mut last_stamp = match self.last_stamp.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let mut arrivals = Vec::with_capacity(released.inputs.len());
        for input in released.inputs {
            if let Some(s) = input.stamp_ns() {
                *last_stamp = (*last_stamp).max(s);
            }
            let log_time = input.stamp_ns().unwrap_or(*last_stamp);
            let copy = if self.copy_inputs { own_message_from_input(&input, log_time).map(|(message, schema)| InputCopy { message, schema }) } else { None };
            arrivals.push(Arrival { input, copy });
        }
        drop(last_stamp);
        for a in arrivals {
            self.arrive(a);
        }
    }
}
