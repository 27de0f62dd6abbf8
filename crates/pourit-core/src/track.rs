//! Stream tracking across frames: per-frame feedback measurements in, a filtered (or, through
//! short perception gaps, predicted) landing point and lowest point out.
//!
//! Each frame is judged alone by the feedback stage; one frame where the model misses the stream
//! would make the controller HOLD. The tracker keeps a constant-velocity Kalman filter in the
//! robot base frame (metres, z up) for the landing point and one for the lowest point:
//!
//! * **model**: every base axis of each point is an independent 2-state filter (position,
//!   velocity). The axes are independent because the measurement noise is taken isotropic and the
//!   process noise (white acceleration) is too, so the 6x6 filter of a 3D point factors exactly
//!   into three 2x2 ones as long as the initial covariance is per-axis; nothing couples them.
//!   Between stamps `dt` apart (from the stamps in ns; a stamp that is not later than the filter's
//!   own time predicts nothing, `dt = 0`), `F = [[1, dt], [0, 1]]` and the discrete
//!   white-noise-acceleration process noise is `Q = sa^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]`
//!   (`sa = accel_sigma_m_s2`); the measurement is the position with variance `measurement_sigma_m^2`.
//! * **start**: a track starts at a measurement: position exactly the measurement (variance
//!   `measurement_sigma_m^2`), velocity 0 (variance `initial_velocity_sigma_m_s^2`).
//! * **gate**: a measurement whose landing point is farther than `gate_sigma` from the prediction
//!   (Mahalanobis distance over the three axes, innovation covariance `P + R`) is ignored as an
//!   outlier (a distractor, a splash); the frame is reported as predicted. After `max_gated`
//!   consecutive ignored measurements the next measurement outside the gate restarts the track on
//!   itself (the stream really moved). The lowest point follows the landing point's gate decision.
//! * **coast**: frames where perception saw no stream ([`Measurement::PerceptionGap`]) are
//!   predicted while at most `max_coast_ms` have passed since the last accepted observation; the
//!   first frame past that is lost and the track is dropped; so is a gated measurement past it.
//!   (A measurement inside the gate is always accepted: the gate widens as the prediction ages.)
//! * **lost**: pose problems ([`Measurement::Lost`]) drop the track at once: the arm must stop.
//!
//! Pure: time comes in as `stamp_ns`.

use pourit_config::{KeyError, Section};
use serde::{Deserialize, Serialize};

use crate::config_check::{bad, positive};
use crate::error::Result;
use crate::feedback::{Feedback, InvalidReason};
pub use crate::feedback::{TrackEstimate, TrackState};

/// Tracking parameters (robot.toml `[tracking]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingParams {
    /// Whether the pipeline tracks the stream at all (false: every frame is judged alone).
    pub enabled: bool,
    /// How long feedback may be predicted through perception-only gaps, counted from the last
    /// accepted observation (ms). 150: four missed frames at 30 Hz; on the sample the prediction
    /// stays within 7 mm of the last observation that long (measured with 250: 18 mm at 233 ms).
    pub max_coast_ms: u64,
    /// Gate on the landing point: measurements farther than this many standard deviations
    /// (Mahalanobis distance with the innovation covariance) from the prediction are ignored.
    pub gate_sigma: f64,
    /// Standard deviation of a measured landing or lowest point, per base axis (m).
    pub measurement_sigma_m: f64,
    /// Standard deviation of the white acceleration of the constant-velocity model (m/s^2). 0.25:
    /// the controller's acceleration limit when it was chosen (`control.max_accel_m_s2`, since
    /// raised to 0.8; not re-measured), which is how fast the arm makes the landing point change; 1.0 let the velocity estimate follow the noise (a
    /// 41 mm drift over 233 ms of prediction on the sample), 0.1 gated true observations.
    pub accel_sigma_m_s2: f64,
    /// Standard deviation of the velocity of a newly started track, whose velocity is 0 (m/s).
    pub initial_velocity_sigma_m_s: f64,
    /// Consecutive gated measurements that are ignored; the next one outside the gate restarts
    /// the track on itself.
    pub max_gated: u32,
}

impl Default for TrackingParams {
    fn default() -> Self {
        Self { enabled: true, max_coast_ms: 150, gate_sigma: 4.0, measurement_sigma_m: 0.003, accel_sigma_m_s2: 0.25, initial_velocity_sigma_m_s: 0.1, max_gated: 3 }
    }
}

