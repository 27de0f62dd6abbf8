//! The pure pipeline: one frame's model output (or a ready mask), poses and calibration in;
//! mask, skeleton, polyline, 3D points, feedback and command out. No I/O, no clock, no threads:
//! time comes in as the frame's capture stamp, and stage timings through an injected [`Stopwatch`].

use nalgebra::{Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::cam::{cam_to_image, CamOutput, ImageCam};
use crate::config::{StageParams, ValidParams};
use crate::control::{Command, Controller};
use crate::error::Result;
use crate::feedback::{self, Feedback, InvalidReason, LandingModel};
use crate::frames::{Calibration, ContainerPoses};
use crate::lift::{lift_all, LiftedSet, StreamPlane};
use crate::mask::{filter_components_guided, mask_at_least, passes_gate, EmptyReason, Mask, MaskResult, PredictedStream};
use crate::onset::{source_tilt_rad, OnsetDecision, OnsetEvidence};
use crate::skeleton::Thinner;
use crate::stream::{polyline, Polyline2};
pub use crate::sync::PoseStatus;
use crate::track::{Measurement, StreamTracker, TrackEstimate, TrackState};

/// A monotonic reading in nanoseconds, injected by the shell for stage timings.
pub trait Stopwatch {
    fn now_ns(&self) -> u64;
}

/// A stopwatch that always reads 0: deterministic outputs (tests, golden files).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoStopwatch;

impl Stopwatch for NoStopwatch {
    fn now_ns(&self) -> u64 {
        0
    }
}

/// What the perception side delivers for a frame.
#[derive(Debug, Clone)]
pub enum Perception {
    /// The model's CAM and logit.
    Cam(CamOutput),
    /// A ready binary mask (for example the reference model's); `filter` applies the component
    /// stage (minimum area, neck rule, guided by the track when there is one) to it, otherwise
    /// every set pixel counts.
    Mask { mask: Mask, filter: bool },
}

/// One frame's input.
#[derive(Debug, Clone)]
pub struct FrameInput {
    /// Capture time of the image (ns); the pipeline's clock.
    pub stamp_ns: u64,
    pub perception: Perception,
    pub poses: Option<ContainerPoses>,
    pub pose_status: PoseStatus,
}

/// Per-stage durations (ns) read from the injected stopwatch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageTimings {
    pub cam_ns: u64,
    pub mask_ns: u64,
    pub skeleton_ns: u64,
    pub stream_ns: u64,
    pub lift_ns: u64,
    pub feedback_ns: u64,
    pub control_ns: u64,
}

impl StageTimings {
    pub fn total_ns(&self) -> u64 {
        self.cam_ns + self.mask_ns + self.skeleton_ns + self.stream_ns + self.lift_ns + self.feedback_ns + self.control_ns
    }
}

impl FrameOutput {
    /// The normalised CAM on image pixels, for pictures (`None` without a CAM).
    pub fn image_cam(&self) -> Option<ImageCam> {
        let cam = self.cam.as_ref()?;
        cam_to_image(cam, self.mask.mask.width, self.mask.mask.height).ok()
    }
}

/// Everything the daemon, the CLI and overlays need about one frame.
#[derive(Debug, Clone)]
pub struct FrameOutput {
    pub stamp_ns: u64,
    pub liquid_probability: f32,
    /// The model's CAM output the mask came from (only for CAM input); [`FrameOutput::image_cam`]
    /// maps it onto the image for pictures.
    pub cam: Option<CamOutput>,
    pub mask: MaskResult,
    pub skeleton: Mask,
    pub polyline: Option<Polyline2>,
    /// The projected source-container neck (image coordinates).
    pub neck_uv: Option<[f64; 2]>,
    pub plane: Option<StreamPlane>,
    /// Every mask pixel lifted.
    pub mask_points: LiftedSet,
    /// Every simplified polyline vertex lifted (the 3D polyline).
    pub polyline_points: LiftedSet,
    pub feedback: Feedback,
    /// The target mouth radius the feedback used (for overlays).
    pub mouth_radius_m: f64,
    pub command: Command,
    pub timings: StageTimings,
}

/// The pipeline: calibration, parameters and the state that persists between frames.
#[derive(Debug, Clone)]
pub struct Pipeline {
    calibration: Calibration,
    params: StageParams,
    thinner: Thinner,
    /// The stream tracker (`None` with `tracking.enabled = false`).
    tracker: Option<StreamTracker>,
    controller: Controller,
    /// The onset stage's run of armed frames (onset.rs).
    onset: OnsetEvidence,
}

