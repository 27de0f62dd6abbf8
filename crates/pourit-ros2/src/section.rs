//! robot.toml's `[ros2]`: ROS 2 topic names, frame names, the node's identity and QoS. Replay
//! reads rosbag2 recordings with its topic mapping whether or not `enabled` is set; the daemon
//! speaks ROS 2 (rmw_zenoh) only when `enabled = true`.

use serde::{Deserialize, Serialize};

pub use pourit_config::KeyError;
use pourit_config::Section;

/// QoS reliability of the daemon's ROS 2 publishers and subscriptions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    Reliable,
    BestEffort,
}

/// What the image topics carry, which decides the camera model taken from CameraInfo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageKind {
    /// The driver's raw image (`image_raw`): CameraInfo's K and its lens (`distortion_model`
    /// plumb_bob, rational_polynomial or equidistant, and D). The model sees the raw image;
    /// every lifted pixel is undistorted, every projected point distorted.
    Raw,
    /// A rectified image (`image_rect`, image_proc's output): CameraInfo's P gives the rectified
    /// intrinsics (fx', fy', cx', cy'); D and K describe the raw image and are not used.
    Rectified,
}

/// `[ros2]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Section {
    /// The daemon subscribes and publishes ROS 2 topics over rmw_zenoh (beside its own keys).
    /// Default false.
    pub enabled: bool,
    /// ROS_DOMAIN_ID: the first chunk of every rmw_zenoh key. 0..=232. Default 0.
    pub domain_id: u32,
    /// The node's namespace ("/" or "/a/b"). Default "/".
    pub namespace: String,
    /// The node's name. Default "pourit".
    pub node_name: String,

    /// `sensor_msgs/msg/Image` input (rgb8, bgr8, rgba8, bgra8, mono8). Empty: not read.
    pub image_topic: String,
    /// `sensor_msgs/msg/CompressedImage` input (jpeg, png). Empty: not read.
    pub compressed_image_topic: String,
    /// `sensor_msgs/msg/CameraInfo` input (the intrinsics as `images` says, width, height).
    pub camera_info_topic: String,
    /// What `image_topic` / `compressed_image_topic` carry: "raw" (CameraInfo's K and D) or
    /// "rectified" (CameraInfo's P, no distortion). Default "raw".
    pub images: ImageKind,
    /// `geometry_msgs/msg/PoseStamped` of the source container in `camera_frame` or in any frame
    /// of the tf tree (then carried into `camera_frame` at its stamp).
    pub source_pose_topic: String,
    /// `geometry_msgs/msg/PoseStamped` of the target container (as `source_pose_topic`).
    pub target_pose_topic: String,
    /// `tf2_msgs/msg/TFMessage`, dynamic transforms (any publishers, many per message): the tf
    /// buffer the hand-eye and the container chains are looked up in.
    pub tf_topic: String,
    /// `tf2_msgs/msg/TFMessage`, static transforms (transient-local): the same buffer, valid at
    /// any time.
    pub tf_static_topic: String,

    /// The robot's base frame: the hand-eye is `base_frame <- camera_frame` in the tf tree (any
    /// chain), the frame of every output.
    pub base_frame: String,
    /// The camera's optical frame (x right, y down, z forward): the images' and the poses' frame.
    pub camera_frame: String,
    /// The source container's frame in the tf tree (any depth: looked up as `camera_frame <-
    /// source_frame` at each image's stamp).
    pub source_frame: String,
    /// The target container's frame in the tf tree (looked up as `camera_frame <- target_frame`).
    pub target_frame: String,

    /// How much history the tf buffer keeps per dynamic edge (ms). 100..=600000. Default
    /// 10000 (tf2's).
    pub tf_cache_ms: u64,
    /// How far a lookup may reach past an edge's newest (or before its oldest) sample, using
    /// that sample as it is (ms). 0..=1000. Default 0 (tf2 allows none).
    pub tf_max_extrapolation_ms: u64,
    /// How long an image may wait for a transform its stamp needs that has not arrived yet
    /// (the arm's driver publishes after the camera), as tf2's message filter waits (ms).
    /// 0..=1000. Default 50 (a 100 Hz driver's two periods and its latency).
    pub tf_wait_ms: u64,
    /// How many images may wait at once; the oldest goes out when one more comes. 1..=100.
    /// Default 8.
    pub tf_wait_max_frames: u32,

    /// `geometry_msgs/msg/TwistStamped` velocity command (base frame; zero while holding).
    pub cmd_vel_topic: String,
    /// `geometry_msgs/msg/PointStamped`: the landing point of the stream (valid frames).
    pub landing_point_topic: String,
    /// `geometry_msgs/msg/PointStamped`: the stream's lowest lifted point.
    pub lowest_point_topic: String,
    /// `visualization_msgs/msg/MarkerArray`: stream, landing point, mouth, track (rviz2).
    pub markers_topic: String,
    /// `pourit_msgs/msg/Feedback` (ros2/pourit_msgs): the full feedback of every frame.
    pub feedback_topic: String,

    /// QoS reliability of every publisher and subscription. Default "reliable".
    pub reliability: Reliability,
    /// QoS history depth (KEEP_LAST). 1..=1000. Default 10.
    pub depth: u32,
}