impl Section for TrackingParams {
    const NAME: &'static str = "tracking";

    /// Checks every value's range; errors name the key (`tracking.<field>`).
    fn validate(&self) -> Result<(), KeyError> {
        #[cfg(test)]
        VALIDATIONS.with(|n| n.set(n.get() + 1));
        if self.max_coast_ms == 0 {
            return Err(bad("tracking.max_coast_ms", "must be >= 1 (set tracking.enabled = false to turn tracking off)"));
        }
        positive("tracking.gate_sigma", self.gate_sigma)?;
        positive("tracking.measurement_sigma_m", self.measurement_sigma_m)?;
        positive("tracking.accel_sigma_m_s2", self.accel_sigma_m_s2)?;
        positive("tracking.initial_velocity_sigma_m_s", self.initial_velocity_sigma_m_s)?;
        if self.max_gated == 0 {
            return Err(bad("tracking.max_gated", "must be >= 1"));
        }
        Ok(())
    }
}

#[cfg(test)]
thread_local! {
    /// How often `TrackingParams`' [`Section::validate`] ran on this thread (a test counts them).
    pub(crate) static VALIDATIONS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// What one frame tells the tracker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measurement {
    /// Valid feedback: the measured landing and lowest points (base frame, m).
    Observed { landing_base: [f64; 3], lowest_base: [f64; 3] },
    /// The frame was processed with good poses but perception saw no stream (no_liquid,
    /// empty_mask, no_stream, extrapolation_too_far): predict through it.
    PerceptionGap,
    /// Pose problems (no_source_pose, no_target_pose, stale_pose, unhealthy_pose,
    /// degenerate_geometry): the track is dropped.
    Lost,
}

impl Measurement {
    /// How an invalid reason counts for tracking.
    pub fn from_invalid_reason(reason: InvalidReason) -> Self {
        match reason {
            InvalidReason::NoLiquid | InvalidReason::EmptyMask | InvalidReason::NoStream | InvalidReason::ExtrapolationTooFar => Measurement::PerceptionGap,
            InvalidReason::NoSourcePose | InvalidReason::NoTargetPose | InvalidReason::StalePose | InvalidReason::UnhealthyPose | InvalidReason::DegenerateGeometry => {
                Measurement::Lost
            }
        }
    }

    /// The measurement a frame's feedback makes. Valid feedback without both points, or with a
    /// non-finite coordinate, counts as [`Measurement::Lost`] (something upstream is broken).
    pub fn from_feedback(fb: &Feedback) -> Self {
        if fb.valid {
            match (fb.landing_point_base, fb.lowest_point_base) {
                (Some(landing_base), Some(lowest_base)) => Measurement::Observed { landing_base, lowest_base },
                _ => Measurement::Lost,
            }
        } else {
            fb.invalid_reason.map_or(Measurement::Lost, Self::from_invalid_reason)
        }
    }
}


/// One axis: position, velocity and their covariance `[[p00, p01], [p01, p11]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct AxisFilter {
    x: f64,
    v: f64,
    p00: f64,
    p01: f64,
    p11: f64,
}

impl AxisFilter {
    fn start(x: f64, r2: f64, v2: f64) -> Self {
        Self { x, v: 0.0, p00: r2, p01: 0.0, p11: v2 }
    }

    fn predict(&mut self, dt: f64, q2: f64) {
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt, dt * dt * dt * dt);
        self.x += self.v * dt;
        let p00 = self.p00 + 2.0 * dt * self.p01 + dt2 * self.p11 + q2 * dt4 / 4.0;
        let p01 = self.p01 + dt * self.p11 + q2 * dt3 / 2.0;
        let p11 = self.p11 + q2 * dt2;
        (self.p00, self.p01, self.p11) = (p00, p01, p11);
    }

    /// Innovation and its variance for a position measurement `z` with variance `r2`.
    fn innovation(&self, z: f64, r2: f64) -> (f64, f64) {
        (z - self.x, self.p00 + r2)
    }

    fn update(&mut self, z: f64, r2: f64) {
        let (y, s) = self.innovation(z, r2);
        let (k0, k1) = (self.p00 / s, self.p01 / s);
        self.x += k0 * y;
        self.v += k1 * y;
        let (p00, p01, p11) = (self.p00, self.p01, self.p11);
        self.p00 = (1.0 - k0) * p00;
        self.p01 = (1.0 - k0) * p01;
        self.p11 = p11 - k1 * p01;
    }
}

