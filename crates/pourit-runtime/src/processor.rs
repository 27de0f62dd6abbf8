//! The frame processor: the sequential state of the frame path (the calibration, the pose
//! histories, the pipeline with its controller) and the three steps of a frame:
//!
//! 1. [`FrameProcessor::admit`] (sequential, cheap): the checks that need no pixels (calibration
//!    known, capture stamp after the previous image's, the picture's size from its header),
//!    pose pairing by capture time, the oracle mask of the frame;
//! 2. [`perceive`] (pure in the frame, so any worker thread may run it): the pixels decoded and
//!    the CAM inferred by a [`Perceiver`] (or the oracle mask decoded);
//! 3. [`FrameProcessor::finish`] (sequential, in admission order): the pipeline and the
//!    format's typed output messages.
//!
//! [`FrameProcessor::process_image`] runs the three in a row (`infer`, `bench`, tests); the frame
//! loop ([`crate::frame_loop`]) runs step 2 on its workers. Time is the image's capture stamp;
//! stage timings come from the caller's [`Stopwatch`] and go into [`FrameTimings`] only, never
//! into messages.

use std::collections::BTreeMap;

use image::RgbImage;
use pourit_core::cam::CamOutput;
use pourit_core::camera::Intrinsics;
use pourit_core::config::{StageParams, ValidParams};
use pourit_core::frames::Calibration;
use pourit_core::mask::Mask;
use pourit_core::nalgebra::Isometry3;
use pourit_core::pipeline::{FrameInput, FrameOutput, Perception, Pipeline, StageTimings, Stopwatch};
use pourit_core::preprocess::RgbView;
use pourit_core::sync::{pair, Pairing, PoseHealth, PoseHistory};
use pourit_model::{CamModel, Inference, ModelError};
use pourit_session::inputs::{ImageMsg, Input, InputIssue};
use pourit_session::outputs::{self, OutputOptions};
use pourit_session::proto::GroundTruth;
use pourit_session::writer::OutMessage;
use pourit_session::SessionError;

use crate::pixels::{self, PixelError};

/// What turns an image into a CAM (the ONNX model, or a test double). `Send`: the frame loop
/// runs each perceiver on a worker thread of its own.
pub trait Perceiver: Send {
    /// The CAM output with its preprocess and inference durations, timed on `clock`.
    fn perceive(&mut self, rgb: &RgbView<'_>, calibration: &Calibration, camera_from_source: Option<&Isometry3<f64>>, clock: &dyn Stopwatch) -> Result<Inference, ModelError>;
}

impl Perceiver for CamModel {
    fn perceive(&mut self, rgb: &RgbView<'_>, calibration: &Calibration, camera_from_source: Option<&Isometry3<f64>>, clock: &dyn Stopwatch) -> Result<Inference, ModelError> {
        self.infer(rgb, calibration, camera_from_source, clock)
    }
}

impl<T: Perceiver + ?Sized> Perceiver for Box<T> {
    fn perceive(&mut self, rgb: &RgbView<'_>, calibration: &Calibration, camera_from_source: Option<&Isometry3<f64>>, clock: &dyn Stopwatch) -> Result<Inference, ModelError> {
        (**self).perceive(rgb, calibration, camera_from_source, clock)
    }
}

/// Why an image was not processed: the one type for a frame that gives no output, with a typed
/// reason ([`FrameSkip::kind`] is its name in summaries and the status).
#[derive(Debug, thiserror::Error)]
pub enum FrameSkip {
    #[error("image at {stamp_ns} ns: dropped: a newer image (at {newer_ns} ns) arrived before a worker was free")]
    Dropped { stamp_ns: u64, newer_ns: u64 },
    #[error("image at {stamp_ns} ns: no camera calibration and hand-eye yet (session has no /camera/calibration or /tf/base_from_camera, and no config gave them)")]
    NoCalibration { stamp_ns: u64 },
    #[error("image at {stamp_ns} ns: cannot decode {format:?} payload: {source}")]
    CorruptImage { stamp_ns: u64, format: String, source: PixelError },
    #[error("image at {stamp_ns} ns: {width}x{height}, but the calibration is {cal_width}x{cal_height}")]
    WrongImageSize { stamp_ns: u64, width: u32, height: u32, cal_width: u32, cal_height: u32 },
    #[error("image at {stamp_ns} ns: capture time not after the previous image's ({previous_ns} ns)")]
    NonMonotonic { stamp_ns: u64, previous_ns: u64 },
    #[error("image at {stamp_ns} ns: no oracle mask with this capture stamp (--oracle-mask expects /camera/mask before each image)")]
    NoOracleMask { stamp_ns: u64 },
    #[error("image at {stamp_ns} ns: oracle mask: {source}")]
    BadOracleMask { stamp_ns: u64, source: PixelError },
    #[error("image at {stamp_ns} ns: building the pipeline: {source}")]
    Pipeline { stamp_ns: u64, source: pourit_core::Error },
    #[error("image at {stamp_ns} ns: {source}")]
    Perception { stamp_ns: u64, source: ModelError },
    #[error("image at {stamp_ns} ns: {source}")]
    Processing { stamp_ns: u64, source: pourit_core::Error },
    #[error("image at {stamp_ns} ns: encoding the outputs: {source}")]
    Encoding { stamp_ns: u64, source: SessionError },
}

impl FrameSkip {
    /// [`FrameSkip::Dropped`]'s kind: frames the live loop replaced by a newer one (counted apart
    /// from the frames skipped for a fault).
    pub const DROPPED: &'static str = "dropped";