impl Pipeline {
    /// Builds the pipeline from parameters validated once (at load, or by [`ValidParams::new`]);
    /// only the calibration, which may come from the input stream, is checked here.
    pub fn new(calibration: Calibration, params: ValidParams) -> Result<Self> {
        calibration.intrinsics.validate()?;
        let params = *params.get();
        let tracker = params.tracking.enabled.then(|| StreamTracker::from_valid(params.tracking));
        Ok(Self { calibration, params, thinner: Thinner::default(), tracker, controller: Controller::new(params.control), onset: OnsetEvidence::default() })
    }

    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    pub fn params(&self) -> &StageParams {
        &self.params
    }

    /// The projected neck of the source container.
    fn neck_uv(&self, poses: Option<&ContainerPoses>) -> Option<Point2<f64>> {
        let p = poses?;
        let neck_cam = p.camera_from_source * Point3::from(self.params.source.neck_point_m);
        self.calibration.intrinsics.project(&neck_cam)
    }

    /// The stream the tracker predicts for `stamp_ns`, in image pixels: the projected neck, then
    /// the track's landing and lowest points predicted to the stamp (lowest first: the stream
    /// runs neck -> lowest visible point -> landing point) and projected with the calibration.
    /// `None` without a track (or tracking off), without a projected neck, or when neither point
    /// projects (behind the camera).
    fn predicted_stream(&self, stamp_ns: u64, neck: Option<Point2<f64>>) -> Option<PredictedStream> {
        let neck = neck?;
        let estimate = self.tracker.as_ref()?.predict(stamp_ns)?;
        let camera_from_base = self.calibration.base_from_camera.inverse();
        let mut vertices = vec![neck];
        for p_base in [estimate.lowest_base, estimate.landing_base].into_iter().flatten() {
            if let Some(uv) = self.calibration.intrinsics.project(&(camera_from_base * Point3::from(p_base))) {
                vertices.push(uv);
            }
        }
        PredictedStream::new(vertices)
    }

