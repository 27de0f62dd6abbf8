//! Building the format's messages: inputs (for `make-session` and recorders) and the outputs of a
//! processed frame (mask and CAM pictures, 2D annotations, 3D scene, feedback, command).

use foxglove::schemas::{
    line_primitive, points_annotation, CameraCalibration, Color, CompressedImage, FrameTransform, ImageAnnotations, LinePrimitive, Point2, Point3, PointsAnnotation, Pose,
    Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive, Vector3,
};
use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use pourit_core::camera::Intrinsics;
use pourit_core::config::StageParams;
use pourit_core::frames::Calibration;
use pourit_core::nalgebra::{Isometry3, Point3 as NPoint3};
use pourit_core::overlay::jet;
use pourit_core::pipeline::FrameOutput;
use pourit_core::sync::Pairing;
use pourit_core::track::{TrackEstimate, TrackState};

use crate::proto;
use crate::topics::{self, Topic, CAMERA_FRAME};
use crate::writer::{encode, OutMessage};
use crate::SessionError;

/// Lifted mask points drawn in the 3D scene at most (evenly thinned).
pub const SCENE_MASK_POINTS: usize = 300;
/// Segments of the mouth rim circle in the 3D scene.
pub const MOUTH_CIRCLE_SEGMENTS: usize = 48;

/// Which outputs to produce besides feedback and command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputOptions {
    /// Mask (PNG) and CAM heat map (JPEG) pictures.
    pub images: bool,
    /// ImageAnnotations and SceneUpdate.
    pub annotations: bool,
    /// JPEG quality of the CAM heat map.
    pub cam_jpeg_quality: u8,
}

impl Default for OutputOptions {
    fn default() -> Self {
        Self { images: true, annotations: true, cam_jpeg_quality: 80 }
    }
}

impl OutputOptions {
    /// What the daemon produces per frame (annotations, feedback, command; no pictures): also
    /// what `infer` and `bench` time, so they measure the path that runs on the robot.
    pub fn live() -> Self {
        Self { images: false, ..Self::default() }
    }
}

fn ts(ns: u64) -> Option<foxglove::schemas::Timestamp> {
    topics::timestamp(ns)
}

/// `foxglove.CameraCalibration` of intrinsics: K, and the lens as ROS names it (`plumb_bob`
/// with zero D when there is none).
pub fn calibration(stamp_ns: u64, k: &Intrinsics) -> CameraCalibration {
    let (model, d) = k.distortion.to_ros();
    let (model, d) = if model.is_empty() { ("plumb_bob", vec![0.0; 5]) } else { (model, d) };
    CameraCalibration {
        timestamp: ts(stamp_ns),
        frame_id: CAMERA_FRAME.into(),
        width: k.width,
        height: k.height,
        distortion_model: model.into(),
        d,
        k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }
}

/// `foxglove.FrameTransform` for `parent_from_child` (the child frame's pose in the parent).
pub fn frame_transform(stamp_ns: u64, parent: &str, child: &str, parent_from_child: &Isometry3<f64>) -> FrameTransform {
    let t = parent_from_child.translation.vector;
    let q = parent_from_child.rotation.quaternion();
    FrameTransform {
        timestamp: ts(stamp_ns),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x: t.x, y: t.y, z: t.z }),
        rotation: Some(Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
    }
}

/// `foxglove.CompressedImage` around encoded bytes.
pub fn compressed_image(stamp_ns: u64, format: &str, data: Vec<u8>) -> CompressedImage {
    CompressedImage { timestamp: ts(stamp_ns), frame_id: CAMERA_FRAME.into(), data: data.into(), format: format.into() }
}

/// An uncompressed `rgb8` camera frame (`foxglove.RawImage`, rows packed).
pub fn raw_image(stamp_ns: u64, width: u32, height: u32, rgb: Vec<u8>) -> foxglove::schemas::RawImage {
    foxglove::schemas::RawImage { timestamp: ts(stamp_ns), frame_id: CAMERA_FRAME.into(), width, height, encoding: "rgb8".into(), step: width * 3, data: rgb.into() }
}

/// PNG of an 8-bit grey or RGB buffer (fast, deterministic settings).
pub fn png(width: u32, height: u32, data: &[u8], colour: ExtendedColorType) -> Result<Vec<u8>, SessionError> {
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
        .write_image(data, width, height, colour)
        .map_err(|e| SessionError::Encode { what: "PNG", reason: e.to_string() })?;
    Ok(out)
}

/// An RGB picture as a PNG file's bytes, encoded as `image`'s own PNG writer saves a file
/// (default compression and adaptive filters): overlay pictures.
pub fn png_file(picture: &image::RgbImage) -> Result<Vec<u8>, SessionError> {
    let mut out = Vec::new();
    PngEncoder::new(&mut out)
        .write_image(picture.as_raw(), picture.width(), picture.height(), ExtendedColorType::Rgb8)
        .map_err(|e| SessionError::Encode { what: "PNG", reason: e.to_string() })?;
    Ok(out)
}

