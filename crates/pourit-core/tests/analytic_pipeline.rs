//! End-to-end pipeline on an analytic scene: a ballistic stream in the lifting plane is projected
//! and rasterised into a mask; the pipeline must recover its landing point at the target's rim
//! height, both when the stream is seen crossing the rim and when it must be extrapolated.

// Calibration digits are the example files', verbatim (more than an f64 holds).
#![allow(clippy::excessive_precision)]

use nalgebra::{Isometry3, Matrix4, Point3, Translation3, UnitQuaternion, Vector3};
use pourit_core::camera::Intrinsics;
use pourit_core::config::{StageParams, ValidParams};
use pourit_core::feedback::LandingModel;
use pourit_core::frames::{isometry_from_matrix, Calibration, ContainerPoses};
use pourit_core::lift::StreamPlane;
use pourit_core::mask::Mask;
use pourit_core::pipeline::{FrameInput, NoStopwatch, Perception, Pipeline, PoseStatus};

fn calibration() -> Calibration {
    // The real example frames' intrinsics and hand-eye.
    let k = Intrinsics::new(606.0253295898438, 605.8736572265625, 237.60296630859375, 249.40521240234375, 480, 480).unwrap();
    let m = Matrix4::new(
        1.104005639247118697e-02, 3.235810323898867802e-01, -9.461360539755085952e-01, 9.100163756093732070e-01,
        9.998828702535235147e-01, 6.458025570411751737e-03, 1.387586679481833674e-02, -2.792491413806108547e-04,
        1.060013813243437797e-02, -9.461784236512832402e-01, -3.234718344591172023e-01, 9.810014811647256305e-01,
        0.0, 0.0, 0.0, 1.0,
    );
    Calibration { intrinsics: k, base_from_camera: isometry_from_matrix(&m, "Tcam2base", 1e-4).unwrap() }
}

fn source_pose() -> Isometry3<f64> {
    // The real scene1 bottle pose.
    let m = Matrix4::new(
        -8.856131695653732261e-02, 9.951853738440290531e-01, 4.198767468964435812e-02, -2.771540954499235321e-02,
        9.625909797398082279e-01, 7.467145885003004246e-02, 2.604664641691213367e-01, -1.118601766948493503e-01,
        2.560771345951832201e-01, 6.348421000633130973e-02, -9.645694667660759114e-01, 4.803752013661859999e-01,
        0.0, 0.0, 0.0, 1.0,
    );
    isometry_from_matrix(&m, "Tobj2cam", 1e-4).unwrap()
}

/// A ballistic stream: in the base frame, from `start`, horizontal direction `h`, z = z0 + b s - a s^2.
struct Stream {
    start: Vector3<f64>,
    h: Vector3<f64>,
    b: f64,
    a: f64,
}

impl Stream {
    fn at(&self, s: f64) -> Vector3<f64> {
        self.start + self.h * s + Vector3::z() * (self.b * s - self.a * s * s)
    }
    fn s_at_height(&self, z: f64) -> f64 {
        // a s^2 - b s + (z - z0) = 0, descending root.
        let c = z - self.start.z;
        (self.b + (self.b * self.b - 4.0 * self.a * c).sqrt()) / (2.0 * self.a)
    }
}

fn scene() -> (Calibration, Isometry3<f64>, Stream) {
    let cal = calibration();
    let pose = source_pose();
    let plane = StreamPlane::new(&cal, &pose, &StageParams::default().lift).unwrap();
    let n_base = cal.base_from_camera.rotation * plane.normal_camera.into_inner();
    let mut h = n_base.cross(&Vector3::z()).normalize();
    // Start at the bottle's neck (10 cm along its +y), moved onto the plane; flow away from the bottle.
    let neck_cam = pose * Point3::new(0.0, 0.10, 0.0);
    let neck_on_plane = neck_cam.coords - plane.normal_camera.into_inner() * (plane.normal_camera.dot(&neck_cam.coords) - plane.offset);
    let start = (cal.base_from_camera * Point3::from(neck_on_plane)).coords;
    let origin_base = (cal.base_from_camera * Point3::from(pose.translation.vector)).coords;
    if h.dot(&(start - origin_base)) < 0.0 {
        h = -h;
    }
    (cal, pose, Stream { start, h, b: 0.3, a: 12.0 })
}