impl Default for Ros2Section {
    fn default() -> Self {
        Self {
            enabled: false,
            domain_id: 0,
            namespace: "/".into(),
            node_name: "pourit".into(),
            image_topic: "/camera/image_raw".into(),
            compressed_image_topic: "/camera/image_raw/compressed".into(),
            camera_info_topic: "/camera/camera_info".into(),
            images: ImageKind::Raw,
            source_pose_topic: "/pourit/source_pose".into(),
            target_pose_topic: "/pourit/target_pose".into(),
            tf_topic: "/tf".into(),
            tf_static_topic: "/tf_static".into(),
            base_frame: "base_link".into(),
            camera_frame: "camera_optical_frame".into(),
            source_frame: "pourit_source".into(),
            target_frame: "pourit_target".into(),
            tf_cache_ms: 10_000,
            tf_max_extrapolation_ms: 0,
            tf_wait_ms: 50,
            tf_wait_max_frames: 8,
            cmd_vel_topic: "/pourit/cmd_vel".into(),
            landing_point_topic: "/pourit/landing_point".into(),
            lowest_point_topic: "/pourit/lowest_point".into(),
            markers_topic: "/pourit/markers".into(),
            feedback_topic: "/pourit/feedback".into(),
            reliability: Reliability::Reliable,
            depth: 10,
        }
    }
}

/// A ROS 2 name: non-empty tokens of `[A-Za-z0-9_]` (not starting with a digit) separated by
/// single '/', absolute (leading '/') when `absolute`.
fn check_name(key: &'static str, value: &str, absolute: bool) -> Result<(), KeyError> {
    let bad = |reason: &str| Err(KeyError::value(format!("ros2.{key}"), format!("{value:?}"), reason));
    let body = match value.strip_prefix('/') {
        Some(b) => b,
        None if absolute => return bad("must start with '/'"),
        None => value,
    };
    if body.is_empty() {
        return if absolute && key == "namespace" { Ok(()) } else { bad("must not be empty") };
    }
    for token in body.split('/') {
        if token.is_empty() {
            return bad("must have no empty token ('//' or a trailing '/')");
        }
        if token.starts_with(|c: char| c.is_ascii_digit()) {
            return bad("must have no token starting with a digit");
        }
        if !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return bad("may hold only letters, digits, '_' and '/'");
        }
    }
    Ok(())
}

impl Section for Ros2Section {
    const NAME: &'static str = "ros2";

    /// Checks every value; the error names its key.
    fn validate(&self) -> Result<(), KeyError> {
        if self.domain_id > 232 {
            return Err(KeyError::value("ros2.domain_id", self.domain_id, "must be in 0..=232 (the ROS 2 domains)"));
        }
        for (key, v, range) in [("tf_cache_ms", self.tf_cache_ms, 100..=600_000), ("tf_max_extrapolation_ms", self.tf_max_extrapolation_ms, 0..=1000), ("tf_wait_ms", self.tf_wait_ms, 0..=1000), ("tf_wait_max_frames", u64::from(self.tf_wait_max_frames), 1..=100)] {
            if !range.contains(&v) {
                return Err(KeyError::value(format!("ros2.{key}"), v, format!("must be in {}..={}", range.start(), range.end())));
            }
        }
        if !(1..=1000).contains(&self.depth) {
            return Err(KeyError::value("ros2.depth", self.depth, "must be in 1..=1000"));
        }
        check_name("namespace", &self.namespace, true)?;
        check_name("node_name", &self.node_name, false)?;
        if self.node_name.contains('/') {
            return Err(KeyError::new("ros2.node_name", format!("{:?} must be one token (no '/')", self.node_name)));
        }
        let mut seen: Vec<(&str, &str)> = Vec::new();
        for (key, topic) in self.topics() {
            if topic.is_empty() {
                continue;
            }
            check_name(key, topic, true)?;
            if let Some((other, _)) = seen.iter().find(|(_, t)| *t == topic) {
                return Err(KeyError::new(format!("ros2.{key}"), format!("{topic:?} is also ros2.{other}")));
            }
            seen.push((key, topic));
        }
        for (key, frame) in [("base_frame", &self.base_frame), ("camera_frame", &self.camera_frame), ("source_frame", &self.source_frame), ("target_frame", &self.target_frame)] {
            if frame.is_empty() || frame.chars().any(|c| c.is_whitespace()) {
                return Err(KeyError::new(format!("ros2.{key}"), format!("{frame:?} must be a non-empty frame id without spaces")));
            }
        }
        if self.base_frame == self.camera_frame {
            return Err(KeyError::new("ros2.camera_frame", format!("{:?} is also ros2.base_frame", self.camera_frame)));
        }
        Ok(())
    }
}