    /// Processes one frame.
    pub fn process(&mut self, input: FrameInput, clock: &dyn Stopwatch) -> Result<FrameOutput> {
        let k = self.calibration.intrinsics;
        let (w, h) = (k.width, k.height);
        let mut timings = StageTimings::default();
        let mut t = clock.now_ns();
        let mut lap = |slot: &mut u64| {
            let now = clock.now_ns();
            *slot = now.saturating_sub(t);
            t = now;
        };
        let neck = self.neck_uv(input.poses.as_ref());
        // The track's prediction for this frame, before the tracker sees the frame: it guides the
        // component choice (mask.rs).
        let predicted = self.predicted_stream(input.stamp_ns, neck);
        // The onset stage (onset.rs): tilted past the pour angle, the stream not established yet.
        let tilt = input.poses.as_ref().map(|p| source_tilt_rad(&self.calibration.base_from_camera, &p.camera_from_source, self.params.onset.source_up_axis));
        let mut onset = self.onset.decide(&self.params.onset, tilt);
        // whether the frame passed [mask]'s own classifier gate (an oracle's mask always does)
        let mut strict = true;

        // CAM -> mask.
        let (probability, image_cam, mask) = match input.perception {
            Perception::Cam(out) => {
                // The image-sized CAM is only built for pictures (FrameOutput::image_cam): the
                // mask is computed where the CAM can reach the threshold.
                let prob = out.probability();
                // `[mask]` first: a frame whose own mask it finds is processed as without the
                // onset stage (so it does not depend on the stage's state); an armed frame it
                // leaves empty gets the onset's gate and neck distance
                strict = passes_gate(out.logit, &self.params.mask);
                let cam_mask = |mp: &crate::mask::MaskParams| -> Result<MaskResult> {
                    Ok(match passes_gate(out.logit, mp) {
                        true => filter_components_guided(&mask_at_least(&out, w, h, mp.sigma as f32)?, neck, predicted.as_ref(), mp),
                        false => MaskResult::classifier_negative(w, h),
                    })
                };
                let mut m = cam_mask(&self.params.mask)?;
                if onset == OnsetDecision::Armed && m.empty_reason.is_some() {
                    m = cam_mask(&self.params.onset.armed_mask_params(&self.params.mask))?;
                    strict = false;
                }
                lap(&mut timings.cam_ns);
                (prob, Some(out), m)
            }
            Perception::Mask { mask, filter } => {
                // a ready mask (an oracle's) is not the classifier's: the onset stage stays out
                onset = OnsetDecision::Idle;
                if mask.width != w || mask.height != h {
                    return Err(crate::error::Error::Shape {
                        what: "mask",
                        reason: format!("mask is {}x{} but the camera is {w}x{h}", mask.width, mask.height),
                    });
                }
                let m = if filter {
                    filter_components_guided(&mask, neck, predicted.as_ref(), &self.params.mask)
                } else {
                    let n = mask.count();
                    MaskResult {
                        raw_pixels: n,
                        components_found: usize::from(n > 0),
                        components_kept: usize::from(n > 0),
                        components_rejected_by_track: 0,
                        empty_reason: (n == 0).then_some(EmptyReason::BelowThreshold),
                        mask,
                    }
                };
                (1.0, None, m)
            }
        };
        lap(&mut timings.mask_ns);

        let skeleton = self.thinner.thin(&mask.mask);
        lap(&mut timings.skeleton_ns);
        let line = polyline(&skeleton, neck, &self.params.stream);
        lap(&mut timings.stream_ns);

        let mask_pixels = mask.mask.count();
        let invalid = |reason| Feedback::invalid(input.stamp_ns, reason, probability, mask_pixels);
        let mut plane = None;
        let mut mask_points = LiftedSet::default();
        let mut polyline_points = LiftedSet::default();
        let mut path_points: Vec<Vector3<f64>> = Vec::new();
        let mut feedback = match (&input.poses, input.pose_status) {
            (None, _) => invalid(InvalidReason::NoSourcePose),
            (Some(_), PoseStatus::Stale) => invalid(InvalidReason::StalePose),
            (Some(_), PoseStatus::Unhealthy) => invalid(InvalidReason::UnhealthyPose),
            (Some(poses), PoseStatus::Fresh) => match StreamPlane::new(&self.calibration, &poses.camera_from_source, &self.params.lift) {
                Err(_) => invalid(InvalidReason::DegenerateGeometry),
                Ok(pl) => {
                    plane = Some(pl);
                    let lp = &self.params.lift;
                    mask_points = lift_all(&self.calibration, &pl, mask.mask.pixels().into_iter().map(|[u, v]| [u as f64, v as f64]), lp);
                    if let Some(line) = &line {
                        polyline_points = lift_all(&self.calibration, &pl, line.vertices_px.iter().copied(), lp);
                        let path = lift_all(&self.calibration, &pl, line.path_px.iter().map(|&[u, v]| [u as f64, v as f64]), lp);
                        path_points = path.points.iter().map(|p| Vector3::from(p.base)).collect();
                    }
                    Feedback::invalid(input.stamp_ns, InvalidReason::NoLiquid, probability, mask_pixels)
                }
            },
        };
        lap(&mut timings.lift_ns);

        if let Some(pl) = plane {
            feedback = self.feedback(input.stamp_ns, probability, &mask, &mask_points, &polyline_points, &path_points, &pl, input.poses.as_ref());
        }
        if onset == OnsetDecision::Armed {
            // an armed frame's relaxed mask counts after enough evidence: it lands near the lip, as
            // a trickle does, in a run of agreeing frames; what passes `[mask]`'s gate always counts
            let lip = input.poses.as_ref().map(|p| self.calibration.base_from_camera * p.camera_from_source * Point3::from(self.params.source.neck_point_m));
            let near_lip = |f: &Feedback| match (f.valid, f.landing_point_base, lip) {
                (true, Some(l), Some(lip)) => (l[0] - lip.x).hypot(l[1] - lip.y) <= self.params.onset.max_reach_m,
                _ => false,
            };
            let evidence = mask.mask.centroid().filter(|_| strict || near_lip(&feedback));
            if !self.onset.observe(&self.params.onset, evidence, strict) && !strict && feedback.valid {
                feedback = invalid(InvalidReason::NoLiquid);
            }
        }
        if onset == OnsetDecision::BelowPourAngle && self.params.onset.no_liquid_below_pour_angle && feedback.valid {
            feedback = invalid(InvalidReason::NoLiquid);
        }
        if let Some(tracker) = self.tracker.as_mut() {
            // A frame without a target pose cannot be steered on, whatever perception saw.
            let measurement = match Measurement::from_feedback(&feedback) {
                Measurement::PerceptionGap if input.poses.as_ref().and_then(|p| p.camera_from_target).is_none() => Measurement::Lost,
                m => m,
            };
            let estimate = tracker.update(input.stamp_ns, &measurement);
            // A perception gap, or an observation the gate refused (a distractor, a one-frame
            // outlier): the command follows the track's prediction, not the frame.
            if matches!(measurement, Measurement::PerceptionGap) || estimate.gated {
                self.predict_feedback(&mut feedback, &estimate, input.poses.as_ref());
            }
            feedback.track = Some(estimate);
        }
        lap(&mut timings.feedback_ns);
        let command = self.controller.update(input.stamp_ns, Some(&feedback));
        lap(&mut timings.control_ns);

        Ok(FrameOutput {
            stamp_ns: input.stamp_ns,
            liquid_probability: probability,
            cam: image_cam,
            mask,
            skeleton,
            polyline: line,
            neck_uv: neck.map(|p| [p.x, p.y]),
            plane,
            mask_points,
            polyline_points,
            feedback,
            mouth_radius_m: self.params.target.mouth_radius_m,
            command,
            timings,
        })
    }

