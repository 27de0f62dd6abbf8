//! `std_msgs`: the header and colours.

use serde::{Deserialize, Serialize};

use super::builtin_interfaces::{Time, TIME};
use crate::description::{BaseType as B, Field};

/// `std_msgs/msg/Header`: the stamp and coordinate frame of the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `std_msgs/msg/ColorRGBA`: each channel in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct ColorRGBA {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

ros_message!(Header, HEADER, "std_msgs/msg/Header", include_str!("../../msg/std_msgs/Header.msg"), [
    Field::one("stamp", B::Nested(&TIME)),
    Field::one("frame_id", B::String),
]);
ros_message!(ColorRGBA, COLOR_RGBA, "std_msgs/msg/ColorRGBA", include_str!("../../msg/std_msgs/ColorRGBA.msg"), [
    Field::one("r", B::Float32),
    Field::one("g", B::Float32),
    Field::one("b", B::Float32),
    Field::one("a", B::Float32),
]);