    pub fn kind(&self) -> &'static str {
        match self {
            FrameSkip::Dropped { .. } => Self::DROPPED,
            FrameSkip::NoCalibration { .. } => "no_calibration",
            FrameSkip::CorruptImage { .. } => "corrupt_image",
            FrameSkip::WrongImageSize { .. } => "wrong_image_size",
            FrameSkip::NonMonotonic { .. } => "non_monotonic_image",
            FrameSkip::NoOracleMask { .. } => "no_oracle_mask",
            FrameSkip::BadOracleMask { .. } => "bad_oracle_mask",
            FrameSkip::Pipeline { .. } | FrameSkip::Perception { .. } | FrameSkip::Processing { .. } | FrameSkip::Encoding { .. } => "processing_error",
        }
    }

    /// Whether the image itself is bad (its bytes, size or stamp), rather than the run's state.
    pub fn is_bad_input(&self) -> bool {
        matches!(self, FrameSkip::CorruptImage { .. } | FrameSkip::WrongImageSize { .. } | FrameSkip::NonMonotonic { .. } | FrameSkip::BadOracleMask { .. })
    }
}

/// Durations of one frame's steps (ns), from the injected stopwatch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FrameTimings {
    pub decode_ns: u64,
    pub preprocess_ns: u64,
    pub inference_ns: u64,
    pub pipeline: StageTimings,
    pub encode_ns: u64,
}

/// One processed frame.
#[derive(Debug, Clone)]
pub struct Processed {
    pub rgb: RgbImage,
    pub output: FrameOutput,
    pub pairing: Pairing,
    pub calibration: Calibration,
    /// The perceiver's raw CAM output (network-resolution CAM, logit, crop), as it entered the
    /// pipeline (`None` with an oracle mask).
    pub cam: Option<CamOutput>,
    /// The format's typed output messages (overlay annotations, scene, feedback, command; the
    /// mask and CAM pictures when the options ask for them), in that order; each sink routes
    /// them by [`pourit_session::topics::Topic`].
    pub messages: Vec<OutMessage>,
    pub timings: FrameTimings,
}

impl Processed {
    /// The JSON line of this frame that replay writes and the daemon mirrors.
    pub fn feedback_json(&self) -> serde_json::Value {
        serde_json::json!({
            "stamp_ns": self.output.stamp_ns,
            "feedback": self.output.feedback,
            "command": self.output.command,
            "pose_status": self.pairing.status,
            "source_pose_skew_ns": self.pairing.source_skew_ns,
            "target_pose_skew_ns": self.pairing.target_skew_ns,
        })
    }
}

/// Oracle masks (and ground-truth records) kept waiting for their image at most (two seconds at
/// 30 Hz).
pub const MAX_ORACLE_MASKS: usize = 64;

/// The perceiver of a run that takes oracle masks and has no model.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoModel;

impl Perceiver for NoModel {
    fn perceive(&mut self, _: &RgbView<'_>, _: &Calibration, _: Option<&Isometry3<f64>>, _: &dyn Stopwatch) -> Result<Inference, ModelError> {
        Err(ModelError::NoModel)
    }
}