/// JPEG of an RGB buffer for the CAM pictures of `/pourit/cam` (4:4:4, like [`jpeg`]): the
/// `jpeg-encoder` crate, with runtime-detected AVX2, 2.5x faster than `image`'s encoder on a
/// 480x480 picture (3.8 vs 9.4 ms on an AMD EPYC), and replay encodes one per frame. Session
/// inputs (`make-session`) keep [`jpeg`], so remaking the sample gives the same images.
pub fn cam_jpeg(width: u32, height: u32, rgb: &[u8], quality: u8) -> Result<Vec<u8>, SessionError> {
    let too_large = || SessionError::Encode { what: "JPEG", reason: format!("{width}x{height} is larger than JPEG's 65535x65535") };
    let (w, h) = (u16::try_from(width).map_err(|_| too_large())?, u16::try_from(height).map_err(|_| too_large())?);
    let mut out = Vec::new();
    let mut encoder = jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100));
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::R_4_4_4);
    encoder.encode(rgb, w, h, jpeg_encoder::ColorType::Rgb).map_err(|e| SessionError::Encode { what: "JPEG", reason: e.to_string() })?;
    Ok(out)
}

/// JPEG of an RGB buffer.
pub fn jpeg(width: u32, height: u32, rgb: &[u8], quality: u8) -> Result<Vec<u8>, SessionError> {
    let mut out = Vec::new();
    JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
        .write_image(rgb, width, height, ExtendedColorType::Rgb8)
        .map_err(|e| SessionError::Encode { what: "JPEG", reason: e.to_string() })?;
    Ok(out)
}

fn colour(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// Foxglove image coordinates: the origin is the top-left corner of the top-left pixel, pourit's
/// pixel (u, v) centre is at (u + 0.5, v + 0.5).
fn px(uv: [f64; 2]) -> Point2 {
    Point2 { x: uv[0] + 0.5, y: uv[1] + 0.5 }
}

fn points(stamp_ns: u64, kind: points_annotation::Type, pts: Vec<Point2>, c: Option<Color>, thickness: f64) -> PointsAnnotation {
    PointsAnnotation { timestamp: ts(stamp_ns), r#type: kind as i32, points: pts, outline_color: c, outline_colors: vec![], fill_color: c, thickness, metadata: vec![] }
}

fn sphere(p: [f64; 3], d: f64, c: Option<Color>) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(Pose { position: Some(Vector3 { x: p[0], y: p[1], z: p[2] }), orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }) }),
        size: Some(Vector3 { x: d, y: d, z: d }),
        color: c,
    }
}

/// The tracker's landing point and state, when it has one.
fn tracked_landing(fb: &pourit_core::feedback::Feedback) -> Option<([f64; 3], TrackState)> {
    let t = fb.track.as_ref()?;
    Some((t.landing_base?, t.state))
}

/// White while observed, magenta while predicted.
fn track_colour(state: TrackState) -> Option<Color> {
    match state {
        TrackState::Observed => colour(1.0, 1.0, 1.0, 0.7),
        TrackState::Predicted { .. } => colour(1.0, 0.0, 1.0, 0.7),
        TrackState::Lost => None,
    }
}

/// "track observed", "track predicted 67 ms", "track predicted (gated)".
fn track_label(t: &TrackEstimate) -> String {
    match t.state {
        TrackState::Observed => "track observed".into(),
        TrackState::Predicted { since_observation_ns } => {
            format!("track predicted {} ms{}", since_observation_ns / 1_000_000, if t.gated { " (gated)" } else { "" })
        }
        TrackState::Lost => "track lost".into(),
    }
}

/// A horizontal circle (in its frame's xy plane) of `radius` around `centre`: a mouth rim.
fn rim(centre: [f64; 3], radius: f64) -> LinePrimitive {
    LinePrimitive {
        r#type: line_primitive::Type::LineLoop as i32,
        pose: None,
        thickness: 0.003,
        scale_invariant: false,
        points: (0..MOUTH_CIRCLE_SEGMENTS)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / MOUTH_CIRCLE_SEGMENTS as f64;
                Point3 { x: centre[0] + radius * a.cos(), y: centre[1] + radius * a.sin(), z: centre[2] }
            })
            .collect(),
        color: colour(0.2, 0.4, 1.0, 1.0),
        colors: vec![],
        indices: vec![],
    }
}

fn label(at: [f64; 3], text: &str) -> TextPrimitive {
    TextPrimitive {
        pose: Some(Pose { position: Some(Vector3 { x: at[0], y: at[1], z: at[2] + 0.02 }), orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }) }),
        billboard: true,
        font_size: 14.0,
        scale_invariant: true,
        color: colour(1.0, 1.0, 1.0, 1.0),
        text: text.into(),
    }
}

