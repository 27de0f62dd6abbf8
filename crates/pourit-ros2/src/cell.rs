//! A ROS 2 robot cell's messages into pourit's inputs, through a tf buffer as tf2 keeps one.
//!
//! `/tf` and `/tf_static` feed one [`TfBuffer`] (any publishers, any tree). Each image waits
//! here until the transforms its frame needs are there at its stamp, as tf2's message filter
//! waits: the hand-eye `base_frame <- camera_frame` and the containers `camera_frame <-
//! source_frame / target_frame`, looked up at the image's header stamp (static edges at any time,
//! dynamic ones interpolated). A chain is looked up when both of its frames are in the tree; one
//! that needs data not arrived yet (extrapolation into the future: the arm's driver publishes
//! after the camera) or a link not published yet (frames not connected: a detector's first
//! transform) holds the image up to `[ros2] tf_wait_ms`, measured on the clock the caller
//! passes (the daemon's, or a bag's log times), and at most `tf_wait_max_frames` images wait.
//! Then the image goes out with the transforms that resolved, and each one that did not is an
//! issue named as tf2 names it. A PoseStamped in a frame other than the camera's waits the same
//! way for `camera_frame <- its frame` at its stamp.
//!
//! What comes out are pourit's own inputs (the resolved poses stamped with the image's stamp,
//! then the image), so a daemon's recording holds what its loop received and replays to the same
//! bytes without the tree. Pure: no clock, no I/O.

use std::collections::VecDeque;

use pourit_core::nalgebra::Isometry3;
use crate::tf_buffer::{TfBuffer, TfConfig, TfError};

use crate::inputs::{Decoded, Ros2Inputs, Ros2Problem, RosInput};
use crate::section::Ros2Section;
use pourit_session::inputs::{rotation_from_quaternion, ImageMsg, Input, InputIssue};
use pourit_session::reader::{decode_own_record, RawMessage};
use pourit_session::rosbag2::CDR_ENCODING;

/// What one call gives, in order: inputs for the frame loop, and the problems found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Released {
    pub inputs: Vec<Input>,
    pub issues: Vec<InputIssue>,
}

impl Released {
    fn append(&mut self, other: Released) {
        self.inputs.extend(other.inputs);
        self.issues.extend(other.issues);
    }
}

#[derive(Debug, Clone)]
enum Waiting {
    Image(ImageMsg),
    Pose { role: RosInput, frame: String, stamp_ns: u64, frame_from_container: Isometry3<f64> },
}

#[derive(Debug, Clone)]
struct Pending {
    item: Waiting,
    since_ns: u64,
}

/// A pose as the own format carries it back: its rotation as decoding takes it
/// ([`rotation_from_quaternion`]: a composed rotation, unit to a few ulps, as it is), so that the
/// recording of what the loop received decodes to the same bits (record == replay).
fn canonical(p: Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(p.translation, rotation_from_quaternion(*p.rotation.quaternion()))
}

/// One lookup of [`Ros2Cell::resolve`].
type Lookup = (Option<Chain>, String, Result<Isometry3<f64>, TfError>);

/// The chains an image needs (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chain {
    HandEye,
    Source,
    Target,
}

impl Chain {
    pub const ALL: [Chain; 3] = [Chain::HandEye, Chain::Source, Chain::Target];

    pub fn name(self) -> &'static str {
        match self {
            Chain::HandEye => "hand-eye",
            Chain::Source => "source container",
            Chain::Target => "target container",
        }
    }
}

/// The tf buffer and the images waiting for it.
#[derive(Debug, Clone)]
pub struct Ros2Cell {
    inputs: Ros2Inputs,
    tf: TfBuffer,
    pending: VecDeque<Pending>,
    last_hand_eye: Option<Isometry3<f64>>,
    wait_ns: u64,
    max_waiting: usize,
}

impl Default for Ros2Cell {
    fn default() -> Self {
        Self::new(&Ros2Section::default())
    }
}

