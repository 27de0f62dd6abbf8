//! ROS 2 messages (CDR) into pourit's inputs, and pourit's inputs back into ROS 2 messages. The
//! one decoder for rosbag2 recordings (replay, info) and for rmw_zenoh samples (the daemon): the
//! topic names and frame names come from `[ros2]` ([`Ros2Section`]), the header stamps are the
//! capture stamps, exactly like the own format's. Every problem is an
//! typed [`Ros2Problem`]; on its way to the frame path it becomes an [`InputIssue::Ros2`] naming
//! the ROS topic ([`Ros2Problem::on`]).

use pourit_core::camera::{Distortion, Intrinsics};
use pourit_core::nalgebra::{Isometry3, Matrix3, Quaternion, Translation3};
use crate::msg::builtin_interfaces::Time;
use crate::msg::geometry_msgs::{Point, Pose, PoseStamped, Quaternion as RosQuaternion, Transform, TransformStamped, Vector3};
use crate::msg::sensor_msgs::{CameraInfo, CompressedImage, Image, RegionOfInterest};
use crate::msg::std_msgs::Header;
use crate::msg::tf2_msgs::TFMessage;
use crate::RosMessage;

use crate::section::{ImageKind, Ros2Section};
use pourit_session::inputs::{rotation_from_quaternion, ImageMsg, Input, InputIssue, RawLayout};

/// What is wrong with a ROS 2 input message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Ros2Problem {
    #[error("type {got:?}, expected {expected}")]
    WrongType { expected: &'static str, got: String },
    #[error("type hash {got:?}, expected {expected}")]
    WrongTypeHash { expected: String, got: String },
    #[error("message encoding {got:?}, expected cdr")]
    WrongEncoding { got: String },
    #[error("sample without the rmw_zenoh attachment (sequence number, source time, publisher gid)")]
    NoAttachment,
    #[error("attachment: {0}")]
    BadAttachment(String),
    #[error("message at log time {log_time} ns does not decode: {reason}")]
    Undecodable { log_time: u64, reason: String },
    #[error("{what} {got:?} is not supported ({supported})")]
    UnsupportedEncoding { what: &'static str, got: String, supported: &'static str },
    #[error("frame {got:?}, expected {want:?}")]
    WrongFrame { got: String, want: String },
    #[error("camera info: {0}")]
    BadCameraInfo(String),
    #[error("non-finite or degenerate pose at {stamp_ns} ns")]
    BadTransform { stamp_ns: u64 },
    #[error("header stamp {sec} s {nanosec} ns is not a time after 1970")]
    BadStamp { sec: i32, nanosec: u32 },
    /// A transform the frame at `at_ns` needs could not be looked up (tf2's words).
    #[error("{chain} at {at_ns} ns: {error}")]
    Tf { chain: String, at_ns: u64, error: crate::tf_buffer::TfError },
    /// A transform of /tf or /tf_static could not be stored.
    #[error("{error}")]
    TfRejected { error: crate::tf_buffer::TfError },
}

impl Ros2Problem {
    /// The frame path's issue for this problem on the ROS topic `topic`.
    pub fn on(self, topic: &str) -> InputIssue {
        InputIssue::Ros2 { topic: topic.to_string(), kind: self.kind(), reason: self.to_string() }
    }

    /// A short kind name for counting (every kind starts with `ros2_` or `tf_`).
    pub fn kind(&self) -> &'static str {
        match self {
            Ros2Problem::WrongType { .. } => "ros2_wrong_type",
            Ros2Problem::WrongTypeHash { .. } => "ros2_wrong_type_hash",
            Ros2Problem::WrongEncoding { .. } => "ros2_wrong_encoding",
            Ros2Problem::NoAttachment => "ros2_no_attachment",
            Ros2Problem::BadAttachment(_) => "ros2_bad_attachment",
            Ros2Problem::Undecodable { .. } => "ros2_undecodable",
            Ros2Problem::UnsupportedEncoding { .. } => "ros2_unsupported_encoding",
            Ros2Problem::WrongFrame { .. } => "ros2_wrong_frame",
            Ros2Problem::BadCameraInfo(_) => "ros2_bad_camera_info",
            Ros2Problem::BadTransform { .. } => "ros2_bad_transform",
            Ros2Problem::BadStamp { .. } => "ros2_bad_stamp",
            Ros2Problem::Tf { error, .. } | Ros2Problem::TfRejected { error } => error.kind(),
        }
    }
}

