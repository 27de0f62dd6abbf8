//! `robot.toml`: the schema of pourit's configuration, with defaults from the paper and the
//! reference implementation, and validation that names the offending key.
//!
//! Parsing works on text; reading the file is the binaries' job.

use nalgebra::Isometry3;
use pourit_config::{KeyError, Section};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::config_check::{bad, finite};
use crate::control::ControlParams;
use crate::error::{Error, Result};
use crate::feedback::{FeedbackParams, TargetParams};
use crate::frames::{isometry_from_matrix, Calibration, RowMajor4, DEFAULT_ORTHONORMAL_TOLERANCE};
use crate::lift::LiftParams;
use crate::mask::MaskParams;
use crate::onset::OnsetParams;
use crate::stream::StreamParams;
use crate::sync::PoseHealthParams;
use crate::track::TrackingParams;

/// `[hand_eye]`: the camera's pose in the robot base (`Tcam2base`), a 4x4 row-major matrix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeSection {
    pub base_from_camera: RowMajor4,
}

impl HandEyeSection {
    /// `base_from_camera` as a rigid transform; the error names the key.
    pub fn isometry(&self) -> Result<Isometry3<f64>, KeyError> {
        isometry_from_matrix(&self.base_from_camera.to_matrix(), "hand_eye.base_from_camera", DEFAULT_ORTHONORMAL_TOLERANCE)
            .map_err(|e| bad("hand_eye.base_from_camera", e.to_string()))
    }
}

impl Section for HandEyeSection {
    const NAME: &'static str = "hand_eye";

    fn validate(&self) -> Result<(), KeyError> {
        self.isometry().map(|_| ())
    }
}

/// `[source]`: the pouring container.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceParams {
    /// The neck (spout) in the source container's frame (metres): where the stream starts.
    /// Used to pick the stream's mask component and to orient the polyline.
    pub neck_point_m: [f64; 3],
}

impl Default for SourceParams {
    fn default() -> Self {
        // The reference example bottle: neck along its +y axis, about 10 cm from its origin.
        Self { neck_point_m: [0.0, 0.10, 0.0] }
    }
}

impl Section for SourceParams {
    const NAME: &'static str = "source";

    fn validate(&self) -> Result<(), KeyError> {
        for (i, v) in self.neck_point_m.iter().enumerate() {
            finite(&format!("source.neck_point_m[{i}]"), *v)?;
        }
        Ok(())
    }
}

/// `[sync]`: pairing images with poses by capture time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyncParams {
    /// Largest |image time - pose time| for a pose to be used with a frame (ms).
    pub max_pose_skew_ms: u64,
}

impl Default for SyncParams {
    fn default() -> Self {
        // Pose estimation runs at 20 Hz in the paper: one pose period (50 ms).
        Self { max_pose_skew_ms: 50 }
    }
}

impl Section for SyncParams {
    const NAME: &'static str = "sync";

    fn validate(&self) -> Result<(), KeyError> {
        if self.max_pose_skew_ms == 0 {
            return Err(bad("sync.max_pose_skew_ms", "must be >= 1"));
        }
        Ok(())
    }
}

/// `[limits]`: bounds on what inputs may cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsParams {
    /// Largest image (and mask, and calibrated camera) in pixels, width x height: images are
    /// checked from their header before they are decoded, so a small file that claims a huge
    /// picture costs nothing.
    pub max_image_pixels: u64,
}

impl Default for LimitsParams {
    fn default() -> Self {
        // 4096 x 4096: four times a 4K camera's frame.
        Self { max_image_pixels: 4096 * 4096 }
    }
}

impl Section for LimitsParams {
    const NAME: &'static str = "limits";

    fn validate(&self) -> Result<(), KeyError> {
        if self.max_image_pixels == 0 {
            return Err(bad("limits.max_image_pixels", "must be >= 1"));
        }
        Ok(())
    }
}

impl LimitsParams {
    /// Whether a `width` x `height` picture is within the limit.
    pub fn allows(&self, width: u32, height: u32) -> bool {
        u64::from(width) * u64::from(height) <= self.max_image_pixels
    }
}

