//! The daemon as a ROS 2 node over rmw_zenoh (`[ros2] enabled = true`, docs/ros2.md): a
//! liveliness token for the node and for each publisher and subscription (so `ros2 node list`
//! and `ros2 topic list` on a ROS 2 machine see it), subscriptions to the `[ros2]` input topics
//! whose samples go through [`check_sample`] to the shared decoder
//! (`pourit_ros2::inputs`), and publishers that put the outputs' CDR with rmw_zenoh's
//! 33-byte attachment. The wire rules are pourit-ros2's, the Zenoh session pourit-transport's.

use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;

use anyhow::Result;
use pourit_ros2::rmw_zenoh::{self, Attachment, NodeInfo, Qos, TopicInfo};
use pourit_ros2::inputs::{Ros2Inputs, Ros2Problem, RosInput};
use pourit_ros2::outputs::{Ros2Outputs, RosOutput};
use pourit_ros2::section::{Reliability, Ros2Section};
use pourit_session::writer::OutMessage;
use pourit_transport::{Alive, CallbackSubscriber, HistorySubscriber, Payload, Publisher, Received, Traffic, Transport, TransportError};

/// A publisher's GID: 16 stable bytes from its liveliness token (rmw_zenoh hashes the token
/// too; subscribers treat the GID as opaque). Two FNV-1a 64 hashes with different offsets.
pub fn gid_from_token(token: &str) -> [u8; 16] {
    let fnv = |offset: u64| token.bytes().fold(offset, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3));
    let mut gid = [0u8; 16];
    gid[..8].copy_from_slice(&fnv(0xcbf2_9ce4_8422_2325).to_le_bytes());
    gid[8..].copy_from_slice(&fnv(0x6c62_272e_07bb_0142).to_le_bytes());
    gid
}

/// Checks an rmw_zenoh sample of `role` before it is decoded: it carries the attachment every
/// ROS 2 publisher puts, and its key names the type and type hash pourit decodes (the
/// subscription takes any type and hash on the topic so that a mismatch is counted by name,
/// where rmw_zenoh would silently not match).
pub fn check_sample(role: RosInput, r: &Received) -> Result<(), Ros2Problem> {
    let mut chunks = r.key.rsplitn(3, '/');
    let hash = chunks.next().unwrap_or_default();
    let dds_type = chunks.next().unwrap_or_default();
    let expected_type = pourit_ros2::dds_type_name(role.type_name());
    if dds_type != expected_type {
        return Err(Ros2Problem::WrongType { expected: role.type_name(), got: dds_type.to_string() });
    }
    if hash != role.type_hash() {
        return Err(Ros2Problem::WrongTypeHash { expected: role.type_hash().to_string(), got: hash.to_string() });
    }
    match &r.attachment {
        None => Err(Ros2Problem::NoAttachment),
        Some(a) => Attachment::decode(a).map(|_| ()).map_err(|e| Ros2Problem::BadAttachment(e.to_string())),
    }
}

/// One ROS 2 publisher: its Zenoh publisher, GID and sequence numbers (from 1).
struct RosPublisher {
    publisher: Publisher,
    gid: [u8; 16],
    sequence: AtomicI64,
}

impl RosPublisher {
    fn put(&self, cdr: Vec<u8>, source_time_ns: i64) -> Result<(), TransportError> {
        let sequence_number = self.sequence.fetch_add(1, Ordering::Relaxed) + 1;
        let attachment = Attachment { sequence_number, source_timestamp_ns: source_time_ns, source_gid: self.gid };
        self.publisher.put_with_attachment_blocking(cdr, attachment.encode().to_vec())
    }
}

/// The daemon's ROS 2 node: tokens, subscriptions and publishers, undeclared when dropped.
pub struct Ros2Node {
    outputs: Ros2Outputs,
    publishers: Vec<(RosOutput, RosPublisher)>,
    /// The liveliness tokens ROS 2 graph tools list, node first.
    pub tokens: Vec<String>,
    _alive: Vec<Alive>,
    _subscribers: Vec<CallbackSubscriber>,
    _history_subscribers: Vec<HistorySubscriber>,
}

fn qos(section: &Ros2Section, transient_local: bool) -> Qos {
    Qos { reliable: section.reliability == Reliability::Reliable, transient_local, depth: if transient_local { 1 } else { section.depth } }
}


