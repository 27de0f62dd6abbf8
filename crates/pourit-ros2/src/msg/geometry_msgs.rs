//! `geometry_msgs`: points, vectors, poses, transforms and twists (metres, radians).

use serde::{Deserialize, Serialize};

use super::std_msgs::{Header, HEADER};
use crate::description::{BaseType as B, Field};

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion` (the ROS default is the identity, `w` = 1, but `Default`
/// here is all zeros like the CDR zero value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/msg/Transform`: maps `child_frame_id` coordinates to the parent frame's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: `header.frame_id` is the parent frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `geometry_msgs/msg/Twist`: linear (m/s) and angular (rad/s) velocity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

/// `geometry_msgs/msg/PointStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct PointStamped {
    pub header: Header,
    pub point: Point,
}

ros_message!(Vector3, VECTOR3, "geometry_msgs/msg/Vector3", include_str!("../../msg/geometry_msgs/Vector3.msg"), [
    Field::one("x", B::Float64),
    Field::one("y", B::Float64),
    Field::one("z", B::Float64),
]);
ros_message!(Point, POINT, "geometry_msgs/msg/Point", include_str!("../../msg/geometry_msgs/Point.msg"), [
    Field::one("x", B::Float64),
    Field::one("y", B::Float64),
    Field::one("z", B::Float64),
]);
ros_message!(Quaternion, QUATERNION, "geometry_msgs/msg/Quaternion", include_str!("../../msg/geometry_msgs/Quaternion.msg"), [
    Field::one("x", B::Float64),
    Field::one("y", B::Float64),
    Field::one("z", B::Float64),
    Field::one("w", B::Float64),
]);
ros_message!(Pose, POSE, "geometry_msgs/msg/Pose", include_str!("../../msg/geometry_msgs/Pose.msg"), [
    Field::one("position", B::Nested(&POINT)),
    Field::one("orientation", B::Nested(&QUATERNION)),
]);
ros_message!(PoseStamped, POSE_STAMPED, "geometry_msgs/msg/PoseStamped", include_str!("../../msg/geometry_msgs/PoseStamped.msg"), [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("pose", B::Nested(&POSE)),
]);
ros_message!(Transform, TRANSFORM, "geometry_msgs/msg/Transform", include_str!("../../msg/geometry_msgs/Transform.msg"), [
    Field::one("translation", B::Nested(&VECTOR3)),
    Field::one("rotation", B::Nested(&QUATERNION)),
]);
ros_message!(TransformStamped, TRANSFORM_STAMPED, "geometry_msgs/msg/TransformStamped", include_str!("../../msg/geometry_msgs/TransformStamped.msg"), [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("child_frame_id", B::String),
    Field::one("transform", B::Nested(&TRANSFORM)),
]);
ros_message!(Twist, TWIST, "geometry_msgs/msg/Twist", include_str!("../../msg/geometry_msgs/Twist.msg"), [
    Field::one("linear", B::Nested(&VECTOR3)),
    Field::one("angular", B::Nested(&VECTOR3)),
]);
ros_message!(TwistStamped, TWIST_STAMPED, "geometry_msgs/msg/TwistStamped", include_str!("../../msg/geometry_msgs/TwistStamped.msg"), [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("twist", B::Nested(&TWIST)),
]);
ros_message!(PointStamped, POINT_STAMPED, "geometry_msgs/msg/PointStamped", include_str!("../../msg/geometry_msgs/PointStamped.msg"), [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("point", B::Nested(&POINT)),
]);
