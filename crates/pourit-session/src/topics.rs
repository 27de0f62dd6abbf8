//! Session format v1: topics, their schemas and frame ids (docs/session-format.md).

use std::borrow::Cow;

use foxglove::schemas::{CameraCalibration, CompressedImage, FrameTransform, ImageAnnotations, RawImage, SceneUpdate};
use foxglove::Encode;

use crate::proto::FILE_DESCRIPTOR_SET;

/// Camera images: `foxglove.CompressedImage` (`jpeg` or `png`, RGB) or `foxglove.RawImage`
/// (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`: no decoding), frame [`CAMERA_FRAME`].
pub const IMAGE: &str = "/camera/image";
/// The other schema `/camera/image` takes: uncompressed frames.
pub const RAW_IMAGE_SCHEMA: &str = "foxglove.RawImage";

/// The schema record of [`RAW_IMAGE_SCHEMA`].
pub fn raw_image_schema() -> SchemaDef {
    foxglove_schema::<RawImage>(RAW_IMAGE_SCHEMA)
}
/// Intrinsics: `foxglove.CameraCalibration` (K, width, height; no distortion).
pub const CALIBRATION: &str = "/camera/calibration";
/// Hand-eye `base_from_camera`: `foxglove.FrameTransform`, parent `base`, child `camera`.
pub const HAND_EYE: &str = "/tf/base_from_camera";
/// Source container pose `camera_from_source`: `foxglove.FrameTransform`, parent `camera`, child `source`.
pub const SOURCE_POSE: &str = "/pose/camera_from_source";
/// Target container pose `camera_from_target`: `foxglove.FrameTransform`, parent `camera`, child `target`.
pub const TARGET_POSE: &str = "/pose/camera_from_target";
/// Synthetic ground truth: `pourit.v1.GroundTruth`.
pub const GROUND_TRUTH: &str = "/ground_truth";
/// An oracle's liquid mask for the image of the same capture stamp (simulation, labelled data):
/// `foxglove.CompressedImage`, PNG, 8-bit grey, non-zero = liquid. Used instead of the model
/// when the daemon or replay runs with `--oracle-mask`.
pub const ORACLE_MASK: &str = "/camera/mask";

/// Replay / daemon outputs.
pub const MASK: &str = "/pourit/mask";
pub const CAM: &str = "/pourit/cam";
pub const OVERLAY: &str = "/pourit/overlay";
pub const SCENE: &str = "/pourit/scene";
pub const FEEDBACK: &str = "/pourit/feedback";
pub const COMMAND: &str = "/pourit/command";
/// The daemon's frame-loop events (`pourit.v1.LoopEvent`), in recordings only.
pub const LOOP: &str = "/pourit/loop";

pub const BASE_FRAME: &str = "base";
pub const CAMERA_FRAME: &str = "camera";
pub const SOURCE_FRAME: &str = "source";
pub const TARGET_FRAME: &str = "target";

/// A topic of the format: the one table of topic name, schema and direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    Image,
    Calibration,
    HandEye,
    SourcePose,
    TargetPose,
    GroundTruth,
    OracleMask,
    Mask,
    Cam,
    Overlay,
    Scene,
    Feedback,
    Command,
    Loop,
}

impl Topic {
    /// Every topic of the format, inputs first.
    pub const ALL: [Topic; 14] = [
        Topic::Image,
        Topic::Calibration,
        Topic::HandEye,
        Topic::SourcePose,
        Topic::TargetPose,
        Topic::GroundTruth,
        Topic::OracleMask,
        Topic::Mask,
        Topic::Cam,
        Topic::Overlay,
        Topic::Scene,
        Topic::Feedback,
        Topic::Command,
        Topic::Loop,
    ];

    /// The inputs a replay needs (ground truth is optional).
    pub const INPUTS: [Topic; 5] = [Topic::Image, Topic::Calibration, Topic::HandEye, Topic::SourcePose, Topic::TargetPose];

