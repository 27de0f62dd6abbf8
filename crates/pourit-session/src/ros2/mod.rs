//! ROS 2 in the session adapter (docs/ros2.md): `[ros2]` ([`section`]), ROS 2 inputs into
//! pourit's ([`inputs`]) through the tf tree ([`cell`]), pourit's outputs as ROS 2 messages ([`outputs`]) and rosbag2 MCAP
//! recordings ([`bag`]). The messages, their CDR and their type hashes are pourit-ros2's; the
//! rmw_zenoh transport is the daemon's.

pub mod bag;
pub mod cell;
pub mod inputs;
pub mod outputs;
pub mod section;

/// A rosbag2 MCAP channel's message encoding.
pub const CDR_ENCODING: &str = "cdr";
/// A rosbag2 MCAP schema's encoding (the .msg text of the type and its dependencies).
pub const ROS2MSG_ENCODING: &str = "ros2msg";