/// The processing parameters every stage reads (everything in robot.toml but calibration and adapters).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageParams {
    pub source: SourceParams,
    pub target: TargetParams,
    pub mask: MaskParams,
    pub stream: StreamParams,
    pub lift: LiftParams,
    pub feedback: FeedbackParams,
    pub control: ControlParams,
    pub sync: SyncParams,
    pub pose_health: PoseHealthParams,
    pub limits: LimitsParams,
    pub tracking: TrackingParams,
    pub onset: OnsetParams,
}

/// Stage parameters that passed [`StageParams::validate`]: the form [`crate::pipeline::Pipeline::new`]
/// (and the runtime's frame processor) take, so a value checked when the file was loaded is not
/// checked again per frame or per consumer. Made only by [`ValidParams::new`] (which validates),
/// by [`PipelineConfig`]'s loader (which validated the file), or as the defaults (valid: a test says so).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ValidParams(StageParams);

impl ValidParams {
    /// Validates `params` (errors name the key).
    pub fn new(params: StageParams) -> Result<Self> {
        params.validate()?;
        Ok(Self(params))
    }

    pub fn get(&self) -> &StageParams {
        &self.0
    }
}

impl std::ops::Deref for ValidParams {
    type Target = StageParams;
    fn deref(&self) -> &StageParams {
        &self.0
    }
}

/// The pipeline's sections of `robot.toml` (calibration and stage parameters). The file's other
/// sections belong to the adapters and the runtime; whoever reads the whole file names them to
/// [`PipelineConfig::from_toml_str_beside`], and any other top-level key is an error naming it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PipelineConfig {
    /// `[camera]`: pinhole intrinsics of the (rectified) colour camera.
    pub camera: Intrinsics,
    pub hand_eye: HandEyeSection,
    #[serde(default)]
    pub source: SourceParams,
    #[serde(default)]
    pub target: TargetParams,
    #[serde(default)]
    pub mask: MaskParams,
    #[serde(default)]
    pub stream: StreamParams,
    #[serde(default)]
    pub lift: LiftParams,
    #[serde(default)]
    pub feedback: FeedbackParams,
    #[serde(default)]
    pub control: ControlParams,
    #[serde(default)]
    pub sync: SyncParams,
    #[serde(default)]
    pub pose_health: PoseHealthParams,
    #[serde(default)]
    pub limits: LimitsParams,
    #[serde(default)]
    pub tracking: TrackingParams,
    #[serde(default)]
    pub onset: OnsetParams,
    /// The stage parameters as validated at load ([`PipelineConfig::params`]).
    #[serde(skip)]
    checked: ValidParams,
}

impl StageParams {
    /// Checks every processing parameter's range: each section's own checks
    /// ([`Section::validate`]), in file order but `limits` before `pose_health`.
    pub fn validate(&self) -> Result<()> {
        self.source.validate()?;
        self.target.validate()?;
        self.mask.validate()?;
        self.stream.validate()?;
        self.lift.validate()?;
        self.feedback.validate()?;
        self.control.validate()?;
        self.sync.validate()?;
        self.limits.validate()?;
        self.pose_health.validate()?;
        self.tracking.validate()?;
        self.onset.validate()?;
        Ok(())
    }
}

impl PipelineConfig {
    /// The top-level sections [`PipelineConfig`] reads, in its field order: each section type's
    /// [`Section::NAME`] (a test holds them equal to the fields).
    pub const SECTIONS: [&'static str; 14] = [
        Intrinsics::NAME,
        HandEyeSection::NAME,
        SourceParams::NAME,
        TargetParams::NAME,
        MaskParams::NAME,
        StreamParams::NAME,
        LiftParams::NAME,
        FeedbackParams::NAME,
        ControlParams::NAME,
        SyncParams::NAME,
        PoseHealthParams::NAME,
        LimitsParams::NAME,
        TrackingParams::NAME,
        OnsetParams::NAME,
    ];