/// Rasterises the stream from s = 0 to `s_end` as disks of `radius_px` into a mask.
fn rasterise(cal: &Calibration, stream: &Stream, s_end: f64, radius_px: f64) -> Mask {
    let k = cal.intrinsics;
    let camera_from_base = cal.base_from_camera.inverse();
    let mut m = Mask::empty(k.width, k.height);
    let steps = 4000;
    for i in 0..=steps {
        let s = s_end * i as f64 / steps as f64;
        let pc = camera_from_base * Point3::from(stream.at(s));
        let uv = k.project(&pc).unwrap();
        let r = radius_px.ceil() as i64;
        for dv in -r..=r {
            for du in -r..=r {
                let (u, v) = (uv.x.round() as i64 + du, uv.y.round() as i64 + dv);
                if u < 0 || v < 0 || u >= k.width as i64 || v >= k.height as i64 {
                    continue;
                }
                if ((u as f64 - uv.x).powi(2) + (v as f64 - uv.y).powi(2)).sqrt() <= radius_px {
                    m.data[v as usize * k.width as usize + u as usize] = true;
                }
            }
        }
    }
    m
}

/// A target whose mouth centre (0, 0, 0.05 in its frame) sits at `mouth_base`, upright.
fn target_pose(cal: &Calibration, mouth_base: Vector3<f64>) -> Isometry3<f64> {
    let base_from_target = Isometry3::from_parts(Translation3::from(mouth_base - Vector3::new(0.0, 0.0, 0.05)), UnitQuaternion::identity());
    cal.base_from_camera.inverse() * base_from_target
}

fn run(mask: Mask, cal: Calibration, pose: Isometry3<f64>, target: Isometry3<f64>) -> pourit_core::pipeline::FrameOutput {
    let mut params = StageParams::default();
    params.source.neck_point_m = [0.0, 0.10, 0.0];
    params.mask.neck_max_distance_px = 200.0;
    let mut pipe = Pipeline::new(cal, ValidParams::new(params).unwrap()).unwrap();
    pipe.process(
        FrameInput {
            stamp_ns: 5_000_000_000,
            perception: Perception::Mask { mask, filter: true },
            poses: Some(ContainerPoses { camera_from_source: pose, camera_from_target: Some(target) }),
            pose_status: PoseStatus::Fresh,
        },
        &NoStopwatch,
    )
    .unwrap()
}

#[test]
fn observed_crossing_recovers_landing_point() {
    let (cal, pose, stream) = scene();
    let z_rim = stream.start.z - 0.08;
    let s_rim = stream.s_at_height(z_rim);
    let truth = stream.at(s_rim);
    // Mouth 2 cm beside the true landing point.
    let mouth = truth + Vector3::new(0.02, 0.0, 0.0);
    let mask = rasterise(&cal, &stream, s_rim * 1.25, 2.5);
    let out = run(mask, cal, pose, target_pose(&cal, mouth));
    let fb = &out.feedback;
    assert!(fb.valid, "{:?}", fb.invalid_reason);
    assert_eq!(fb.landing_model, Some(LandingModel::Observed));
    let got = Vector3::from(fb.landing_point_base.unwrap());
    let err = (got - truth).norm();
    assert!(err < 0.003, "landing error {err:.4} m (got {got:?}, truth {truth:?})");
    let d = fb.distance_m.unwrap();
    assert!((d - 0.02).abs() < 0.003, "distance {d}");
    assert!(fb.inside_mouth.unwrap()); // 2 cm < 3.5 cm radius
    assert_eq!(out.command.mode, pourit_core::control::CommandMode::Track);
}

#[test]
fn parabola_extrapolates_landing_point_below_the_view() {
    let (cal, pose, stream) = scene();
    // Stream seen down to 6 cm above the rim: extrapolate.
    let z_rim = stream.start.z - 0.12;
    let s_seen = stream.s_at_height(z_rim + 0.06);
    let truth = stream.at(stream.s_at_height(z_rim));
    let mouth = truth + Vector3::new(0.0, 0.06, 0.0);
    let mask = rasterise(&cal, &stream, s_seen, 2.5);
    let out = run(mask, cal, pose, target_pose(&cal, mouth));
    let fb = &out.feedback;
    assert!(fb.valid, "{:?}", fb.invalid_reason);
    assert_eq!(fb.landing_model, Some(LandingModel::Parabola));
    let got = Vector3::from(fb.landing_point_base.unwrap());
    let err = (got - truth).norm();
    assert!(err < 0.01, "extrapolated landing error {err:.4} m (got {got:?}, truth {truth:?})");
    assert!(!fb.inside_mouth.unwrap());
    let off = fb.offset_base_xy.unwrap();
    assert!((off[1] - 0.06).abs() < 0.01 && off[0].abs() < 0.01, "offset {off:?}");
}

