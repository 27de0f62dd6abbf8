//! Session format v1: topics, their schemas and frame ids (docs/session-format.md).

use std::borrow::Cow;

use foxglove::schemas::{CameraCalibration, CompressedImage, FrameTransform, ImageAnnotations, SceneUpdate};
use foxglove::Encode;

use crate::proto::FILE_DESCRIPTOR_SET;

/// Camera images: `foxglove.CompressedImage` (`jpeg` or `png`, RGB), frame [`CAMERA_FRAME`].
pub const IMAGE: &str = "/camera/image";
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

/// Replay / daemon outputs.
pub const MASK: &str = "/pourit/mask";
pub const CAM: &str = "/pourit/cam";
pub const OVERLAY: &str = "/pourit/overlay";
pub const SCENE: &str = "/pourit/scene";
pub const FEEDBACK: &str = "/pourit/feedback";
pub const COMMAND: &str = "/pourit/command";

pub const BASE_FRAME: &str = "base";
pub const CAMERA_FRAME: &str = "camera";
pub const SOURCE_FRAME: &str = "source";
pub const TARGET_FRAME: &str = "target";

/// Every topic of the format, inputs first.
pub const ALL: [&str; 12] = [IMAGE, CALIBRATION, HAND_EYE, SOURCE_POSE, TARGET_POSE, GROUND_TRUTH, MASK, CAM, OVERLAY, SCENE, FEEDBACK, COMMAND];

/// The inputs a replay needs (ground truth is optional).
pub const INPUTS: [&str; 5] = [IMAGE, CALIBRATION, HAND_EYE, SOURCE_POSE, TARGET_POSE];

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

/// The schema a topic of the format carries (`None` for topics outside the format).
pub fn schema(topic: &str) -> Option<SchemaDef> {
    Some(match topic {
        IMAGE | MASK | CAM => foxglove_schema::<CompressedImage>("foxglove.CompressedImage"),
        CALIBRATION => foxglove_schema::<CameraCalibration>("foxglove.CameraCalibration"),
        HAND_EYE | SOURCE_POSE | TARGET_POSE => foxglove_schema::<FrameTransform>("foxglove.FrameTransform"),
        OVERLAY => foxglove_schema::<ImageAnnotations>("foxglove.ImageAnnotations"),
        SCENE => foxglove_schema::<SceneUpdate>("foxglove.SceneUpdate"),
        GROUND_TRUTH => pourit_schema("pourit.v1.GroundTruth"),
        FEEDBACK => pourit_schema("pourit.v1.Feedback"),
        COMMAND => pourit_schema("pourit.v1.Command"),
        _ => return None,
    })
}

/// The schema name a topic must carry.
pub fn schema_name(topic: &str) -> Option<&'static str> {
    Some(match topic {
        IMAGE | MASK | CAM => "foxglove.CompressedImage",
        CALIBRATION => "foxglove.CameraCalibration",
        HAND_EYE | SOURCE_POSE | TARGET_POSE => "foxglove.FrameTransform",
        OVERLAY => "foxglove.ImageAnnotations",
        SCENE => "foxglove.SceneUpdate",
        GROUND_TRUTH => "pourit.v1.GroundTruth",
        FEEDBACK => "pourit.v1.Feedback",
        COMMAND => "pourit.v1.Command",
        _ => return None,
    })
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
        for t in ALL {
            let s = schema(t).unwrap();
            assert_eq!(Some(s.name.as_str()), schema_name(t), "{t}");
            assert_eq!(s.encoding, "protobuf");
            assert!(!s.data.is_empty(), "{t}");
        }
        assert!(schema("/other").is_none());
    }

    #[test]
    fn timestamps_round_trip() {
        for ns in [0u64, 1, 999_999_999, 1_000_000_000, 1_765_700_000_123_456_789] {
            assert_eq!(nanos(&timestamp(ns).unwrap()), ns);
        }
        assert!(timestamp(u64::MAX).is_none());
    }
}
