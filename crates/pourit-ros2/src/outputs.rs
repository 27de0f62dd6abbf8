//! pourit's outputs as ROS 2 messages: the command as `geometry_msgs/msg/TwistStamped`, the
//! landing and lowest points as `geometry_msgs/msg/PointStamped`, the 3D scene as
//! `visualization_msgs/msg/MarkerArray` (rviz2) and the feedback as `pourit_msgs/msg/Feedback`.
//! They are translated from the product's own output messages ([`OutMessage`]), so the ROS 2
//! topics carry exactly what the own keys and files carry, for the daemon and replay alike.

use foxglove::schemas::{line_primitive, SceneUpdate};
use foxglove::Decode;
use crate::msg::builtin_interfaces::Duration;
use crate::msg::geometry_msgs::{Point, PointStamped, Pose, Quaternion, Twist, TwistStamped, Vector3};
use crate::msg::pourit_msgs::Feedback as RosFeedback;
use crate::msg::std_msgs::{ColorRGBA, Header};
use crate::msg::visualization_msgs::{Marker, MarkerArray};
use crate::RosMessage;

use crate::inputs::time_from_nanos;
use crate::section::Ros2Section;
use pourit_session::proto;
use pourit_session::topics::{self, Topic};
use pourit_session::writer::OutMessage;

/// The ROS 2 outputs, each on its `[ros2]` topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RosOutput {
    CmdVel,
    LandingPoint,
    LowestPoint,
    Markers,
    Feedback,
}

impl RosOutput {
    pub const ALL: [RosOutput; 5] = [RosOutput::CmdVel, RosOutput::LandingPoint, RosOutput::LowestPoint, RosOutput::Markers, RosOutput::Feedback];

    pub fn type_name(self) -> &'static str {
        match self {
            RosOutput::CmdVel => TwistStamped::TYPE_NAME,
            RosOutput::LandingPoint | RosOutput::LowestPoint => PointStamped::TYPE_NAME,
            RosOutput::Markers => MarkerArray::TYPE_NAME,
            RosOutput::Feedback => RosFeedback::TYPE_NAME,
        }
    }

    pub fn type_hash(self) -> &'static str {
        match self {
            RosOutput::CmdVel => TwistStamped::type_hash(),
            RosOutput::LandingPoint | RosOutput::LowestPoint => PointStamped::type_hash(),
            RosOutput::Markers => MarkerArray::type_hash(),
            RosOutput::Feedback => RosFeedback::type_hash(),
        }
    }

    pub fn definition(self) -> String {
        match self {
            RosOutput::CmdVel => TwistStamped::ros2msg_schema(),
            RosOutput::LandingPoint | RosOutput::LowestPoint => PointStamped::ros2msg_schema(),
            RosOutput::Markers => MarkerArray::ros2msg_schema(),
            RosOutput::Feedback => RosFeedback::ros2msg_schema(),
        }
    }
}

/// One ROS 2 message to publish or record: CDR bytes of `kind`'s type at `log_time`.
#[derive(Debug, Clone, PartialEq)]
pub struct RosMessageOut {
    pub kind: RosOutput,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// Why an own output could not be translated (a message pourit itself wrote does not decode:
/// a bug, reported rather than hidden).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{topic} at {log_time} ns as ROS 2: {reason}")]
pub struct TranslateError {
    pub topic: Topic,
    pub log_time: u64,
    pub reason: String,
}

/// `[ros2]`'s outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Outputs {
    section: Ros2Section,
}

fn point(p: Option<proto::Vector3>) -> Point {
    p.map_or(Point { x: f64::NAN, y: f64::NAN, z: f64::NAN }, |v| Point { x: v.x, y: v.y, z: v.z })
}

fn vector(p: Option<proto::Vector3>) -> Vector3 {
    p.map_or(Vector3 { x: f64::NAN, y: f64::NAN, z: f64::NAN }, |v| Vector3 { x: v.x, y: v.y, z: v.z })
}

fn small(v: i32) -> u8 {
    u8::try_from(v).unwrap_or(0)
}

fn skew(v: Option<u64>) -> i64 {
    v.map_or(-1, |n| i64::try_from(n).unwrap_or(i64::MAX))
}

