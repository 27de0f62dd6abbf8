//! Liquid-to-container feedback in the robot base frame.
//!
//! The paper feeds a "liquid-to-container distance" back to the controller but does not define
//! it; this is pourit's definition:
//!
//! * **lowest point**: the lifted mask point with the smallest base z (what the reference publishes);
//! * **landing point**: where the stream reaches the height of the target container's mouth.
//!   If the lifted polyline crosses that height, the crossing is interpolated on the polyline
//!   (`observed`). Otherwise the polyline is extrapolated with a ballistic model in the stream
//!   plane: with `s` the horizontal coordinate along the plane and `z` the height, a free jet
//!   follows `z = c + b s + a s^2` with `a < 0`; fitted by least squares to the vertices, it is
//!   solved for the mouth height on the branch the stream travels along (`parabola`). When the
//!   stream is too vertical or too short for that fit (the parabola is ill-conditioned or opens
//!   upwards), the last part of the polyline is extended as a straight line (`linear`).
//!   Extrapolation farther than `max_extrapolation_m` below the lowest point is refused;
//! * **offset** and **distance**: horizontal (base x, y) vector from the landing point to the mouth
//!   centre and its length; **inside_mouth** when the distance is below the mouth radius.

use nalgebra::{Isometry3, Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use pourit_config::{KeyError, Section};

use crate::config_check::{finite, non_negative, positive};
use crate::lift::LiftedPoint;

/// Target container geometry (robot.toml `[target]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetParams {
    /// The mouth centre in the target container's own frame (metres). The rim height used for
    /// the landing point is this point's base-frame z.
    pub mouth_center_m: [f64; 3],
    /// Mouth radius (metres): landing within it counts as inside.
    pub mouth_radius_m: f64,
}

impl Default for TargetParams {
    fn default() -> Self {
        // A 7 cm cup, 10 cm tall, with its origin at its centre (category-level pose convention).
        Self { mouth_center_m: [0.0, 0.0, 0.05], mouth_radius_m: 0.035 }
    }
}

impl Section for TargetParams {
    const NAME: &'static str = "target";

    fn validate(&self) -> Result<(), KeyError> {
        for (i, v) in self.mouth_center_m.iter().enumerate() {
            finite(&format!("target.mouth_center_m[{i}]"), *v)?;
        }
        positive("target.mouth_radius_m", self.mouth_radius_m)
    }
}

/// Parameters of the feedback stage (robot.toml `[feedback]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeedbackParams {
    /// Largest vertical extrapolation below the stream's lowest point (metres).
    pub max_extrapolation_m: f64,
    /// Minimum horizontal extent of the polyline, relative to its vertical extent, for the
    /// parabola fit; below it the stream counts as vertical and is extended linearly.
    pub min_parabola_aspect: f64,
    /// Length of the polyline's lower end, along the polyline, whose chord gives the direction
    /// of the linear extension (metres). A length, not a vertex count: the stream stage's
    /// simplification spaces vertices by the stream's curvature, so the last few vertices can
    /// span a few millimetres of a near-vertical stream, where pixel noise turns the direction.
    pub linear_tail_m: f64,
}

impl Default for FeedbackParams {
    fn default() -> Self {
        Self { max_extrapolation_m: 0.3, min_parabola_aspect: 0.15, linear_tail_m: 0.05 }
    }
}

impl Section for FeedbackParams {
    const NAME: &'static str = "feedback";

    fn validate(&self) -> Result<(), KeyError> {
        non_negative("feedback.max_extrapolation_m", self.max_extrapolation_m)?;
        non_negative("feedback.min_parabola_aspect", self.min_parabola_aspect)?;
        positive("feedback.linear_tail_m", self.linear_tail_m)
    }
}

// The stream tracker's part of a frame's feedback (crate::track computes it).