/// The processor's sequential state.
pub struct FrameProcessor {
    params: ValidParams,
    options: OutputOptions,
    intrinsics: Option<Intrinsics>,
    base_from_camera: Option<Isometry3<f64>>,
    /// The pipeline with the calibration epoch it was built for.
    pipeline: Option<(u64, Pipeline)>,
    /// Incremented when the calibration changes.
    calibration_epoch: u64,
    source: PoseHistory,
    target: PoseHistory,
    health: PoseHealth,
    last_image_ns: Option<u64>,
    /// Oracle masks by capture stamp, waiting for their image (`None`: the perceiver runs).
    oracle_masks: Option<BTreeMap<u64, ImageMsg>>,
    /// Ground truth by capture time (synthetic sessions).
    ground_truth: BTreeMap<u64, GroundTruth>,
}

impl FrameProcessor {
    /// `fallback`: calibration used until (unless) the inputs provide their own.
    pub fn new(params: ValidParams, fallback: Option<Calibration>, options: OutputOptions) -> Self {
        Self {
            params,
            options,
            intrinsics: fallback.map(|c| c.intrinsics),
            base_from_camera: fallback.map(|c| c.base_from_camera),
            pipeline: None,
            calibration_epoch: 0,
            source: PoseHistory::default(),
            target: PoseHistory::default(),
            health: PoseHealth::new(params.pose_health),
            last_image_ns: None,
            oracle_masks: None,
            ground_truth: BTreeMap::new(),
        }
    }

    /// Takes each frame's liquid mask from the oracle-mask input (paired by capture stamp)
    /// instead of running the perceiver; the mask goes through the component filter and every
    /// later stage as a model's would.
    pub fn with_oracle_masks(mut self) -> Self {
        self.oracle_masks = Some(BTreeMap::new());
        self
    }

    /// Whether frames are perceived from oracle masks.
    pub fn oracle_masks(&self) -> bool {
        self.oracle_masks.is_some()
    }

    pub fn params(&self) -> &StageParams {
        &self.params
    }

    /// The current calibration, when both intrinsics and hand-eye are known.
    pub fn calibration(&self) -> Option<Calibration> {
        Some(Calibration { intrinsics: self.intrinsics?, base_from_camera: self.base_from_camera? })
    }

    /// The ground truth recorded for the image of capture stamp `stamp_ns` (synthetic sessions).
    pub fn ground_truth(&self, stamp_ns: u64) -> Option<&GroundTruth> {
        self.ground_truth.get(&stamp_ns)
    }

    fn set_calibration(&mut self, intrinsics: Option<Intrinsics>, base_from_camera: Option<Isometry3<f64>>) {
        let changed = (intrinsics.is_some() && intrinsics != self.intrinsics) || (base_from_camera.is_some() && base_from_camera != self.base_from_camera);
        if let Some(k) = intrinsics {
            self.intrinsics = Some(k);
        }
        if let Some(t) = base_from_camera {
            self.base_from_camera = Some(t);
        }
        if changed {
            // A new calibration restarts the pipeline (and its controller) at the next frame
            // admitted under it (frames admitted before still finish with the old one).
            self.calibration_epoch += 1;
        }
    }

    /// Feeds a non-image input; what is not used is an [`InputIssue`] (the caller counts it).
    /// Images go through [`Self::admit`].
    pub fn handle(&mut self, input: Input) -> Result<(), InputIssue> {
        match input {
            Input::Calibration(k) => {
                if !self.params.limits.allows(k.width, k.height) {
                    return Err(InputIssue::CalibrationTooLarge { width: k.width, height: k.height, max_pixels: self.params.limits.max_image_pixels });
                }
                self.set_calibration(Some(k), None)
            }
            Input::HandEye { base_from_camera, .. } => self.set_calibration(None, Some(base_from_camera)),
            Input::SourcePose { stamp_ns, camera_from_source } => {
                self.source.push(stamp_ns, camera_from_source).map_err(|reason| InputIssue::PoseRejected { topic: pourit_session::topics::Topic::SourcePose, stamp_ns, reason })?;
                self.health.update(&camera_from_source);
            }
            Input::TargetPose { stamp_ns, camera_from_target } => {
                self.target.push(stamp_ns, camera_from_target).map_err(|reason| InputIssue::PoseRejected { topic: pourit_session::topics::Topic::TargetPose, stamp_ns, reason })?
            }
            Input::GroundTruth(g) => {
                self.ground_truth.insert(g.stamp_ns, g);
                // Bounded: ground truth is looked up for the frame just processed.
                while self.ground_truth.len() > MAX_ORACLE_MASKS {
                    self.ground_truth.pop_first();
                }
            }
            Input::OracleMask(m) => {
                if let Some(masks) = self.oracle_masks.as_mut() {
                    masks.insert(m.stamp_ns, m);
                    while masks.len() > MAX_ORACLE_MASKS {
                        masks.pop_first();
                    }
                }
            }
            Input::Image(_) => {}
        }
        Ok(())
    }

