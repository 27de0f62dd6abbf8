//! The channel table: every channel of the live interface, joining its Zenoh key (owned by
//! pourit-transport) to its session topic and schema (owned by pourit-session). The daemon
//! routes received samples and typed outputs through it; `record` and `publish` map keys to
//! topics with it. docs/pipeline.md has the same table with the CLI flags and file suffixes.

use pourit_session::topics::Topic;
use pourit_transport::keys::{self, KeyDef};

/// One channel: its key and the session topic its payloads are recorded on (`None`: the JSON
/// feedback mirror, which is not part of the session format).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Channel {
    pub key: KeyDef,
    pub topic: Option<Topic>,
}

/// Every channel (one per data key of [`keys::ALL`]).
pub const CHANNELS: [Channel; 10] = [
    Channel { key: keys::IMAGE, topic: Some(Topic::Image) },
    Channel { key: keys::ORACLE_MASK, topic: Some(Topic::OracleMask) },
    Channel { key: keys::CALIBRATION, topic: Some(Topic::Calibration) },
    Channel { key: keys::HAND_EYE, topic: Some(Topic::HandEye) },
    Channel { key: keys::SOURCE_POSE, topic: Some(Topic::SourcePose) },
    Channel { key: keys::TARGET_POSE, topic: Some(Topic::TargetPose) },
    Channel { key: keys::FEEDBACK, topic: Some(Topic::Feedback) },
    Channel { key: keys::FEEDBACK_JSON, topic: None },
    Channel { key: keys::COMMAND, topic: Some(Topic::Command) },
    Channel { key: keys::OVERLAY, topic: Some(Topic::Overlay) },
];

impl Channel {
    /// The protobuf schema of its payloads (`None`: JSON).
    pub fn schema(&self) -> Option<&'static str> {
        self.topic.map(Topic::schema_name)
    }

    /// The channel of a key.
    pub fn of_key(key: KeyDef) -> Option<Channel> {
        CHANNELS.into_iter().find(|c| c.key == key)
    }

    /// The channel that carries a session topic (`None`: topics with no live key, such as the
    /// mask pictures or ground truth).
    pub fn of_topic(topic: Topic) -> Option<Channel> {
        CHANNELS.into_iter().find(|c| c.topic == Some(topic))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_has_one_channel_and_directions_agree() {
        for k in keys::ALL {
            let c = Channel::of_key(k).unwrap();
            assert_eq!(CHANNELS.iter().filter(|c| c.key == k).count(), 1);
            if let Some(t) = c.topic {
                assert_eq!(t.is_input(), k.input, "{}", k.suffix);
                assert_eq!(Channel::of_topic(t), Some(c));
            }
        }
        // Every input the frame path needs has a key.
        for t in Topic::INPUTS {
            assert!(Channel::of_topic(t).is_some(), "{t}");
        }
        assert_eq!(Channel::of_key(keys::FEEDBACK_JSON).unwrap().schema(), None);
        assert_eq!(Channel::of_key(keys::SOURCE_POSE).unwrap().schema(), Some("foxglove.FrameTransform"));
        assert_eq!(Channel::of_topic(Topic::Mask), None);
    }
}