impl Ros2Node {
    /// Declares the node on `transport`: `on_sample` gets every sample of a `[ros2]` input topic.
    pub async fn start(transport: &Transport, section: &Ros2Section, on_sample: Arc<dyn Fn(RosInput, Received) + Send + Sync>) -> Result<Self> {
        let mut node = NodeInfo::new(section.domain_id, transport.id(), 0, section.node_name.clone());
        node.namespace = section.namespace.clone();
        let mut alive = vec![transport.liveliness(&node.node_token()).await?];
        let mut tokens = vec![node.node_token()];
        let mut entity_id = 0u64;
        let inputs = Ros2Inputs::new(section);
        let mut subscribers = Vec::new();
        let mut history_subscribers = Vec::new();
        for (topic, role) in inputs.subscriptions() {
            entity_id += 1;
            let info = TopicInfo { name: node.qualify(topic), type_name: role.type_name().into(), type_hash: role.type_hash().into(), qos: qos(section, role.transient_local()) };
            let token = node.subscription_token(entity_id, &info);
            alive.push(transport.liveliness(&token).await?);
            tokens.push(token);
            // Any type and hash on the topic: a mismatch is counted, not silently unmatched.
            let key = rmw_zenoh::topic_key(section.domain_id, &info.name, "*", "*");
            let f = on_sample.clone();
            if role.transient_local() {
                // /tf_static: the latched transforms of publishers that started before us.
                history_subscribers.push(transport.subscriber_callback_with_history(&key, info.qos.depth as usize, move |r| f(role, r)).await?);
            } else {
                subscribers.push(transport.subscriber_callback(&key, move |r| f(role, r)).await?);
            }
        }
        let outputs = Ros2Outputs::new(section);
        let mut publishers = Vec::new();
        for (topic, kind) in outputs.publications() {
            entity_id += 1;
            let info = TopicInfo { name: node.qualify(topic), type_name: kind.type_name().into(), type_hash: kind.type_hash().into(), qos: qos(section, false) };
            let token = node.publisher_token(entity_id, &info);
            let key = rmw_zenoh::topic_key(section.domain_id, &info.name, kind.type_name(), kind.type_hash());
            let traffic = match kind {
                RosOutput::CmdVel => Traffic::Command,
                RosOutput::Markers => Traffic::Bulk,
                RosOutput::LandingPoint | RosOutput::LowestPoint | RosOutput::Feedback => Traffic::Latest,
            };
            let publisher = transport.publisher(&key, Payload::Cdr, traffic).await?;
            alive.push(transport.liveliness(&token).await?);
            publishers.push((kind, RosPublisher { publisher, gid: gid_from_token(&token), sequence: AtomicI64::new(0) }));
            tokens.push(token);
        }
        Ok(Self { outputs, publishers, tokens, _alive: alive, _subscribers: subscribers, _history_subscribers: history_subscribers })
    }

    /// Publishes the ROS 2 messages of one output message (feedback, command, scene); returns
    /// the problems (counted by the caller), never fails.
    pub fn publish(&self, m: &OutMessage) -> Vec<String> {
        let msgs = match self.outputs.translate(m) {
            Ok(msgs) => msgs,
            Err(e) => return vec![e.to_string()],
        };
        let now = i64::try_from(pourit_runtime::clock::wall_ns()).unwrap_or(i64::MAX);
        let mut problems = Vec::new();
        for r in msgs {
            if let Some((_, p)) = self.publishers.iter().find(|(k, _)| *k == r.kind) {
                if let Err(e) = p.put(r.data, now) {
                    problems.push(e.to_string());
                }
            }
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(key: String, attachment: Option<Vec<u8>>) -> Received {
        Received { key, payload: vec![0, 1, 0, 0], encoding: String::new(), schema: String::new(), attachment }
    }

    #[test]
    fn samples_need_the_attachment_and_the_right_type_and_hash() {
        let role = RosInput::Image;
        let key = rmw_zenoh::topic_key(0, "/camera/image_raw", role.type_name(), role.type_hash());
        assert!(key.ends_with("/sensor_msgs::msg::dds_::Image_/RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"), "{key}");
        let good = Attachment { sequence_number: 1, source_timestamp_ns: 5, source_gid: [7; 16] }.encode().to_vec();
        assert_eq!(check_sample(role, &sample(key.clone(), Some(good.clone()))), Ok(()));
        assert_eq!(check_sample(role, &sample(key.clone(), None)), Err(Ros2Problem::NoAttachment));
        assert!(matches!(check_sample(role, &sample(key.clone(), Some(good[..20].to_vec()))), Err(Ros2Problem::BadAttachment(_))));
        let wrong_hash = format!("{}RIHS01_{}", &key[..key.len() - 71], "0".repeat(64));
        assert!(matches!(check_sample(role, &sample(wrong_hash, Some(good.clone()))), Err(Ros2Problem::WrongTypeHash { .. })));
        let wrong_type = rmw_zenoh::topic_key(0, "/camera/image_raw", "std_msgs/msg/String", role.type_hash());
        assert!(matches!(check_sample(role, &sample(wrong_type, Some(good))), Err(Ros2Problem::WrongType { .. })));
    }

    #[test]
    fn gids_are_stable_and_differ_between_tokens() {
        assert_eq!(gid_from_token("@ros2_lv/0/a/0/1/MP"), gid_from_token("@ros2_lv/0/a/0/1/MP"));
        assert_ne!(gid_from_token("@ros2_lv/0/a/0/1/MP"), gid_from_token("@ros2_lv/0/a/0/2/MP"));
    }
}