    /// Processes one image on this thread: [`Self::admit`], [`perceive`], [`Self::finish`].
    pub fn process_image(&mut self, img: &ImageMsg, perceiver: &mut dyn Perceiver, clock: &dyn Stopwatch) -> Result<Processed, FrameSkip> {
        let admitted = self.admit(img.clone())?;
        let perceived = perceive(admitted, Some(perceiver), clock);
        self.finish(perceived, clock)
    }

    /// The first, sequential step of a frame: the checks that need no pixels, pose pairing and
    /// the oracle mask. What it returns may be perceived anywhere ([`perceive`]) and must then be
    /// given to [`Self::finish`] in the order the images were admitted.
    pub fn admit(&mut self, img: ImageMsg) -> Result<Admitted, FrameSkip> {
        let stamp_ns = img.stamp_ns;
        let Some(calibration) = self.calibration() else { return Err(FrameSkip::NoCalibration { stamp_ns }) };
        if let Some(prev) = self.last_image_ns {
            if stamp_ns <= prev {
                return Err(FrameSkip::NonMonotonic { stamp_ns, previous_ns: prev });
            }
        }
        let k = calibration.intrinsics;
        // The size first: a picture that is not the camera's is never decompressed.
        let (width, height) = pixels::picture_size(&img).map_err(|source| FrameSkip::CorruptImage { stamp_ns, format: img.format.clone(), source })?;
        if (width, height) != (k.width, k.height) {
            return Err(FrameSkip::WrongImageSize { stamp_ns, width, height, cal_width: k.width, cal_height: k.height });
        }
        pixels::check_raw(&img).map_err(|source| FrameSkip::CorruptImage { stamp_ns, format: img.format.clone(), source })?;
        self.last_image_ns = Some(stamp_ns);
        let max_skew_ns = self.params.sync.max_pose_skew_ms.saturating_mul(1_000_000);
        let pairing = pair(&self.source, &self.target, stamp_ns, max_skew_ns, self.health.healthy());
        let oracle = match self.oracle_masks.as_mut() {
            Some(masks) => {
                let m = masks.remove(&stamp_ns).ok_or(FrameSkip::NoOracleMask { stamp_ns })?;
                // Older masks can no longer find their image.
                masks.retain(|s, _| *s > stamp_ns);
                Some(m)
            }
            None => None,
        };
        Ok(Admitted { image: img, calibration, calibration_epoch: self.calibration_epoch, pairing, oracle })
    }

    /// The last, sequential step of a frame: the pipeline (its controller) and the output
    /// messages. Frames must come in the order [`Self::admit`] returned them.
    pub fn finish(&mut self, perceived: Result<Perceived, FrameSkip>, clock: &dyn Stopwatch) -> Result<Processed, FrameSkip> {
        let Perceived { stamp_ns, rgb, calibration, calibration_epoch, pairing, perception, decode_ns } = perceived?;
        // A calibration that changed since the pipeline was built restarts it (and its controller).
        if self.pipeline.as_ref().is_some_and(|(epoch, _)| *epoch != calibration_epoch) {
            self.pipeline = None;
        }
        let pipeline = match &mut self.pipeline {
            Some((_, p)) => p,
            empty => &mut empty.insert((calibration_epoch, Pipeline::new(calibration, self.params).map_err(|source| FrameSkip::Pipeline { stamp_ns, source })?)).1,
        };
        let (perception, cam, preprocess_ns, inference_ns) = match perception {
            Sensed::Oracle { mask, decode_ns } => (Perception::Mask { mask, filter: true }, None, decode_ns, 0),
            Sensed::Cam(result) => {
                let Inference { output, preprocess_ns, inference_ns } = result.map_err(|source| FrameSkip::Perception { stamp_ns, source })?;
                (Perception::Cam(output.clone()), Some(output), preprocess_ns, inference_ns)
            }
        };
        let output = pipeline
            .process(FrameInput { stamp_ns, perception, poses: pairing.poses, pose_status: pairing.status }, clock)
            .map_err(|source| FrameSkip::Processing { stamp_ns, source })?;
        let t1 = clock.now_ns();
        let messages = outputs::frame_messages(&output, &pairing, &calibration, &self.params, &self.options).map_err(|source| FrameSkip::Encoding { stamp_ns, source })?;
        let encode_ns = clock.now_ns().saturating_sub(t1);
        let timings = FrameTimings { decode_ns, preprocess_ns, inference_ns, pipeline: output.timings, encode_ns };
        Ok(Processed { rgb, output, pairing, calibration, cam, messages, timings })
    }
}