/// Where the estimate of a frame comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum TrackState {
    /// The frame's measurement was accepted: the estimate is the filtered position.
    Observed,
    /// No accepted measurement this frame (a perception gap or a gated measurement): the estimate
    /// is the prediction, `since_observation_ns` after the last accepted observation.
    Predicted { since_observation_ns: u64 },
    /// No track: nothing to report.
    Lost,
}

/// The tracker's output for one frame. Positions and velocities are base frame; `None` when lost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackEstimate {
    #[serde(flatten)]
    pub state: TrackState,
    /// Estimated landing point (m).
    pub landing_base: Option<[f64; 3]>,
    /// Estimated lowest point (m).
    pub lowest_base: Option<[f64; 3]>,
    /// Estimated velocity of the landing point (m/s).
    pub landing_velocity_base: Option<[f64; 3]>,
    /// Position variance of the landing point per base axis (m^2).
    pub landing_variance_m2: Option<[f64; 3]>,
    /// This frame's measurement was outside the gate and ignored.
    pub gated: bool,
}

impl TrackEstimate {
    pub(crate) fn lost(gated: bool) -> Self {
        Self { state: TrackState::Lost, landing_base: None, lowest_base: None, landing_velocity_base: None, landing_variance_m2: None, gated }
    }
}

/// How the landing point was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LandingModel {
    Observed,
    Parabola,
    Linear,
    /// Not measured this frame: the stream tracker's prediction through a perception gap
    /// (`Feedback::predicted_from` says why the frame itself had no landing point).
    Predicted,
}

/// Why feedback is not valid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InvalidReason {
    /// The classifier says no liquid is flowing.
    NoLiquid,
    /// Liquid was seen, but no mask component survived (threshold, area or neck rule).
    EmptyMask,
    /// The mask did not thin to a usable stream polyline.
    NoStream,
    /// The lifting plane is undefined or every ray missed it.
    DegenerateGeometry,
    /// No source container pose for this frame.
    NoSourcePose,
    /// No target container pose: lowest point available, distance not.
    NoTargetPose,
    /// The pose is older than the allowed skew for this frame.
    StalePose,
    /// The pose health gate says the pose tracker lost the container.
    UnhealthyPose,
    /// The landing point would need more extrapolation than allowed.
    ExtrapolationTooFar,
}

impl InvalidReason {
    /// The snake_case name used in JSON and messages.
    pub fn name(self) -> &'static str {
        match self {
            InvalidReason::NoLiquid => "no_liquid",
            InvalidReason::EmptyMask => "empty_mask",
            InvalidReason::NoStream => "no_stream",
            InvalidReason::DegenerateGeometry => "degenerate_geometry",
            InvalidReason::NoSourcePose => "no_source_pose",
            InvalidReason::NoTargetPose => "no_target_pose",
            InvalidReason::StalePose => "stale_pose",
            InvalidReason::UnhealthyPose => "unhealthy_pose",
            InvalidReason::ExtrapolationTooFar => "extrapolation_too_far",
        }
    }
}

/// The feedback of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feedback {
    /// Capture time of the frame (ns).
    pub stamp_ns: u64,
    pub valid: bool,
    pub invalid_reason: Option<InvalidReason>,
    pub liquid_probability: f32,
    pub mask_pixels: usize,
    pub lowest_point_base: Option<[f64; 3]>,
    pub landing_point_base: Option<[f64; 3]>,
    pub landing_model: Option<LandingModel>,
    pub mouth_center_base: Option<[f64; 3]>,
    /// Mouth centre minus landing point, base x and y (metres).
    pub offset_base_xy: Option<[f64; 2]>,
    pub distance_m: Option<f64>,
    pub inside_mouth: Option<bool>,
    /// 3D length of the lifted polyline (metres).
    pub stream_length_m: f64,
    /// The stream tracker's estimate for this frame (`None` with `tracking.enabled = false`).
    /// The fields above are this frame's own measurement, except on a predicted frame.
    #[serde(default)]
    pub track: Option<TrackEstimate>,
    /// On a predicted frame (`landing_model = predicted`): why the frame itself was invalid.
    /// Its landing and lowest points are the tracker's prediction, and offset, distance and
    /// inside_mouth are computed from them and this frame's mouth centre.
    #[serde(default)]
    pub predicted_from: Option<InvalidReason>,
}

