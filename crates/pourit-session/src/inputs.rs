//! Decoding and validating input messages from what they are: the topic they came on, their
//! schema name, their bytes and a fallback stamp (for messages without a header stamp). The same
//! decoder serves MCAP records ([`crate::reader::decode_own_record`]) and Zenoh samples. Every
//! problem is an [`InputIssue`] that names the topic and what is wrong; the caller counts it and
//! goes on.

use foxglove::schemas::{CameraCalibration, CompressedImage, FrameTransform, RawImage};
use foxglove::Decode;
use pourit_core::camera::{Distortion, Intrinsics};
use pourit_core::nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion};

use crate::proto::GroundTruth;
use crate::topics::{self, Topic};

/// An image message: compressed (`foxglove.CompressedImage`: `format` "png" or "jpeg") or raw
/// (`foxglove.RawImage`: `format` is the pixel encoding, `raw` the layout).
#[derive(Debug, Clone, PartialEq)]
pub struct ImageMsg {
    pub stamp_ns: u64,
    pub format: String,
    pub data: Vec<u8>,
    /// The layout of a raw image (`None`: compressed).
    pub raw: Option<RawLayout>,
}

/// Width, height and row stride (bytes) of a raw image; its encoding is [`ImageMsg::format`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawLayout {
    pub width: u32,
    pub height: u32,
    pub step: u32,
}

/// A decoded input.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    Image(ImageMsg),
    Calibration(Intrinsics),
    HandEye { stamp_ns: u64, base_from_camera: Isometry3<f64> },
    SourcePose { stamp_ns: u64, camera_from_source: Isometry3<f64> },
    TargetPose { stamp_ns: u64, camera_from_target: Isometry3<f64> },
    GroundTruth(GroundTruth),
    /// An oracle's liquid mask (decoded by the frame processor, like the image).
    OracleMask(ImageMsg),
}

/// Why an input message was not used: it does not decode or validate, or the frame path
/// rejected it (a pose out of order, a calibration above the limits, a network calibration the
/// configuration does not accept).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputIssue {
    #[error("{topic}: schema {got:?}, expected {expected}")]
    WrongSchema { topic: Topic, expected: &'static str, got: String },
    #[error("{topic}: message at log time {log_time} ns does not decode: {reason}")]
    Undecodable { topic: Topic, log_time: u64, reason: String },
    #[error("{topic}: {reason}")]
    BadCalibration { topic: Topic, reason: String },
    #[error("{topic}: frames {parent:?} <- {child:?}, expected {want_parent:?} <- {want_child:?}")]
    WrongFrames { topic: Topic, parent: String, child: String, want_parent: &'static str, want_child: &'static str },
    #[error("{topic}: non-finite or degenerate transform at {stamp_ns} ns")]
    BadTransform { topic: Topic, stamp_ns: u64 },
    #[error("{topic}: pose at {stamp_ns} ns dropped: {}", .reason.kind())]
    PoseRejected { topic: Topic, stamp_ns: u64, reason: pourit_core::sync::PoseRejection },
    #[error("calibration of {width}x{height} ignored: above limits.max_image_pixels = {max_pixels}")]
    CalibrationTooLarge { width: u32, height: u32, max_pixels: u64 },
    #[error("{topic}: calibration from the network is not used (zenoh.accept_network_calibration = false); robot.toml's is")]
    NetworkCalibrationIgnored { topic: Topic },
    /// A ROS 2 message (rosbag2 record or rmw_zenoh sample) on its ROS topic. The typed problem
    /// is pourit-ros2's `Ros2Problem`; the frame path counts its kind and logs its description.
    #[error("{topic}: {reason}")]
    Ros2 { topic: String, kind: &'static str, reason: String },
}

impl InputIssue {
    /// A short kind name for counting.
    pub fn kind(&self) -> &'static str {
        match self {
            InputIssue::WrongSchema { .. } => "wrong_schema",
            InputIssue::Undecodable { .. } => "undecodable",
            InputIssue::BadCalibration { .. } => "bad_calibration",
            InputIssue::WrongFrames { .. } => "wrong_frames",
            InputIssue::BadTransform { .. } => "bad_transform",
            InputIssue::PoseRejected { reason, .. } => reason.kind(),
            InputIssue::CalibrationTooLarge { .. } => "calibration_too_large",
            InputIssue::NetworkCalibrationIgnored { .. } => "network_calibration_ignored",
            InputIssue::Ros2 { kind, .. } => kind,
        }
    }
}

/// How far from 1 the norm of a carried quaternion may be for it to be taken as it is (a rotation
/// composed or interpolated in f64 is unit to a few ulps).
pub const UNIT_QUATERNION_TOLERANCE: f64 = 1e-12;

/// The rotation a carried quaternion stands for: taken as it is when it is unit to rounding
/// ([`UNIT_QUATERNION_TOLERANCE`]), else normalised. Normalising a rotation that is already unit
/// can move its last bits, and not always to a fixed point, so a recording of what the loop used
/// would replay a pose an ulp away; taken as it is, the pose decodes to the bits it was recorded
/// with (record == replay).
pub fn rotation_from_quaternion(q: Quaternion<f64>) -> UnitQuaternion<f64> {
    if (q.norm() - 1.0).abs() <= UNIT_QUATERNION_TOLERANCE {
        UnitQuaternion::new_unchecked(q)
    } else {
        UnitQuaternion::from_quaternion(q)
    }
}

fn stamp_or(ts: Option<&foxglove::schemas::Timestamp>, log_time: u64) -> u64 {
    ts.map(topics::nanos).unwrap_or(log_time)
}

