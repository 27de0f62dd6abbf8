//! Pairing camera frames with container poses by capture time, and the pose health gate.
//!
//! Both the live daemon and replay keep a short history of each pose stream and pick, for every
//! image, the pose nearest in capture time within `sync.max_pose_skew_ms`; farther than that the
//! pose is stale and the controller holds. The health gate is DeepIM's loss-of-track rule
//! (docs/method.md section 4): over the last `window_frames` poses, a mean per-frame motion above
//! `max_mean_rotation_deg` or `max_mean_translation_m` means the tracker lost the container.
//!
//! The translation limit is 2 cm, not DeepIM's 1 cm: a pose estimator's own noise adds to every
//! step whatever the frame rate (white noise of std `s` per axis gives a mean step of
//! `4 s / sqrt(pi)` = 2.26 s: 9 mm for the 4 mm of a typical 6-DoF estimator, at 30 Hz as at 5 Hz),
//! while a container moved by a pouring arm travels a few mm per frame. 1 cm left a 4 mm-noise
//! estimator unhealthy in about a third of its frames at 30 Hz (docs/sim.md); 2 cm keeps it
//! healthy and still flags a lost track (a 25 cm jump alone lifts a 10-frame mean by 2.5 cm).

use std::collections::VecDeque;

use nalgebra::Isometry3;
use pourit_config::{KeyError, Section};
use serde::{Deserialize, Serialize};

use crate::config_check::{bad, positive};
use crate::frames::ContainerPoses;

/// Poses kept per stream.
pub const HISTORY_CAPACITY: usize = 64;

/// Why a pose sample was not stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseRejection {
    /// Its capture time is not after the newest stored pose.
    NonMonotonic,
    /// It contains NaN or infinity.
    NonFinite,
}

impl PoseRejection {
    /// The snake_case name used in summaries and the daemon's status.
    pub fn kind(self) -> &'static str {
        match self {
            PoseRejection::NonMonotonic => "non_monotonic_pose",
            PoseRejection::NonFinite => "non_finite_pose",
        }
    }
}

/// A time-ordered history of one pose stream.
#[derive(Debug, Clone, Default)]
pub struct PoseHistory {
    samples: VecDeque<(u64, Isometry3<f64>)>,
}

impl PoseHistory {
    /// Stores a pose captured at `stamp_ns`. Out-of-order or non-finite poses are rejected (the
    /// caller counts them); the oldest sample is dropped beyond [`HISTORY_CAPACITY`].
    pub fn push(&mut self, stamp_ns: u64, pose: Isometry3<f64>) -> Result<(), PoseRejection> {
        let finite = pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite());
        if !finite {
            return Err(PoseRejection::NonFinite);
        }
        if let Some((last, _)) = self.samples.back() {
            if stamp_ns <= *last {
                return Err(PoseRejection::NonMonotonic);
            }
        }
        if self.samples.len() == HISTORY_CAPACITY {
            self.samples.pop_front();
        }
        self.samples.push_back((stamp_ns, pose));
        Ok(())
    }

    /// The pose nearest to `stamp_ns` and its |skew| in ns (ties: the earlier pose).
    pub fn nearest(&self, stamp_ns: u64) -> Option<(u64, Isometry3<f64>, u64)> {
        self.samples
            .iter()
            .map(|(t, p)| (*t, *p, t.abs_diff(stamp_ns)))
            .min_by(|a, b| a.2.cmp(&b.2).then(a.0.cmp(&b.0)))
    }

    pub fn newest_stamp(&self) -> Option<u64> {
        self.samples.back().map(|(t, _)| *t)
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// `[pose_health]`: DeepIM's loss-of-track rule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseHealthParams {
    pub enabled: bool,
    /// Frames averaged (DeepIM: 10).
    pub window_frames: usize,
    /// Mean rotation between consecutive poses above this is a lost track (degrees; DeepIM: 10).
    pub max_mean_rotation_deg: f64,
    /// Mean translation between consecutive poses above this is a lost track (metres; DeepIM's
    /// 0.01 doubled for estimator noise, see the module docs).
    pub max_mean_translation_m: f64,
}

impl Default for PoseHealthParams {
    fn default() -> Self {
        Self { enabled: true, window_frames: 10, max_mean_rotation_deg: 10.0, max_mean_translation_m: 0.02 }
    }
}