/// The ROS 2 inputs pourit reads, each on its `[ros2]` topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RosInput {
    Image,
    CompressedImage,
    CameraInfo,
    SourcePose,
    TargetPose,
    Tf,
    TfStatic,
}

impl RosInput {
    pub const ALL: [RosInput; 7] = [RosInput::Image, RosInput::CompressedImage, RosInput::CameraInfo, RosInput::SourcePose, RosInput::TargetPose, RosInput::Tf, RosInput::TfStatic];

    /// The ROS 2 type (`pkg/msg/Type`) the topic carries.
    pub fn type_name(self) -> &'static str {
        match self {
            RosInput::Image => Image::TYPE_NAME,
            RosInput::CompressedImage => CompressedImage::TYPE_NAME,
            RosInput::CameraInfo => CameraInfo::TYPE_NAME,
            RosInput::SourcePose | RosInput::TargetPose => PoseStamped::TYPE_NAME,
            RosInput::Tf | RosInput::TfStatic => TFMessage::TYPE_NAME,
        }
    }

    /// The RIHS01 hash of [`RosInput::type_name`].
    pub fn type_hash(self) -> &'static str {
        match self {
            RosInput::Image => Image::type_hash(),
            RosInput::CompressedImage => CompressedImage::type_hash(),
            RosInput::CameraInfo => CameraInfo::type_hash(),
            RosInput::SourcePose | RosInput::TargetPose => PoseStamped::type_hash(),
            RosInput::Tf | RosInput::TfStatic => TFMessage::type_hash(),
        }
    }

    /// The ros2msg schema text (the type and its dependencies) of a rosbag2 channel.
    pub fn definition(self) -> String {
        match self {
            RosInput::Image => Image::ros2msg_schema(),
            RosInput::CompressedImage => CompressedImage::ros2msg_schema(),
            RosInput::CameraInfo => CameraInfo::ros2msg_schema(),
            RosInput::SourcePose | RosInput::TargetPose => PoseStamped::ros2msg_schema(),
            RosInput::Tf | RosInput::TfStatic => TFMessage::ros2msg_schema(),
        }
    }

    /// Whether its QoS is transient-local (`/tf_static`: late joiners get the latched transforms).
    pub fn transient_local(self) -> bool {
        self == RosInput::TfStatic
    }
}

/// One thing a ROS message gives: an input as it is, a transform for the tf buffer, or a
/// container pose in a frame other than the camera's (resolved through the tf tree).
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    Input(Input),
    Transform { parent: String, child: String, stamp_ns: u64, parent_from_child: Isometry3<f64>, is_static: bool },
    /// A PoseStamped of the source (`role` SourcePose) or target container in `frame`.
    Pose { role: RosInput, frame: String, stamp_ns: u64, frame_from_container: Isometry3<f64> },
}

/// Raw image encodings the frame path takes (sensor_msgs/Image `encoding`).
pub const IMAGE_ENCODINGS: [&str; 6] = ["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1"];

/// `[ros2]`'s inputs: which topic is which input, and the frames they must be in (the default:
/// `[ros2]`'s defaults).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Ros2Inputs {
    section: Ros2Section,
}

/// A frame id without a leading '/' (tf2 strips it too).
fn frame(id: &str) -> &str {
    id.strip_prefix('/').unwrap_or(id)
}

/// A header stamp in ns since 1970 (`None`: before 1970 or not normalised).
pub fn nanos_from_time(t: &Time) -> Option<u64> {
    if t.sec < 0 || t.nanosec >= 1_000_000_000 {
        return None;
    }
    Some(t.sec as u64 * 1_000_000_000 + u64::from(t.nanosec))
}

/// ns since 1970 as a header stamp (saturating at the year 2038's i32 seconds).
pub fn time_from_nanos(ns: u64) -> Time {
    let sec = (ns / 1_000_000_000).min(i32::MAX as u64) as i32;
    Time { sec, nanosec: (ns % 1_000_000_000) as u32 }
}

/// A ROS pose as an isometry (`None`: non-finite, or a quaternion 1e-3 off unit norm).
pub fn isometry_from_pose(p: &Point, q: &RosQuaternion) -> Option<Isometry3<f64>> {
    if ![p.x, p.y, p.z, q.x, q.y, q.z, q.w].iter().all(|v| v.is_finite()) {
        return None;
    }
    let quat = Quaternion::new(q.w, q.x, q.y, q.z);
    if (quat.norm() - 1.0).abs() > 1e-3 {
        return None;
    }
    Some(Isometry3::from_parts(Translation3::new(p.x, p.y, p.z), rotation_from_quaternion(quat)))
}