/// An admitted frame between [`FrameProcessor::admit`] and [`perceive`]: its picture still
/// compressed.
#[derive(Debug, Clone)]
pub struct Admitted {
    image: ImageMsg,
    pub calibration: Calibration,
    /// Which calibration the frame was admitted under (changes restart the pipeline).
    calibration_epoch: u64,
    pub pairing: Pairing,
    /// The frame's oracle mask, still compressed (oracle-mask mode).
    oracle: Option<ImageMsg>,
}

impl Admitted {
    pub fn stamp_ns(&self) -> u64 {
        self.image.stamp_ns
    }

    /// Whether the frame needs a perceiver (no oracle mask).
    pub fn needs_perceiver(&self) -> bool {
        self.oracle.is_none()
    }
}

/// What the perception step found: the model's CAM, or the oracle's mask.
#[derive(Debug)]
enum Sensed {
    Cam(Result<Inference, ModelError>),
    Oracle { mask: Mask, decode_ns: u64 },
}

/// A perceived frame, ready for [`FrameProcessor::finish`].
#[derive(Debug)]
pub struct Perceived {
    pub stamp_ns: u64,
    pub rgb: RgbImage,
    pub calibration: Calibration,
    calibration_epoch: u64,
    pub pairing: Pairing,
    perception: Sensed,
    pub decode_ns: u64,
}