impl Ros2Cell {
    pub fn new(section: &Ros2Section) -> Self {
        let ms = 1_000_000;
        Self {
            inputs: Ros2Inputs::new(section),
            tf: TfBuffer::new(TfConfig { cache_ns: section.tf_cache_ms * ms, max_extrapolation_ns: section.tf_max_extrapolation_ms * ms }),
            pending: VecDeque::new(),
            last_hand_eye: None,
            wait_ns: section.tf_wait_ms * ms,
            max_waiting: section.tf_wait_max_frames as usize,
        }
    }

    pub fn inputs(&self) -> &Ros2Inputs {
        &self.inputs
    }

    pub fn tf(&self) -> &TfBuffer {
        &self.tf
    }

    /// How many images and poses wait for transforms.
    pub fn waiting(&self) -> usize {
        self.pending.len()
    }

    /// The (target, source) frames of a chain.
    pub fn frames(&self, chain: Chain) -> (&str, &str) {
        let s = self.inputs.section();
        match chain {
            Chain::HandEye => (&s.base_frame, &s.camera_frame),
            Chain::Source => (&s.camera_frame, &s.source_frame),
            Chain::Target => (&s.camera_frame, &s.target_frame),
        }
    }

    /// Whether the tree holds both frames of a chain (else the chain comes another way: robot.toml,
    /// a PoseStamped topic, or not at all).
    pub fn in_tree(&self, chain: Chain) -> bool {
        let (a, b) = self.frames(chain);
        self.tf.has_frame(a) && self.tf.has_frame(b)
    }

    /// One ROS message of `role` arriving at `now_ns` (the caller's clock: the daemon's, or a
    /// bag's log time). Returns what is ready, in order.
    pub fn message(&mut self, role: RosInput, type_name: &str, data: &[u8], log_time: u64, now_ns: u64) -> Released {
        let mut out = Released::default();
        match self.inputs.decode(role, type_name, data, log_time) {
            Err(problem) => out.issues.push(self.issue(role, problem)),
            Ok(decoded) => {
                for d in decoded {
                    match d {
                        Decoded::Input(Input::Image(img)) => self.pending.push_back(Pending { item: Waiting::Image(img), since_ns: now_ns }),
                        Decoded::Input(other) => out.inputs.push(other),
                        Decoded::Transform { parent, child, stamp_ns, parent_from_child, is_static } => {
                            if let Err(error) = self.tf.set_transform(&parent, &child, stamp_ns, parent_from_child, is_static) {
                                out.issues.push(self.issue(role, Ros2Problem::TfRejected { error }));
                            }
                        }
                        Decoded::Pose { role, frame, stamp_ns, frame_from_container } => {
                            self.pending.push_back(Pending { item: Waiting::Pose { role, frame, stamp_ns, frame_from_container }, since_ns: now_ns })
                        }
                    }
                }
            }
        }
        out.append(self.release(now_ns, false));
        out
    }

    /// Releases what has waited its time by `now_ns` (the daemon calls it between messages).
    pub fn expire(&mut self, now_ns: u64) -> Released {
        self.release(now_ns, false)
    }

    /// Releases everything still waiting (the end of a recording).
    pub fn finish(&mut self) -> Released {
        self.release(u64::MAX, true)
    }

    fn issue(&self, role: RosInput, problem: Ros2Problem) -> InputIssue {
        problem.on(self.inputs.topic(role))
    }

    fn release(&mut self, now_ns: u64, all: bool) -> Released {
        let mut out = Released::default();
        while let Some(front) = self.pending.front() {
            let over = all || now_ns.saturating_sub(front.since_ns) >= self.wait_ns || self.pending.len() > self.max_waiting;
            let resolved = self.resolve(&front.item);
            // as tf2's message filter: wait while a transform may still come (data not arrived
            // yet, or a link of the chain not published yet)
            let waits = resolved.iter().any(|(_, _, r)| matches!(r, Err(TfError::ExtrapolationFuture { .. } | TfError::NotConnected { .. })));
            if waits && !over {
                break;
            }
            let Some(p) = self.pending.pop_front() else { break };
            out.append(self.emit(p.item, resolved));
        }
        out
    }