impl Ros2Inputs {
    pub fn new(section: &Ros2Section) -> Self {
        Self { section: section.clone() }
    }

    pub fn section(&self) -> &Ros2Section {
        &self.section
    }

    /// The configured topic of each input (inputs with an empty topic are off).
    pub fn subscriptions(&self) -> Vec<(&str, RosInput)> {
        RosInput::ALL.into_iter().map(|r| (self.topic(r), r)).filter(|(t, _)| !t.is_empty()).collect()
    }

    /// The `[ros2]` topic of an input.
    pub fn topic(&self, role: RosInput) -> &str {
        let s = &self.section;
        match role {
            RosInput::Image => &s.image_topic,
            RosInput::CompressedImage => &s.compressed_image_topic,
            RosInput::CameraInfo => &s.camera_info_topic,
            RosInput::SourcePose => &s.source_pose_topic,
            RosInput::TargetPose => &s.target_pose_topic,
            RosInput::Tf => &s.tf_topic,
            RosInput::TfStatic => &s.tf_static_topic,
        }
    }

    /// The input a ROS topic is (`None`: a topic pourit does not read).
    pub fn role(&self, topic: &str) -> Option<RosInput> {
        RosInput::ALL.into_iter().find(|r| !topic.is_empty() && self.topic(*r) == topic)
    }