impl Feedback {
    /// Feedback that carries only a reason (nothing measured).
    pub fn invalid(stamp_ns: u64, reason: InvalidReason, liquid_probability: f32, mask_pixels: usize) -> Self {
        Self {
            stamp_ns,
            valid: false,
            invalid_reason: Some(reason),
            liquid_probability,
            mask_pixels,
            lowest_point_base: None,
            landing_point_base: None,
            landing_model: None,
            mouth_center_base: None,
            offset_base_xy: None,
            distance_m: None,
            inside_mouth: None,
            stream_length_m: 0.0,
            track: None,
            predicted_from: None,
        }
    }
}

/// Lowest lifted point (smallest base z); ties keep the first in order.
pub fn lowest_point(points: &[LiftedPoint]) -> Option<&LiftedPoint> {
    points.iter().fold(None, |best: Option<&LiftedPoint>, p| match best {
        Some(b) if b.base[2] <= p.base[2] => Some(b),
        _ => Some(p),
    })
}

/// The landing point of the stream at height `z_rim` (base frame), see the module docs.
/// `polyline` is ordered from the neck; `plane_normal_base` is the stream plane's normal.
pub fn landing_point(
    polyline: &[Vector3<f64>],
    plane_normal_base: &Vector3<f64>,
    z_rim: f64,
    p: &FeedbackParams,
) -> Result<(Vector3<f64>, LandingModel), InvalidReason> {
    if polyline.len() < 2 {
        return Err(InvalidReason::NoStream);
    }
    // Liquid falls: whatever the 2D orientation said, the stream runs from its higher end.
    let reversed: Vec<Vector3<f64>>;
    let polyline = if polyline[0].z < polyline[polyline.len() - 1].z {
        reversed = polyline.iter().rev().copied().collect();
        &reversed[..]
    } else {
        polyline
    };
    // Observed: first downward crossing of z_rim along the polyline.
    for w in polyline.windows(2) {
        let (a, b) = (w[0], w[1]);
        if a.z >= z_rim && b.z <= z_rim && a.z != b.z {
            let f = (a.z - z_rim) / (a.z - b.z);
            return Ok((a + (b - a) * f, LandingModel::Observed));
        }
    }
    let lowest = polyline.iter().map(|q| q.z).fold(f64::INFINITY, f64::min);
    if lowest < z_rim {
        // Below the rim somewhere but never crossing downward (a stream rising? noise): use the
        // polyline point nearest the rim height.
        let q = polyline.iter().min_by(|a, b| (a.z - z_rim).abs().total_cmp(&(b.z - z_rim).abs())).copied();
        return q.map(|q| (q, LandingModel::Observed)).ok_or(InvalidReason::NoStream);
    }
    if lowest - z_rim > p.max_extrapolation_m {
        return Err(InvalidReason::ExtrapolationTooFar);
    }
    // Horizontal in-plane direction h, pointing the way the stream travels.
    let up = Vector3::z();
    let mut h = plane_normal_base.cross(&up);
    if h.norm() < 1e-9 {
        return Err(InvalidReason::DegenerateGeometry);
    }
    h.normalize_mut();
    let first = polyline[0];
    let last = polyline[polyline.len() - 1];
    if (last - first).dot(&h) < 0.0 {
        h = -h;
    }
    let s: Vec<f64> = polyline.iter().map(|q| (q - first).dot(&h)).collect();
    let z: Vec<f64> = polyline.iter().map(|q| q.z).collect();
    let s_span = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - s.iter().cloned().fold(f64::INFINITY, f64::min);
    let z_span = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - lowest;
    let at = |s_val: f64| first + h * s_val;
    if polyline.len() >= 3 && s_span > p.min_parabola_aspect * z_span && s_span > 1e-6 {
        if let Some([c, b, a]) = fit_quadratic(&s, &z) {
            if a < 0.0 {
                // Solve a s^2 + b s + (c - z_rim) = 0 for the root past the last vertex.
                let disc = b * b - 4.0 * a * (c - z_rim);
                if disc >= 0.0 {
                    let r = disc.sqrt();
                    let roots = [(-b + r) / (2.0 * a), (-b - r) / (2.0 * a)];
                    let s_last = s[s.len() - 1];
                    if let Some(root) = roots.iter().copied().filter(|x| *x >= s_last - 1e-9).reduce(f64::min) {
                        let mut q = at(root);
                        q.z = z_rim;
                        return Ok((q, LandingModel::Parabola));
                    }
                }
            }
        }
    }
    // Linear extension of the tail: the chord of the last `linear_tail_m` of the polyline (at
    // least its last segment, at most the whole polyline).
    let dir = last - tail_start(polyline, p.linear_tail_m);
    if dir.z >= -1e-9 {
        // The tail does not descend: fall straight down from the last point.
        let mut q = last;
        q.z = z_rim;
        return Ok((q, LandingModel::Linear));
    }
    let f = (last.z - z_rim) / -dir.z;
    Ok((last + dir * f, LandingModel::Linear))
}