/// `pourit.v1.Feedback` as `pourit_msgs/msg/Feedback` in `base_frame` (unknown values NaN / -1).
pub fn ros_feedback_from_own(f: &proto::Feedback, base_frame: &str) -> RosFeedback {
    let track = f.track.unwrap_or_default();
    RosFeedback {
        header: Header { stamp: time_from_nanos(f.stamp_ns), frame_id: base_frame.to_string() },
        valid: f.valid,
        invalid_reason: small(f.invalid_reason),
        liquid_probability: f.liquid_probability,
        mask_pixels: f.mask_pixels,
        lowest_point: point(f.lowest_point_base),
        landing_point: point(f.landing_point_base),
        landing_model: small(f.landing_model),
        mouth_center: point(f.mouth_center_base),
        offset: f.offset_base_xy.map_or(Vector3 { x: f64::NAN, y: f64::NAN, z: f64::NAN }, |o| Vector3 { x: o.x, y: o.y, z: 0.0 }),
        distance: f.distance_m.unwrap_or(f64::NAN),
        inside_mouth: f.inside_mouth.map_or(-1, i8::from),
        stream_length: f.stream_length_m,
        source_pose_skew_ns: skew(f.source_pose_skew_ns),
        target_pose_skew_ns: skew(f.target_pose_skew_ns),
        track_state: small(track.state),
        track_since_observation_ns: skew(track.since_observation_ns),
        track_landing_point: point(track.landing_base),
        track_lowest_point: point(track.lowest_base),
        track_landing_velocity: vector(track.landing_velocity_base),
        track_landing_variance: vector(track.landing_variance_m2),
        track_gated: track.gated,
        predicted_from: small(f.predicted_from),
    }
}

/// `pourit.v1.Command` as the velocity a ROS controller takes: linear x, y in `base_frame`
/// (zero while holding), no rotation.
pub fn twist_from_command(c: &proto::Command, base_frame: &str) -> TwistStamped {
    let v = c.velocity_base_xy.unwrap_or_default();
    let hold = c.mode != proto::CommandMode::Track as i32;
    let (x, y) = if hold { (0.0, 0.0) } else { (v.x, v.y) };
    TwistStamped { header: Header { stamp: time_from_nanos(c.stamp_ns), frame_id: base_frame.to_string() }, twist: Twist { linear: Vector3 { x, y, z: 0.0 }, angular: Vector3::default() } }
}

fn rgba(c: Option<foxglove::schemas::Color>) -> ColorRGBA {
    c.map_or(ColorRGBA { r: 1.0, g: 1.0, b: 1.0, a: 1.0 }, |c| ColorRGBA { r: c.r as f32, g: c.g as f32, b: c.b as f32, a: c.a as f32 })
}

fn pose(p: Option<foxglove::schemas::Pose>) -> Pose {
    let p = p.unwrap_or_default();
    let t = p.position.unwrap_or_default();
    let q = p.orientation.unwrap_or(foxglove::schemas::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 });
    Pose { position: Point { x: t.x, y: t.y, z: t.z }, orientation: Quaternion { x: q.x, y: q.y, z: q.z, w: q.w } }
}

impl Ros2Outputs {
    pub fn new(section: &Ros2Section) -> Self {
        Self { section: section.clone() }
    }

    /// The outputs of `[ros2]`'s defaults.
    pub fn default_section() -> Self {
        Self::new(&Ros2Section::default())
    }

    /// The `[ros2]` topic of an output (empty: off).
    pub fn topic(&self, kind: RosOutput) -> &str {
        let s = &self.section;
        match kind {
            RosOutput::CmdVel => &s.cmd_vel_topic,
            RosOutput::LandingPoint => &s.landing_point_topic,
            RosOutput::LowestPoint => &s.lowest_point_topic,
            RosOutput::Markers => &s.markers_topic,
            RosOutput::Feedback => &s.feedback_topic,
        }
    }

    /// The outputs whose topic is on.
    pub fn publications(&self) -> Vec<(&str, RosOutput)> {
        RosOutput::ALL.into_iter().map(|k| (self.topic(k), k)).filter(|(t, _)| !t.is_empty()).collect()
    }

    /// A pourit frame id in the ROS tree.
    fn frame(&self, own: &str) -> String {
        let s = &self.section;
        match own {
            topics::BASE_FRAME => s.base_frame.clone(),
            topics::CAMERA_FRAME => s.camera_frame.clone(),
            topics::SOURCE_FRAME => s.source_frame.clone(),
            topics::TARGET_FRAME => s.target_frame.clone(),
            other => other.to_string(),
        }
    }