#[test]
fn lowest_point_is_the_stream_end() {
    let (cal, pose, stream) = scene();
    let s_end = stream.s_at_height(stream.start.z - 0.1);
    let truth = stream.at(s_end);
    let out = run(rasterise(&cal, &stream, s_end, 2.0), cal, pose, target_pose(&cal, truth));
    let low = Vector3::from(out.feedback.lowest_point_base.unwrap());
    // The rasterised disk reaches ~2 px (~2 mm at 0.55 m) past the end.
    assert!((low - truth).norm() < 0.004, "lowest point {low:?} vs {truth:?}");
}

fn frame(stamp_ns: u64, mask: Mask, pose: Isometry3<f64>, target: Option<Isometry3<f64>>, pose_status: PoseStatus) -> FrameInput {
    FrameInput { stamp_ns, perception: Perception::Mask { mask, filter: true }, poses: Some(ContainerPoses { camera_from_source: pose, camera_from_target: target }), pose_status }
}

fn tracked_pipeline(cal: Calibration, enabled: bool) -> Pipeline {
    tracked_pipeline_guided(cal, enabled, StageParams::default().mask.track_max_distance_px)
}

/// `tracked_pipeline` with the mask stage's track distance; a huge one makes every component
/// consistent with the track, so the component choice is the plain near-neck rule.
fn tracked_pipeline_guided(cal: Calibration, enabled: bool, track_max_distance_px: f64) -> Pipeline {
    let mut params = StageParams::default();
    params.mask.neck_max_distance_px = 200.0;
    params.mask.track_max_distance_px = track_max_distance_px;
    params.tracking.enabled = enabled;
    Pipeline::new(cal, ValidParams::new(params).unwrap()).unwrap()
}