/// The vertex where the polyline's last `length` (along the polyline) begins: the first vertex,
/// walking back from the end, at which the accumulated length reaches `length`; the vertex
/// before the last when the last segment alone is longer, the first when the polyline is shorter.
fn tail_start(polyline: &[Vector3<f64>], length: f64) -> Vector3<f64> {
    let mut walked = 0.0;
    for i in (0..polyline.len() - 1).rev() {
        walked += (polyline[i + 1] - polyline[i]).norm();
        if walked >= length {
            return polyline[i];
        }
    }
    polyline[0]
}

/// Least-squares fit of `z = c + b s + a s^2`; returns `[c, b, a]`, `None` when singular.
fn fit_quadratic(s: &[f64], z: &[f64]) -> Option<[f64; 3]> {
    // Centre s for conditioning.
    let n = s.len() as f64;
    let mean = s.iter().sum::<f64>() / n;
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for (&si, &zi) in s.iter().zip(z) {
        let x = si - mean;
        let row = nalgebra::Vector3::new(1.0, x, x * x);
        ata += row * row.transpose();
        atb += row * zi;
    }
    let sol = ata.cholesky()?.solve(&atb);
    let (c0, b0, a) = (sol[0], sol[1], sol[2]);
    // Undo the centring: z = c0 + b0 (s - m) + a (s - m)^2.
    let b = b0 - 2.0 * a * mean;
    let c = c0 - b0 * mean + a * mean * mean;
    [c, b, a].iter().all(|v| v.is_finite()).then_some([c, b, a])
}

/// The mouth centre of the target in the base frame.
pub fn mouth_center_base(base_from_camera: &Isometry3<f64>, camera_from_target: &Isometry3<f64>, t: &TargetParams) -> Point3<f64> {
    base_from_camera * (camera_from_target * Point3::from(t.mouth_center_m))
}

/// Offset (mouth minus landing, base x/y), distance and inside flag.
pub fn offset_to_mouth(landing: &Vector3<f64>, mouth: &Point3<f64>, t: &TargetParams) -> (Vector2<f64>, f64, bool) {
    let off = Vector2::new(mouth.x - landing.x, mouth.y - landing.y);
    let d = off.norm();
    (off, d, d <= t.mouth_radius_m)
}