    /// Decodes one CDR message of `role` (`type_name`: the type its channel or key declares;
    /// `log_time`: the stamp of messages whose header stamp is zero). A TF message gives every
    /// transform it holds (for the tf buffer, [`crate::cell::Ros2Cell`]).
    pub fn decode(&self, role: RosInput, type_name: &str, data: &[u8], log_time: u64) -> Result<Vec<Decoded>, Ros2Problem> {
        if type_name != role.type_name() {
            return Err(Ros2Problem::WrongType { expected: role.type_name(), got: type_name.to_string() });
        }
        let undecodable = |e: &dyn std::fmt::Display| Ros2Problem::Undecodable { log_time, reason: e.to_string() };
        let stamp = |h: &Header| -> Result<u64, Ros2Problem> {
            match nanos_from_time(&h.stamp) {
                Some(0) => Ok(log_time),
                Some(ns) => Ok(ns),
                None => Err(Ros2Problem::BadStamp { sec: h.stamp.sec, nanosec: h.stamp.nanosec }),
            }
        };
        let s = &self.section;
        match role {
            RosInput::Image => {
                let m: Image = crate::decode(data).map_err(|e| undecodable(&e))?;
                if !IMAGE_ENCODINGS.contains(&m.encoding.as_str()) {
                    return Err(Ros2Problem::UnsupportedEncoding { what: "image encoding", got: m.encoding, supported: "rgb8, bgr8, rgba8, bgra8, mono8" });
                }
                let stamp_ns = stamp(&m.header)?;
                Ok(vec![Decoded::Input(Input::Image(ImageMsg { stamp_ns, format: m.encoding, data: m.data, raw: Some(RawLayout { width: m.width, height: m.height, step: m.step }) }))])
            }
            RosInput::CompressedImage => {
                let m: CompressedImage = crate::decode(data).map_err(|e| undecodable(&e))?;
                // image_transport writes "jpeg", "png" or "<encoding>; jpeg compressed <encoding>".
                let f = m.format.to_ascii_lowercase();
                let format = if f.contains("jpeg") || f.contains("jpg") {
                    "jpeg"
                } else if f.contains("png") {
                    "png"
                } else {
                    return Err(Ros2Problem::UnsupportedEncoding { what: "compressed format", got: m.format, supported: "jpeg, png" });
                };
                let stamp_ns = stamp(&m.header)?;
                Ok(vec![Decoded::Input(Input::Image(ImageMsg { stamp_ns, format: format.into(), data: m.data, raw: None }))])
            }
            RosInput::CameraInfo => {
                let m: CameraInfo = crate::decode(data).map_err(|e| undecodable(&e))?;
                let bad = |reason: String| Ros2Problem::BadCameraInfo(reason);
                if m.binning_x > 1 || m.binning_y > 1 || m.roi.width != 0 || m.roi.height != 0 {
                    return Err(bad("binning or a region of interest: pourit needs the full image's intrinsics".into()));
                }
                let (k, distortion) = match s.images {
                    ImageKind::Raw => {
                        // The raw image's lens: K and D (R and P describe rectification, which
                        // pourit does not do: it undistorts the pixels it lifts instead).
                        let distortion = Distortion::from_ros(&m.distortion_model, &m.d).map_err(|e| bad(e.to_string()))?;
                        (Matrix3::from_row_slice(&m.k), distortion)
                    }
                    ImageKind::Rectified => {
                        // P = [fx' 0 cx' Tx; 0 fy' cy' Ty; 0 0 1 0], row-major
                        let p = &m.p;
                        if p[0] <= 0.0 || p[5] <= 0.0 {
                            return Err(bad("rectified images, but P holds no intrinsics (an uncalibrated camera?)".into()));
                        }
                        if p[3] != 0.0 || p[7] != 0.0 || p[11] != 0.0 {
                            return Err(bad(format!("P's fourth column ({}, {}, {}) is not zero: a stereo pair's second camera, not one camera", p[3], p[7], p[11])));
                        }
                        (Matrix3::new(p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]), Distortion::None)
                    }
                };
                let intrinsics = Intrinsics::from_matrix(&k, m.width, m.height).map_err(|e| bad(e.to_string()))?.with_distortion(distortion);
                Ok(vec![Decoded::Input(Input::Calibration(intrinsics))])
            }
            RosInput::SourcePose | RosInput::TargetPose => {
                let m: PoseStamped = crate::decode(data).map_err(|e| undecodable(&e))?;
                let stamp_ns = stamp(&m.header)?;
                let pose = isometry_from_pose(&m.pose.position, &m.pose.orientation).ok_or(Ros2Problem::BadTransform { stamp_ns })?;
                let in_frame = frame(&m.header.frame_id);
                if in_frame.is_empty() {
                    return Err(Ros2Problem::WrongFrame { got: m.header.frame_id, want: format!("{} or a frame of the tf tree", s.camera_frame) });
                }
                if in_frame != s.camera_frame {
                    return Ok(vec![Decoded::Pose { role, frame: in_frame.to_string(), stamp_ns, frame_from_container: pose }]);
                }
                Ok(vec![Decoded::Input(if role == RosInput::SourcePose { Input::SourcePose { stamp_ns, camera_from_source: pose } } else { Input::TargetPose { stamp_ns, camera_from_target: pose } })])
            }
            RosInput::Tf | RosInput::TfStatic => {
                let m: TFMessage = crate::decode(data).map_err(|e| undecodable(&e))?;
                let mut out = Vec::with_capacity(m.transforms.len());
                for t in &m.transforms {
                    let stamp_ns = stamp(&t.header)?;
                    let tr = &t.transform.translation;
                    let p = isometry_from_pose(&Point { x: tr.x, y: tr.y, z: tr.z }, &t.transform.rotation).ok_or(Ros2Problem::BadTransform { stamp_ns })?;
                    out.push(Decoded::Transform { parent: frame(&t.header.frame_id).to_string(), child: frame(&t.child_frame_id).to_string(), stamp_ns, parent_from_child: p, is_static: role == RosInput::TfStatic });
                }
                Ok(out)
            }
        }
    }

    /// A pourit input as the ROS 2 message a ROS robot would publish for it: (input, CDR bytes)
    /// on its `[ros2]` topic. Ground truth and oracle masks have no ROS form (`None`), nor has a
    /// kind whose topic is off.
    pub fn message_from_input(&self, input: &Input) -> Option<(RosInput, Vec<u8>)> {
        let s = &self.section;
        let header = |stamp_ns: u64, frame_id: &str| Header { stamp: time_from_nanos(stamp_ns), frame_id: frame_id.to_string() };
        let pose = |p: &Isometry3<f64>| {
            let t = p.translation.vector;
            let q = p.rotation.quaternion();
            (Point { x: t.x, y: t.y, z: t.z }, RosQuaternion { x: q.i, y: q.j, z: q.k, w: q.w })
        };
        let (role, bytes) = match input {
            Input::Image(img) => match img.raw {
                Some(l) => (RosInput::Image, crate::encode(&Image { header: header(img.stamp_ns, &s.camera_frame), height: l.height, width: l.width, encoding: img.format.clone(), is_bigendian: 0, step: l.step, data: img.data.clone() })),
                None => (RosInput::CompressedImage, crate::encode(&CompressedImage { header: header(img.stamp_ns, &s.camera_frame), format: img.format.clone(), data: img.data.clone() })),
            },
            Input::Calibration(k) => (
                RosInput::CameraInfo,
                crate::encode(&CameraInfo {
                    header: header(0, &s.camera_frame),
                    height: k.height,
                    width: k.width,
                    distortion_model: match k.distortion.to_ros().0 { "" => "plumb_bob".into(), m => m.into() },
                    d: match k.distortion.to_ros() { ("", _) => vec![0.0; 5], (_, d) => d },
                    k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                    r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    p: [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
                    binning_x: 0,
                    binning_y: 0,
                    roi: RegionOfInterest::default(),
                }),
            ),
            Input::HandEye { stamp_ns, base_from_camera } => {
                let (p, q) = pose(base_from_camera);
                let t = TransformStamped { header: header(*stamp_ns, &s.base_frame), child_frame_id: s.camera_frame.clone(), transform: Transform { translation: Vector3 { x: p.x, y: p.y, z: p.z }, rotation: q } };
                (RosInput::TfStatic, crate::encode(&TFMessage { transforms: vec![t] }))
            }
            Input::SourcePose { stamp_ns, camera_from_source: c } | Input::TargetPose { stamp_ns, camera_from_target: c } => {
                let (position, orientation) = pose(c);
                let role = if matches!(input, Input::SourcePose { .. }) { RosInput::SourcePose } else { RosInput::TargetPose };
                (role, crate::encode(&PoseStamped { header: header(*stamp_ns, &s.camera_frame), pose: Pose { position, orientation } }))
            }
            Input::GroundTruth(_) | Input::OracleMask(_) => return None,
        };
        if self.topic(role).is_empty() {
            return None;
        }
        bytes.ok().map(|b| (role, b))
    }
}