/// A frame where the mask is empty is predicted from the track: the controller keeps tracking,
/// on the predicted landing point against this frame's mouth; past max_coast_ms it holds again.
/// Observed frames keep their measured feedback exactly.
#[test]
fn perception_gap_is_predicted_and_observed_frames_are_unchanged() {
    use pourit_core::control::CommandMode;
    use pourit_core::feedback::InvalidReason;
    use pourit_core::track::TrackState;
    let (cal, pose, stream) = scene();
    let z_rim = stream.start.z - 0.08;
    let truth = stream.at(stream.s_at_height(z_rim));
    let mouth = truth + Vector3::new(0.02, 0.0, 0.0);
    let seen = rasterise(&cal, &stream, stream.s_at_height(z_rim) * 1.25, 2.5);
    let empty = Mask::empty(cal.intrinsics.width, cal.intrinsics.height);
    let (mut on, mut off) = (tracked_pipeline(cal, true), tracked_pipeline(cal, false));
    let t0 = 5_000_000_000u64;

    let a = on.process(frame(t0, seen.clone(), pose, Some(target_pose(&cal, mouth)), PoseStatus::Fresh), &NoStopwatch).unwrap().feedback;
    let b = off.process(frame(t0, seen.clone(), pose, Some(target_pose(&cal, mouth)), PoseStatus::Fresh), &NoStopwatch).unwrap().feedback;
    assert_eq!(b.track, None);
    let track = a.track.unwrap();
    assert_eq!(track.state, TrackState::Observed);
    // A new track starts exactly at the measurement.
    assert_eq!(track.landing_base, a.landing_point_base);
    assert_eq!(pourit_core::feedback::Feedback { track: None, ..a.clone() }, b);

    // 100 ms later the mask is empty and the target moved 1 cm along base y.
    let mouth2 = mouth + Vector3::new(0.0, 0.01, 0.0);
    let out = on.process(frame(t0 + 100_000_000, empty.clone(), pose, Some(target_pose(&cal, mouth2)), PoseStatus::Fresh), &NoStopwatch).unwrap();
    let fb = &out.feedback;
    assert!(fb.valid);
    assert_eq!((fb.landing_model, fb.predicted_from, fb.invalid_reason), (Some(LandingModel::Predicted), Some(InvalidReason::EmptyMask), None));
    assert_eq!(fb.track.unwrap().state, TrackState::Predicted { since_observation_ns: 100_000_000 });
    // The track was at rest (one observation): the prediction is the observed landing point.
    let landing = Vector3::from(fb.landing_point_base.unwrap());
    assert!((landing - Vector3::from(a.landing_point_base.unwrap())).norm() < 1e-12);
    assert_eq!(fb.lowest_point_base, a.lowest_point_base);
    let m = Vector3::from(fb.mouth_center_base.unwrap());
    assert!((m - mouth2).norm() < 1e-9, "{m:?} vs {mouth2:?}");
    let o = fb.offset_base_xy.unwrap();
    assert!((o[0] - (mouth2.x - landing.x)).abs() < 1e-12 && (o[1] - (mouth2.y - landing.y)).abs() < 1e-12);
    assert!((fb.distance_m.unwrap() - (o[0].hypot(o[1]))).abs() < 1e-12);
    assert_eq!(out.command.mode, CommandMode::Track);
    // Without tracking the same frame holds.
    let held = off.process(frame(t0 + 100_000_000, empty.clone(), pose, Some(target_pose(&cal, mouth2)), PoseStatus::Fresh), &NoStopwatch).unwrap();
    assert_eq!((held.feedback.valid, held.command.mode), (false, CommandMode::Hold));

    // Past max_coast_ms (251 ms after the observation; the default is 150): invalid as before, HOLD.
    let out = on.process(frame(t0 + 251_000_000, empty.clone(), pose, Some(target_pose(&cal, mouth2)), PoseStatus::Fresh), &NoStopwatch).unwrap();
    assert_eq!((out.feedback.valid, out.feedback.invalid_reason, out.feedback.landing_model), (false, Some(InvalidReason::EmptyMask), None));
    assert_eq!(out.feedback.track.unwrap().state, TrackState::Lost);
    assert_eq!(out.command.mode, CommandMode::Hold);

    // A stale pose drops the track at once, and a gap right after has nothing to predict from;
    // so does a gap without a target pose.
    on.process(frame(t0 + 300_000_000, seen.clone(), pose, Some(target_pose(&cal, mouth)), PoseStatus::Fresh), &NoStopwatch).unwrap();
    let stale = on.process(frame(t0 + 333_000_000, seen.clone(), pose, Some(target_pose(&cal, mouth)), PoseStatus::Stale), &NoStopwatch).unwrap();
    assert_eq!((stale.feedback.invalid_reason, stale.feedback.track.unwrap().state), (Some(InvalidReason::StalePose), TrackState::Lost));
    let gap = on.process(frame(t0 + 366_000_000, empty.clone(), pose, Some(target_pose(&cal, mouth)), PoseStatus::Fresh), &NoStopwatch).unwrap();
    assert_eq!((gap.feedback.valid, gap.command.mode), (false, CommandMode::Hold));
    on.process(frame(t0 + 400_000_000, seen, pose, Some(target_pose(&cal, mouth)), PoseStatus::Fresh), &NoStopwatch).unwrap();
    let no_target = on.process(frame(t0 + 433_000_000, empty, pose, None, PoseStatus::Fresh), &NoStopwatch).unwrap();
    assert_eq!((no_target.feedback.valid, no_target.feedback.track.unwrap().state), (false, TrackState::Lost));
}