    /// The lookups an item needs: (the image's chain, or None for a pose's; what was looked up;
    /// the result).
    fn resolve(&self, item: &Waiting) -> Vec<Lookup> {
        match item {
            Waiting::Image(img) => Chain::ALL
                .into_iter()
                .filter(|c| self.in_tree(*c))
                .map(|c| {
                    let (a, b) = self.frames(c);
                    (Some(c), format!("{} {a} <- {b}", c.name()), self.tf.lookup(a, b, Some(img.stamp_ns)))
                })
                .collect(),
            Waiting::Pose { frame, stamp_ns, .. } => {
                let camera = &self.inputs.section().camera_frame;
                vec![(None, format!("pose {camera} <- {frame}"), self.tf.lookup(camera, frame, Some(*stamp_ns)))]
            }
        }
    }

    fn emit(&mut self, item: Waiting, resolved: Vec<Lookup>) -> Released {
        let mut out = Released::default();
        let (at_ns, issue_role) = match &item {
            Waiting::Image(img) => (img.stamp_ns, RosInput::Tf),
            Waiting::Pose { stamp_ns, role, .. } => (*stamp_ns, *role),
        };
        let mut ok = Vec::new();
        for (chain, what, r) in resolved {
            match r {
                Ok(p) => ok.push((chain, canonical(p))),
                Err(error) => out.issues.push(self.issue(issue_role, Ros2Problem::Tf { chain: what, at_ns, error })),
            }
        }
        match item {
            Waiting::Image(img) => {
                let stamp_ns = img.stamp_ns;
                for (chain, p) in ok {
                    match chain {
                        Some(Chain::HandEye) if self.last_hand_eye != Some(p) => {
                            self.last_hand_eye = Some(p);
                            // a static chain keeps its calibration's stamp, a dynamic one the image's
                            let (a, b) = self.frames(Chain::HandEye);
                            let at = self.tf.static_stamp(a, b).ok().flatten().unwrap_or(stamp_ns);
                            out.inputs.push(Input::HandEye { stamp_ns: at, base_from_camera: p });
                        }
                        Some(Chain::Source) => out.inputs.push(Input::SourcePose { stamp_ns, camera_from_source: p }),
                        Some(Chain::Target) => out.inputs.push(Input::TargetPose { stamp_ns, camera_from_target: p }),
                        Some(Chain::HandEye) | None => {}
                    }
                }
                out.inputs.push(Input::Image(img));
            }
            Waiting::Pose { role, stamp_ns, frame_from_container, .. } => {
                if let Some((_, camera_from_frame)) = ok.first() {
                    let c = canonical(camera_from_frame * frame_from_container);
                    out.inputs.push(if role == RosInput::SourcePose { Input::SourcePose { stamp_ns, camera_from_source: c } } else { Input::TargetPose { stamp_ns, camera_from_target: c } });
                }
            }
        }
        out
    }

    /// What the tree says of a chain, for `info`: connected (with its edges), or the missing link.
    pub fn describe(&self, chain: Chain) -> String {
        let (a, b) = self.frames(chain);
        for f in [a, b] {
            if !self.tf.has_frame(f) {
                return format!("frame {f:?} never appeared on /tf or /tf_static");
            }
        }
        let (ra, rb) = (self.tf.root_of(a), self.tf.root_of(b));
        if ra != rb {
            return format!("not connected: {a:?} is in the tree rooted at {ra:?}, {b:?} in the tree rooted at {rb:?}; no transform links {ra:?} and {rb:?}");
        }
        let edges = |f: &str| {
            let mut v = Vec::new();
            let mut c = f.to_string();
            while let Some(p) = self.tf.parent(&c) {
                let kind = if self.tf.is_static_edge(&c) == Some(true) { "static" } else { "dynamic" };
                v.push(format!("{p} -> {c} ({kind})"));
                c = p.to_string();
            }
            v
        };
        let (ea, eb) = (edges(a), edges(b));
        // the edges below the common root, each side
        let mut all: Vec<String> = ea.iter().filter(|e| !eb.contains(e)).chain(eb.iter().filter(|e| !ea.contains(e))).cloned().collect();
        all.dedup();
        format!("connected through {}", if all.is_empty() { "no edge".to_string() } else { all.join(", ") })
    }
}