    /// The ROS 2 messages of one own output message (none for pictures, loop events and inputs),
    /// each only when its topic is on.
    pub fn translate(&self, m: &OutMessage) -> Result<Vec<RosMessageOut>, TranslateError> {
        let err = |e: &dyn std::fmt::Display| TranslateError { topic: m.topic, log_time: m.log_time, reason: e.to_string() };
        let base = &self.section.base_frame;
        let mut out: Vec<(RosOutput, Result<Vec<u8>, crate::CdrError>)> = Vec::new();
        match m.topic {
            Topic::Command => {
                let c: proto::Command = prost::Message::decode(m.data.as_slice()).map_err(|e| err(&e))?;
                out.push((RosOutput::CmdVel, crate::encode(&twist_from_command(&c, base))));
            }
            Topic::Feedback => {
                let f: proto::Feedback = prost::Message::decode(m.data.as_slice()).map_err(|e| err(&e))?;
                let header = Header { stamp: time_from_nanos(f.stamp_ns), frame_id: base.clone() };
                if let Some(p) = f.landing_point_base {
                    out.push((RosOutput::LandingPoint, crate::encode(&PointStamped { header: header.clone(), point: point(Some(p)) })));
                }
                if let Some(p) = f.lowest_point_base {
                    out.push((RosOutput::LowestPoint, crate::encode(&PointStamped { header: header.clone(), point: point(Some(p)) })));
                }
                out.push((RosOutput::Feedback, crate::encode(&ros_feedback_from_own(&f, base))));
            }
            Topic::Scene => {
                let scene = SceneUpdate::decode(m.data.as_slice()).map_err(|e| err(&e))?;
                out.push((RosOutput::Markers, crate::encode(&self.markers_from_scene(&scene, m.log_time))));
            }
            _ => {}
        }
        out.into_iter()
            .filter(|(k, _)| !self.topic(*k).is_empty())
            .map(|(kind, data)| Ok(RosMessageOut { kind, log_time: m.log_time, data: data.map_err(|e| err(&e))? }))
            .collect()
    }