/// The second step of a frame, pure in it (any thread may run it): the pixels decoded, then the
/// CAM inferred by `perceiver` (or the oracle mask decoded). `None`: no perceiver (oracle masks).
pub fn perceive(a: Admitted, perceiver: Option<&mut dyn Perceiver>, clock: &dyn Stopwatch) -> Result<Perceived, FrameSkip> {
    let Admitted { image, calibration, calibration_epoch, pairing, oracle } = a;
    let stamp_ns = image.stamp_ns;
    let t0 = clock.now_ns();
    let rgb = pixels::rgb_from_message(&image).map_err(|source| FrameSkip::CorruptImage { stamp_ns, format: image.format.clone(), source })?;
    let decode_ns = clock.now_ns().saturating_sub(t0);
    let k = calibration.intrinsics;
    if rgb.dimensions() != (k.width, k.height) {
        return Err(FrameSkip::WrongImageSize { stamp_ns, width: rgb.width(), height: rgb.height(), cal_width: k.width, cal_height: k.height });
    }
    let perception = match oracle {
        Some(m) => {
            let t = clock.now_ns();
            let mask = pixels::mask_from_message(&m, rgb.width(), rgb.height()).map_err(|source| FrameSkip::BadOracleMask { stamp_ns, source })?;
            Sensed::Oracle { mask, decode_ns: clock.now_ns().saturating_sub(t) }
        }
        None => {
            let view = RgbView { width: rgb.width(), height: rgb.height(), data: rgb.as_raw() };
            Sensed::Cam(match perceiver {
                Some(p) => p.perceive(&view, &calibration, pairing.poses.as_ref().map(|p| &p.camera_from_source), clock),
                None => Err(ModelError::NoModel),
            })
        }
    };
    Ok(Perceived { stamp_ns, rgb, calibration, calibration_epoch, pairing, perception, decode_ns })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pourit_core::cam::{Cam, CamGeometry};
    use pourit_core::feedback::InvalidReason;
    use pourit_core::pipeline::{NoStopwatch, PoseStatus};
    use pourit_core::sync::PoseRejection;
    use pourit_session::inputs::RawLayout;
    use pourit_session::proto;
    use pourit_session::topics::Topic;

    /// A perceiver that reports "no liquid" (negative logit) and counts its calls.
    struct NoLiquid(usize);

    impl Perceiver for NoLiquid {
        fn perceive(&mut self, rgb: &RgbView<'_>, _: &Calibration, _: Option<&Isometry3<f64>>, _: &dyn Stopwatch) -> Result<Inference, ModelError> {
            self.0 += 1;
            let cam = Cam::new(4, 4, vec![0.0; 16]).map_err(|e| ModelError::Inference { path: "no-liquid".into(), source: pourit_model::InferenceError::Cam(e) })?;
            Ok(Inference { output: CamOutput { cam, logit: -3.0, geometry: CamGeometry::full(rgb.width, rgb.height) }, preprocess_ns: 0, inference_ns: 0 })
        }
    }

    /// A camera looking along base +x (its y axis is base down).
    fn base_from_camera() -> Isometry3<f64> {
        use pourit_core::nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
        let r = Rotation3::from_matrix_unchecked(Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0));
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::from_rotation_matrix(&r))
    }

    fn calibration() -> Calibration {
        Calibration { intrinsics: Intrinsics::new(100.0, 100.0, 15.5, 11.5, 32, 24).unwrap(), base_from_camera: base_from_camera() }
    }

    fn png_image(w: u32, h: u32) -> Vec<u8> {
        outputs::png(w, h, &vec![90u8; (w * h * 3) as usize], image::ExtendedColorType::Rgb8).unwrap()
    }

    fn image_at(ms: u64) -> ImageMsg {
        ImageMsg { raw: None, stamp_ns: ms * 1_000_000, format: "png".into(), data: png_image(32, 24) }
    }

    fn pose() -> Isometry3<f64> {
        Isometry3::translation(0.0, 0.0, 0.5)
    }

    #[test]
    fn a_raw_frame_of_the_wrong_size_is_refused_before_conversion() {
        let mut p = FrameProcessor::new(ValidParams::default(), Some(calibration()), OutputOptions::default());
        let mut n = NoLiquid(0);
        let img = |w: u32, h: u32, n: usize| ImageMsg { raw: Some(RawLayout { width: w, height: h, step: w * 3 }), stamp_ns: 1, format: "rgb8".into(), data: vec![90; n] };
        assert_eq!(p.process_image(&img(4000, 4000, 10), &mut n, &NoStopwatch).unwrap_err().kind(), "wrong_image_size");
        assert_eq!(p.process_image(&img(32, 24, 10), &mut n, &NoStopwatch).unwrap_err().kind(), "corrupt_image");
        let ok = p.process_image(&img(32, 24, 32 * 24 * 3), &mut n, &NoStopwatch).unwrap();
        assert_eq!(ok.rgb.dimensions(), (32, 24));
        assert_eq!(n.0, 1);
    }

    #[test]
    fn pairs_by_capture_time_and_holds_on_stale_or_missing_poses() {
        // the classifier's negative frame is NO_LIQUID (the onset stage, which would relax the
        // gate for the tilted source, is pourit-core's to test)
        let params = StageParams { onset: pourit_core::onset::OnsetParams { enabled: false, ..Default::default() }, ..StageParams::default() };
        let mut p = FrameProcessor::new(ValidParams::new(params).unwrap(), Some(calibration()), OutputOptions::default());
        let mut n = NoLiquid(0);
        // No source pose at all.
        let out = p.process_image(&image_at(0), &mut n, &NoStopwatch).unwrap();
        assert_eq!(out.output.feedback.invalid_reason, Some(InvalidReason::NoSourcePose));
        assert!(out.output.command.hold_reason.is_some());
        // A pose 40 ms before the image: within the default 50 ms skew.
        p.handle(Input::SourcePose { stamp_ns: 60_000_000, camera_from_source: pose() }).unwrap();
        let out = p.process_image(&image_at(100), &mut n, &NoStopwatch).unwrap();
        assert_eq!(out.pairing.status, PoseStatus::Fresh);
        assert_eq!(out.pairing.source_skew_ns, Some(40_000_000));
        assert_eq!(out.output.feedback.invalid_reason, Some(InvalidReason::NoLiquid));
        // 140 ms later without a new pose: stale.
        let out = p.process_image(&image_at(200), &mut n, &NoStopwatch).unwrap();
        assert_eq!(out.pairing.status, PoseStatus::Stale);
        assert_eq!(out.output.feedback.invalid_reason, Some(InvalidReason::StalePose));
        // Messages in the documented order, the feedback decodable.
        let topics: Vec<Topic> = out.messages.iter().map(|m| m.topic).collect();
        assert_eq!(topics, vec![Topic::Mask, Topic::Cam, Topic::Overlay, Topic::Scene, Topic::Feedback, Topic::Command]);
        let fb = <proto::Feedback as prost::Message>::decode(out.messages[4].data.as_slice()).unwrap();
        assert_eq!(fb.invalid_reason, proto::InvalidReason::StalePose as i32);
        assert_eq!(n.0, 3);
    }

    #[test]
    fn bad_images_are_skipped_with_their_reason() {
        let mut p = FrameProcessor::new(ValidParams::default(), None, OutputOptions::default());
        let mut n = NoLiquid(0);
        assert!(matches!(p.process_image(&image_at(0), &mut n, &NoStopwatch), Err(FrameSkip::NoCalibration { .. })));
        p.handle(Input::Calibration(calibration().intrinsics)).unwrap();
        assert!(matches!(p.process_image(&image_at(0), &mut n, &NoStopwatch), Err(FrameSkip::NoCalibration { .. })), "hand-eye still missing");
        p.handle(Input::HandEye { stamp_ns: 0, base_from_camera: base_from_camera() }).unwrap();
        let corrupt = ImageMsg { raw: None, stamp_ns: 1, format: "jpeg".into(), data: b"\xff\xd8 nope".to_vec() };
        assert_eq!(p.process_image(&corrupt, &mut n, &NoStopwatch).unwrap_err().kind(), "corrupt_image");
        let small = ImageMsg { raw: None, stamp_ns: 2, format: "png".into(), data: png_image(16, 12) };
        assert_eq!(p.process_image(&small, &mut n, &NoStopwatch).unwrap_err().kind(), "wrong_image_size");
        assert!(p.process_image(&image_at(10), &mut n, &NoStopwatch).is_ok());
        assert_eq!(p.process_image(&image_at(10), &mut n, &NoStopwatch).unwrap_err().kind(), "non_monotonic_image");
        assert_eq!(p.handle(Input::SourcePose { stamp_ns: 5, camera_from_source: Isometry3::translation(f64::NAN, 0.0, 0.0) }), Err(InputIssue::PoseRejected { topic: pourit_session::topics::Topic::SourcePose, stamp_ns: 5, reason: PoseRejection::NonFinite }));
        // The perceiver ran only for the one good frame.
        assert_eq!(n.0, 1);
    }

    fn mask_png(w: u32, h: u32, on: impl Fn(u32, u32) -> bool) -> Vec<u8> {
        let grey: Vec<u8> = (0..h).flat_map(|v| (0..w).map(move |u| (u, v))).map(|(u, v)| if on(u, v) { 255 } else { 0 }).collect();
        outputs::png(w, h, &grey, image::ExtendedColorType::L8).unwrap()
    }

    #[test]
    fn oracle_masks_replace_the_perceiver_and_pair_by_stamp() {
        let mut p = FrameProcessor::new(ValidParams::default(), Some(calibration()), OutputOptions::default()).with_oracle_masks();
        let mut n = NoLiquid(0);
        assert!(p.oracle_masks());
        // No mask for this image: skipped with its reason, the perceiver never runs.
        assert!(matches!(p.process_image(&image_at(0), &mut n, &NoStopwatch), Err(FrameSkip::NoOracleMask { stamp_ns: 0 })));
        // A 3-pixel-wide vertical stripe (72 pixels) at the image's stamp.
        let stripe = |u: u32, _: u32| (15..18).contains(&u);
        p.handle(Input::OracleMask(ImageMsg { raw: None, stamp_ns: 100_000_000, format: "png".into(), data: mask_png(32, 24, stripe) })).unwrap();
        let out = p.process_image(&image_at(100), &mut n, &NoStopwatch).unwrap();
        assert!(out.cam.is_none());
        assert_eq!(out.output.mask.raw_pixels, 72, "the oracle mask entered the mask stage");
        // Wrong size and lossy masks are errors that name the problem.
        p.handle(Input::OracleMask(ImageMsg { raw: None, stamp_ns: 200_000_000, format: "png".into(), data: mask_png(16, 12, stripe) })).unwrap();
        let e = p.process_image(&image_at(200), &mut n, &NoStopwatch).unwrap_err();
        assert_eq!(e.kind(), "bad_oracle_mask");
        assert!(e.to_string().contains("16x12"), "{e}");
        p.handle(Input::OracleMask(ImageMsg { raw: None, stamp_ns: 300_000_000, format: "jpeg".into(), data: vec![1, 2, 3] })).unwrap();
        assert_eq!(p.process_image(&image_at(300), &mut n, &NoStopwatch).unwrap_err().kind(), "bad_oracle_mask");
        assert_eq!(n.0, 0);
        // Without oracle mode masks are ignored and the perceiver runs.
        let mut q = FrameProcessor::new(ValidParams::default(), Some(calibration()), OutputOptions::default());
        let mut n = NoLiquid(0);
        q.handle(Input::OracleMask(ImageMsg { raw: None, stamp_ns: 0, format: "png".into(), data: mask_png(32, 24, stripe) })).unwrap();
        assert!(q.process_image(&image_at(0), &mut n, &NoStopwatch).unwrap().cam.is_some());
        assert_eq!(n.0, 1);
    }

    #[test]
    fn waiting_oracle_masks_are_bounded() {
        let mut p = FrameProcessor::new(ValidParams::default(), Some(calibration()), OutputOptions::default()).with_oracle_masks();
        for k in 0..(MAX_ORACLE_MASKS as u64 + 10) {
            p.handle(Input::OracleMask(ImageMsg { raw: None, stamp_ns: k, format: "png".into(), data: vec![] })).unwrap();
        }
        assert_eq!(p.oracle_masks.as_ref().map(|m| m.len()), Some(MAX_ORACLE_MASKS));
        assert_eq!(p.oracle_masks.as_ref().and_then(|m| m.keys().next().copied()), Some(10));
    }

    /// A PNG signature plus an IHDR chunk (8-bit RGB) for `w` x `h`, with its CRC.
    fn png_header(w: u32, h: u32) -> Vec<u8> {
        fn crc32(bytes: &[u8]) -> u32 {
            let mut c = 0xffff_ffffu32;
            for &b in bytes {
                c ^= u32::from(b);
                for _ in 0..8 {
                    c = if c & 1 == 1 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
                }
            }
            !c
        }
        let chunk = |kind: &[u8], body: &[u8]| {
            let mut c = kind.to_vec();
            c.extend(body);
            let mut out = (body.len() as u32).to_be_bytes().to_vec();
            out.extend(&c);
            out.extend(crc32(&c).to_be_bytes());
            out
        };
        let mut ihdr = w.to_be_bytes().to_vec();
        ihdr.extend(h.to_be_bytes());
        ihdr.extend([8, 2, 0, 0, 0]);
        let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
        out.extend(chunk(b"IHDR", &ihdr));
        // The start of a compressed stream (never inflated by the header check).
        out.extend(chunk(b"IDAT", &[0x78, 0x9c, 0, 0, 0, 0]));
        out
    }

    /// A small PNG whose header claims a picture far larger than the camera is rejected from the
    /// header (before any decompression); a calibration above the pixel limit is not accepted.
    #[test]
    fn oversized_pictures_and_calibrations_are_refused_before_decoding() {
        use pourit_core::config::LimitsParams;
        // 51 bytes: a PNG signature, an IHDR chunk claiming 20000 x 20000 RGB (1.2 GB decoded) and
        // the start of its data.
        let bomb = png_header(20_000, 20_000);
        assert_eq!(image::ImageReader::with_format(std::io::Cursor::new(&bomb), image::ImageFormat::Png).into_dimensions().unwrap(), (20_000, 20_000));
        let mut p = FrameProcessor::new(ValidParams::default(), Some(calibration()), OutputOptions::default());
        let mut n = NoLiquid(0);
        let e = p.process_image(&ImageMsg { raw: None, stamp_ns: 1, format: "png".into(), data: bomb }, &mut n, &NoStopwatch).unwrap_err();
        assert!(matches!(e, FrameSkip::WrongImageSize { width: 20_000, height: 20_000, .. }), "{e}");
        let params = StageParams { limits: LimitsParams { max_image_pixels: 1000 }, ..StageParams::default() };
        let mut p = FrameProcessor::new(ValidParams::new(params).unwrap(), None, OutputOptions::default());
        let big = Intrinsics::new(500.0, 500.0, 16.0, 16.0, 40, 30).unwrap();
        let e = p.handle(Input::Calibration(big)).unwrap_err();
        assert_eq!(e.kind(), "calibration_too_large");
        assert!(e.to_string().contains("40x30"), "{e}");
        assert!(p.calibration().is_none(), "the calibration was not taken");
        p.handle(Input::Calibration(calibration().intrinsics)).unwrap();
    }
}