/// A distractor (the same stream 40 px to the side: a landing point centimetres away) after ten
/// steady observations is refused by the tracker's gate: the frame's feedback is the prediction,
/// which for a track at rest is exactly the observed landing point, and the controller keeps
/// tracking on it instead of jumping. (The mask stage's track guidance is turned off here, so
/// that the distractor reaches the tracker: with it, a stream 40 px off the predicted one is
/// dropped already in the mask, a perception gap.)
#[test]
fn an_outlier_observation_is_gated_and_the_command_follows_the_prediction() {
    use pourit_core::control::CommandMode;
    use pourit_core::track::TrackState;
    let (cal, pose, stream) = scene();
    let z_rim = stream.start.z - 0.08;
    let truth = stream.at(stream.s_at_height(z_rim));
    let mouth = truth + Vector3::new(0.02, 0.0, 0.0);
    let seen = rasterise(&cal, &stream, stream.s_at_height(z_rim) * 1.25, 2.5);
    let (w, h) = (cal.intrinsics.width as usize, cal.intrinsics.height as usize);
    let bytes = seen.to_bytes();
    let mut moved = vec![0u8; bytes.len()];
    for v in 0..h {
        for u in 40..w {
            moved[v * w + u] = bytes[v * w + u - 40];
        }
    }
    let distractor = Mask::from_bytes(w as u32, h as u32, &moved).unwrap();
    let target = Some(target_pose(&cal, mouth));
    let t0 = 5_000_000_000u64;
    let period = 33_333_333u64;

    // What the distractor alone measures: far from the stream's landing point.
    let alone = tracked_pipeline(cal, true).process(frame(t0, distractor.clone(), pose, target, PoseStatus::Fresh), &NoStopwatch).unwrap().feedback;
    assert!(alone.valid && alone.landing_model != Some(LandingModel::Predicted));

    let mut on = tracked_pipeline_guided(cal, true, 1e9);
    let mut observed = None;
    for k in 0..10 {
        let fb = on.process(frame(t0 + k * period, seen.clone(), pose, target, PoseStatus::Fresh), &NoStopwatch).unwrap().feedback;
        assert_eq!(fb.track.unwrap().state, TrackState::Observed);
        observed = fb.landing_point_base;
    }
    let observed = Vector3::from(observed.unwrap());
    let jump = (Vector3::from(alone.landing_point_base.unwrap()) - observed).norm();
    assert!(jump > 0.02, "the distractor moves the landing point by {jump:.4} m only");

    let out = on.process(frame(t0 + 10 * period, distractor, pose, target, PoseStatus::Fresh), &NoStopwatch).unwrap();
    let fb = &out.feedback;
    let track = fb.track.unwrap();
    assert!(track.gated && fb.valid);
    assert_eq!(track.state, TrackState::Predicted { since_observation_ns: period });
    assert_eq!((fb.landing_model, fb.predicted_from), (Some(LandingModel::Predicted), None));
    // Ten identical measurements: the track is at rest exactly at the observed landing point.
    let landing = Vector3::from(fb.landing_point_base.unwrap());
    assert!((landing - observed).norm() < 1e-9, "predicted {landing:?} vs observed {observed:?}");
    assert_eq!(out.command.mode, CommandMode::Track);
}