    /// The scene as rviz2 markers: a DELETEALL first (each frame replaces the last), then per
    /// entity (namespace = its id) its lines as LINE_STRIP / LINE_LIST, its spheres grouped by
    /// size as SPHERE_LIST, its texts as TEXT_VIEW_FACING.
    pub fn markers_from_scene(&self, scene: &SceneUpdate, stamp_ns: u64) -> MarkerArray {
        let mut markers = vec![Marker { action: Marker::DELETEALL, ..Marker::default() }];
        for e in &scene.entities {
            let header = Header { stamp: time_from_nanos(stamp_ns), frame_id: self.frame(&e.frame_id) };
            let mut id = 0;
            let mut add = |mut m: Marker| {
                m.header = header.clone();
                m.ns = e.id.clone();
                m.id = id;
                m.action = Marker::ADD;
                m.frame_locked = e.frame_locked;
                m.lifetime = Duration { sec: 0, nanosec: 0 };
                id += 1;
                markers.push(m);
            };
            for l in &e.lines {
                let mut points: Vec<Point> = l.points.iter().map(|p| Point { x: p.x, y: p.y, z: p.z }).collect();
                let kind = match line_primitive::Type::try_from(l.r#type) {
                    Ok(line_primitive::Type::LineList) => Marker::LINE_LIST,
                    Ok(line_primitive::Type::LineLoop) => {
                        if let Some(first) = points.first().cloned() {
                            points.push(first);
                        }
                        Marker::LINE_STRIP
                    }
                    _ => Marker::LINE_STRIP,
                };
                let mut p = pose(l.pose);
                if l.pose.is_none() {
                    p.orientation.w = 1.0;
                }
                add(Marker { r#type: kind, pose: p, scale: Vector3 { x: l.thickness, y: 0.0, z: 0.0 }, color: rgba(l.color), points, ..Marker::default() });
            }
            // Spheres of one size become one SPHERE_LIST (the lifted mask is hundreds of them).
            let mut sizes: Vec<(f64, f64, f64)> = Vec::new();
            for s in &e.spheres {
                let v = s.size.unwrap_or_default();
                if !sizes.contains(&(v.x, v.y, v.z)) {
                    sizes.push((v.x, v.y, v.z));
                }
            }
            for (x, y, z) in sizes {
                let group: Vec<_> = e.spheres.iter().filter(|s| s.size.is_some_and(|v| (v.x, v.y, v.z) == (x, y, z))).collect();
                let points = group.iter().map(|s| pose(s.pose).position).collect();
                let colors = group.iter().map(|s| rgba(s.color)).collect();
                let identity = Pose { position: Point::default(), orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 } };
                add(Marker { r#type: Marker::SPHERE_LIST, pose: identity, scale: Vector3 { x, y, z }, color: ColorRGBA { r: 1.0, g: 1.0, b: 1.0, a: 1.0 }, points, colors, ..Marker::default() });
            }
            for t in &e.texts {
                add(Marker { r#type: Marker::TEXT_VIEW_FACING, pose: pose(t.pose), scale: Vector3 { x: 0.0, y: 0.0, z: 0.02 }, color: rgba(t.color), text: t.text.clone(), ..Marker::default() });
            }
        }
        MarkerArray { markers }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::schemas::{LinePrimitive, Point3, SceneEntity, SpherePrimitive};

    #[test]
    fn commands_are_twists_in_the_base_frame_and_holds_are_zero() {
        let track = proto::Command { stamp_ns: 1_500_000_000, mode: proto::CommandMode::Track as i32, velocity_base_xy: Some(proto::Vector2 { x: 0.05, y: -0.02 }), ..Default::default() };
        let t = twist_from_command(&track, "base_link");
        assert_eq!((t.header.stamp.sec, t.header.stamp.nanosec, t.header.frame_id.as_str()), (1, 500_000_000, "base_link"));
        assert_eq!((t.twist.linear.x, t.twist.linear.y, t.twist.linear.z, t.twist.angular.z), (0.05, -0.02, 0.0, 0.0));
        let hold = proto::Command { mode: proto::CommandMode::Hold as i32, velocity_base_xy: Some(proto::Vector2 { x: 0.05, y: 0.01 }), ..track };
        assert_eq!((twist_from_command(&hold, "b").twist.linear.x, twist_from_command(&hold, "b").twist.linear.y), (0.0, 0.0));
    }

    #[test]
    fn feedback_marks_what_is_unknown_as_nan_and_minus_one() {
        let f = proto::Feedback { stamp_ns: 3, valid: false, invalid_reason: proto::InvalidReason::NoStream as i32, liquid_probability: 0.7, mask_pixels: 12, ..Default::default() };
        let r = ros_feedback_from_own(&f, "base_link");
        assert_eq!((r.invalid_reason, r.inside_mouth, r.source_pose_skew_ns, r.track_since_observation_ns), (RosFeedback::REASON_NO_STREAM, -1, -1, -1));
        assert!(r.landing_point.x.is_nan() && r.distance.is_nan() && r.track_landing_point.z.is_nan());
        let v = proto::Feedback { valid: true, landing_point_base: Some(proto::Vector3 { x: 0.1, y: 0.2, z: 0.3 }), distance_m: Some(0.01), inside_mouth: Some(true), source_pose_skew_ns: Some(5), ..f };
        let r = ros_feedback_from_own(&v, "base_link");
        assert_eq!((r.landing_point.x, r.landing_point.y, r.landing_point.z, r.distance, r.inside_mouth, r.source_pose_skew_ns), (0.1, 0.2, 0.3, 0.01, 1, 5));
    }

    #[test]
    fn the_scene_becomes_rviz_markers() {
        let out = Ros2Outputs::new(&Ros2Section::default());
        let p = |x: f64| Point3 { x, y: 0.0, z: 0.0 };
        let loop_ = LinePrimitive { r#type: line_primitive::Type::LineLoop as i32, points: vec![p(0.0), p(1.0), p(2.0)], thickness: 0.003, ..Default::default() };
        let sphere = |x: f64, d: f64| SpherePrimitive { pose: Some(foxglove::schemas::Pose { position: Some(foxglove::schemas::Vector3 { x, y: 0.0, z: 0.0 }), orientation: None }), size: Some(foxglove::schemas::Vector3 { x: d, y: d, z: d }), color: None };
        let entity = SceneEntity { frame_id: "base".into(), id: "pourit.stream".into(), lines: vec![loop_], spheres: vec![sphere(0.0, 0.003), sphere(1.0, 0.003), sphere(2.0, 0.012)], ..Default::default() };
        let target = SceneEntity { frame_id: "target".into(), id: "pourit.target".into(), frame_locked: true, ..Default::default() };
        let m = out.markers_from_scene(&SceneUpdate { deletions: vec![], entities: vec![entity, target] }, 2_000_000_000).markers;
        assert_eq!(m[0].action, Marker::DELETEALL);
        assert_eq!(m.len(), 4, "DELETEALL, the closed rim, two sphere sizes");
        assert_eq!((m[1].r#type, m[1].points.len(), m[1].header.frame_id.as_str(), m[1].ns.as_str(), m[1].id), (Marker::LINE_STRIP, 4, "base_link", "pourit.stream", 0));
        assert_eq!(m[1].points[3], m[1].points[0]);
        assert_eq!((m[2].r#type, m[2].points.len(), m[2].scale.x), (Marker::SPHERE_LIST, 2, 0.003));
        assert_eq!((m[3].points.len(), m[3].scale.x, m[3].id), (1, 0.012, 2));
        assert!(m[1..].iter().all(|k| k.header.stamp.sec == 2 && k.action == Marker::ADD));
    }
}