    /// The topic name in a session file.
    pub const fn name(self) -> &'static str {
        match self {
            Topic::Image => IMAGE,
            Topic::Calibration => CALIBRATION,
            Topic::HandEye => HAND_EYE,
            Topic::SourcePose => SOURCE_POSE,
            Topic::TargetPose => TARGET_POSE,
            Topic::GroundTruth => GROUND_TRUTH,
            Topic::OracleMask => ORACLE_MASK,
            Topic::Mask => MASK,
            Topic::Cam => CAM,
            Topic::Overlay => OVERLAY,
            Topic::Scene => SCENE,
            Topic::Feedback => FEEDBACK,
            Topic::Command => COMMAND,
            Topic::Loop => LOOP,
        }
    }

    /// The schema every message on the topic carries (protobuf encoding); `/camera/image` also
    /// takes [`RAW_IMAGE_SCHEMA`] (uncompressed frames: no decoding).
    pub const fn schema_name(self) -> &'static str {
        match self {
            Topic::Image | Topic::OracleMask | Topic::Mask | Topic::Cam => "foxglove.CompressedImage",
            Topic::Calibration => "foxglove.CameraCalibration",
            Topic::HandEye | Topic::SourcePose | Topic::TargetPose => "foxglove.FrameTransform",
            Topic::Overlay => "foxglove.ImageAnnotations",
            Topic::Scene => "foxglove.SceneUpdate",
            Topic::GroundTruth => "pourit.v1.GroundTruth",
            Topic::Feedback => "pourit.v1.Feedback",
            Topic::Command => "pourit.v1.Command",
            Topic::Loop => "pourit.v1.LoopEvent",
        }
    }

    /// Whether a message with schema `name` may come on this topic: its own schema, and for
    /// `/camera/image` also [`RAW_IMAGE_SCHEMA`].
    pub fn accepts_schema(self, name: &str) -> bool {
        name == self.schema_name() || (self == Topic::Image && name == RAW_IMAGE_SCHEMA)
    }

    /// The schema record of an accepted schema `name` that is not the topic's own (`None` for the
    /// topic's own, which [`Topic::schema`] gives).
    pub fn other_schema(self, name: &str) -> Option<SchemaDef> {
        (self == Topic::Image && name == RAW_IMAGE_SCHEMA).then(raw_image_schema)
    }

    /// Read by replay and the daemon (ground truth included: it is scored, not processed; the
    /// oracle mask only in `--oracle-mask` runs).
    pub const fn is_input(self) -> bool {
        matches!(self, Topic::Image | Topic::Calibration | Topic::HandEye | Topic::SourcePose | Topic::TargetPose | Topic::GroundTruth | Topic::OracleMask)
    }

    /// The topic of a session-file topic name (`None` for topics outside the format).
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The schema record (name, encoding, descriptor) of the topic's schema.
    pub fn schema(self) -> SchemaDef {
        let name = self.schema_name();
        match name {
            "foxglove.CompressedImage" => foxglove_schema::<CompressedImage>(name),
            "foxglove.CameraCalibration" => foxglove_schema::<CameraCalibration>(name),
            "foxglove.FrameTransform" => foxglove_schema::<FrameTransform>(name),
            "foxglove.ImageAnnotations" => foxglove_schema::<ImageAnnotations>(name),
            "foxglove.SceneUpdate" => foxglove_schema::<SceneUpdate>(name),
            _ => pourit_schema(name),
        }
    }
}

impl std::fmt::Display for Topic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A schema record: name, encoding and data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaDef {
    pub name: String,
    pub encoding: String,
    pub data: Cow<'static, [u8]>,
}

fn foxglove_schema<T: Encode>(fallback: &str) -> SchemaDef {
    match T::get_schema() {
        Some(s) => SchemaDef { name: s.name, encoding: s.encoding, data: s.data },
        // The generated Foxglove types always carry a schema; keep the name if one did not.
        None => SchemaDef { name: fallback.into(), encoding: "protobuf".into(), data: Cow::Borrowed(&[]) },
    }
}

fn pourit_schema(name: &str) -> SchemaDef {
    SchemaDef { name: name.into(), encoding: "protobuf".into(), data: Cow::Borrowed(FILE_DESCRIPTOR_SET) }
}

/// Nanoseconds -> a Foxglove timestamp (`None` past the year 2106).
pub fn timestamp(ns: u64) -> Option<foxglove::schemas::Timestamp> {
    let sec = u32::try_from(ns / 1_000_000_000).ok()?;
    foxglove::schemas::Timestamp::new_checked(sec, (ns % 1_000_000_000) as u32)
}

/// A Foxglove timestamp -> nanoseconds.
pub fn nanos(t: &foxglove::schemas::Timestamp) -> u64 {
    u64::from(t.sec()) * 1_000_000_000 + u64::from(t.nsec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_has_its_named_schema() {
        for t in Topic::ALL {
            let s = t.schema();
            assert_eq!(s.name, t.schema_name(), "{t}");
            assert_eq!(s.encoding, "protobuf");
            assert!(!s.data.is_empty(), "{t}");
            assert_eq!(Topic::from_name(t.name()), Some(t));
        }
        assert!(Topic::from_name("/other").is_none());
        assert!(Topic::INPUTS.iter().all(|t| t.is_input()) && Topic::GroundTruth.is_input() && !Topic::Feedback.is_input());
    }

    #[test]
    fn timestamps_round_trip() {
        for ns in [0u64, 1, 999_999_999, 1_000_000_000, 1_765_700_000_123_456_789] {
            assert_eq!(nanos(&timestamp(ns).unwrap()), ns);
        }
        assert!(timestamp(u64::MAX).is_none());
    }
}