/// The mask (PNG) and CAM heat map (JPEG) pictures of a processed frame, at its log time. Pure,
/// so callers may run it on another thread (replay does).
pub fn image_messages(out: &FrameOutput, opts: &OutputOptions) -> Result<Vec<OutMessage>, SessionError> {
    let t = out.stamp_ns;
    let mut msgs = Vec::with_capacity(2);
    let m = &out.mask.mask;
    let grey: Vec<u8> = m.data.iter().map(|&b| if b { 255 } else { 0 }).collect();
    let data = encode(&compressed_image(t, "png", png(m.width, m.height, &grey, ExtendedColorType::L8)?))?;
    msgs.push(OutMessage { topic: Topic::Mask, log_time: t, data });
    if let Some(cam) = &out.image_cam() {
        let mut rgb = vec![0u8; cam.values.len() * 3];
        for (px, &v) in rgb.chunks_exact_mut(3).zip(&cam.values) {
            px.copy_from_slice(&jet(v));
        }
        let data = encode(&compressed_image(t, "jpeg", cam_jpeg(cam.width, cam.height, &rgb, opts.cam_jpeg_quality)?))?;
        msgs.push(OutMessage { topic: Topic::Cam, log_time: t, data });
    }
    Ok(msgs)
}

/// The output messages of one processed frame, all at log time `out.stamp_ns`, in a fixed order:
/// pictures (when `opts.images`), overlay, scene, feedback, command.
pub fn frame_messages(out: &FrameOutput, pairing: &Pairing, calibration: &Calibration, params: &StageParams, opts: &OutputOptions) -> Result<Vec<OutMessage>, SessionError> {
    let t = out.stamp_ns;
    let k = &calibration.intrinsics;
    let mut msgs = if opts.images { image_messages(out, opts)? } else { Vec::with_capacity(4) };
    let fb = &out.feedback;
    if opts.annotations {
        let mut ann = ImageAnnotations { timestamp: ts(t), ..Default::default() };
        if let Some(line) = &out.polyline {
            ann.points.push(points(t, points_annotation::Type::LineStrip, line.vertices_px.iter().copied().map(px).collect(), colour(1.0, 0.9, 0.0, 1.0), 3.0));
        }
        let base_from_camera = calibration.base_from_camera;
        let project = |p: [f64; 3]| k.project(&(base_from_camera.inverse() * NPoint3::from(p))).map(|uv| [uv.x, uv.y]);
        let mut marks = Vec::new();
        let mut cols = Vec::new();
        if let Some(n) = out.neck_uv {
            marks.push(px(n));
            cols.push(Color { r: 0.0, g: 1.0, b: 1.0, a: 1.0 });
        }
        if let Some(uv) = fb.landing_point_base.and_then(project) {
            marks.push(px(uv));
            cols.push(if fb.inside_mouth == Some(true) { Color { r: 0.0, g: 1.0, b: 0.0, a: 1.0 } } else { Color { r: 1.0, g: 0.0, b: 0.0, a: 1.0 } });
        }
        if let Some(uv) = fb.mouth_center_base.and_then(project) {
            marks.push(px(uv));
            cols.push(Color { r: 0.2, g: 0.4, b: 1.0, a: 1.0 });
        }
        if let Some((p, state)) = tracked_landing(fb) {
            if let Some(uv) = project(p) {
                marks.push(px(uv));
                cols.push(track_colour(state).unwrap_or_default());
            }
        }
        if !marks.is_empty() {
            let mut a = points(t, points_annotation::Type::Points, marks, None, 8.0);
            a.outline_colors = cols;
            ann.points.push(a);
        }
        msgs.push(OutMessage { topic: Topic::Overlay, log_time: t, data: encode(&ann)? });

        let mut entity = SceneEntity { timestamp: ts(t), frame_id: topics::BASE_FRAME.into(), id: "pourit.stream".into(), frame_locked: false, ..Default::default() };
        if out.polyline_points.points.len() >= 2 {
            entity.lines.push(LinePrimitive {
                r#type: line_primitive::Type::LineStrip as i32,
                pose: None,
                thickness: 0.004,
                scale_invariant: false,
                points: out.polyline_points.points.iter().map(|p| Point3 { x: p.base[0], y: p.base[1], z: p.base[2] }).collect(),
                color: colour(1.0, 0.9, 0.0, 1.0),
                colors: vec![],
                indices: vec![],
            });
        }
        if let Some(p) = fb.landing_point_base {
            entity.spheres.push(sphere(p, 0.012, if fb.inside_mouth == Some(true) { colour(0.0, 1.0, 0.0, 1.0) } else { colour(1.0, 0.0, 0.0, 1.0) }));
        }
        if let Some(p) = fb.mouth_center_base {
            entity.spheres.push(sphere(p, 2.0 * out.mouth_radius_m, colour(0.2, 0.4, 1.0, 0.3)));
        }
        if let Some(p) = fb.lowest_point_base {
            entity.spheres.push(sphere(p, 0.008, colour(1.0, 0.5, 0.0, 1.0)));
        }
        // The stream tracker's landing point: an ellipsoid of two standard deviations per axis
        // (at least 6 mm), coloured by its state, labelled with the state and the prediction's age.
        if let (Some((p, state)), Some(track)) = (tracked_landing(fb), fb.track.as_ref()) {
            let sd = track.landing_variance_m2.map_or([0.0; 3], |v| v.map(|x| x.max(0.0).sqrt()));
            let mut s = sphere(p, 0.0, track_colour(state));
            s.size = Some(Vector3 { x: (4.0 * sd[0]).max(0.006), y: (4.0 * sd[1]).max(0.006), z: (4.0 * sd[2]).max(0.006) });
            entity.spheres.push(s);
            entity.texts.push(label(p, &track_label(track)));
        }
        // The lifted mask (evenly thinned to at most SCENE_MASK_POINTS) and the mouth rim as the
        // feedback tests it: a horizontal circle at the mouth centre.
        let mask = &out.mask_points.points;
        let stride = mask.len().div_ceil(SCENE_MASK_POINTS).max(1);
        entity.spheres.extend(mask.iter().step_by(stride).map(|p| sphere(p.base, 0.003, colour(0.3, 0.8, 1.0, 0.8))));
        if let Some(c) = fb.mouth_center_base {
            entity.lines.push(rim(c, out.mouth_radius_m));
        }
        // The containers in their own frames (the tf tree places them): the source's neck and the
        // target's mouth rim as robot.toml describes them.
        let container = |frame: &str, id: &str| SceneEntity { timestamp: ts(t), frame_id: frame.into(), id: id.into(), frame_locked: true, ..Default::default() };
        let mut source = container(topics::SOURCE_FRAME, "pourit.source");
        source.spheres.push(sphere(params.source.neck_point_m, 0.015, colour(0.0, 1.0, 1.0, 0.9)));
        source.texts.push(label(params.source.neck_point_m, "source neck"));
        let mut target = container(topics::TARGET_FRAME, "pourit.target");
        target.lines.push(rim(params.target.mouth_center_m, params.target.mouth_radius_m));
        target.texts.push(label(params.target.mouth_center_m, "target mouth"));
        msgs.push(OutMessage { topic: Topic::Scene, log_time: t, data: encode(&SceneUpdate { deletions: vec![], entities: vec![entity, source, target] })? });
    }
    let feedback = proto::Feedback::from_core(fb, pairing.source_skew_ns, pairing.target_skew_ns);
    msgs.push(OutMessage { topic: Topic::Feedback, log_time: t, data: prost::Message::encode_to_vec(&feedback) });
    msgs.push(command_message(&out.command));
    Ok(msgs)
}