impl Ros2Section {
    /// The topic keys with their values (inputs, then outputs).
    pub fn topics(&self) -> [(&'static str, &str); 12] {
        [
            ("image_topic", &self.image_topic),
            ("compressed_image_topic", &self.compressed_image_topic),
            ("camera_info_topic", &self.camera_info_topic),
            ("source_pose_topic", &self.source_pose_topic),
            ("target_pose_topic", &self.target_pose_topic),
            ("tf_topic", &self.tf_topic),
            ("tf_static_topic", &self.tf_static_topic),
            ("cmd_vel_topic", &self.cmd_vel_topic),
            ("landing_point_topic", &self.landing_point_topic),
            ("lowest_point_topic", &self.lowest_point_topic),
            ("markers_topic", &self.markers_topic),
            ("feedback_topic", &self.feedback_topic),
        ]
    }

}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_ros_conventions_and_valid() {
        let s = Ros2Section::default();
        s.validate().unwrap();
        assert!(!s.enabled);
        assert_eq!((s.image_topic.as_str(), s.cmd_vel_topic.as_str(), s.tf_static_topic.as_str()), ("/camera/image_raw", "/pourit/cmd_vel", "/tf_static"));
        assert_eq!(toml::from_str::<Ros2Section>("").unwrap(), s);
    }

    #[test]
    fn bad_values_name_their_key() {
        for (text, key) in [
            ("domain_id = 233", "ros2.domain_id"),
            ("depth = 0", "ros2.depth"),
            ("tf_cache_ms = 50", "ros2.tf_cache_ms"),
            ("tf_wait_ms = 5000", "ros2.tf_wait_ms"),
            ("tf_wait_max_frames = 0", "ros2.tf_wait_max_frames"),
            ("tf_max_extrapolation_ms = 2000", "ros2.tf_max_extrapolation_ms"),
            ("namespace = \"robots\"", "ros2.namespace"),
            ("namespace = \"/a//b\"", "ros2.namespace"),
            ("node_name = \"a/b\"", "ros2.node_name"),
            ("node_name = \"2x\"", "ros2.node_name"),
            ("image_topic = \"camera/image\"", "ros2.image_topic"),
            ("cmd_vel_topic = \"/camera/image_raw\"", "ros2.cmd_vel_topic"),
            ("feedback_topic = \"/pourit/feed back\"", "ros2.feedback_topic"),
            ("camera_frame = \"\"", "ros2.camera_frame"),
            ("camera_frame = \"base_link\"", "ros2.camera_frame"),
        ] {
            let s: Ros2Section = toml::from_str(text).unwrap();
            let e = s.validate().unwrap_err().to_string();
            assert!(e.starts_with(&format!("config key `{key}`: ")), "{text}: {e}");
        }
        assert!(toml::from_str::<Ros2Section>("reliability = \"sometimes\"").is_err());
        assert!(toml::from_str::<Ros2Section>("images = \"undistorted\"").unwrap_err().to_string().contains("rectified"));
        assert!(toml::from_str::<Ros2Section>("image = \"/x\"").unwrap_err().to_string().contains("image"));
        let off: Ros2Section = toml::from_str("compressed_image_topic = \"\"\nnamespace = \"/cell_2\"\nreliability = \"best_effort\"").unwrap();
        off.validate().unwrap();
        assert_eq!(off.reliability, Reliability::BestEffort);
    }
}