impl Section for PoseHealthParams {
    const NAME: &'static str = "pose_health";

    fn validate(&self) -> Result<(), KeyError> {
        if self.window_frames == 0 {
            return Err(bad("pose_health.window_frames", "must be >= 1"));
        }
        positive("pose_health.max_mean_rotation_deg", self.max_mean_rotation_deg)?;
        positive("pose_health.max_mean_translation_m", self.max_mean_translation_m)
    }
}

/// Running state of the health gate over the source pose stream.
#[derive(Debug, Clone)]
pub struct PoseHealth {
    params: PoseHealthParams,
    last: Option<Isometry3<f64>>,
    deltas: VecDeque<(f64, f64)>,
}

impl PoseHealth {
    pub fn new(params: PoseHealthParams) -> Self {
        Self { params, last: None, deltas: VecDeque::new() }
    }

    /// Feeds the next pose of the stream; returns whether the track is healthy.
    pub fn update(&mut self, pose: &Isometry3<f64>) -> bool {
        if let Some(prev) = self.last {
            let d = prev.inverse() * pose;
            self.deltas.push_back((d.rotation.angle().to_degrees(), d.translation.vector.norm()));
            while self.deltas.len() > self.params.window_frames.max(1) {
                self.deltas.pop_front();
            }
        }
        self.last = Some(*pose);
        self.healthy()
    }

    /// Whether the track is healthy (always true when disabled or before any motion was seen).
    pub fn healthy(&self) -> bool {
        if !self.params.enabled || self.deltas.is_empty() {
            return true;
        }
        let n = self.deltas.len() as f64;
        let (r, t) = self.deltas.iter().fold((0.0, 0.0), |(a, b), (r, t)| (a + r, b + t));
        r / n <= self.params.max_mean_rotation_deg && t / n <= self.params.max_mean_translation_m
    }
}

/// How the shell judged the poses it paired with this frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PoseStatus {
    /// Paired within the allowed skew and healthy.
    #[default]
    Fresh,
    /// The nearest pose is farther than the allowed skew.
    Stale,
    /// The pose health gate rejected the pose track.
    Unhealthy,
}

/// Poses paired with one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pairing {
    pub poses: Option<ContainerPoses>,
    pub status: PoseStatus,
    /// |image time - pose time| of the source and target poses used (ns).
    pub source_skew_ns: Option<u64>,
    pub target_skew_ns: Option<u64>,
}

