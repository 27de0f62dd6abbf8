//! `visualization_msgs`: RViz / Foxglove markers (ROS 2 Jazzy: with texture and mesh file).

use serde::{Deserialize, Serialize};

use super::builtin_interfaces::{Duration, DURATION};
use super::geometry_msgs::{Point, Pose, Vector3, POINT, POSE, VECTOR3};
use super::sensor_msgs::{CompressedImage, COMPRESSED_IMAGE};
use super::std_msgs::{ColorRGBA, Header, COLOR_RGBA, HEADER};
use crate::description::{BaseType as B, Field};

/// `visualization_msgs/msg/Marker`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Marker {
    pub header: Header,
    /// Namespace: with `id`, the marker's identity.
    pub ns: String,
    pub id: i32,
    /// The shape ([`Marker::ARROW`] ... [`Marker::ARROW_STRIP`]).
    pub r#type: i32,
    /// [`Marker::ADD`] (= [`Marker::MODIFY`]), [`Marker::DELETE`] or [`Marker::DELETEALL`].
    pub action: i32,
    pub pose: Pose,
    pub scale: Vector3,
    pub color: ColorRGBA,
    /// How long the marker lasts (0: forever).
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub points: Vec<Point>,
    pub colors: Vec<ColorRGBA>,
    pub texture_resource: String,
    pub texture: CompressedImage,
    pub uv_coordinates: Vec<UVCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    pub const ARROW: i32 = 0;
    pub const CUBE: i32 = 1;
    pub const SPHERE: i32 = 2;
    pub const CYLINDER: i32 = 3;
    pub const LINE_STRIP: i32 = 4;
    pub const LINE_LIST: i32 = 5;
    pub const CUBE_LIST: i32 = 6;
    pub const SPHERE_LIST: i32 = 7;
    pub const POINTS: i32 = 8;
    pub const TEXT_VIEW_FACING: i32 = 9;
    pub const MESH_RESOURCE: i32 = 10;
    pub const TRIANGLE_LIST: i32 = 11;
    pub const ARROW_STRIP: i32 = 12;
    pub const ADD: i32 = 0;
    pub const MODIFY: i32 = 0;
    pub const DELETE: i32 = 2;
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/msg/UVCoordinate`: a texture coordinate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct UVCoordinate {
    pub u: f32,
    pub v: f32,
}

/// `visualization_msgs/msg/MeshFile`: an embedded mesh (`filename` gives its format).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct MeshFile {
    pub filename: String,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

ros_message!(Marker, MARKER, "visualization_msgs/msg/Marker", include_str!("../../msg/visualization_msgs/Marker.msg"), [
    Field::one("header", B::Nested(&HEADER)),
    Field::one("ns", B::String),
    Field::one("id", B::Int32),
    Field::one("type", B::Int32),
    Field::one("action", B::Int32),
    Field::one("pose", B::Nested(&POSE)),
    Field::one("scale", B::Nested(&VECTOR3)),
    Field::one("color", B::Nested(&COLOR_RGBA)),
    Field::one("lifetime", B::Nested(&DURATION)),
    Field::one("frame_locked", B::Bool),
    Field::seq("points", B::Nested(&POINT)),
    Field::seq("colors", B::Nested(&COLOR_RGBA)),
    Field::one("texture_resource", B::String),
    Field::one("texture", B::Nested(&COMPRESSED_IMAGE)),
    Field::seq("uv_coordinates", B::Nested(&UV_COORDINATE)),
    Field::one("text", B::String),
    Field::one("mesh_resource", B::String),
    Field::one("mesh_file", B::Nested(&MESH_FILE)),
    Field::one("mesh_use_embedded_materials", B::Bool),
]);
ros_message!(UVCoordinate, UV_COORDINATE, "visualization_msgs/msg/UVCoordinate", include_str!("../../msg/visualization_msgs/UVCoordinate.msg"), [
    Field::one("u", B::Float32),
    Field::one("v", B::Float32),
]);
ros_message!(MeshFile, MESH_FILE, "visualization_msgs/msg/MeshFile", include_str!("../../msg/visualization_msgs/MeshFile.msg"), [
    Field::one("filename", B::String),
    Field::seq("data", B::Uint8),
]);
ros_message!(MarkerArray, MARKER_ARRAY, "visualization_msgs/msg/MarkerArray", include_str!("../../msg/visualization_msgs/MarkerArray.msg"), [
    Field::seq("markers", B::Nested(&MARKER)),
]);