    /// Turns the feedback of a perception gap or of a gated observation into predicted feedback
    /// when the tracker predicted through it: the tracker's landing and lowest points, with
    /// offset, distance and inside_mouth from this frame's mouth centre; `predicted_from` keeps a
    /// gap's own reason (none for a gated observation, whose `track.gated` says why).
    fn predict_feedback(&self, fb: &mut Feedback, estimate: &TrackEstimate, poses: Option<&ContainerPoses>) {
        let (TrackState::Predicted { .. }, Some(landing), Some(lowest), Some(camera_from_target)) =
            (estimate.state, estimate.landing_base, estimate.lowest_base, poses.and_then(|p| p.camera_from_target))
        else {
            return;
        };
        let mouth = feedback::mouth_center_base(&self.calibration.base_from_camera, &camera_from_target, &self.params.target);
        let (off, d, inside) = feedback::offset_to_mouth(&Vector3::from(landing), &mouth, &self.params.target);
        fb.predicted_from = fb.invalid_reason.take();
        fb.valid = true;
        fb.lowest_point_base = Some(lowest);
        fb.landing_point_base = Some(landing);
        fb.landing_model = Some(LandingModel::Predicted);
        fb.mouth_center_base = Some([mouth.x, mouth.y, mouth.z]);
        fb.offset_base_xy = Some([off.x, off.y]);
        fb.distance_m = Some(d);
        fb.inside_mouth = Some(inside);
    }

    #[allow(clippy::too_many_arguments)]
    fn feedback(
        &self,
        stamp_ns: u64,
        probability: f32,
        mask: &MaskResult,
        mask_points: &LiftedSet,
        polyline_points: &LiftedSet,
        path_points: &[Vector3<f64>],
        plane: &StreamPlane,
        poses: Option<&ContainerPoses>,
    ) -> Feedback {
        let mask_pixels = mask.mask.count();
        let invalid = |reason| Feedback::invalid(stamp_ns, reason, probability, mask_pixels);
        match mask.empty_reason {
            Some(EmptyReason::ClassifierNegative) => return invalid(InvalidReason::NoLiquid),
            Some(_) => return invalid(InvalidReason::EmptyMask),
            None => {}
        }
        let Some(lowest) = feedback::lowest_point(&mask_points.points) else {
            return invalid(InvalidReason::DegenerateGeometry);
        };
        let mut fb = invalid(InvalidReason::NoStream);
        fb.lowest_point_base = Some(lowest.base);
        let vertices: Vec<Vector3<f64>> = polyline_points.points.iter().map(|p| Vector3::from(p.base)).collect();
        fb.stream_length_m = feedback::polyline_length(&vertices);
        if path_points.len() < 2 {
            return fb;
        }
        let Some(camera_from_target) = poses.and_then(|p| p.camera_from_target) else {
            fb.invalid_reason = Some(InvalidReason::NoTargetPose);
            return fb;
        };
        let base_from_camera = self.calibration.base_from_camera;
        let mouth = feedback::mouth_center_base(&base_from_camera, &camera_from_target, &self.params.target);
        fb.mouth_center_base = Some([mouth.x, mouth.y, mouth.z]);
        let normal_base = base_from_camera.rotation * plane.normal_camera.into_inner();
        // Fit on a subsampled path (every pixel is redundant for a smooth curve).
        let stride = (path_points.len() / 48).max(1);
        let mut fit: Vec<Vector3<f64>> = path_points.iter().step_by(stride).copied().collect();
        if let Some(last) = path_points.last() {
            if fit.last() != Some(last) {
                fit.push(*last);
            }
        }
        match feedback::landing_point(&fit, &normal_base, mouth.z, &self.params.feedback) {
            Err(reason) => {
                fb.invalid_reason = Some(reason);
                fb
            }
            Ok((landing, model)) => {
                let (off, d, inside) = feedback::offset_to_mouth(&landing, &mouth, &self.params.target);
                fb.landing_point_base = Some([landing.x, landing.y, landing.z]);
                fb.landing_model = Some(model);
                fb.offset_base_xy = Some([off.x, off.y]);
                fb.distance_m = Some(d);
                fb.inside_mouth = Some(inside);
                fb.valid = true;
                fb.invalid_reason = None;
                fb
            }
        }
    }
}