/// Pairs an image captured at `stamp_ns` with the nearest poses within `max_skew_ns`.
/// No source pose at all -> `poses: None`; a source pose too far in time -> `Stale` (the pose is
/// still returned for display); a target pose too far in time is left out (feedback then reports
/// `no_target_pose`).
pub fn pair(source: &PoseHistory, target: &PoseHistory, stamp_ns: u64, max_skew_ns: u64, healthy: bool) -> Pairing {
    let Some((_, src, src_skew)) = source.nearest(stamp_ns) else {
        return Pairing { poses: None, status: PoseStatus::Fresh, source_skew_ns: None, target_skew_ns: None };
    };
    let tgt = target.nearest(stamp_ns).filter(|(_, _, skew)| *skew <= max_skew_ns);
    let status = if src_skew > max_skew_ns {
        PoseStatus::Stale
    } else if !healthy {
        PoseStatus::Unhealthy
    } else {
        PoseStatus::Fresh
    };
    Pairing {
        poses: Some(ContainerPoses { camera_from_source: src, camera_from_target: tgt.map(|(_, p, _)| p) }),
        status,
        source_skew_ns: Some(src_skew),
        target_skew_ns: tgt.map(|(_, _, s)| s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn at(x: f64) -> Isometry3<f64> {
        Isometry3::translation(x, 0.0, 0.5)
    }

    #[test]
    fn nearest_within_skew_and_stale_beyond() {
        let mut s = PoseHistory::default();
        for k in 0..5u64 {
            s.push(k * 50_000_000, at(k as f64)).unwrap();
        }
        let t = PoseHistory::default();
        let p = pair(&s, &t, 110_000_000, 50_000_000, true);
        assert_eq!(p.status, PoseStatus::Fresh);
        assert_eq!(p.poses.unwrap().camera_from_source, at(2.0));
        assert_eq!(p.source_skew_ns, Some(10_000_000));
        assert!(p.poses.unwrap().camera_from_target.is_none());
        let p = pair(&s, &t, 400_000_000, 50_000_000, true);
        assert_eq!(p.status, PoseStatus::Stale);
        assert!(pair(&PoseHistory::default(), &t, 0, 1, true).poses.is_none());
        assert_eq!(pair(&s, &t, 100_000_000, 50_000_000, false).status, PoseStatus::Unhealthy);
    }

    #[test]
    fn rejects_out_of_order_and_nan_and_bounds_memory() {
        let mut s = PoseHistory::default();
        s.push(10, at(0.0)).unwrap();
        assert_eq!(s.push(10, at(1.0)), Err(PoseRejection::NonMonotonic));
        assert_eq!(s.push(5, at(1.0)), Err(PoseRejection::NonMonotonic));
        assert_eq!(s.push(20, at(f64::NAN)), Err(PoseRejection::NonFinite));
        for k in 0..200u64 {
            s.push(100 + k, at(0.0)).unwrap();
        }
        assert_eq!(s.len(), HISTORY_CAPACITY);
        assert_eq!(s.newest_stamp(), Some(299));
    }

    /// A still container seen by an estimator with 4 mm of white noise per axis: the mean step is
    /// 4 s / sqrt(pi) = 9.03 mm (the mean of a chi(3) variable times sqrt(2) s), under the 2 cm
    /// limit in every window; the 1 cm of DeepIM would flag many windows.
    #[test]
    fn a_noisy_estimator_of_a_still_container_stays_healthy() {
        // xorshift64* and Box-Muller: reproducible Gaussian noise without a dependency.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut uniform = || {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let mut gauss = || (-2.0 * uniform().ln()).sqrt() * (2.0 * std::f64::consts::PI * uniform()).cos();
        let s = 0.004;
        let mut h = PoseHealth::new(PoseHealthParams::default());
        let mut strict = PoseHealth::new(PoseHealthParams { max_mean_translation_m: 0.01, ..Default::default() });
        let (mut sum, mut n, mut strict_unhealthy) = (0.0, 0usize, 0usize);
        let mut prev: Option<Vector3<f64>> = None;
        for _ in 0..3000 {
            let t = Vector3::new(s * gauss(), s * gauss(), 0.5 + s * gauss());
            if let Some(p) = prev {
                sum += (t - p).norm();
                n += 1;
            }
            prev = Some(t);
            let pose = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::identity());
            assert!(h.update(&pose));
            strict_unhealthy += usize::from(!strict.update(&pose));
        }
        let expected = 4.0 * s / std::f64::consts::PI.sqrt();
        assert!((sum / n as f64 - expected).abs() < 0.03 * expected, "mean step {} vs {expected}", sum / n as f64);
        assert!(strict_unhealthy > 100, "{strict_unhealthy} of 3000 windows over 1 cm");
    }

    #[test]
    fn health_gate_follows_deepim_rule() {
        let mut h = PoseHealth::new(PoseHealthParams::default());
        // Smooth motion: 5 mm and 2 deg per frame -> healthy.
        for k in 0..20 {
            let p = Isometry3::from_parts(Translation3::new(0.005 * k as f64, 0.0, 0.5), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (2.0 * k as f64).to_radians()));
            assert!(h.update(&p), "frame {k}");
        }
        // A jump of 25 cm: the mean over 10 frames becomes (9*5 mm + 250 mm)/10 > 2 cm -> lost.
        let jump = Isometry3::from_parts(Translation3::new(0.095 + 0.25, 0.0, 0.5), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 40f64.to_radians()));
        assert!(!h.update(&jump));
        // Staying still for a window recovers.
        for _ in 0..10 {
            h.update(&jump);
        }
        assert!(h.healthy());
        // Rotation alone: 12 deg per frame is lost.
        let mut h = PoseHealth::new(PoseHealthParams::default());
        for k in 0..12 {
            h.update(&Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.5), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), (12.0 * k as f64).to_radians())));
        }
        assert!(!h.healthy());
        let mut off = PoseHealth::new(PoseHealthParams { enabled: false, ..Default::default() });
        off.update(&at(0.0));
        assert!(off.update(&at(10.0)));
    }
}