/// The mask stage follows the track: after ten observations of the stream, a frame with the
/// stream and a blob beside the neck (inside the near-neck radius, at least 40 px from every
/// stream pixel) keeps exactly the stream, so the feedback is the stream's; without a track the
/// same frame keeps both components.
#[test]
fn a_distractor_beside_the_neck_is_dropped_with_a_track() {
    use pourit_core::track::TrackState;
    let (cal, pose, stream) = scene();
    let z_rim = stream.start.z - 0.08;
    let mouth = stream.at(stream.s_at_height(z_rim)) + Vector3::new(0.02, 0.0, 0.0);
    let seen = rasterise(&cal, &stream, stream.s_at_height(z_rim) * 1.25, 2.5);
    let target = Some(target_pose(&cal, mouth));
    let (t0, period) = (5_000_000_000u64, 33_333_333u64);
    let mut on = tracked_pipeline(cal, true);
    let mut last = None;
    for k in 0..10 {
        let out = on.process(frame(t0 + k * period, seen.clone(), pose, target, PoseStatus::Fresh), &NoStopwatch).unwrap();
        assert_eq!((out.mask.components_kept, out.mask.components_rejected_by_track), (1, 0), "frame {k}: the stream is consistent with its own track");
        assert_eq!(out.feedback.track.unwrap().state, TrackState::Observed);
        last = Some(out);
    }
    let last = last.unwrap();
    let neck = last.neck_uv.map(|[u, v]| nalgebra::Point2::new(u, v)).unwrap();
    // A 12 x 12 px blob, the first of these placements around the neck that is at least 40 px
    // from every stream pixel and inside the image.
    let (w, h) = (cal.intrinsics.width as i64, cal.intrinsics.height as i64);
    let stream_px = seen.pixels();
    // Distance from a pixel to the box [u0, u0 + 11] x [v0, v0 + 11], per axis.
    let far_from_stream = |u0: i64, v0: i64| {
        stream_px.iter().all(|&[u, v]| {
            let (u, v) = (u as i64, v as i64);
            let du = (u0 - u).max(u - (u0 + 11)).max(0);
            let dv = (v0 - v).max(v - (v0 + 11)).max(0);
            du * du + dv * dv >= 40 * 40
        })
    };
    let (u0, v0) = [(-80, -6), (60, -6), (-6, -80), (-6, 60), (-70, -70), (60, -70), (-70, 60), (60, 60)]
        .iter()
        .map(|&(du, dv)| (neck.x.round() as i64 + du, neck.y.round() as i64 + dv))
        .find(|&(u0, v0)| u0 >= 0 && v0 >= 0 && u0 + 12 <= w && v0 + 12 <= h && far_from_stream(u0, v0))
        .expect("a placement beside the neck away from the stream");
    let mut with_blob = seen.clone();
    for v in v0..v0 + 12 {
        for u in u0..u0 + 12 {
            with_blob.data[(v * w + u) as usize] = true;
        }
    }
    // Inside the near-neck radius (200 px here): even the blob's farthest corner is.
    assert!((((u0 - neck.x.round() as i64).abs() + 12).pow(2) + ((v0 - neck.y.round() as i64).abs() + 12).pow(2)) as f64 <= 200.0f64.powi(2));

    let out = on.process(frame(t0 + 10 * period, with_blob.clone(), pose, target, PoseStatus::Fresh), &NoStopwatch).unwrap();
    assert_eq!((out.mask.components_found, out.mask.components_kept, out.mask.components_rejected_by_track), (2, 1, 1));
    assert_eq!(out.mask.mask, seen, "exactly the stream is kept");
    assert_eq!(out.feedback.track.unwrap().state, TrackState::Observed);
    assert_eq!(out.feedback.landing_point_base, last.feedback.landing_point_base);
    // Without a track the plain near-neck rule keeps the blob too.
    let plain = tracked_pipeline(cal, true).process(frame(t0, with_blob, pose, target, PoseStatus::Fresh), &NoStopwatch).unwrap();
    assert_eq!((plain.mask.components_kept, plain.mask.components_rejected_by_track), (2, 0));
}

fn raw_mask_again(lens: &Calibration, stream: &Stream, s_end: f64) -> Mask {
    rasterise(lens, stream, s_end, 2.5)
}

/// The same stream seen through a wide-angle lens (plumb_bob, k1 = -0.28): the mask is the raw
/// image's (every point projected through the lens), the pipeline lifts with the lens, and the
/// landing point is the one of the ideal camera's frame within 1 mm, for a stream seen crossing
/// the rim and for one extrapolated by the parabola.
#[test]
fn a_lens_gives_the_landing_points_of_the_ideal_camera() {
    use pourit_core::camera::Distortion;
    let (cal, pose, stream) = scene();
    let lens = Calibration { intrinsics: cal.intrinsics.with_distortion(Distortion::PlumbBob([-0.281, 0.0712, 0.00023, -0.00011, -0.0074])), ..cal };
    for (rim_below, seen_above) in [(0.08, None), (0.12, Some(0.06))] {
        let z_rim = stream.start.z - rim_below;
        let s_end = match seen_above {
            None => stream.s_at_height(z_rim) * 1.25,
            Some(h) => stream.s_at_height(z_rim + h),
        };
        let truth = stream.at(stream.s_at_height(z_rim));
        let mouth = truth + Vector3::new(0.02, 0.0, 0.0);
        let ideal_mask = rasterise(&cal, &stream, s_end, 2.5);
        let raw_mask = rasterise(&lens, &stream, s_end, 2.5);
        // the lens moves the stream's pixels by more than the tolerance would hide
        let moved = raw_mask.data.iter().zip(&ideal_mask.data).filter(|(a, b)| a != b).count();
        let ideal = run(ideal_mask, cal, pose, target_pose(&cal, mouth)).feedback;
        assert!(moved > 200, "the lens moved only {moved} mask pixels");
        let raw = run(raw_mask, lens, pose, target_pose(&cal, mouth)).feedback;
        assert!(ideal.valid && raw.valid, "{:?} {:?}", ideal.invalid_reason, raw.invalid_reason);
        assert_eq!(ideal.landing_model, raw.landing_model);
        let (a, b) = (Vector3::from(ideal.landing_point_base.unwrap()), Vector3::from(raw.landing_point_base.unwrap()));
        assert!((a - b).norm() < 0.001, "rim {rim_below} m below: landing {:.2} mm apart ({:?} vs {:?})", (a - b).norm() * 1e3, a, b);
        // and without the lens in the calibration, the raw mask lands elsewhere
        let wrong = run(raw_mask_again(&lens, &stream, s_end), cal, pose, target_pose(&cal, mouth)).feedback;
        let w = Vector3::from(wrong.landing_point_base.expect("a landing point without the lens too"));
        eprintln!("rim {rim_below} m below: with the lens {:.3} mm from the ideal camera's landing point, ignoring it {:.2} mm, {moved} mask pixels moved", (a - b).norm() * 1e3, (w - a).norm() * 1e3);
        assert!((w - a).norm() > 0.002, "ignoring the lens should cost more than 2 mm");
    }
}

