//! The pour's onset (robot.toml `[onset]`): the first second of a pour is a trickle a few pixels
//! wide, and the classifier's probability stays low on it (often under 0.1) while its CAM already
//! lies on the stream, mostly on its lower part, farther from the neck than the component rule
//! allows. So while the source container is tilted past `pour_angle_deg` (the pose says a pour
//! may start) and no stream is tracked yet, the mask stage runs with the onset's own classifier
//! gate and neck distance. A relaxed mask counts (its feedback stays valid) only when its landing
//! point lies within `max_reach_m` of the lip, as a trickle's does, and `evidence_frames`
//! consecutive armed frames gave such a mask with agreeing centroids (evidence over frames
//! against blobs on the container or the table); otherwise the frame's feedback is NO_LIQUID.
//! The stream tracker and the controller take the frames as any other. A frame that passes
//! `[mask]`'s own gate establishes the stream and ends the onset until the container goes back
//! under the pour angle; then, and while upright, the `[mask]` values hold. A container coming
//! back down from its peak tilt by `disarm_tilt_drop_deg` without a stream (a dry pour) is not
//! armed either. Under the pour angle
//! no liquid can leave the container: with `no_liquid_below_pour_angle` such a frame's feedback is
//! NO_LIQUID whatever the classifier says.
//!
//! The state (the run of armed frames with a mask) lives in the pipeline and advances with the
//! frames only: record == replay holds.

use nalgebra::{Isometry3, Vector3};
use pourit_config::{KeyError, Section};
use serde::{Deserialize, Serialize};

use crate::config_check::{bad, finite, positive};
use crate::lift::Axis;
use crate::mask::MaskParams;

/// Parameters of the onset stage (robot.toml `[onset]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnsetParams {
    /// Off: the `[mask]` values hold on every frame.
    pub enabled: bool,
    /// The source container's axis that points up when it stands upright (the reference
    /// bottle's: +y, the axis its neck lies on).
    pub source_up_axis: Axis,
    /// The tilt (degrees between that axis and the base frame's up) from which a pour may start.
    pub pour_angle_deg: f64,
    /// The classifier gate while armed: a frame passes when sigmoid(logit) > this.
    pub min_probability: f64,
    /// The component rule's neck distance while armed (px): the trickle's CAM lies low on it.
    pub neck_max_distance_px: f64,
    /// Consecutive armed frames with a mask, each centroid within `evidence_max_shift_px` of the
    /// one before, before a relaxed mask counts (1: the first).
    pub evidence_frames: u32,
    /// How far (px) an armed frame's mask centroid may move from the previous frame's and still
    /// be the same stream.
    pub evidence_max_shift_px: f64,
    /// How far (m, horizontally) from the lip (`[source] neck_point_m`) a relaxed mask's landing
    /// point may lie: a trickle leaves the lip at a few cm/s and lands close below it; a blob
    /// on the container or the table lifts to a landing far from it.
    pub max_reach_m: f64,
    /// The onset is over once the tilt has come down this far (degrees) from its largest value
    /// since the container tilted past the pour angle: a pour starts while the container tilts
    /// up, and one that comes back down without having poured is empty.
    pub disarm_tilt_drop_deg: f64,
    /// No liquid while the source is tilted less than `pour_angle_deg` (the angle is then the
    /// smallest tilt at which the cell's containers pour): the frame's feedback is NO_LIQUID.
    pub no_liquid_below_pour_angle: bool,
}

impl Default for OnsetParams {
    fn default() -> Self {
        Self { enabled: true, source_up_axis: Axis::Y, pour_angle_deg: 40.0, min_probability: 0.0, neck_max_distance_px: 200.0, evidence_frames: 2, evidence_max_shift_px: 20.0, max_reach_m: 0.03, disarm_tilt_drop_deg: 5.0, no_liquid_below_pour_angle: true }
    }
}

impl Section for OnsetParams {
    const NAME: &'static str = "onset";