/// An input decoded from ROS 2 in pourit's own format, as recordings and replay outputs keep
/// their inputs: the message on its format topic, and its schema when it is not the topic's own
/// (a raw image). `None` for inputs that come only in the own format (ground truth, oracle masks).
pub fn own_message_from_input(input: &Input, log_time: u64) -> Option<(pourit_session::writer::OutMessage, Option<pourit_session::topics::SchemaDef>)> {
    use pourit_session::outputs::{calibration, compressed_image, frame_transform};
    use pourit_session::topics::{self as t, Topic};
    use pourit_session::writer::{encode, OutMessage};
    let (topic, data, schema) = match input {
        Input::Image(img) => match img.raw {
            Some(l) => {
                let m = foxglove::schemas::RawImage { timestamp: t::timestamp(img.stamp_ns), frame_id: t::CAMERA_FRAME.into(), width: l.width, height: l.height, encoding: img.format.clone(), step: l.step, data: img.data.clone().into() };
                (Topic::Image, encode(&m), Some(t::raw_image_schema()))
            }
            None => (Topic::Image, encode(&compressed_image(img.stamp_ns, &img.format, img.data.clone())), None),
        },
        Input::Calibration(k) => (Topic::Calibration, encode(&calibration(log_time, k)), None),
        Input::HandEye { stamp_ns, base_from_camera } => (Topic::HandEye, encode(&frame_transform(*stamp_ns, t::BASE_FRAME, t::CAMERA_FRAME, base_from_camera)), None),
        Input::SourcePose { stamp_ns, camera_from_source } => (Topic::SourcePose, encode(&frame_transform(*stamp_ns, t::CAMERA_FRAME, t::SOURCE_FRAME, camera_from_source)), None),
        Input::TargetPose { stamp_ns, camera_from_target } => (Topic::TargetPose, encode(&frame_transform(*stamp_ns, t::CAMERA_FRAME, t::TARGET_FRAME, camera_from_target)), None),
        Input::GroundTruth(_) | Input::OracleMask(_) => return None,
    };
    Some((OutMessage { topic, log_time, data: data.ok()? }, schema))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pourit_core::nalgebra::Vector3 as NVector3;

    fn inputs() -> Vec<Input> {
        let pose = Isometry3::new(NVector3::new(0.1, -0.2, 0.5), NVector3::new(0.3, -0.1, 0.2));
        vec![
            Input::Image(ImageMsg { stamp_ns: 1_700_000_000_123_456_789, format: "bgr8".into(), data: (0..24).collect(), raw: Some(RawLayout { width: 2, height: 3, step: 8 }) }),
            Input::Image(ImageMsg { stamp_ns: 5, format: "jpeg".into(), data: vec![0xff, 0xd8, 1, 2], raw: None }),
            Input::Calibration(Intrinsics::new(600.0, 601.0, 239.5, 250.25, 480, 480).unwrap()),
            Input::HandEye { stamp_ns: 7, base_from_camera: pose },
            Input::SourcePose { stamp_ns: 8, camera_from_source: pose.inverse() },
            Input::TargetPose { stamp_ns: 9, camera_from_target: pose * pose },
        ]
    }

    #[test]
    fn every_input_goes_to_ros_and_back_unchanged() {
        let r = Ros2Inputs::default();
        for input in inputs() {
            let (role, cdr) = r.message_from_input(&input).unwrap();
            let back = r.decode(role, role.type_name(), &cdr, 0).unwrap();
            assert_eq!(back.len(), 1, "{input:?}");
            let back: Vec<Input> = back
                .into_iter()
                .map(|d| match d {
                    Decoded::Input(i) => i,
                    Decoded::Transform { parent, child, stamp_ns, parent_from_child, is_static } => {
                        assert_eq!((parent.as_str(), child.as_str(), is_static), ("base_link", "camera_optical_frame", true));
                        Input::HandEye { stamp_ns, base_from_camera: parent_from_child }
                    }
                    other => panic!("{other:?}"),
                })
                .collect();
            match (&input, &back[0]) {
                (Input::HandEye { base_from_camera: a, stamp_ns: s }, Input::HandEye { base_from_camera: b, stamp_ns: t })
                | (Input::SourcePose { camera_from_source: a, stamp_ns: s }, Input::SourcePose { camera_from_source: b, stamp_ns: t })
                | (Input::TargetPose { camera_from_target: a, stamp_ns: s }, Input::TargetPose { camera_from_target: b, stamp_ns: t }) => {
                    assert_eq!(s, t);
                    assert!((a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-12, "{input:?}");
                }
                (a, b) => assert_eq!(a, b),
            }
        }
    }

    #[test]
    fn tf_gives_every_transform_it_holds_without_the_leading_slash() {
        let r = Ros2Inputs::default();
        let iso = Isometry3::translation(1.0, 2.0, 3.0);
        let t = |parent: &str, child: &str| TransformStamped {
            header: Header { stamp: time_from_nanos(42), frame_id: parent.into() },
            child_frame_id: child.into(),
            transform: Transform { translation: Vector3 { x: 1.0, y: 2.0, z: 3.0 }, rotation: RosQuaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 } },
        };
        let msg = TFMessage { transforms: vec![t("odom", "base_link"), t("/camera_optical_frame", "pourit_source")] };
        let got = r.decode(RosInput::Tf, TFMessage::TYPE_NAME, &crate::encode(&msg).unwrap(), 0).unwrap();
        assert_eq!(got, vec![
            Decoded::Transform { parent: "odom".into(), child: "base_link".into(), stamp_ns: 42, parent_from_child: iso, is_static: false },
            Decoded::Transform { parent: "camera_optical_frame".into(), child: "pourit_source".into(), stamp_ns: 42, parent_from_child: iso, is_static: false },
        ]);
    }

    #[test]
    fn bad_messages_are_named_problems() {
        let r = Ros2Inputs::default();
        let problem = |role: RosInput, ty: &str, data: &[u8]| match r.decode(role, ty, data, 0) {
            Err(problem) => problem,
            other => panic!("{other:?}"),
        };
        assert!(matches!(problem(RosInput::Image, "std_msgs/msg/String", &[0, 1, 0, 0]), Ros2Problem::WrongType { .. }));
        let (_, img) = r.message_from_input(&inputs()[0]).unwrap();
        for cut in [0, 3, 4, 10, img.len() - 1] {
            assert!(matches!(problem(RosInput::Image, Image::TYPE_NAME, &img[..cut]), Ros2Problem::Undecodable { .. }), "cut at {cut}");
        }
        let yuv = Image { encoding: "yuv422".into(), ..Image::default() };
        assert!(matches!(problem(RosInput::Image, Image::TYPE_NAME, &crate::encode(&yuv).unwrap()), Ros2Problem::UnsupportedEncoding { .. }));
        let tiff = CompressedImage { format: "tiff".into(), ..CompressedImage::default() };
        assert!(matches!(problem(RosInput::CompressedImage, CompressedImage::TYPE_NAME, &crate::encode(&tiff).unwrap()), Ros2Problem::UnsupportedEncoding { .. }));
        let pose = PoseStamped { header: Header { stamp: time_from_nanos(1), frame_id: "".into() }, pose: Pose { orientation: RosQuaternion { w: 1.0, ..RosQuaternion::default() }, ..Pose::default() } };
        assert!(matches!(problem(RosInput::SourcePose, PoseStamped::TYPE_NAME, &crate::encode(&pose).unwrap()), Ros2Problem::WrongFrame { .. }));
        let mut zero_q = pose.clone();
        zero_q.header.frame_id = "camera_optical_frame".into();
        zero_q.pose.orientation.w = 0.0;
        assert!(matches!(problem(RosInput::TargetPose, PoseStamped::TYPE_NAME, &crate::encode(&zero_q).unwrap()), Ros2Problem::BadTransform { .. }));
        let mut before_1970 = pose.clone();
        before_1970.header.frame_id = "camera_optical_frame".into();
        before_1970.header.stamp.sec = -1;
        assert!(matches!(problem(RosInput::SourcePose, PoseStamped::TYPE_NAME, &crate::encode(&before_1970).unwrap()), Ros2Problem::BadStamp { .. }));
        let (_, info) = r.message_from_input(&inputs()[2]).unwrap();
        let mut unknown_lens: CameraInfo = crate::decode(&info).unwrap();
        unknown_lens.distortion_model = "kannala_brandt".into();
        unknown_lens.d[0] = 0.1;
        assert!(matches!(problem(RosInput::CameraInfo, CameraInfo::TYPE_NAME, &crate::encode(&unknown_lens).unwrap()), Ros2Problem::BadCameraInfo(_)));
    }

    /// A camera driver's CameraInfo for its rectified image: plumb_bob with non-zero D, K of the
    /// raw image, P the rectified intrinsics. With `images = "rectified"` the intrinsics are P's.
    #[test]
    fn a_rectified_image_takes_ps_intrinsics_and_ignores_the_raw_lens() {
        let section = Ros2Section { images: ImageKind::Rectified, ..Ros2Section::default() };
        let r = Ros2Inputs::new(&section);
        let info = CameraInfo {
            header: Header { stamp: time_from_nanos(0), frame_id: "camera_optical_frame".into() },
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".into(),
            d: vec![-0.28, 0.07, 0.0002, -0.0001, 0.0],
            k: [612.0, 0.0, 321.5, 0.0, 611.0, 238.5, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [590.25, 0.0, 318.75, 0.0, 0.0, 589.5, 241.25, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        };
        let got = r.decode(RosInput::CameraInfo, CameraInfo::TYPE_NAME, &crate::encode(&info).unwrap(), 0).unwrap();
        let [Decoded::Input(Input::Calibration(k))] = got.as_slice() else { panic!("{got:?}") };
        assert_eq!((k.fx, k.fy, k.cx, k.cy, k.width, k.height), (590.25, 589.5, 318.75, 241.25, 640, 480));
        // the same message on a raw image topic: K and the lens
        let got = Ros2Inputs::default().decode(RosInput::CameraInfo, CameraInfo::TYPE_NAME, &crate::encode(&info).unwrap(), 0).unwrap();
        let [Decoded::Input(Input::Calibration(raw))] = got.as_slice() else { panic!("{got:?}") };
        assert_eq!((raw.fx, raw.fy, raw.cx, raw.cy), (612.0, 611.0, 321.5, 238.5));
        assert_eq!(raw.distortion, Distortion::PlumbBob([-0.28, 0.07, 0.0002, -0.0001, 0.0]));
        // a stereo pair's right camera (Tx = -fx' * baseline) and an uncalibrated P are refused
        let mut right = info.clone();
        right.p[3] = -590.25 * 0.05;
        assert!(r.decode(RosInput::CameraInfo, CameraInfo::TYPE_NAME, &crate::encode(&right).unwrap(), 0).unwrap_err().to_string().contains("stereo"));
        let mut uncalibrated = info;
        uncalibrated.p = [0.0; 12];
        assert!(r.decode(RosInput::CameraInfo, CameraInfo::TYPE_NAME, &crate::encode(&uncalibrated).unwrap(), 0).unwrap_err().to_string().contains("no intrinsics"));
    }
}