/// A 3D point as three axis filters.
type PointFilter = [AxisFilter; 3];

fn start_point(z: &[f64; 3], r2: f64, v2: f64) -> PointFilter {
    z.map(|zi| AxisFilter::start(zi, r2, v2))
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    landing: PointFilter,
    lowest: PointFilter,
    /// The time the filters are at (ns).
    stamp_ns: u64,
    /// The last accepted observation (ns).
    observed_ns: u64,
    /// Consecutive gated measurements.
    gated_run: u32,
}

/// The stream tracker: [`StreamTracker::update`] once per frame, in capture order.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamTracker {
    params: TrackingParams,
    track: Option<Track>,
}

impl StreamTracker {
    /// Validates the parameters and builds a tracker without a track. (`enabled` is the
    /// pipeline's business: a tracker always tracks.)
    pub fn new(params: TrackingParams) -> Result<Self> {
        params.validate()?;
        Ok(Self::from_valid(params))
    }

    /// A tracker from parameters already validated (the pipeline's, checked at load).
    pub(crate) fn from_valid(params: TrackingParams) -> Self {
        Self { params, track: None }
    }

    pub fn params(&self) -> &TrackingParams {
        &self.params
    }

    /// Whether a track exists.
    pub fn has_track(&self) -> bool {
        self.track.is_some()
    }

    /// Drops the track.
    pub fn reset(&mut self) {
        self.track = None;
    }

    /// The track predicted to `stamp_ns` without changing the tracker: what a perception gap at
    /// that stamp would report (state `Predicted`, positions and variances advanced by the
    /// constant-velocity model; a stamp not later than the track's own time predicts nothing).
    /// `None` without a track, and when more than `max_coast_ms` have passed since the last
    /// accepted observation (a gap at that stamp would drop the track). The pipeline calls it
    /// before the mask stage, so that the component choice can follow the track.
    pub fn predict(&self, stamp_ns: u64) -> Option<TrackEstimate> {
        let mut t = self.track?;
        let since = stamp_ns.saturating_sub(t.observed_ns);
        if since > self.params.max_coast_ms.saturating_mul(1_000_000) {
            return None;
        }
        predict_to(&mut t, stamp_ns, &self.params);
        Some(estimate(&t, TrackState::Predicted { since_observation_ns: since }, false))
    }

    /// One frame at capture time `stamp_ns` (see the module docs for the rules).
    pub fn update(&mut self, stamp_ns: u64, measurement: &Measurement) -> TrackEstimate {
        let p = self.params;
        let r2 = p.measurement_sigma_m * p.measurement_sigma_m;
        let max_coast_ns = p.max_coast_ms.saturating_mul(1_000_000);
        match *measurement {
            Measurement::Lost => {
                self.track = None;
                TrackEstimate::lost(false)
            }
            Measurement::Observed { landing_base, lowest_base } if !landing_base.iter().chain(&lowest_base).all(|v| v.is_finite()) => {
                self.track = None;
                TrackEstimate::lost(false)
            }
            Measurement::PerceptionGap => match self.track.as_mut() {
                None => TrackEstimate::lost(false),
                Some(t) => {
                    let since = stamp_ns.saturating_sub(t.observed_ns);
                    if since > max_coast_ns {
                        self.track = None;
                        return TrackEstimate::lost(false);
                    }
                    predict_to(t, stamp_ns, &p);
                    estimate(t, TrackState::Predicted { since_observation_ns: since }, false)
                }
            },
            Measurement::Observed { landing_base, lowest_base } => {
                let Some(t) = self.track.as_mut() else {
                    return self.restart(stamp_ns, &landing_base, &lowest_base);
                };
                predict_to(t, stamp_ns, &p);
                let d2: f64 = t.landing.iter().zip(&landing_base).map(|(f, &z)| {
                    let (y, s) = f.innovation(z, r2);
                    y * y / s
                }).sum();
                if d2.is_finite() && d2 <= p.gate_sigma * p.gate_sigma {
                    for (f, &z) in t.landing.iter_mut().zip(&landing_base) {
                        f.update(z, r2);
                    }
                    for (f, &z) in t.lowest.iter_mut().zip(&lowest_base) {
                        f.update(z, r2);
                    }
                    t.observed_ns = t.observed_ns.max(stamp_ns);
                    t.gated_run = 0;
                    return estimate(t, TrackState::Observed, false);
                }
                let since = stamp_ns.saturating_sub(t.observed_ns);
                if since > max_coast_ns {
                    self.track = None;
                    return TrackEstimate::lost(true);
                }
                t.gated_run += 1;
                if t.gated_run > p.max_gated {
                    return self.restart(stamp_ns, &landing_base, &lowest_base);
                }
                estimate(t, TrackState::Predicted { since_observation_ns: since }, true)
            }
        }
    }