/// Decodes a session record that is an input: of the own format (protobuf on a format topic,
/// [`pourit_session::reader::decode_own_record`]), or of a rosbag2 recording (CDR on a topic
/// `[ros2]` maps), which goes through the cell's tf buffer (images may wait there for
/// transforms; the record's log time is the clock, and [`Ros2Cell::finish`] releases what still
/// waits at the end). Gives what is ready, in order: nothing for another topic (the outputs of an
/// earlier replay, say) or a waiting image.
pub fn decode_record(msg: &RawMessage, cell: &mut Ros2Cell) -> Released {
    if let Some(role) = cell.inputs().role(&msg.channel.topic) {
        if msg.channel.message_encoding != CDR_ENCODING {
            return Released { inputs: Vec::new(), issues: vec![Ros2Problem::WrongEncoding { got: msg.channel.message_encoding.clone() }.on(&msg.channel.topic)] };
        }
        let schema = msg.channel.schema.as_ref().map(|s| s.name.as_str()).unwrap_or_default();
        return cell.message(role, schema, &msg.data, msg.log_time, msg.log_time);
    }
    match decode_own_record(msg) {
        Ok(i) => Released { inputs: i.into_iter().collect(), issues: Vec::new() },
        Err(issue) => Released { inputs: Vec::new(), issues: vec![issue] },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pourit_core::nalgebra::{Translation3, UnitQuaternion, Vector3};
    use crate::msg::builtin_interfaces::Time;
    use crate::msg::geometry_msgs::{Quaternion as Q, Transform, TransformStamped, Vector3 as V};
    use crate::msg::std_msgs::Header;
    use crate::msg::tf2_msgs::TFMessage;
    use crate::RosMessage;

    const MS: u64 = 1_000_000;
    const T0: u64 = 1_767_225_600_000_000_000;

    fn iso(x: f64, y: f64, z: f64, axis: Vector3<f64>, angle: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_scaled_axis(axis.normalize() * angle))
    }

    fn tf(edges: &[(&str, &str, u64, Isometry3<f64>)]) -> Vec<u8> {
        let transforms = edges
            .iter()
            .map(|(p, c, t, i)| {
                let q = i.rotation.quaternion();
                let v = i.translation.vector;
                TransformStamped {
                    header: Header { stamp: Time { sec: (t / 1_000_000_000) as i32, nanosec: (t % 1_000_000_000) as u32 }, frame_id: p.to_string() },
                    child_frame_id: c.to_string(),
                    transform: Transform { translation: V { x: v.x, y: v.y, z: v.z }, rotation: Q { x: q.i, y: q.j, z: q.k, w: q.w } },
                }
            })
            .collect();
        crate::encode(&TFMessage { transforms }).unwrap()
    }

    fn image(cell: &Ros2Cell, stamp_ns: u64) -> Vec<u8> {
        let input = Input::Image(ImageMsg { stamp_ns, format: "jpeg".into(), data: vec![0xff, 0xd8], raw: None });
        cell.inputs().message_from_input(&input).unwrap().1
    }

    fn section() -> Ros2Section {
        Ros2Section {
            camera_frame: "camera_color_optical_frame".into(),
            source_frame: "held_cup".into(),
            target_frame: "target_cup".into(),
            ..Ros2Section::default()
        }
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-12 && a.rotation.angle_to(&b.rotation) < 1e-12
    }

    /// The cell of the issue: a static hand-eye chain, the cup in the gripper on a 100 Hz arm
    /// whose transforms arrive after the image, and the target from a fiducial.
    #[test]
    fn an_image_waits_for_the_arm_and_gets_every_chain_at_its_stamp() {
        let mut cell = Ros2Cell::new(&section());
        let hand = iso(0.4, -0.1, 0.8, Vector3::new(1.0, 0.2, 0.0), 2.4);
        let optical = iso(0.0, 0.0, 0.0, Vector3::new(1.0, -1.0, 1.0), 2.0 * std::f64::consts::FRAC_PI_3);
        let arm_base = iso(0.05, 0.0, 0.0, Vector3::z(), 0.1);
        let grasp = iso(0.0, 0.0, 0.12, Vector3::y(), 0.2);
        let tag = iso(0.1, 0.05, 0.6, Vector3::x(), 0.3);
        let tag_target = iso(0.0, 0.0, -0.02, Vector3::z(), 0.0);
        let statics = tf(&[("base_link", "camera_link", 0, hand), ("camera_link", "camera_color_optical_frame", 0, optical), ("base_link", "arm_base", 0, arm_base), ("tool0", "held_cup", 0, grasp), ("tag36h11:3", "target_cup", 0, tag_target)]);
        assert!(cell.message(RosInput::TfStatic, TFMessage::TYPE_NAME, &statics, T0, T0).issues.is_empty());
        let tool = |t: u64| iso(0.3 + (t - T0) as f64 * 1e-10, 0.2, 0.4, Vector3::x(), 0.5 + (t - T0) as f64 * 1e-9);
        // the arm up to T0 + 30 ms, then an image at T0 + 33.3 ms: it waits
        for k in 0..=3 {
            let t = T0 + k * 10 * MS;
            assert!(cell.message(RosInput::Tf, TFMessage::TYPE_NAME, &tf(&[("arm_base", "tool0", t, tool(t))]), t, t + 2 * MS).inputs.is_empty());
        }
        let stamp = T0 + 33_333_333;
        let r = cell.message(RosInput::CompressedImage, "sensor_msgs/msg/CompressedImage", &image(&cell, stamp), stamp, stamp + MS);
        assert_eq!((r.inputs.len(), cell.waiting()), (0, 1), "{r:?}");
        // the fiducial's detection at the image stamp, then the arm's next sample: released
        assert!(cell.message(RosInput::Tf, TFMessage::TYPE_NAME, &tf(&[("camera_color_optical_frame", "tag36h11:3", stamp, tag)]), stamp, stamp + 20 * MS).inputs.is_empty());
        let t = T0 + 40 * MS;
        let r = cell.message(RosInput::Tf, TFMessage::TYPE_NAME, &tf(&[("arm_base", "tool0", t, tool(t))]), t, t + 2 * MS);
        assert!(r.issues.is_empty(), "{r:?}");
        assert_eq!(r.inputs.len(), 4, "{r:?}");
        let base_from_camera = hand * optical;
        // the arm at the image stamp: interpolated between 30 and 40 ms (both linear in t here)
        let camera_from_source = base_from_camera.inverse() * arm_base * tool(stamp) * grasp;
        let camera_from_target = tag * tag_target;
        match r.inputs.as_slice() {
            [Input::HandEye { stamp_ns: a, base_from_camera: h }, Input::SourcePose { stamp_ns: b, camera_from_source: s }, Input::TargetPose { stamp_ns: c, camera_from_target: g }, Input::Image(img)] => {
                // the static hand-eye keeps its broadcaster's stamp
                assert_eq!((*a, *b, *c, img.stamp_ns), (T0, stamp, stamp, stamp));
                assert!(close(h, &base_from_camera));
                assert!((s.translation.vector - camera_from_source.translation.vector).norm() < 1e-9, "{s} vs {camera_from_source}");
                assert!(s.rotation.angle_to(&camera_from_source.rotation) < 1e-9);
                assert!(close(g, &camera_from_target));
            }
            other => panic!("{other:?}"),
        }
        // the hand-eye is static: the next image carries no new HandEye
        let stamp2 = stamp + 33_333_333;
        let t = T0 + 70 * MS;
        cell.message(RosInput::Tf, TFMessage::TYPE_NAME, &tf(&[("arm_base", "tool0", t, tool(t)), ("camera_color_optical_frame", "tag36h11:3", stamp2, tag)]), t, t);
        let r = cell.message(RosInput::CompressedImage, "sensor_msgs/msg/CompressedImage", &image(&cell, stamp2), stamp2, t + MS);
        assert!(matches!(r.inputs.as_slice(), [Input::SourcePose { .. }, Input::TargetPose { .. }, Input::Image(_)]), "{r:?}");
    }

    #[test]
    fn an_image_whose_arm_never_comes_goes_out_after_the_wait_with_the_extrapolation_named() {
        let s = section();
        let mut cell = Ros2Cell::new(&s);
        let statics = tf(&[("base_link", "camera_color_optical_frame", 0, Isometry3::identity()), ("base_link", "arm_base", 0, Isometry3::identity()), ("tool0", "held_cup", 0, Isometry3::identity())]);
        cell.message(RosInput::TfStatic, TFMessage::TYPE_NAME, &statics, T0, T0);
        cell.message(RosInput::Tf, TFMessage::TYPE_NAME, &tf(&[("arm_base", "tool0", T0, Isometry3::identity())]), T0, T0);
        let stamp = T0 + 100 * MS;
        assert!(cell.message(RosInput::CompressedImage, "sensor_msgs/msg/CompressedImage", &image(&cell, stamp), stamp, stamp).inputs.is_empty());
        assert!(cell.expire(stamp + (s.tf_wait_ms - 1) * MS).inputs.is_empty());
        let r = cell.expire(stamp + s.tf_wait_ms * MS);
        assert!(matches!(r.inputs.as_slice(), [Input::HandEye { .. }, Input::Image(_)]), "{r:?}");
        match r.issues.as_slice() {
            [InputIssue::Ros2 { topic, kind: "tf_extrapolation_future", reason }] => {
                assert_eq!(topic, "/tf");
                let want = format!("requested {stamp} ns, but the latest data of arm_base -> tool0 is at {T0} ns ({} ns after it)", 100 * MS);
                assert!(reason.starts_with("source container camera_color_optical_frame <- held_cup") && reason.contains(&want), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(r.issues[0].kind(), "tf_extrapolation_future");
        // a missing grasp: not connected; the image waits for the link, then goes on with the
        // error named, and `describe` names the gap
        let mut cell = Ros2Cell::new(&s);
        cell.message(RosInput::TfStatic, TFMessage::TYPE_NAME, &tf(&[("base_link", "camera_color_optical_frame", 0, Isometry3::identity()), ("world", "held_cup", 0, Isometry3::identity())]), T0, T0);
        assert!(cell.message(RosInput::CompressedImage, "sensor_msgs/msg/CompressedImage", &image(&cell, stamp), stamp, stamp).inputs.is_empty());
        let r = cell.expire(stamp + s.tf_wait_ms * MS);
        assert_eq!(r.issues.iter().map(InputIssue::kind).collect::<Vec<_>>(), ["tf_not_connected"]);
        assert!(cell.describe(Chain::Source).contains("rooted at \"world\""), "{}", cell.describe(Chain::Source));
        assert!(cell.describe(Chain::Target).contains("\"target_cup\" never appeared"));
        assert!(cell.describe(Chain::HandEye).contains("base_link -> camera_color_optical_frame (static)"), "{}", cell.describe(Chain::HandEye));
    }

    /// What the cell hands the loop decodes from the recording to the same bits.
    #[test]
    fn released_poses_survive_the_recording_bit_for_bit() {
        // composed rotations (unit to a few ulps, some of them where normalising again moves the
        // last bits), written to the own format as the recorder does and decoded as replay does
        let mut q = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -1.1, 0.7));
        for k in 0..2000 {
            q *= UnitQuaternion::from_scaled_axis(Vector3::new(0.01 * (k % 97) as f64, 0.02, -0.03 * (k % 13) as f64));
            let p = canonical(Isometry3::from_parts(Translation3::new(0.1, 0.2 + 1e-3 * k as f64, 0.3), q));
            let input = Input::SourcePose { stamp_ns: 7, camera_from_source: p };
            let (msg, schema) = crate::inputs::own_message_from_input(&input, 7).unwrap();
            let schema = schema.map(|s| s.name).unwrap_or_else(|| msg.topic.schema_name().to_string());
            let back = pourit_session::inputs::decode(msg.topic, &schema, &msg.data, 7).unwrap();
            assert_eq!(back, Some(input), "after {k} products");
        }
    }

    #[test]
    fn at_most_the_configured_number_of_images_wait_and_order_is_kept() {
        let s = Ros2Section { tf_wait_max_frames: 2, ..section() };
        let mut cell = Ros2Cell::new(&s);
        cell.message(RosInput::TfStatic, TFMessage::TYPE_NAME, &tf(&[("base_link", "camera_color_optical_frame", 0, Isometry3::identity()), ("base_link", "arm_base", 0, Isometry3::identity()), ("tool0", "held_cup", 0, Isometry3::identity())]), T0, T0);
        cell.message(RosInput::Tf, TFMessage::TYPE_NAME, &tf(&[("arm_base", "tool0", T0, Isometry3::identity())]), T0, T0);
        let mut stamps = Vec::new();
        for k in 1..=3u64 {
            let r = cell.message(RosInput::CompressedImage, "sensor_msgs/msg/CompressedImage", &image(&cell, T0 + k * MS), T0 + k * MS, T0 + k * MS);
            stamps.extend(r.inputs.iter().filter_map(|i| if let Input::Image(m) = i { Some(m.stamp_ns) } else { None }));
        }
        assert_eq!((stamps.as_slice(), cell.waiting()), ([T0 + MS].as_slice(), 2));
        let r = cell.finish();
        let rest: Vec<u64> = r.inputs.iter().filter_map(|i| if let Input::Image(m) = i { Some(m.stamp_ns) } else { None }).collect();
        assert_eq!(rest, [T0 + 2 * MS, T0 + 3 * MS]);
        assert_eq!(cell.waiting(), 0);
    }

    #[test]
    fn a_pose_in_another_frame_of_the_tree_is_carried_into_the_camera_frame() {
        use crate::msg::geometry_msgs::{Point, Pose, PoseStamped};
        let mut cell = Ros2Cell::new(&section());
        let base_from_camera = iso(0.4, -0.1, 0.8, Vector3::new(1.0, 0.2, 0.0), 2.4);
        cell.message(RosInput::TfStatic, TFMessage::TYPE_NAME, &tf(&[("base_link", "camera_color_optical_frame", 0, base_from_camera)]), T0, T0);
        let base_from_target = iso(0.6, 0.1, 0.05, Vector3::z(), 0.7);
        let q = base_from_target.rotation.quaternion();
        let v = base_from_target.translation.vector;
        let msg = PoseStamped { header: Header { stamp: Time { sec: (T0 / 1_000_000_000) as i32, nanosec: 5 }, frame_id: "base_link".into() }, pose: Pose { position: Point { x: v.x, y: v.y, z: v.z }, orientation: Q { x: q.i, y: q.j, z: q.k, w: q.w } } };
        let r = cell.message(RosInput::TargetPose, PoseStamped::TYPE_NAME, &crate::encode(&msg).unwrap(), T0, T0);
        match r.inputs.as_slice() {
            [Input::TargetPose { stamp_ns, camera_from_target }] => {
                assert_eq!(*stamp_ns, T0 + 5);
                assert!(close(camera_from_target, &(base_from_camera.inverse() * base_from_target)));
            }
            other => panic!("{other:?}"),
        }
    }
}