/// A command message (also the watchdog's HOLD).
pub fn command_message(c: &pourit_core::control::Command) -> OutMessage {
    OutMessage { topic: Topic::Command, log_time: c.stamp_ns, data: prost::Message::encode_to_vec(&proto::Command::from_core(c)) }
}

#[cfg(test)]
mod track_marks {
    use super::*;
    use pourit_core::feedback::{Feedback, InvalidReason};

    fn estimate(state: TrackState, gated: bool) -> TrackEstimate {
        TrackEstimate { state, landing_base: Some([0.1, 0.2, 0.3]), lowest_base: None, landing_velocity_base: None, landing_variance_m2: Some([1e-6, 4e-6, 0.0]), gated }
    }

    #[test]
    fn the_track_is_labelled_and_coloured_by_its_state() {
        assert_eq!(track_label(&estimate(TrackState::Observed, false)), "track observed");
        assert_eq!(track_label(&estimate(TrackState::Predicted { since_observation_ns: 66_700_000 }, false)), "track predicted 66 ms");
        assert_eq!(track_label(&estimate(TrackState::Predicted { since_observation_ns: 33_300_000 }, true)), "track predicted 33 ms (gated)");
        assert_eq!(track_colour(TrackState::Predicted { since_observation_ns: 1 }), colour(1.0, 0.0, 1.0, 0.7));
        assert_eq!(track_colour(TrackState::Lost), None);
        let mut fb = Feedback::invalid(7, InvalidReason::NoStream, 0.9, 10);
        assert_eq!(tracked_landing(&fb), None);
        fb.track = Some(estimate(TrackState::Observed, false));
        assert_eq!(tracked_landing(&fb), Some(([0.1, 0.2, 0.3], TrackState::Observed)));
    }
}