/// 3D length of a polyline.
pub fn polyline_length(points: &[Vector3<f64>]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plane x = 0.5 in base; the stream travels along +y and falls.
    fn ballistic(n: usize, s_max: f64, z0: f64, a: f64) -> Vec<Vector3<f64>> {
        (0..n).map(|i| {
            let s = s_max * i as f64 / (n - 1) as f64;
            Vector3::new(0.5, 0.1 + s, z0 + 0.2 * s + a * s * s)
        }).collect()
    }

    #[test]
    fn parabola_extrapolates_exact_ballistic_curve() {
        let a = -20.0;
        let line = ballistic(12, 0.06, 1.0, a);
        let z_rim = 0.85;
        let (q, model) = landing_point(&line, &Vector3::x(), z_rim, &FeedbackParams::default()).unwrap();
        assert_eq!(model, LandingModel::Parabola);
        // Analytic: 1.0 + 0.2 s - 20 s^2 = 0.85 -> s = (0.2 + sqrt(0.04 + 12)) / 40
        let s = (0.2 + (0.04f64 + 4.0 * 20.0 * 0.15).sqrt()) / 40.0;
        assert!((q - Vector3::new(0.5, 0.1 + s, z_rim)).norm() < 1e-9, "{q:?}");
    }

    #[test]
    fn direction_of_travel_picks_the_right_root() {
        // Same curve traversed towards -y.
        let line: Vec<_> = ballistic(12, 0.06, 1.0, -20.0).into_iter().map(|q| Vector3::new(q.x, 0.2 - q.y, q.z)).collect();
        let (q, _) = landing_point(&line, &(-Vector3::x()), 0.85, &FeedbackParams::default()).unwrap();
        let s = (0.2 + (0.04f64 + 12.0).sqrt()) / 40.0;
        assert!((q.y - (0.1 - s)).abs() < 1e-9, "{q:?}");
    }

    #[test]
    fn upside_down_order_is_reoriented() {
        let mut line = ballistic(12, 0.06, 1.0, -20.0);
        line.reverse();
        let (q, model) = landing_point(&line, &Vector3::x(), 0.85, &FeedbackParams::default()).unwrap();
        assert_eq!(model, LandingModel::Parabola);
        let s = (0.2 + (0.04f64 + 12.0).sqrt()) / 40.0;
        assert!((q.y - (0.1 + s)).abs() < 1e-9, "{q:?}");
    }

    #[test]
    fn observed_crossing_is_interpolated() {
        let line = vec![Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.0, 0.1, 0.9), Vector3::new(0.0, 0.2, 0.7)];
        let (q, model) = landing_point(&line, &Vector3::x(), 0.8, &FeedbackParams::default()).unwrap();
        assert_eq!(model, LandingModel::Observed);
        assert!((q - Vector3::new(0.0, 0.15, 0.8)).norm() < 1e-12);
    }

    #[test]
    fn vertical_stream_extends_linearly() {
        let line: Vec<_> = (0..6).map(|i| Vector3::new(0.3, 0.2 + 0.001 * i as f64, 1.0 - 0.02 * i as f64)).collect();
        let (q, model) = landing_point(&line, &Vector3::x(), 0.8, &FeedbackParams::default()).unwrap();
        assert_eq!(model, LandingModel::Linear);
        // Line through the tail: y grows 0.001 per 0.02 of drop; from z 0.9 to 0.8 -> +0.005.
        assert!((q - Vector3::new(0.3, 0.205 + 0.005, 0.8)).norm() < 1e-12, "{q:?}");
    }

    #[test]
    fn linear_tail_is_a_length_along_the_polyline() {
        // A vertical stream 10 cm long (vertices every 1 cm) whose last 2 cm bend by 1 mm sideways
        // (pixel noise at the lower end): a 5 cm tail follows the stream, the last 2 cm do not.
        let mut line: Vec<_> = (0..11).map(|i| Vector3::new(0.3, 0.2, 1.0 - 0.01 * i as f64)).collect();
        line[10].y += 0.001;
        line[9].y += 0.0005;
        let five_cm = FeedbackParams { linear_tail_m: 0.05, ..FeedbackParams::default() };
        let (q, model) = landing_point(&line, &Vector3::x(), 0.8, &five_cm).unwrap();
        assert_eq!(model, LandingModel::Linear);
        // Chord from (0.2, 0.95) to (0.201, 0.90): 0.001 per 0.05 of drop; 0.1 more drop -> +0.002.
        assert!((q - Vector3::new(0.3, 0.201 + 0.002, 0.8)).norm() < 1e-12, "{q:?}");
        let two_cm = FeedbackParams { linear_tail_m: 0.02, ..FeedbackParams::default() };
        let (q, _) = landing_point(&line, &Vector3::x(), 0.8, &two_cm).unwrap();
        // Chord from (0.2, 0.92) to (0.201, 0.90): 0.001 per 0.02 -> +0.005 more.
        assert!((q - Vector3::new(0.3, 0.201 + 0.005, 0.8)).norm() < 1e-12, "{q:?}");
        // Longer than the polyline: the whole polyline's chord.
        let long = FeedbackParams { linear_tail_m: 1.0, ..FeedbackParams::default() };
        let (q, _) = landing_point(&line, &Vector3::x(), 0.8, &long).unwrap();
        assert!((q - Vector3::new(0.3, 0.201 + 0.001, 0.8)).norm() < 1e-12, "{q:?}");
    }

    #[test]
    fn too_far_is_refused() {
        let line = ballistic(8, 0.05, 1.5, -20.0);
        assert_eq!(landing_point(&line, &Vector3::x(), 0.8, &FeedbackParams::default()), Err(InvalidReason::ExtrapolationTooFar));
        assert_eq!(landing_point(&line[..1], &Vector3::x(), 0.8, &FeedbackParams::default()), Err(InvalidReason::NoStream));
    }

    #[test]
    fn offset_and_inside() {
        let t = TargetParams { mouth_center_m: [0.0, 0.0, 0.05], mouth_radius_m: 0.04 };
        let (off, d, inside) = offset_to_mouth(&Vector3::new(0.5, 0.1, 0.8), &Point3::new(0.53, 0.14, 0.8), &t);
        assert!((off - Vector2::new(0.03, 0.04)).norm() < 1e-12);
        assert!((d - 0.05).abs() < 1e-12);
        assert!(!inside);
        let (_, _, inside) = offset_to_mouth(&Vector3::new(0.5, 0.1, 0.8), &Point3::new(0.51, 0.1, 0.8), &t);
        assert!(inside);
    }

    #[test]
    fn reason_names_match_serde() {
        for r in [InvalidReason::NoLiquid, InvalidReason::EmptyMask, InvalidReason::NoStream, InvalidReason::DegenerateGeometry, InvalidReason::NoSourcePose,
                  InvalidReason::NoTargetPose, InvalidReason::StalePose, InvalidReason::UnhealthyPose, InvalidReason::ExtrapolationTooFar] {
            assert_eq!(serde_json::to_value(r).unwrap(), serde_json::Value::String(r.name().into()));
        }
    }

    #[test]
    fn lowest_point_picks_min_base_z() {
        let p = |z: f64| LiftedPoint { uv: [0.0, 0.0], camera: [0.0; 3], base: [0.0, 0.0, z] };
        let pts = vec![p(0.9), p(0.8), p(0.85), p(0.8)];
        assert_eq!(lowest_point(&pts).unwrap().base[2], 0.8);
        assert!(lowest_point(&[]).is_none());
    }

    #[test]
    fn mouth_center_transforms_through_both_frames() {
        let base_from_camera = Isometry3::translation(1.0, 0.0, 0.0);
        let camera_from_target = Isometry3::translation(0.0, 2.0, 0.0);
        let m = mouth_center_base(&base_from_camera, &camera_from_target, &TargetParams::default());
        assert_eq!(m, Point3::new(1.0, 2.0, 0.05));
    }
}
