//! ROS 2 for pourit, as a pure library (no network, files, clock or threads). Everything
//! pourit knows of ROS 2 is here; the daemon's rmw_zenoh node is only the adapter that moves
//! samples, and pourit-session only writes rosbag2 files.
//!
//! - [`msg`]: the message types pourit publishes and reads (serde structs whose fields are the
//!   ROS 2 Jazzy `.msg` fields, in order), each a [`RosMessage`];
//! - [`cdr_codec`]: their CDR (XCDR1) encoding, as ROS 2 middlewares and rosbag2 carry it;
//! - [`description`] and [`type_hash`]: the field table of every type and the RIHS01 type hash
//!   (REP 2011) computed from it; [`RosMessage::ros2msg_schema`] gives the rosbag2 MCAP schema;
//! - [`rmw_zenoh`]: the key expressions, liveliness tokens and attachments of ROS 2's Zenoh
//!   middleware (`rmw_zenoh_cpp`);
//! - [`tf_buffer`]: a transform buffer as tf2 keeps one (a tree of frames, bounded history,
//!   interpolated lookups, tf2's named errors);
//! - [`section`]: robot.toml's `[ros2]` (topics, frames, node identity, QoS, tf waits);
//! - [`inputs`]: a robot cell's messages (CDR) into pourit's inputs, and back (for recording);
//! - [`cell`]: the robot cell: images wait in the tf buffer for the transforms of their frame,
//!   and [`cell::decode_record`] decodes any session record (own format or rosbag2);
//! - [`outputs`]: pourit's outputs as ROS 2 messages (cmd_vel, points, feedback, markers).

pub mod cdr_codec;
pub mod cell;
pub mod description;
pub mod inputs;
pub mod msg;
pub mod outputs;
pub mod rmw_zenoh;
pub mod section;
pub mod tf_buffer;
pub mod type_hash;

use serde::de::DeserializeOwned;
use serde::Serialize;

pub use cdr_codec::{decode, encode, CdrError};
pub use description::MessageDescription;

/// A ROS 2 message type: its name, its field table and what follows from them.
pub trait RosMessage: Serialize + DeserializeOwned {
    /// The ROS 2 type name, e.g. `"sensor_msgs/msg/Image"`.
    const TYPE_NAME: &'static str;

    /// The type's field table and `.msg` text (the single description the hash, the schema and
    /// the decoder's layout check are derived from).
    fn description() -> &'static MessageDescription;

    /// The RIHS01 type hash, `RIHS01_<64 hex digits>` (computed once, then cached).
    fn type_hash() -> &'static str {
        Self::description().type_hash()
    }

    /// The DDS type name, e.g. `"sensor_msgs::msg::dds_::Image_"` (rmw_zenoh's key expressions).
    fn dds_type_name() -> String {
        dds_type_name(Self::TYPE_NAME)
    }

    /// The rosbag2 MCAP schema of this type (encoding `ros2msg`): its `.msg` text followed by
    /// the text of every type it uses.
    fn ros2msg_schema() -> String {
        Self::description().ros2msg_schema()
    }
}

/// The DDS type name of a ROS 2 type name: `pkg/msg/Type` -> `pkg::msg::dds_::Type_` (the
/// name rosidl_typesupport_fastrtps / rmw_zenoh_cpp use on the wire). A name without the
/// `pkg/msg/Type` form is returned with its `/` replaced by `::` and no `dds_` part.
pub fn dds_type_name(type_name: &str) -> String {
    let parts: Vec<&str> = type_name.split('/').collect();
    match parts.as_slice() {
        [pkg, kind, name] => format!("{pkg}::{kind}::dds_::{name}_"),
        _ => type_name.replace('/', "::"),
    }
}
