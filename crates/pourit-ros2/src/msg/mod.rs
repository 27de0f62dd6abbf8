//! The ROS 2 message types, one module per ROS package. Field names, types and order are the
//! ROS 2 Jazzy `.msg` files' (checked against rosbags' Jazzy type store by the RIHS01 hash and
//! CDR byte tests); `.msg` constants are Rust `pub const`s. Every type implements
//! [`crate::RosMessage`]; its description (field table and `.msg` text, shipped under
//! `crates/pourit-ros2/msg/`) is a `pub static` named after the type in SCREAMING_CASE.

/// Declares the `MessageDescription` static of a type and its `RosMessage` impl.
macro_rules! ros_message {
    ($ty:ident, $desc:ident, $name:literal, $text:expr, [$($field:expr),* $(,)?]) => {
        #[doc = concat!("The description of `", $name, "`.")]
        pub static $desc: $crate::description::MessageDescription =
            $crate::description::MessageDescription::new($name, $text, &[$($field),*]);

        impl $crate::RosMessage for $ty {
            const TYPE_NAME: &'static str = $name;
            fn description() -> &'static $crate::description::MessageDescription {
                &$desc
            }
        }
    };
}

pub mod builtin_interfaces;
pub mod geometry_msgs;
pub mod pourit_msgs;
pub mod sensor_msgs;
pub mod std_msgs;
pub mod tf2_msgs;
pub mod visualization_msgs;

use crate::description::MessageDescription;

/// The description of every message type of this crate (dependencies included).
pub fn all_descriptions() -> [&'static MessageDescription; 24] {
    use self::{builtin_interfaces as bi, geometry_msgs as gm, sensor_msgs as sm, std_msgs as st, visualization_msgs as vm};
    [
        &bi::TIME, &bi::DURATION, &st::HEADER, &st::COLOR_RGBA, &sm::IMAGE, &sm::COMPRESSED_IMAGE,
        &sm::REGION_OF_INTEREST, &sm::CAMERA_INFO, &gm::VECTOR3, &gm::POINT, &gm::QUATERNION, &gm::POSE,
        &gm::POSE_STAMPED, &gm::TRANSFORM, &gm::TRANSFORM_STAMPED, &gm::TWIST, &gm::TWIST_STAMPED,
        &gm::POINT_STAMPED, &tf2_msgs::TF_MESSAGE, &vm::UV_COORDINATE, &vm::MESH_FILE, &vm::MARKER,
        &vm::MARKER_ARRAY, &pourit_msgs::FEEDBACK,
    ]
}
