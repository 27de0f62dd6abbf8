//! `sensor_msgs`: camera images and calibration.

use serde::{Deserialize, Serialize};

use super::std_msgs::{Header, HEADER};
use crate::description::{BaseType as B, Field};

/// `sensor_msgs/msg/Image`: an uncompressed image (`data`: `height` rows of `step` bytes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    /// The pixel encoding (`rgb8`, `bgr8`, `mono8`, `16UC1`, ...).
    pub encoding: String,
    pub is_bigendian: u8,
    /// Row length in bytes.
    pub step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/CompressedImage`: `format` is e.g. `jpeg` or `png`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`: intrinsics `k` (row-major 3x3), rectification `r`, projection
/// `p` (3x4) and distortion `d` of `distortion_model`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

ros_message!(Image, IMAGE, "sensor_msgs/msg/Image", include_str!("../../msg/sensor_msgs/Image.msg"), [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("height", B::Uint32),
    Field::one("width", B::Uint32),
    Field::one("encoding", B::String),
    Field::one("is_bigendian", B::Uint8),
    Field::one("step", B::Uint32),
    Field::seq("data", B::Uint8),
]);
ros_message!(CompressedImage, COMPRESSED_IMAGE, "sensor_msgs/msg/CompressedImage", include_str!("../../msg/sensor_msgs/CompressedImage.msg"), [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("format", B::String),
    Field::seq("data", B::Uint8),
]);
ros_message!(RegionOfInterest, REGION_OF_INTEREST, "sensor_msgs/msg/RegionOfInterest", include_str!("../../msg/sensor_msgs/RegionOfInterest.msg"), [
    Field::one("x_offset", B::Uint32),
    Field::one("y_offset", B::Uint32),
    Field::one("height", B::Uint32),
    Field::one("width", B::Uint32),
    Field::one("do_rectify", B::Bool),
]);
ros_message!(CameraInfo, CAMERA_INFO, "sensor_msgs/msg/CameraInfo", include_str!("../../msg/sensor_msgs/CameraInfo.msg"), [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("height", B::Uint32),
    Field::one("width", B::Uint32),
    Field::one("distortion_model", B::String),
    Field::seq("d", B::Float64),
    Field::array("k", B::Float64, 9),
    Field::array("r", B::Float64, 9),
    Field::array("p", B::Float64, 12),
    Field::one("binning_x", B::Uint32),
    Field::one("binning_y", B::Uint32),
    Field::one("roi", B::Nested(&REGION_OF_INTEREST)),
]);
