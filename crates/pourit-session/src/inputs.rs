//! Decoding and validating a session's input messages. Every problem is an [`InputIssue`] that
//! names the topic and what is wrong; the caller counts it and goes on.

use foxglove::schemas::{CameraCalibration, CompressedImage, FrameTransform};
use foxglove::Decode;
use pourit_core::camera::Intrinsics;
use pourit_core::nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion};

use crate::proto::GroundTruth;
use crate::reader::RawMessage;
use crate::topics;

/// An image message.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageMsg {
    pub stamp_ns: u64,
    pub format: String,
    pub data: Vec<u8>,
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
}

/// What is wrong with an input message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputIssue {
    #[error("{topic}: schema {got:?}, expected {expected}")]
    WrongSchema { topic: String, expected: &'static str, got: String },
    #[error("{topic}: message at log time {log_time} ns does not decode: {reason}")]
    Undecodable { topic: String, log_time: u64, reason: String },
    #[error("{topic}: {reason}")]
    BadCalibration { topic: String, reason: String },
    #[error("{topic}: frames {parent:?} <- {child:?}, expected {want_parent:?} <- {want_child:?}")]
    WrongFrames { topic: String, parent: String, child: String, want_parent: &'static str, want_child: &'static str },
    #[error("{topic}: non-finite or degenerate transform at {stamp_ns} ns")]
    BadTransform { topic: String, stamp_ns: u64 },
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
        }
    }
}

fn stamp_or(ts: Option<&foxglove::schemas::Timestamp>, log_time: u64) -> u64 {
    ts.map(topics::nanos).unwrap_or(log_time)
}

fn transform(topic: &str, t: &FrameTransform, log_time: u64, want: (&'static str, &'static str)) -> Result<(u64, Isometry3<f64>), InputIssue> {
    if (t.parent_frame_id.as_str(), t.child_frame_id.as_str()) != want {
        return Err(InputIssue::WrongFrames { topic: topic.into(), parent: t.parent_frame_id.clone(), child: t.child_frame_id.clone(), want_parent: want.0, want_child: want.1 });
    }
    let stamp_ns = stamp_or(t.timestamp.as_ref(), log_time);
    let bad = || InputIssue::BadTransform { topic: topic.into(), stamp_ns };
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
    Ok((stamp_ns, Isometry3::from_parts(Translation3::new(p.x, p.y, p.z), UnitQuaternion::from_quaternion(quat))))
}

/// Decodes one message. `Ok(None)`: a topic replay does not consume (outputs of an earlier replay,
/// other topics).
pub fn decode(msg: &RawMessage) -> Result<Option<Input>, InputIssue> {
    let topic = msg.channel.topic.as_str();
    let Some(expected) = topics::schema_name(topic) else { return Ok(None) };
    if !topics::INPUTS.contains(&topic) && topic != topics::GROUND_TRUTH {
        return Ok(None);
    }
    let got = msg.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
    if got != expected || msg.channel.message_encoding != "protobuf" {
        return Err(InputIssue::WrongSchema { topic: topic.into(), expected, got: format!("{got} ({})", msg.channel.message_encoding) });
    }
    let undecodable = |e: &dyn std::fmt::Display| InputIssue::Undecodable { topic: topic.into(), log_time: msg.log_time, reason: e.to_string() };
    let data = msg.data.as_slice();
    Ok(Some(match topic {
        topics::IMAGE => {
            let m = CompressedImage::decode(data).map_err(|e| undecodable(&e))?;
            Input::Image(ImageMsg { stamp_ns: stamp_or(m.timestamp.as_ref(), msg.log_time), format: m.format, data: m.data.to_vec() })
        }
        topics::CALIBRATION => {
            let m = CameraCalibration::decode(data).map_err(|e| undecodable(&e))?;
            let bad = |reason: String| InputIssue::BadCalibration { topic: topic.into(), reason };
            if m.k.len() != 9 {
                return Err(bad(format!("K has {} values, expected 9", m.k.len())));
            }
            if m.d.iter().any(|d| *d != 0.0) {
                return Err(bad("non-zero distortion: pourit needs rectified (pinhole) images".into()));
            }
            let k = Matrix3::from_row_slice(&m.k);
            Input::Calibration(Intrinsics::from_matrix(&k, m.width, m.height).map_err(|e| bad(e.to_string()))?)
        }
        topics::HAND_EYE => {
            let m = FrameTransform::decode(data).map_err(|e| undecodable(&e))?;
            let (stamp_ns, base_from_camera) = transform(topic, &m, msg.log_time, (topics::BASE_FRAME, topics::CAMERA_FRAME))?;
            Input::HandEye { stamp_ns, base_from_camera }
        }
        topics::SOURCE_POSE => {
            let m = FrameTransform::decode(data).map_err(|e| undecodable(&e))?;
            let (stamp_ns, camera_from_source) = transform(topic, &m, msg.log_time, (topics::CAMERA_FRAME, topics::SOURCE_FRAME))?;
            Input::SourcePose { stamp_ns, camera_from_source }
        }
        topics::TARGET_POSE => {
            let m = FrameTransform::decode(data).map_err(|e| undecodable(&e))?;
            let (stamp_ns, camera_from_target) = transform(topic, &m, msg.log_time, (topics::CAMERA_FRAME, topics::TARGET_FRAME))?;
            Input::TargetPose { stamp_ns, camera_from_target }
        }
        topics::GROUND_TRUTH => Input::GroundTruth(<GroundTruth as prost::Message>::decode(data).map_err(|e| undecodable(&e))?),
        _ => return Ok(None),
    }))
}