    fn validate(&self) -> Result<(), KeyError> {
        let a = finite("onset.pour_angle_deg", self.pour_angle_deg)?;
        if !(0.0..=180.0).contains(&a) {
            return Err(bad("onset.pour_angle_deg", format!("must be in [0, 180], got {a}")));
        }
        let p = finite("onset.min_probability", self.min_probability)?;
        if !(0.0..=1.0).contains(&p) {
            return Err(bad("onset.min_probability", format!("must be in [0, 1], got {p}")));
        }
        positive("onset.neck_max_distance_px", self.neck_max_distance_px)?;
        if self.evidence_frames == 0 {
            return Err(bad("onset.evidence_frames", "must be >= 1"));
        }
        positive("onset.evidence_max_shift_px", self.evidence_max_shift_px)?;
        positive("onset.max_reach_m", self.max_reach_m)?;
        let d = finite("onset.disarm_tilt_drop_deg", self.disarm_tilt_drop_deg)?;
        if !(0.0..=180.0).contains(&d) {
            return Err(bad("onset.disarm_tilt_drop_deg", format!("must be in [0, 180], got {d}")));
        }
        Ok(())
    }
}

impl OnsetParams {
    /// The `[mask]` values with the onset's gate and neck distance.
    pub fn armed_mask_params(&self, mask: &MaskParams) -> MaskParams {
        MaskParams { min_probability: self.min_probability, neck_max_distance_px: self.neck_max_distance_px, ..*mask }
    }
}

/// The tilt of the source container (radians): the angle between its up axis and the base
/// frame's up (+z, against gravity).
pub fn source_tilt_rad(base_from_camera: &Isometry3<f64>, camera_from_source: &Isometry3<f64>, up_axis: Axis) -> f64 {
    let mut axis = Vector3::zeros();
    axis[up_axis.index()] = 1.0;
    let up_base = (base_from_camera.rotation * camera_from_source.rotation) * axis;
    up_base.xy().norm().atan2(up_base.z)
}

/// What the onset stage decides for one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnsetDecision {
    /// Not armed (the stream established, no pose, or the stage off): `[mask]` holds.
    Idle,
    /// Tilted less than the pour angle: `[mask]` holds, and with `no_liquid_below_pour_angle`
    /// the frame has no liquid whatever the classifier says.
    BelowPourAngle,
    /// Armed: the mask stage runs with [`OnsetParams::armed_mask_params`].
    Armed,
}

/// The onset stage's state: the pour phase and the run of armed frames whose masks agree.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OnsetEvidence {
    /// A frame passed `[mask]`'s own gate with a mask since the container last tilted past the
    /// pour angle: the stream is established, the onset is over.
    established: bool,
    /// Consecutive armed frames with a mask, each within `evidence_max_shift_px` of the one
    /// before.
    run: u32,
    /// The centroid (px) of the last armed frame's mask.
    last_centroid: Option<[f64; 2]>,
    /// The largest tilt (rad) since the container last tilted past the pour angle.
    peak_tilt_rad: Option<f64>,
}

impl OnsetEvidence {
    /// Whether this frame is armed: the stage on, a source pose tilted at least the pour angle,
    /// and the stream not established yet. A frame under the angle starts a new pour phase.
    pub fn decide(&mut self, params: &OnsetParams, tilt_rad: Option<f64>) -> OnsetDecision {
        let tilted = tilt_rad.is_some_and(|t| t >= params.pour_angle_deg.to_radians());
        if !tilted {
            self.established = false;
            self.peak_tilt_rad = None;
        }
        // a pour starts while the container tilts up: one coming back down from its peak without
        // having poured is empty (or done)
        let rising = match (tilt_rad, tilted) {
            (Some(t), true) => {
                let peak = self.peak_tilt_rad.map_or(t, |p| p.max(t));
                self.peak_tilt_rad = Some(peak);
                t >= peak - params.disarm_tilt_drop_deg.to_radians()
            }
            _ => false,
        };
        if params.enabled && tilted && rising && !self.established {
            return OnsetDecision::Armed;
        }
        self.run = 0;
        self.last_centroid = None;
        if params.enabled && tilt_rad.is_some() && !tilted {
            OnsetDecision::BelowPourAngle
        } else {
            OnsetDecision::Idle
        }
    }