/// The CAM a model would give for `mask` (1 on the mask, 0 elsewhere, at the image's size) with
/// classifier logit `logit`.
fn cam_frame(stamp_ns: u64, mask: &Mask, logit: f32, pose: Isometry3<f64>, target: Isometry3<f64>) -> FrameInput {
    use pourit_core::cam::{Cam, CamGeometry, CamOutput};
    let values = mask.data.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
    let cam = Cam::new(mask.width as usize, mask.height as usize, values).unwrap();
    FrameInput {
        stamp_ns,
        perception: Perception::Cam(CamOutput { cam, logit, geometry: CamGeometry::full(mask.width, mask.height) }),
        poses: Some(ContainerPoses { camera_from_source: pose, camera_from_target: Some(target) }),
        pose_status: PoseStatus::Fresh,
    }
}

fn onset_pipeline(cal: Calibration, onset: pourit_core::onset::OnsetParams) -> Pipeline {
    let mut params = StageParams::default();
    params.source.neck_point_m = [0.0, 0.10, 0.0];
    params.onset = onset;
    Pipeline::new(cal, ValidParams::new(params).unwrap()).unwrap()
}

/// A trickle: it leaves the neck with almost no speed and falls nearly straight down (2.2 cm of
/// horizontal travel over a 10 cm drop); the classifier's probability on it is 0.05.
fn trickle() -> (Calibration, Isometry3<f64>, Stream, Vector3<f64>, Mask) {
    let (cal, pose, s) = scene();
    let stream = Stream { a: 200.0, b: 0.0, ..s };
    let truth = stream.at(stream.s_at_height(stream.start.z - 0.10));
    let mask = rasterise(&cal, &stream, stream.s_at_height(stream.start.z - 0.10) * 1.1, 1.5);
    (cal, pose, stream, truth, mask)
}

#[test]
fn a_trickle_the_classifier_doubts_counts_from_its_second_frame_at_its_landing_point() {
    use pourit_core::feedback::InvalidReason;
    use pourit_core::onset::{source_tilt_rad, OnsetParams};
    let (cal, pose, _, truth, mask) = trickle();
    // the scene's bottle lies on its side (tilt ~95 deg): armed
    assert!(source_tilt_rad(&cal.base_from_camera, &pose, pourit_core::lift::Axis::Y).to_degrees() > 40.0);
    let target = target_pose(&cal, truth + Vector3::new(0.01, 0.0, 0.0));
    let logit = -3.0; // p = 0.047, under [mask]'s 0.5
    let mut pipe = onset_pipeline(cal, OnsetParams::default());
    let first = pipe.process(cam_frame(1_000_000_000, &mask, logit, pose, target), &NoStopwatch).unwrap();
    assert_eq!(first.feedback.invalid_reason, Some(InvalidReason::NoLiquid), "one frame is not evidence yet");
    let second = pipe.process(cam_frame(1_033_333_333, &mask, logit, pose, target), &NoStopwatch).unwrap();
    assert!(second.feedback.valid, "{:?}", second.feedback.invalid_reason);
    let got = Vector3::from(second.feedback.landing_point_base.unwrap());
    assert!((got - truth).norm() < 0.004, "landing {got:?}, truth {truth:?}");
    assert_eq!(second.command.mode, pourit_core::control::CommandMode::Track);
    // without the onset stage the same frames have no liquid
    let mut off = onset_pipeline(cal, OnsetParams { enabled: false, ..OnsetParams::default() });
    for k in 0..3 {
        let out = off.process(cam_frame(1_000_000_000 + k * 33_333_333, &mask, logit, pose, target), &NoStopwatch).unwrap();
        assert_eq!(out.feedback.invalid_reason, Some(InvalidReason::NoLiquid));
    }
}