    fn restart(&mut self, stamp_ns: u64, landing: &[f64; 3], lowest: &[f64; 3]) -> TrackEstimate {
        let p = &self.params;
        let (r2, v2) = (p.measurement_sigma_m * p.measurement_sigma_m, p.initial_velocity_sigma_m_s * p.initial_velocity_sigma_m_s);
        let t = Track { landing: start_point(landing, r2, v2), lowest: start_point(lowest, r2, v2), stamp_ns, observed_ns: stamp_ns, gated_run: 0 };
        self.track = Some(t);
        estimate(&t, TrackState::Observed, false)
    }
}

/// Predicts the track's filters forward to `stamp_ns` (nothing when the stamp is not later).
fn predict_to(t: &mut Track, stamp_ns: u64, p: &TrackingParams) {
    if stamp_ns <= t.stamp_ns {
        return;
    }
    let dt = (stamp_ns - t.stamp_ns) as f64 * 1e-9;
    let q2 = p.accel_sigma_m_s2 * p.accel_sigma_m_s2;
    for f in t.landing.iter_mut().chain(t.lowest.iter_mut()) {
        f.predict(dt, q2);
    }
    t.stamp_ns = stamp_ns;
}

fn estimate(t: &Track, state: TrackState, gated: bool) -> TrackEstimate {
    TrackEstimate {
        state,
        landing_base: Some(t.landing.map(|f| f.x)),
        lowest_base: Some(t.lowest.map(|f| f.x)),
        landing_velocity_base: Some(t.landing.map(|f| f.v)),
        landing_variance_m2: Some(t.landing.map(|f| f.p00)),
        gated,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 30 Hz frame period (ns).
    const PERIOD_NS: u64 = 33_333_333;

    /// Deterministic standard normal samples: xorshift64* and Box-Muller.
    struct Gauss {
        state: u64,
        spare: Option<f64>,
    }

    impl Gauss {
        fn new(seed: u64) -> Self {
            Self { state: seed.max(1), spare: None }
        }

        fn uniform(&mut self) -> f64 {
            self.state ^= self.state >> 12;
            self.state ^= self.state << 25;
            self.state ^= self.state >> 27;
            let r = self.state.wrapping_mul(0x2545_F491_4F6C_DD1D);
            // 53 random bits in (0, 1).
            ((r >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }

        fn normal(&mut self) -> f64 {
            if let Some(s) = self.spare.take() {
                return s;
            }
            let (u1, u2) = (self.uniform(), self.uniform());
            let r = (-2.0 * u1.ln()).sqrt();
            let a = 2.0 * std::f64::consts::PI * u2;
            self.spare = Some(r * a.sin());
            r * a.cos()
        }

        fn noisy(&mut self, p: [f64; 3], sigma: f64) -> [f64; 3] {
            p.map(|v| v + sigma * self.normal())
        }
    }

    fn secs(stamp_ns: u64) -> f64 {
        stamp_ns as f64 * 1e-9
    }

    /// The landing point moving at `v` (m/s) from `p0`, and the lowest point 5 cm above it.
    fn truth(p0: [f64; 3], v: [f64; 3], t_s: f64) -> ([f64; 3], [f64; 3]) {
        let l = [p0[0] + v[0] * t_s, p0[1] + v[1] * t_s, p0[2] + v[2] * t_s];
        (l, [l[0], l[1], l[2] + 0.05])
    }

    fn observed(landing_base: [f64; 3], lowest_base: [f64; 3]) -> Measurement {
        Measurement::Observed { landing_base, lowest_base }
    }

    fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    }

    const P0: [f64; 3] = [0.55, -0.02, 0.12];
    /// 5 cm/s, horizontal, diagonal in base x/y.
    const V: [f64; 3] = [0.03, 0.04, 0.0];

    /// A nearly constant-velocity model for the velocity claim of (a). The velocity a
    /// constant-velocity filter can estimate is limited by its process noise: with 3 mm
    /// measurement noise at 30 Hz after 1 s, the per-axis velocity standard deviation (Riccati
    /// iteration of this filter) is about 46 mm/s with the default 1 m/s^2, 8.7 mm/s with 0.1 and
    /// 2.1 mm/s with 0.01, where a 1 cm/s bound on the 3D velocity error is about 4.7 sigma per axis.
    fn nearly_constant() -> TrackingParams {
        TrackingParams { accel_sigma_m_s2: 0.01, ..TrackingParams::default() }
    }

    /// (a) constant velocity with noise: filtered error below the raw noise, velocity within 1 cm/s.
    #[test]
    fn constant_velocity_is_filtered_below_the_measurement_noise() {
        let sigma = 0.003;
        for params in [TrackingParams::default(), nearly_constant()] {
            let mut tr = StreamTracker::new(params).unwrap();
            let mut g = Gauss::new(0x5eed_0001);
            let (mut filtered_sq, mut measured_sq) = (0.0, 0.0);
            let mut gated = 0;
            let mut last = None;
            for k in 0..=30u64 {
                let stamp = k * PERIOD_NS;
                let (l, w) = truth(P0, V, secs(stamp));
                let (zl, zw) = (g.noisy(l, sigma), g.noisy(w, sigma));
                let e = tr.update(stamp, &observed(zl, zw));
                if e.gated {
                    gated += 1;
                } else {
                    assert_eq!(e.state, TrackState::Observed, "frame {k}");
                }
                if k > 15 {
                    filtered_sq += dist(e.landing_base.unwrap(), l).powi(2);
                    measured_sq += dist(zl, l).powi(2);
                }
                last = Some(e);
            }
            // A 4-sigma gate in 3D rejects a true measurement with probability P(chi2_3 > 16) = 0.11 %.
            assert!(gated <= 1, "{params:?}: {gated} of 31 true measurements gated");
            assert!(filtered_sq < measured_sq, "{params:?}: filtered RMS {} >= measured RMS {}", (filtered_sq / 15.0).sqrt(), (measured_sq / 15.0).sqrt());
            if params == nearly_constant() {
                let v = last.unwrap().landing_velocity_base.unwrap();
                assert!(dist(v, V) < 0.01, "velocity {v:?} vs {V:?}");
            }
        }
    }

    /// Runs `frames` noise-free observed frames of the constant-velocity truth from stamp 0.
    fn run_observed(tr: &mut StreamTracker, frames: u64) -> u64 {
        for k in 0..frames {
            let stamp = k * PERIOD_NS;
            let (l, w) = truth(P0, V, secs(stamp));
            assert_eq!(tr.update(stamp, &observed(l, w)).state, TrackState::Observed);
        }
        (frames - 1) * PERIOD_NS
    }

    /// (b) a 150 ms gap during constant motion is predicted along the true trajectory.
    #[test]
    fn gap_is_predicted_along_the_trajectory() {
        let mut tr = StreamTracker::new(TrackingParams::default()).unwrap();
        let last_obs = run_observed(&mut tr, 31);
        // Gap frames at 33, 67, 100 and 133 ms after the last observation (< 150 ms), then back.
        for j in 1..=4u64 {
            let stamp = last_obs + j * PERIOD_NS;
            let e = tr.update(stamp, &Measurement::PerceptionGap);
            assert_eq!(e.state, TrackState::Predicted { since_observation_ns: j * PERIOD_NS });
            let (l, w) = truth(P0, V, secs(stamp));
            assert!(dist(e.landing_base.unwrap(), l) < 0.005, "gap frame {j}: {:?} vs {l:?}", e.landing_base);
            assert!(dist(e.lowest_base.unwrap(), w) < 0.005, "gap frame {j}: {:?} vs {w:?}", e.lowest_base);
            assert!(!e.gated);
        }
        let stamp = last_obs + 5 * PERIOD_NS;
        let (l, w) = truth(P0, V, secs(stamp));
        let e = tr.update(stamp, &observed(l, w));
        assert_eq!(e.state, TrackState::Observed);
        assert!(dist(e.landing_base.unwrap(), l) < 0.001);
    }

    /// (c) a gap longer than max_coast_ms (250 ms here) is lost at the first frame past it, and stays lost.
    #[test]
    fn gap_longer_than_max_coast_is_lost_at_the_first_frame_past_it() {
        let mut tr = StreamTracker::new(TrackingParams { max_coast_ms: 250, ..TrackingParams::default() }).unwrap();
        let last_obs = run_observed(&mut tr, 10);
        // 7 periods = 233 ms <= 250 ms, 8 periods = 267 ms > 250 ms.
        for j in 1..=7u64 {
            let e = tr.update(last_obs + j * PERIOD_NS, &Measurement::PerceptionGap);
            assert_eq!(e.state, TrackState::Predicted { since_observation_ns: j * PERIOD_NS }, "gap frame {j}");
        }
        let e = tr.update(last_obs + 8 * PERIOD_NS, &Measurement::PerceptionGap);
        assert_eq!(e, TrackEstimate::lost(false));
        assert!(!tr.has_track());
        assert_eq!(tr.update(last_obs + 9 * PERIOD_NS, &Measurement::PerceptionGap).state, TrackState::Lost);

        // The boundary itself: exactly 250 ms is still predicted, 1 ns more is lost.
        let mut tr = StreamTracker::new(TrackingParams { max_coast_ms: 250, ..TrackingParams::default() }).unwrap();
        tr.update(1_000, &observed(P0, P0));
        assert_eq!(tr.update(1_000 + 250_000_000, &Measurement::PerceptionGap).state, TrackState::Predicted { since_observation_ns: 250_000_000 });
        assert_eq!(tr.update(1_000 + 250_000_001, &Measurement::PerceptionGap).state, TrackState::Lost);

        // An outlier past the coast limit is lost too (gated), and the next measurement starts afresh.
        let mut tr = StreamTracker::new(TrackingParams { max_coast_ms: 250, ..TrackingParams::default() }).unwrap();
        let last_obs = run_observed(&mut tr, 10);
        for j in 1..=7u64 {
            tr.update(last_obs + j * PERIOD_NS, &Measurement::PerceptionGap);
        }
        let far = [P0[0] + 0.5, P0[1], P0[2]];
        assert_eq!(tr.update(last_obs + 8 * PERIOD_NS, &observed(far, far)), TrackEstimate::lost(true));
        let e = tr.update(last_obs + 9 * PERIOD_NS, &observed(far, far));
        assert_eq!((e.state, e.landing_base, e.gated), (TrackState::Observed, Some(far), false));
    }

    /// (d) a one-frame 10 cm jump is gated; a persistent one is followed after max_gated frames.
    #[test]
    fn distractor_is_gated_and_a_real_jump_is_followed() {
        // 1 mm noise (and measurement_sigma_m to match) and 0.1 m/s^2: the per-axis position
        // standard deviation stays below 1 mm through three predicted frames, so 5 mm bounds on
        // the 3D error hold by more than 5 sigma.
        let sigma = 0.001;
        let params = TrackingParams { measurement_sigma_m: sigma, accel_sigma_m_s2: 0.1, ..TrackingParams::default() };
        let jump = [0.0, 0.10, 0.0];
        let moved = |p: [f64; 3]| [p[0] + jump[0], p[1] + jump[1], p[2] + jump[2]];
        for persistent in [false, true] {
            let mut tr = StreamTracker::new(params).unwrap();
            let mut g = Gauss::new(0x5eed_0002);
            let (mut last_accepted, mut false_gates) = (0, 0);
            for k in 0..=60u64 {
                let stamp = k * PERIOD_NS;
                let (l, w) = truth(P0, V, secs(stamp));
                let jumped = k == 30 || (persistent && k > 30);
                let (zl, zw) = if jumped { (moved(l), moved(w)) } else { (l, w) };
                let e = tr.update(stamp, &observed(g.noisy(zl, sigma), g.noisy(zw, sigma)));
                let est = e.landing_base.unwrap();
                match (persistent, k) {
                    (_, 30) | (true, 31..=32) => {
                        // Ignored: the estimate stays on the true trajectory.
                        assert_eq!(e.state, TrackState::Predicted { since_observation_ns: stamp - last_accepted }, "frame {k}");
                        assert!(e.gated, "frame {k}");
                        assert!(dist(est, l) < 0.005, "frame {k}: {est:?} vs {l:?}");
                    }
                    (true, 33) => {
                        // The fourth consecutive outlier (max_gated = 3) restarts the track on itself.
                        assert_eq!(params.max_gated, 3);
                        assert_eq!(e.state, TrackState::Observed, "frame {k}");
                        assert!(!e.gated);
                        assert!(dist(est, moved(l)) < 0.005, "frame {k}: {est:?} vs {:?}", moved(l));
                    }
                    _ => {
                        // True measurements: accepted, but for the gate's rare false rejection
                        // (P(chi2_3 > 16) = 0.11 % a frame).
                        if e.gated {
                            false_gates += 1;
                        } else {
                            assert_eq!(e.state, TrackState::Observed, "frame {k}");
                        }
                        if persistent && k >= 48 {
                            // Followed: within 5 mm of the moved trajectory 0.5 s after the restart.
                            assert!(dist(est, moved(l)) < 0.005, "frame {k}: {est:?} vs {:?}", moved(l));
                        }
                    }
                }
                if e.state == TrackState::Observed {
                    last_accepted = stamp;
                }
            }
            assert!(false_gates <= 1, "{false_gates} true measurements gated");
        }
    }

    /// (e) the stream stops: the estimate converges to the stopped position.
    #[test]
    fn stop_converges_to_the_stopped_position() {
        let mut tr = StreamTracker::new(TrackingParams::default()).unwrap();
        let stop_ns = run_observed(&mut tr, 31);
        let (stopped, stopped_low) = truth(P0, V, secs(stop_ns));
        let mut e = None;
        for j in 1..=15u64 {
            // 15 periods = 0.5 s after the stop.
            e = Some(tr.update(stop_ns + j * PERIOD_NS, &observed(stopped, stopped_low)));
            assert_eq!(e.unwrap().state, TrackState::Observed);
        }
        let e = e.unwrap();
        assert!(dist(e.landing_base.unwrap(), stopped) < 0.003, "{:?} vs {stopped:?}", e.landing_base);
        assert!(dist(e.lowest_base.unwrap(), stopped_low) < 0.003);
        assert!(dist(e.landing_velocity_base.unwrap(), [0.0; 3]) < 0.05, "{:?}", e.landing_velocity_base);
    }

    /// (f) a Lost measurement drops the track at once, even mid-coast.
    #[test]
    fn lost_drops_the_track_immediately() {
        let mut tr = StreamTracker::new(TrackingParams::default()).unwrap();
        let last = run_observed(&mut tr, 5);
        assert_eq!(tr.update(last + PERIOD_NS, &Measurement::PerceptionGap).state, TrackState::Predicted { since_observation_ns: PERIOD_NS });
        assert_eq!(tr.update(last + 2 * PERIOD_NS, &Measurement::Lost), TrackEstimate::lost(false));
        assert!(!tr.has_track());
        // Nothing to coast on afterwards; the next observation starts afresh at the measurement.
        assert_eq!(tr.update(last + 3 * PERIOD_NS, &Measurement::PerceptionGap).state, TrackState::Lost);
        let far = [0.9, 0.3, 0.1];
        let e = tr.update(last + 4 * PERIOD_NS, &observed(far, far));
        assert_eq!((e.state, e.landing_base, e.landing_velocity_base), (TrackState::Observed, Some(far), Some([0.0; 3])));
        // Broken numbers are treated as lost, not fed to the filter.
        let e = tr.update(last + 5 * PERIOD_NS, &observed([f64::NAN, 0.0, 0.0], far));
        assert_eq!(e.state, TrackState::Lost);
        assert!(!tr.has_track());
    }

    /// `predict` is the constant-velocity extrapolation, equals what a gap frame reports, and
    /// changes nothing: after it, the tracker's updates are those of a tracker never asked.
    #[test]
    fn predict_extrapolates_without_changing_the_track() {
        let mut tr = StreamTracker::new(TrackingParams::default()).unwrap();
        assert_eq!(tr.predict(0), None, "no track");
        let last = run_observed(&mut tr, 31);
        let untouched = tr.clone();
        for j in 1..=4u64 {
            let stamp = last + j * PERIOD_NS;
            let e = tr.predict(stamp).unwrap();
            assert_eq!(e.state, TrackState::Predicted { since_observation_ns: j * PERIOD_NS });
            // Noise-free constant-velocity truth: the extrapolation stays on the true trajectory
            // (the bound of (b)).
            let (l, w) = truth(P0, V, secs(stamp));
            assert!(dist(e.landing_base.unwrap(), l) < 0.005, "{j}: {:?} vs {l:?}", e.landing_base);
            assert!(dist(e.lowest_base.unwrap(), w) < 0.005, "{j}: {:?} vs {w:?}", e.lowest_base);
            assert_eq!(tr, untouched, "predict changed the tracker");
        }
        // The same numbers a perception gap at that stamp reports.
        let stamp = last + 2 * PERIOD_NS;
        let p = tr.predict(stamp).unwrap();
        assert_eq!(tr.clone().update(stamp, &Measurement::PerceptionGap), p);
        // Past the coast limit there is nothing to predict (a gap would drop the track).
        assert!(tr.predict(last + 150_000_000).is_some());
        assert_eq!(tr.predict(last + 150_000_001), None);
    }

    #[test]
    fn non_increasing_stamps_do_not_predict() {
        let mut tr = StreamTracker::new(TrackingParams::default()).unwrap();
        run_observed(&mut tr, 10);
        let at = 9 * PERIOD_NS;
        let before = tr.update(at, &Measurement::PerceptionGap);
        assert_eq!(before.state, TrackState::Predicted { since_observation_ns: 0 });
        let back = tr.update(at - 5 * PERIOD_NS, &Measurement::PerceptionGap);
        assert_eq!(back.landing_base, before.landing_base);
        assert_eq!(back.landing_variance_m2, before.landing_variance_m2);
        assert_eq!(back.state, TrackState::Predicted { since_observation_ns: 0 });
    }

    #[test]
    fn measurement_classifies_every_invalid_reason() {
        use InvalidReason::*;
        for r in [NoLiquid, EmptyMask, NoStream, ExtrapolationTooFar] {
            assert_eq!(Measurement::from_invalid_reason(r), Measurement::PerceptionGap, "{r:?}");
        }
        for r in [NoSourcePose, NoTargetPose, StalePose, UnhealthyPose, DegenerateGeometry] {
            assert_eq!(Measurement::from_invalid_reason(r), Measurement::Lost, "{r:?}");
        }
        let mut fb = Feedback::invalid(0, NoStream, 0.9, 10);
        fb.lowest_point_base = Some([0.0, 0.0, 0.3]);
        assert_eq!(Measurement::from_feedback(&fb), Measurement::PerceptionGap);
        fb.valid = true;
        fb.invalid_reason = None;
        assert_eq!(Measurement::from_feedback(&fb), Measurement::Lost, "valid without a landing point");
        fb.landing_point_base = Some([0.0, 0.0, 0.1]);
        assert_eq!(Measurement::from_feedback(&fb), observed([0.0, 0.0, 0.1], [0.0, 0.0, 0.3]));
    }

    #[test]
    fn state_serialises_with_snake_case_names() {
        let mut tr = StreamTracker::new(TrackingParams::default()).unwrap();
        let e = tr.update(0, &observed(P0, P0));
        let v = serde_json::to_value(e).unwrap();
        assert_eq!(v["state"], "observed");
        let p = tr.update(5, &Measurement::PerceptionGap);
        let v = serde_json::to_value(p).unwrap();
        assert_eq!((v["state"].as_str(), v["since_observation_ns"].as_u64()), (Some("predicted"), Some(5)));
        assert_eq!(serde_json::from_value::<TrackEstimate>(v).unwrap(), p);
        assert_eq!(serde_json::to_value(TrackEstimate::lost(false)).unwrap()["state"], "lost");
    }

    /// (g) validation names the key.
    #[test]
    fn bad_params_are_named() {
        TrackingParams::default().validate().unwrap();
        let d = TrackingParams::default();
        let cases = [
            (TrackingParams { max_coast_ms: 0, ..d }, "tracking.max_coast_ms"),
            (TrackingParams { gate_sigma: 0.0, ..d }, "tracking.gate_sigma"),
            (TrackingParams { gate_sigma: f64::NAN, ..d }, "tracking.gate_sigma"),
            (TrackingParams { measurement_sigma_m: -0.001, ..d }, "tracking.measurement_sigma_m"),
            (TrackingParams { accel_sigma_m_s2: f64::INFINITY, ..d }, "tracking.accel_sigma_m_s2"),
            (TrackingParams { initial_velocity_sigma_m_s: 0.0, ..d }, "tracking.initial_velocity_sigma_m_s"),
            (TrackingParams { max_gated: 0, ..d }, "tracking.max_gated"),
        ];
        for (p, key) in cases {
            let e = StreamTracker::new(p).unwrap_err().to_string();
            assert!(e.contains(key), "{p:?}: {e:?} does not name {key}");
        }
        let e = toml::from_str::<TrackingParams>("gate_sigmaa = 3.0").unwrap_err().to_string();
        assert!(e.contains("gate_sigmaa"), "{e}");
        assert_eq!(toml::from_str::<TrackingParams>("").unwrap(), d);
    }
}