fn transform(topic: Topic, t: &FrameTransform, log_time: u64, want: (&'static str, &'static str)) -> Result<(u64, Isometry3<f64>), InputIssue> {
    if (t.parent_frame_id.as_str(), t.child_frame_id.as_str()) != want {
        return Err(InputIssue::WrongFrames { topic, parent: t.parent_frame_id.clone(), child: t.child_frame_id.clone(), want_parent: want.0, want_child: want.1 });
    }
    let stamp_ns = stamp_or(t.timestamp.as_ref(), log_time);
    let bad = || InputIssue::BadTransform { topic, stamp_ns };
    let p = t.translation.ok_or_else(bad)?;
    let q = t.rotation.ok_or_else(bad)?;
    let vals = [p.x, p.y, p.z, q.x, q.y, q.z, q.w];
    if !vals.iter().all(|v| v.is_finite()) {
        return Err(bad());
    }
    let quat = Quaternion::new(q.w, q.x, q.y, q.z);
    if (quat.norm() - 1.0).abs() > 1e-3 {
        return Err(bad());
    }
    Ok((stamp_ns, Isometry3::from_parts(Translation3::new(p.x, p.y, p.z), rotation_from_quaternion(quat))))
}

/// Decodes one input message that came on `topic` with schema `schema` (protobuf encoding);
/// `log_time` is its stamp when the message has no header stamp (the record's log time, or the
/// latest stamp seen on a live link). `Ok(None)`: a topic the frame path does not consume.
pub fn decode(topic: Topic, schema: &str, data: &[u8], log_time: u64) -> Result<Option<Input>, InputIssue> {
    if !topic.is_input() {
        return Ok(None);
    }
    let expected = topic.schema_name();
    if !topic.accepts_schema(schema) {
        return Err(InputIssue::WrongSchema { topic, expected, got: schema.to_string() });
    }
    let undecodable = |e: &dyn std::fmt::Display| InputIssue::Undecodable { topic, log_time, reason: e.to_string() };
    Ok(Some(match topic {
        Topic::Image if schema == topics::RAW_IMAGE_SCHEMA => {
            let m = RawImage::decode(data).map_err(|e| undecodable(&e))?;
            Input::Image(ImageMsg { stamp_ns: stamp_or(m.timestamp.as_ref(), log_time), format: m.encoding, data: m.data.to_vec(), raw: Some(RawLayout { width: m.width, height: m.height, step: m.step }) })
        }
        Topic::Image | Topic::OracleMask => {
            let m = CompressedImage::decode(data).map_err(|e| undecodable(&e))?;
            let img = ImageMsg { raw: None, stamp_ns: stamp_or(m.timestamp.as_ref(), log_time), format: m.format, data: m.data.to_vec() };
            if topic == Topic::Image {
                Input::Image(img)
            } else {
                Input::OracleMask(img)
            }
        }
        Topic::Calibration => {
            let m = CameraCalibration::decode(data).map_err(|e| undecodable(&e))?;
            let bad = |reason: String| InputIssue::BadCalibration { topic, reason };
            if m.k.len() != 9 {
                return Err(bad(format!("K has {} values, expected 9", m.k.len())));
            }
            let distortion = Distortion::from_ros(&m.distortion_model, &m.d).map_err(|e| bad(e.to_string()))?;
            let k = Matrix3::from_row_slice(&m.k);
            Input::Calibration(Intrinsics::from_matrix(&k, m.width, m.height).map_err(|e| bad(e.to_string()))?.with_distortion(distortion))
        }
        Topic::HandEye => {
            let m = FrameTransform::decode(data).map_err(|e| undecodable(&e))?;
            let (stamp_ns, base_from_camera) = transform(topic, &m, log_time, (topics::BASE_FRAME, topics::CAMERA_FRAME))?;
            Input::HandEye { stamp_ns, base_from_camera }
        }
        Topic::SourcePose => {
            let m = FrameTransform::decode(data).map_err(|e| undecodable(&e))?;
            let (stamp_ns, camera_from_source) = transform(topic, &m, log_time, (topics::CAMERA_FRAME, topics::SOURCE_FRAME))?;
            Input::SourcePose { stamp_ns, camera_from_source }
        }
        Topic::TargetPose => {
            let m = FrameTransform::decode(data).map_err(|e| undecodable(&e))?;
            let (stamp_ns, camera_from_target) = transform(topic, &m, log_time, (topics::CAMERA_FRAME, topics::TARGET_FRAME))?;
            Input::TargetPose { stamp_ns, camera_from_target }
        }
        Topic::GroundTruth => Input::GroundTruth(<GroundTruth as prost::Message>::decode(data).map_err(|e| undecodable(&e))?),
        _ => return Ok(None),
    }))
}

impl Input {
    /// The topic an input of this kind comes on.
    pub fn topic(&self) -> Topic {
        match self {
            Input::Image(_) => Topic::Image,
            Input::Calibration(_) => Topic::Calibration,
            Input::HandEye { .. } => Topic::HandEye,
            Input::SourcePose { .. } => Topic::SourcePose,
            Input::TargetPose { .. } => Topic::TargetPose,
            Input::GroundTruth(_) => Topic::GroundTruth,
            Input::OracleMask(_) => Topic::OracleMask,
        }
    }

    /// The capture stamp the input carries (`None`: calibration, which holds none).
    pub fn stamp_ns(&self) -> Option<u64> {
        match self {
            Input::Image(i) | Input::OracleMask(i) => Some(i.stamp_ns),
            Input::SourcePose { stamp_ns, .. } | Input::TargetPose { stamp_ns, .. } | Input::HandEye { stamp_ns, .. } => Some(*stamp_ns),
            Input::GroundTruth(g) => Some(g.stamp_ns),
            Input::Calibration(_) => None,
        }
    }
}