#[test]
fn a_blob_that_lands_far_from_the_lip_is_no_onset() {
    use pourit_core::feedback::InvalidReason;
    use pourit_core::onset::OnsetParams;
    // the full-speed stream of the scene (it lands 10 cm from the lip): as a relaxed mask it is
    // not a trickle, so no frame counts; through [mask]'s own gate it does at once
    let (cal, pose, stream) = scene();
    let z = stream.start.z - 0.10;
    let truth = stream.at(stream.s_at_height(z));
    let mask = rasterise(&cal, &stream, stream.s_at_height(z) * 1.1, 2.0);
    let target = target_pose(&cal, truth);
    let mut pipe = onset_pipeline(cal, OnsetParams::default());
    for k in 0..4 {
        let out = pipe.process(cam_frame(1_000_000_000 + k * 33_333_333, &mask, -3.0, pose, target), &NoStopwatch).unwrap();
        assert_eq!(out.feedback.invalid_reason, Some(InvalidReason::NoLiquid), "frame {k}");
    }
    let out = pipe.process(cam_frame(2_000_000_000, &mask, 3.0, pose, target), &NoStopwatch).unwrap();
    assert!(out.feedback.valid && ((Vector3::from(out.feedback.landing_point_base.unwrap()) - truth).norm() < 0.004));
}

#[test]
fn no_liquid_under_the_pour_angle() {
    use pourit_core::feedback::InvalidReason;
    use pourit_core::onset::OnsetParams;
    let (cal, pose, _, truth, mask) = trickle();
    let target = target_pose(&cal, truth);
    // a pour angle above the bottle's tilt: the frame is under it, whatever the classifier says
    let above = OnsetParams { pour_angle_deg: 120.0, ..OnsetParams::default() };
    let out = onset_pipeline(cal, above).process(cam_frame(1_000_000_000, &mask, 3.0, pose, target), &NoStopwatch).unwrap();
    assert_eq!(out.feedback.invalid_reason, Some(InvalidReason::NoLiquid));
    let out = onset_pipeline(cal, OnsetParams { no_liquid_below_pour_angle: false, ..above }).process(cam_frame(1_000_000_000, &mask, 3.0, pose, target), &NoStopwatch).unwrap();
    assert!(out.feedback.valid, "{:?}", out.feedback.invalid_reason);
}

#[test]
fn a_frame_through_the_mask_gate_is_processed_as_without_the_onset_stage() {
    use pourit_core::onset::OnsetParams;
    // whatever the onset stage's state (armed here: the bottle lies on its side), a frame whose
    // [mask] mask is found gives the feedback it gives without the stage (record == replay of a
    // daemon that dropped frames does not depend on which frames armed it)
    let (cal, pose, stream) = scene();
    let z = stream.start.z - 0.10;
    let truth = stream.at(stream.s_at_height(z));
    let mask = rasterise(&cal, &stream, stream.s_at_height(z) * 1.1, 2.0);
    let target = target_pose(&cal, truth);
    let on = onset_pipeline(cal, OnsetParams::default()).process(cam_frame(1_000_000_000, &mask, 3.0, pose, target), &NoStopwatch).unwrap();
    let off = onset_pipeline(cal, OnsetParams { enabled: false, ..OnsetParams::default() }).process(cam_frame(1_000_000_000, &mask, 3.0, pose, target), &NoStopwatch).unwrap();
    assert!(on.feedback.valid);
    assert_eq!(format!("{:?}", on.feedback), format!("{:?}", off.feedback));
    assert_eq!(on.mask.mask, off.mask.mask);
}