    /// Parses and validates robot.toml text that holds core's sections only.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        Self::from_toml_str_beside(text, &[])
    }

    /// Parses and validates core's sections of robot.toml text whose top-level sections `others`
    /// belong to someone else (not read here). Unknown keys inside core's sections, and top-level
    /// keys that are neither core's nor in `others`, are errors naming the key.
    pub fn from_toml_str_beside(text: &str, others: &[&str]) -> Result<Self> {
        let table: toml::Table = toml::from_str(text).map_err(|e| Error::ConfigParse(Box::new(e)))?;
        if let Some(unknown) = table.keys().find(|k| !Self::SECTIONS.contains(&k.as_str()) && !others.contains(&k.as_str())) {
            let known: Vec<&str> = Self::SECTIONS.iter().chain(others).copied().collect();
            return Err(bad(unknown, format!("unknown section, expected one of {}", known.join(", "))).into());
        }
        let mut cfg: PipelineConfig = toml::from_str(text).map_err(|e| Error::ConfigParse(Box::new(e)))?;
        cfg.validate()?;
        cfg.checked = ValidParams(cfg.stage_params());
        Ok(cfg)
    }

    /// The processing parameters as validated when the file was loaded: what the pipeline takes.
    pub fn params(&self) -> ValidParams {
        self.checked
    }

    /// The processing parameters as the sections hold them now (not validated again).
    pub fn stage_params(&self) -> StageParams {
        StageParams {
            source: self.source,
            target: self.target,
            mask: self.mask,
            stream: self.stream,
            lift: self.lift,
            feedback: self.feedback,
            control: self.control,
            sync: self.sync,
            pose_health: self.pose_health,
            limits: self.limits,
            tracking: self.tracking,
            onset: self.onset,
        }
    }

    /// `[camera]`, checked ([`Section::validate`]: the key is `camera`).
    pub fn intrinsics(&self) -> Result<Intrinsics> {
        Section::validate(&self.camera)?;
        Ok(self.camera)
    }

    pub fn base_from_camera(&self) -> Result<Isometry3<f64>> {
        Ok(self.hand_eye.isometry()?)
    }

    pub fn calibration(&self) -> Result<Calibration> {
        Ok(Calibration { intrinsics: self.intrinsics()?, base_from_camera: self.base_from_camera()? })
    }

    /// Validation of what core reads: calibration and stage parameters. The other sections are
    /// validated by their owners (pourit-model, pourit-transport, pourit-viewer, pourit-runtime);
    /// `pourit_shell::config` runs every check at load.
    pub fn validate(&self) -> Result<()> {
        let k = self.calibration()?.intrinsics;
        self.stage_params().validate()?;
        if !self.limits.allows(k.width, k.height) {
            return Err(bad("camera.width", format!("{}x{} exceeds limits.max_image_pixels = {}", k.width, k.height, self.limits.max_image_pixels)).into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `tracking.max_coast_ms` is parsed once and validated once: at load; the pipeline built from
    /// the loaded values and its frames do not check it again (they take `ValidParams`), and a bad
    /// value is refused at load naming the key.
    #[test]
    fn tracking_max_coast_ms_is_validated_once_at_load() {
        use crate::pipeline::{FrameInput, NoStopwatch, Perception, Pipeline, PoseStatus};
        let validations = || crate::track::VALIDATIONS.with(|n| n.get());
        let before = validations();
        let cfg = PipelineConfig::from_toml_str(&format!("{MINIMAL}\n[tracking]\nmax_coast_ms = 250\n")).unwrap();
        assert_eq!(validations() - before, 1, "loading validates once");
        assert_eq!(cfg.params().tracking.max_coast_ms, 250);
        let mut pipe = Pipeline::new(cfg.calibration().unwrap(), cfg.params()).unwrap();
        for stamp_ns in [1, 2, 3] {
            let mask = crate::mask::Mask::empty(480, 480);
            pipe.process(FrameInput { stamp_ns, perception: Perception::Mask { mask, filter: true }, poses: None, pose_status: PoseStatus::Fresh }, &NoStopwatch).unwrap();
        }
        assert_eq!(validations() - before, 1, "neither building the pipeline nor its frames validate again");
        let e = PipelineConfig::from_toml_str(&format!("{MINIMAL}\n[tracking]\nmax_coast_ms = 0\n")).unwrap_err();
        assert!(e.to_string().contains("tracking.max_coast_ms"), "{e}");
        let bad = StageParams { tracking: TrackingParams { max_coast_ms: 0, ..TrackingParams::default() }, ..StageParams::default() };
        assert!(ValidParams::new(bad).is_err(), "the only other way to ValidParams validates");
        assert_eq!(ValidParams::new(StageParams::default()).unwrap(), ValidParams::default(), "the defaults are valid");
    }

    pub(crate) const MINIMAL: &str = r#"
[camera]
fx = 606.0253295898438
fy = 605.8736572265625
cx = 237.60296630859375
cy = 249.40521240234375
width = 480
height = 480

[hand_eye]
base_from_camera = [
  [1.104005639247118697e-02, 3.235810323898867802e-01, -9.461360539755085952e-01, 9.100163756093732070e-01],
  [9.998828702535235147e-01, 6.458025570411751737e-03, 1.387586679481833674e-02, -2.792491413806108547e-04],
  [1.060013813243437797e-02, -9.461784236512832402e-01, -3.234718344591172023e-01, 9.810014811647256305e-01],
  [0.0, 0.0, 0.0, 1.0],
]
"#;

    #[test]
    fn minimal_config_gets_paper_defaults() {
        let c = PipelineConfig::from_toml_str(MINIMAL).unwrap();
        assert_eq!(c.mask.sigma, 0.7);
        assert_eq!(c.lift.plane_normal_axis, crate::lift::Axis::Z);
        assert_eq!(c.control.feedback_timeout_ms, 200);
        assert_eq!(c.camera.width, 480);
        c.calibration().unwrap();
    }

    #[test]
    fn sections_lists_every_section_and_other_top_level_keys_are_named() {
        let c = PipelineConfig::from_toml_str(MINIMAL).unwrap();
        let v = serde_json::to_value(&c).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys, PipelineConfig::SECTIONS);
        let e = err_for("[modle]\npath = \"x\"");
        assert!(e.contains("`modle`") && e.contains("unknown section"), "{e}");
        let e = err_for("stray = 1");
        assert!(e.contains("`stray`"), "{e}");
        let beside = PipelineConfig::from_toml_str_beside(&format!("{MINIMAL}\n[model]\npath = \"x\"\n"), &["model"]).unwrap();
        assert_eq!(beside, c);
        assert!(PipelineConfig::from_toml_str(&format!("{MINIMAL}\n[model]\n")).is_err());
    }

    /// Every section's own `validate` (its [`Section`] impl, next to its type) passes its defaults
    /// and refuses one bad value with a key in the section (`camera`'s key is the section itself);
    /// the table names the sections in [`PipelineConfig::SECTIONS`]' order.
    #[test]
    fn each_sections_validate_names_a_key_in_the_section() {
        fn checked<S: Section>(good: S, bad: S) -> (&'static str, Result<(), KeyError>, Result<(), KeyError>) {
            (S::NAME, good.validate(), bad.validate())
        }
        let camera = PipelineConfig::from_toml_str(MINIMAL).unwrap().camera;
        let eye = HandEyeSection { base_from_camera: RowMajor4([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]) };
        let mut skewed = eye;
        skewed.base_from_camera.0[0][0] = 1.5;
        let cases = [
            checked(camera, Intrinsics { fx: 0.0, ..camera }),
            checked(eye, skewed),
            checked(SourceParams::default(), SourceParams { neck_point_m: [0.0, f64::NAN, 0.0] }),
            checked(TargetParams::default(), TargetParams { mouth_radius_m: 0.0, ..TargetParams::default() }),
            checked(MaskParams::default(), MaskParams { sigma: 1.0, ..MaskParams::default() }),
            checked(StreamParams::default(), StreamParams { min_path_pixels: 1, ..StreamParams::default() }),
            checked(LiftParams::default(), LiftParams { max_range_m: -1.0, ..LiftParams::default() }),
            checked(FeedbackParams::default(), FeedbackParams { linear_tail_m: 0.0, ..FeedbackParams::default() }),
            checked(ControlParams::default(), ControlParams { command_lifetime_ms: 0, ..ControlParams::default() }),
            checked(SyncParams::default(), SyncParams { max_pose_skew_ms: 0 }),
            checked(PoseHealthParams::default(), PoseHealthParams { window_frames: 0, ..PoseHealthParams::default() }),
            checked(LimitsParams::default(), LimitsParams { max_image_pixels: 0 }),
            checked(TrackingParams::default(), TrackingParams { max_gated: 0, ..TrackingParams::default() }),
            checked(OnsetParams::default(), OnsetParams { pour_angle_deg: 181.0, ..OnsetParams::default() }),
        ];
        let names: Vec<&str> = cases.iter().map(|(name, _, _)| *name).collect();
        assert_eq!(names, PipelineConfig::SECTIONS, "one case per section, in order");
        for (name, good, bad) in cases {
            assert_eq!(good, Ok(()), "[{name}]: the valid values pass");
            let e = bad.unwrap_err();
            assert!(e.key == name || e.key.starts_with(&format!("{name}.")), "[{name}]: key {:?} is not in the section", e.key);
            assert!(e.to_string().starts_with(&format!("config key `{}`: ", e.key)), "{e}");
            let core: crate::Error = e.clone().into();
            assert_eq!(core.to_string(), e.to_string(), "core's error says the same");
        }
    }

    fn err_for(extra: &str) -> String {
        PipelineConfig::from_toml_str(&format!("{MINIMAL}\n{extra}")).unwrap_err().to_string()
    }

    #[test]
    fn each_bad_field_is_named() {
        let cases = [
            ("[mask]\nsigma = 1.5", "mask.sigma"),
            ("[mask]\nsigma = 0.0", "mask.sigma"),
            ("[mask]\nmin_probability = -0.1", "mask.min_probability"),
            ("[mask]\nmin_component_area_px = 0", "mask.min_component_area_px"),
            ("[mask]\nneck_max_distance_px = -1.0", "mask.neck_max_distance_px"),
            ("[mask]\ntrack_max_distance_px = 0.0", "mask.track_max_distance_px"),
            ("[mask]\ntrack_max_distance_px = nan", "mask.track_max_distance_px"),
            ("[stream]\nrdp_epsilon_px = -1.0", "stream.rdp_epsilon_px"),
            ("[stream]\nmin_path_pixels = 1", "stream.min_path_pixels"),
            ("[lift]\nmin_axis_gravity_sine = 1.0", "lift.min_axis_gravity_sine"),
            ("[lift]\nmin_ray_plane_cosine = 0.0", "lift.min_ray_plane_cosine"),
            ("[lift]\nmax_range_m = 0.0", "lift.max_range_m"),
            ("[target]\nmouth_radius_m = 0.0", "target.mouth_radius_m"),
            ("[target]\nmouth_center_m = [0.0, nan, 0.0]", "target.mouth_center_m[1]"),
            ("[source]\nneck_point_m = [inf, 0.0, 0.0]", "source.neck_point_m[0]"),
            ("[feedback]\nmax_extrapolation_m = -0.1", "feedback.max_extrapolation_m"),
            ("[feedback]\nlinear_tail_m = 0.0", "feedback.linear_tail_m"),
            ("[control]\nmax_speed_m_s = 0.0", "control.max_speed_m_s"),
            ("[control]\nmax_accel_m_s2 = -1.0", "control.max_accel_m_s2"),
            ("[control]\nkp = -1.0", "control.kp"),
            ("[control]\nkp = 0.0\nki = 0.0", "control.kp"),
            ("[control]\ndeadband_m = nan", "control.deadband_m"),
            ("[control]\nfeedback_timeout_ms = 0", "control.feedback_timeout_ms"),
            ("[control]\ncommand_lifetime_ms = 0", "control.command_lifetime_ms"),
            ("[control]\ncommand_lifetime_ms = 10001", "control.command_lifetime_ms"),
            ("[sync]\nmax_pose_skew_ms = 0", "sync.max_pose_skew_ms"),
            ("[pose_health]\nwindow_frames = 0", "pose_health.window_frames"),
            ("[pose_health]\nmax_mean_translation_m = -0.01", "pose_health.max_mean_translation_m"),
            ("[tracking]\nmax_coast_ms = 0", "tracking.max_coast_ms"),
            ("[tracking]\ngate_sigma = 0.0", "tracking.gate_sigma"),
            ("[tracking]\nmeasurement_sigma_m = nan", "tracking.measurement_sigma_m"),
            ("[tracking]\naccel_sigma_m_s2 = -1.0", "tracking.accel_sigma_m_s2"),
            ("[tracking]\ninitial_velocity_sigma_m_s = inf", "tracking.initial_velocity_sigma_m_s"),
            ("[tracking]\nmax_gated = 0", "tracking.max_gated"),
            ("[onset]\npour_angle_deg = 181.0", "onset.pour_angle_deg"),
            ("[onset]\nmin_probability = 1.5", "onset.min_probability"),
            ("[onset]\nneck_max_distance_px = 0.0", "onset.neck_max_distance_px"),
            ("[onset]\nevidence_frames = 0", "onset.evidence_frames"),
            ("[onset]\nevidence_max_shift_px = -1.0", "onset.evidence_max_shift_px"),
            ("[onset]\nmax_reach_m = 0.0", "onset.max_reach_m"),
            ("[onset]\ndisarm_tilt_drop_deg = -1.0", "onset.disarm_tilt_drop_deg"),
        ];
        for (extra, key) in cases {
            let e = err_for(extra);
            assert!(e.contains(&format!("config key `{key}`: ")), "{extra:?}: error {e:?} does not name {key} in the one form");
        }
    }

    #[test]
    fn unknown_keys_and_types_are_parse_errors_naming_the_key() {
        let e = err_for("[tracking]\ngate_sigmaa = 4.0");
        assert!(e.contains("gate_sigmaa"), "{e}");
        let e = err_for("[mask]\nsigmaa = 0.7");
        assert!(e.contains("sigmaa"), "{e}");
        let e = err_for("[mask]\nsigma = \"high\"");
        assert!(e.contains("sigma"), "{e}");
        let e = err_for("[lift]\nplane_normal_axis = \"w\"");
        assert!(e.contains("plane_normal_axis") || e.contains("unknown variant"), "{e}");
    }

    #[test]
    fn bad_calibration_is_named() {
        let e = PipelineConfig::from_toml_str(&MINIMAL.replace("fx = 606.0253295898438", "fx = 0.0")).unwrap_err().to_string();
        assert!(e.contains("camera") && e.contains("focal"), "{e}");
        let e = PipelineConfig::from_toml_str(&MINIMAL.replace("[0.0, 0.0, 0.0, 1.0]", "[0.0, 0.0, 0.0, 2.0]")).unwrap_err().to_string();
        assert!(e.contains("hand_eye.base_from_camera"), "{e}");
        let e = PipelineConfig::from_toml_str(&MINIMAL.replace("1.104005639247118697e-02, 3.235", "1.5, 3.235")).unwrap_err().to_string();
        assert!(e.contains("orthonormal"), "{e}");
        let e = PipelineConfig::from_toml_str("[camera]\nfx = 1.0").unwrap_err().to_string();
        assert!(e.contains("missing field"), "{e}");
    }
}

#[cfg(test)]
mod example_file_tests {
    use super::*;

    /// The committed, documented config/robot.toml parses, and every value it shows equals the
    /// code's default (so the documentation of defaults cannot drift from the code).
    #[test]
    fn committed_example_documents_the_defaults() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/robot.toml");
        let text = std::fs::read_to_string(path).unwrap();
        let others = ["model", "zenoh", "topics", "viewer", "frame_loop", "watchdog", "ros2"];
        let c = PipelineConfig::from_toml_str_beside(&text, &others).unwrap();
        assert_eq!(c.stage_params(), StageParams::default());
        // The other sections' defaults are checked by pourit-shell's test of the same file.
    }
}