    /// An armed frame's mask (its centroid, `None`: empty), and whether the frame passed
    /// `[mask]`'s own gate with it (`strict`). Returns whether the mask counts: a strict mask
    /// always does (and establishes the stream); a relaxed one once the run of agreeing masks,
    /// this one included, reaches `evidence_frames`.
    pub fn observe(&mut self, params: &OnsetParams, centroid: Option<[f64; 2]>, strict: bool) -> bool {
        let agrees = |c: [f64; 2]| self.last_centroid.is_some_and(|l| (c[0] - l[0]).hypot(c[1] - l[1]) <= params.evidence_max_shift_px);
        self.run = match centroid {
            None => 0,
            Some(c) if agrees(c) => self.run.saturating_add(1),
            Some(_) => 1,
        };
        self.last_centroid = centroid;
        if strict && centroid.is_some() {
            self.established = true;
            return true;
        }
        centroid.is_some() && self.run >= params.evidence_frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn tilted(deg: f64) -> Isometry3<f64> {
        // the bottle's +y axis turned `deg` away from the base's +z, about the base's x axis; the
        // camera looks along the base's +x (camera z = base x, camera y = -base z)
        let base_from_source = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), deg.to_radians()) * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let camera_from_base = base_from_camera().rotation.inverse();
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.5), camera_from_base * base_from_source)
    }

    fn base_from_camera() -> Isometry3<f64> {
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0));
        Isometry3::from_parts(Translation3::new(0.2, 0.0, 1.0), UnitQuaternion::from_rotation_matrix(&r))
    }

    #[test]
    fn tilt_is_the_angle_of_the_up_axis_from_vertical() {
        for deg in [0.0, 10.0, 40.0, 75.0, 120.0] {
            let t = source_tilt_rad(&base_from_camera(), &tilted(deg), Axis::Y).to_degrees();
            assert!((t - deg).abs() < 1e-9, "{deg}: {t}");
        }
        // the bottle's x axis is horizontal whatever the tilt about x
        assert!((source_tilt_rad(&base_from_camera(), &tilted(30.0), Axis::X).to_degrees() - 90.0).abs() < 1e-9);
    }

    #[test]
    fn armed_while_tilted_until_established_and_the_run_needs_agreeing_masks() {
        let p = OnsetParams { evidence_frames: 2, evidence_max_shift_px: 10.0, ..OnsetParams::default() };
        let mut e = OnsetEvidence::default();
        let at = |d: f64| Some(d.to_radians());
        assert_eq!(e.decide(&p, at(39.9)), OnsetDecision::BelowPourAngle);
        assert_eq!(e.decide(&p, None), OnsetDecision::Idle);
        assert_eq!(OnsetEvidence::default().decide(&OnsetParams { enabled: false, ..p }, at(60.0)), OnsetDecision::Idle);
        assert_eq!(e.decide(&p, at(40.0)), OnsetDecision::Armed);
        // two agreeing masks in a row are needed; a jump, an empty mask or an idle frame restarts
        assert!(!e.observe(&p, Some([100.0, 100.0]), false));
        assert!(e.observe(&p, Some([105.0, 108.0]), false));
        assert!(!e.observe(&p, Some([150.0, 100.0]), false), "a jump of 45 px is another blob");
        assert!(e.observe(&p, Some([152.0, 103.0]), false));
        assert!(!e.observe(&p, None, false));
        assert!(!e.observe(&p, Some([152.0, 103.0]), false));
        assert_eq!(e.decide(&p, at(10.0)), OnsetDecision::BelowPourAngle);
        assert_eq!(e.decide(&p, at(50.0)), OnsetDecision::Armed);
        assert!(!e.observe(&p, Some([152.0, 103.0]), false), "the run starts again after an idle frame");
        // a mask through [mask]'s own gate counts at once and ends the onset until the container
        // goes back under the pour angle
        assert!(e.observe(&p, Some([10.0, 10.0]), true));
        assert_eq!(e.decide(&p, at(80.0)), OnsetDecision::Idle);
        assert_eq!(e.decide(&p, at(30.0)), OnsetDecision::BelowPourAngle);
        assert_eq!(e.decide(&p, at(45.0)), OnsetDecision::Armed);
    }

    #[test]
    fn coming_back_down_without_a_stream_ends_the_onset() {
        let p = OnsetParams::default();
        let mut e = OnsetEvidence::default();
        let at = |d: f64| Some(d.to_radians());
        // up to 100 deg and back down: armed while rising or within 5 deg of the peak
        for d in [45.0, 60.0, 80.0, 100.0, 96.0] {
            assert_eq!(e.decide(&p, at(d)), OnsetDecision::Armed, "{d}");
        }
        for d in [94.0, 70.0, 50.0, 55.0] {
            assert_eq!(e.decide(&p, at(d)), OnsetDecision::Idle, "{d}");
        }
        // under the pour angle, then up again: a new pour phase
        assert_eq!(e.decide(&p, at(35.0)), OnsetDecision::BelowPourAngle);
        assert_eq!(e.decide(&p, at(42.0)), OnsetDecision::Armed);
    }
}
