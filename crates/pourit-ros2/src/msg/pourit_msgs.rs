//! `pourit_msgs`: pourit's own messages. The `.msg` files live in the buildable ROS 2 package
//! `ros2/pourit_msgs` and are included from there (one source of truth).

use serde::{Deserialize, Serialize};

use super::geometry_msgs::{Point, Vector3, POINT, VECTOR3};
use super::std_msgs::{Header, HEADER};
use crate::description::{BaseType as B, Field};

/// `pourit_msgs/msg/Feedback`: the liquid-to-container feedback of one camera frame, as the
/// daemon publishes it on `/pourit/feedback` (see `ros2/pourit_msgs/msg/Feedback.msg` for the
/// meaning of every field). Points and vectors are in the base frame (`header.frame_id`), in
/// metres; unknown values are NaN (floats) or -1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Feedback {
    pub header: Header,
    pub valid: bool,
    pub invalid_reason: u8,
    pub liquid_probability: f32,
    pub mask_pixels: u32,
    pub lowest_point: Point,
    pub landing_point: Point,
    pub landing_model: u8,
    pub mouth_center: Point,
    pub offset: Vector3,
    pub distance: f64,
    pub inside_mouth: i8,
    pub stream_length: f64,
    pub source_pose_skew_ns: i64,
    pub target_pose_skew_ns: i64,
    pub track_state: u8,
    pub track_since_observation_ns: i64,
    pub track_landing_point: Point,
    pub track_lowest_point: Point,
    pub track_landing_velocity: Vector3,
    pub track_landing_variance: Vector3,
    pub track_gated: bool,
    pub predicted_from: u8,
}

impl Feedback {
    pub const REASON_NONE: u8 = 0;
    pub const REASON_NO_LIQUID: u8 = 1;
    pub const REASON_EMPTY_MASK: u8 = 2;
    pub const REASON_NO_STREAM: u8 = 3;
    pub const REASON_DEGENERATE_GEOMETRY: u8 = 4;
    pub const REASON_NO_SOURCE_POSE: u8 = 5;
    pub const REASON_NO_TARGET_POSE: u8 = 6;
    pub const REASON_STALE_POSE: u8 = 7;
    pub const REASON_UNHEALTHY_POSE: u8 = 8;
    pub const REASON_EXTRAPOLATION_TOO_FAR: u8 = 9;

    pub const LANDING_NONE: u8 = 0;
    pub const LANDING_OBSERVED: u8 = 1;
    pub const LANDING_PARABOLA: u8 = 2;
    pub const LANDING_LINEAR: u8 = 3;
    pub const LANDING_PREDICTED: u8 = 4;

    pub const TRACK_NONE: u8 = 0;
    pub const TRACK_OBSERVED: u8 = 1;
    pub const TRACK_PREDICTED: u8 = 2;
    pub const TRACK_LOST: u8 = 3;
}

/// The text of `ros2/pourit_msgs/msg/Feedback.msg`.
pub const FEEDBACK_MSG: &str = include_str!("../../../../ros2/pourit_msgs/msg/Feedback.msg");

ros_message!(Feedback, FEEDBACK, "pourit_msgs/msg/Feedback", FEEDBACK_MSG, [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("valid", B::Bool),
    Field::one("invalid_reason", B::Uint8),
    Field::one("liquid_probability", B::Float32),
    Field::one("mask_pixels", B::Uint32),
    Field::one("lowest_point", B::Nested(&POINT)),
    Field::one("landing_point", B::Nested(&POINT)),
    Field::one("landing_model", B::Uint8),
    Field::one("mouth_center", B::Nested(&POINT)),
    Field::one("offset", B::Nested(&VECTOR3)),
    Field::one("distance", B::Float64),
    Field::one("inside_mouth", B::Int8),
    Field::one("stream_length", B::Float64),
    Field::one("source_pose_skew_ns", B::Int64),
    Field::one("target_pose_skew_ns", B::Int64),
    Field::one("track_state", B::Uint8),
    Field::one("track_since_observation_ns", B::Int64),
    Field::one("track_landing_point", B::Nested(&POINT)),
    Field::one("track_lowest_point", B::Nested(&POINT)),
    Field::one("track_landing_velocity", B::Nested(&VECTOR3)),
    Field::one("track_landing_variance", B::Nested(&VECTOR3)),
    Field::one("track_gated", B::Bool),
    Field::one("predicted_from", B::Uint8),
]);
