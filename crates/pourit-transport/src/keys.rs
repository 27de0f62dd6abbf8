//! Key expressions `<prefix>/<robot_id>/<suffix>` and the session-format topic each one carries.

use pourit_session::topics;

/// One key of the interface: its suffix under `<prefix>/<robot_id>/`, the session-format topic
/// its payloads are recorded on (`None`: not recorded), and the payload's schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyDef {
    pub suffix: &'static str,
    pub topic: Option<&'static str>,
    /// `None`: JSON.
    pub schema: Option<&'static str>,
    pub input: bool,
}

pub const IMAGE: KeyDef = KeyDef { suffix: "camera/image", topic: Some(topics::IMAGE), schema: Some("foxglove.CompressedImage"), input: true };
pub const CALIBRATION: KeyDef = KeyDef { suffix: "camera/calibration", topic: Some(topics::CALIBRATION), schema: Some("foxglove.CameraCalibration"), input: true };
pub const HAND_EYE: KeyDef = KeyDef { suffix: "tf/base_from_camera", topic: Some(topics::HAND_EYE), schema: Some("foxglove.FrameTransform"), input: true };
pub const SOURCE_POSE: KeyDef = KeyDef { suffix: "pose/source", topic: Some(topics::SOURCE_POSE), schema: Some("foxglove.FrameTransform"), input: true };
pub const TARGET_POSE: KeyDef = KeyDef { suffix: "pose/target", topic: Some(topics::TARGET_POSE), schema: Some("foxglove.FrameTransform"), input: true };
pub const FEEDBACK: KeyDef = KeyDef { suffix: "feedback", topic: Some(topics::FEEDBACK), schema: Some("pourit.v1.Feedback"), input: false };
pub const FEEDBACK_JSON: KeyDef = KeyDef { suffix: "feedback/json", topic: None, schema: None, input: false };
pub const COMMAND: KeyDef = KeyDef { suffix: "command", topic: Some(topics::COMMAND), schema: Some("pourit.v1.Command"), input: false };
pub const OVERLAY: KeyDef = KeyDef { suffix: "overlay", topic: Some(topics::OVERLAY), schema: Some("foxglove.ImageAnnotations"), input: false };

/// Every data key (not `alive` / `status`).
pub const ALL: [KeyDef; 9] = [IMAGE, CALIBRATION, HAND_EYE, SOURCE_POSE, TARGET_POSE, FEEDBACK, FEEDBACK_JSON, COMMAND, OVERLAY];

/// The liveliness token's suffix.
pub const ALIVE: &str = "alive";
/// The status queryable's suffix.
pub const STATUS: &str = "status";

/// The key space of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    base: String,
}

impl Keys {
    pub fn new(prefix: &str, robot_id: &str) -> Self {
        Self { base: format!("{}/{}", prefix.trim_end_matches('/'), robot_id) }
    }

    /// `<prefix>/<robot_id>`.
    pub fn base(&self) -> &str {
        &self.base
    }

    pub fn key(&self, def: &KeyDef) -> String {
        format!("{}/{}", self.base, def.suffix)
    }

    pub fn alive(&self) -> String {
        format!("{}/{ALIVE}", self.base)
    }

    pub fn status(&self) -> String {
        format!("{}/{STATUS}", self.base)
    }

    /// `<prefix>/<robot_id>/**`.
    pub fn all(&self) -> String {
        format!("{}/**", self.base)
    }

    /// The interface key a received key expression is (exact match on the suffix).
    pub fn def_of(&self, key: &str) -> Option<KeyDef> {
        let suffix = key.strip_prefix(&self.base)?.strip_prefix('/')?;
        ALL.into_iter().find(|d| d.suffix == suffix)
    }

    /// The key that carries a session-format topic.
    pub fn def_of_topic(topic: &str) -> Option<KeyDef> {
        ALL.into_iter().find(|d| d.topic == Some(topic))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_and_topics_map_both_ways() {
        let k = Keys::new("pourit/v1/", "r2");
        assert_eq!(k.key(&IMAGE), "pourit/v1/r2/camera/image");
        assert_eq!(k.key(&FEEDBACK_JSON), "pourit/v1/r2/feedback/json");
        assert_eq!(k.alive(), "pourit/v1/r2/alive");
        assert_eq!(k.status(), "pourit/v1/r2/status");
        for d in ALL {
            assert_eq!(k.def_of(&k.key(&d)), Some(d));
            if let Some(t) = d.topic {
                assert_eq!(Keys::def_of_topic(t), Some(d));
                assert_eq!(topics::schema_name(t), d.schema, "{t}");
            }
        }
        assert_eq!(k.def_of("pourit/v1/r2/camera/other"), None);
        assert_eq!(k.def_of("pourit/v1/r3/camera/image"), None);
    }
}
