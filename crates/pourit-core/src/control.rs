//! Pour-correction control: feedback -> a horizontal velocity command for the source container.
//!
//! Moving the source container horizontally moves the stream (and its landing point) by the same
//! amount, so the plant is close to an integrator from the commanded velocity to the landing
//! point. A PI law on the landing error `e = mouth - landing` (base x/y) gives the velocity:
//!
//! * deadband: |e| below `deadband_m` counts as zero error (no chatter once inside the mouth);
//!   the integrator is frozen there, so a target moving at constant speed keeps being followed;
//! * `u = kp e + ki ∫e`, with conditional integration (anti-windup): the integrator does not
//!   grow while the output is saturated in the error's direction, and is clamped to
//!   `integral_limit_m_s` of velocity contribution;
//! * |u| <= `max_speed_m_s` (vector norm) and |u - u_prev| <= `max_accel_m_s2` dt;
//! * fail-safe HOLD: invalid feedback, feedback older than `feedback_timeout_ms`, or no feedback
//!   at all gives a HOLD command (zero velocity) and resets the integrator;
//! * optional, for moving targets (both off by default): feed-forward of the target mouth's
//!   velocity `v_t` (estimated from successive feedback, first-order low-pass with time constant
//!   `target_velocity_tau_s`), `u += target_feedforward v_t`; and prediction over the loop's
//!   latency `L` (`latency_compensation_s`: camera, perception and the robot's own delay): the
//!   error acted on is `e + (v_t - v_l) L`, where the landing point will be relative to the
//!   mouth when the command takes effect if both keep their velocities. `v_l` is the landing
//!   point's velocity: the stream tracker's estimate (`feedback.track.landing_velocity_base`,
//!   base x/y) when the feedback carries a track, else the previous command `u_prev` (the landing
//!   point moves with the source container).
//!
//! Time is an input: every call passes `now_ns`.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use pourit_config::{KeyError, Section};

use crate::config_check::{bad, non_negative, positive};
use crate::feedback::{Feedback, InvalidReason};

/// Controller parameters (robot.toml `[control]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlParams {
    /// Proportional gain (1/s): 1.0 closes a 5 cm error at 5 cm/s before limits. Default 2.5.
    ///
    /// The defaults of `kp`, `ki`, `max_speed_m_s`, `max_accel_m_s2` and `integral_limit_m_s`
    /// are the gains the closed-loop simulator measured to work (docs/sim.md: with oracle masks
    /// 100/100/100 % success over its three scenarios, where the earlier 1.5, 0.3, 0.05, 0.25
    /// and 0.02 gave 100/90/96.7 %).
    pub kp: f64,
    /// Integral gain (1/s^2), removes steady offsets such as a drifting target. Default 0.8.
    pub ki: f64,
    /// Errors smaller than this are treated as zero (metres). Default 0.003.
    pub deadband_m: f64,
    /// Speed limit of the correction (m/s). Default 0.12.
    pub max_speed_m_s: f64,
    /// Acceleration limit of the correction (m/s^2). Default 0.8.
    pub max_accel_m_s2: f64,
    /// Clamp of the integral term's velocity contribution (m/s). Default 0.04.
    pub integral_limit_m_s: f64,
    /// Feedback older than this (capture time vs now) gives HOLD (ms); also the age at which the
    /// frame loop's watchdog holds.
    pub feedback_timeout_ms: u64,
    /// Gain on the estimated target-mouth velocity added to the command (0 = off, 1 = full
    /// feed-forward of a moving target).
    pub target_feedforward: f64,
    /// Time constant of the target-velocity low-pass (s).
    pub target_velocity_tau_s: f64,
    /// Latency the error is predicted over (s, 0 = off): camera, perception, robot. The error
    /// acted on is `e + (v_mouth - v_landing) L`, with the tracker's landing velocity when the
    /// feedback has a track (module docs). Default 0: the right value is the loop's own latency,
    /// which depends on the camera, the machine and the robot and is not known here; the
    /// analytic test shows that the prediction is exact for constant velocities with the true
    /// latency, not that any particular value is better; and a wrong value only adds the
    /// velocity estimate's noise times `L` to the error (with the tracker's defaults a velocity
    /// standard deviation of centimetres per second, millimetres at 0.1 s, the size of the
    /// deadband).
    pub latency_compensation_s: f64,
    /// How long a command may act after the capture it answers (ms, >= 1): every command's
    /// `deadline_ns` is its `stamp_ns` plus this. An arm acts on a command only before its
    /// deadline and stops when no command that may act has arrived (docs/arm.md). Default 200:
    /// two camera periods at 30 Hz (67 ms) plus a 133 ms latency budget for perception (the
    /// daemon's p99 image to command is 22-29 ms on 2 cores), transport and the arm's own cycle.
    pub command_lifetime_ms: u64,
}

impl ControlParams {
    /// [`ControlParams::command_lifetime_ms`] in ns.
    pub fn command_lifetime_ns(&self) -> u64 {
        self.command_lifetime_ms.saturating_mul(1_000_000)
    }
}

impl Default for ControlParams {
    fn default() -> Self {
        Self {
            kp: 2.5,
            ki: 0.8,
            deadband_m: 0.003,
            max_speed_m_s: 0.12,
            max_accel_m_s2: 0.8,
            integral_limit_m_s: 0.04,
            feedback_timeout_ms: 200,
            target_feedforward: 0.0,
            target_velocity_tau_s: 0.15,
            latency_compensation_s: 0.0,
            command_lifetime_ms: 200,
        }
    }
}

impl Section for ControlParams {
    const NAME: &'static str = "control";

    fn validate(&self) -> Result<(), KeyError> {
        non_negative("control.kp", self.kp)?;
        non_negative("control.ki", self.ki)?;
        if self.kp == 0.0 && self.ki == 0.0 {
            return Err(bad("control.kp", "kp and ki are both 0: the controller would never move"));
        }
        non_negative("control.deadband_m", self.deadband_m)?;
        positive("control.max_speed_m_s", self.max_speed_m_s)?;
        positive("control.max_accel_m_s2", self.max_accel_m_s2)?;
        non_negative("control.integral_limit_m_s", self.integral_limit_m_s)?;
        if self.feedback_timeout_ms == 0 {
            return Err(bad("control.feedback_timeout_ms", "must be >= 1"));
        }
        non_negative("control.target_feedforward", self.target_feedforward)?;
        positive("control.target_velocity_tau_s", self.target_velocity_tau_s)?;
        non_negative("control.latency_compensation_s", self.latency_compensation_s)?;
        if !(1..=10_000).contains(&self.command_lifetime_ms) {
            return Err(bad("control.command_lifetime_ms", format!("must be in 1..=10000, got {}", self.command_lifetime_ms)));
        }
        Ok(())
    }
}

/// Why the controller holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldReason {
    /// No feedback received yet.
    NoFeedback,
    /// The latest feedback is older than the timeout.
    StaleFeedback,
    /// The latest feedback is invalid for this reason.
    InvalidFeedback(InvalidReason),
    /// Time went backwards (a clock or replay error).
    NonMonotonicTime,
}

impl HoldReason {
    /// The snake_case name used in summaries, the daemon's status and logs
    /// (`invalid_feedback:<reason>` for invalid feedback).
    pub fn name(self) -> String {
        match self {
            HoldReason::NoFeedback => "no_feedback".into(),
            HoldReason::StaleFeedback => "stale_feedback".into(),
            HoldReason::InvalidFeedback(i) => format!("invalid_feedback:{}", i.name()),
            HoldReason::NonMonotonicTime => "non_monotonic_time".into(),
        }
    }
}

/// The feedback-timeout rule, the one place that decides the watchdog's HOLD: `None` while the last
/// valid feedback (capture time) is at most `timeout_ns` older than `now_ns`, else why to hold.
pub fn overdue(last_valid_feedback_ns: Option<u64>, now_ns: u64, timeout_ns: u64) -> Option<HoldReason> {
    match last_valid_feedback_ns {
        Some(t) if now_ns.saturating_sub(t) <= timeout_ns => None,
        Some(_) => Some(HoldReason::StaleFeedback),
        None => Some(HoldReason::NoFeedback),
    }
}

/// Controller mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandMode {
    /// Follow `velocity_base_xy`.
    Track,
    /// Stop correcting: zero velocity, keep the current pour set-point.
    Hold,
}

/// The command for the robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// The capture time the command answers (ns): a frame's capture stamp, or the capture clock
    /// when the watchdog held.
    pub stamp_ns: u64,
    /// The time after which the command must not act (ns, the clock of `stamp_ns`): `stamp_ns`
    /// plus `control.command_lifetime_ms`.
    pub deadline_ns: u64,
    /// Capture time of the feedback it is based on, if any.
    pub feedback_stamp_ns: Option<u64>,
    pub mode: CommandMode,
    pub hold_reason: Option<HoldReason>,
    /// Horizontal velocity of the source container in the base frame (m/s).
    pub velocity_base_xy: [f64; 2],
    /// The error it acts on (mouth minus landing, m), when tracking.
    pub error_base_xy: Option<[f64; 2]>,
}

impl Command {
    /// A HOLD (zero velocity) at `stamp_ns` for `reason`, after the feedback of
    /// `feedback_stamp_ns`, that may act for `lifetime_ns`.
    pub fn hold(stamp_ns: u64, lifetime_ns: u64, reason: HoldReason, feedback_stamp_ns: Option<u64>) -> Self {
        Self { stamp_ns, deadline_ns: stamp_ns.saturating_add(lifetime_ns), feedback_stamp_ns, mode: CommandMode::Hold, hold_reason: Some(reason), velocity_base_xy: [0.0, 0.0], error_base_xy: None }
    }
}

/// PI pour controller with anti-windup, deadband, speed and acceleration limits.
#[derive(Debug, Clone)]
pub struct Controller {
    params: ControlParams,
    integral: Vector2<f64>,
    last_output: Vector2<f64>,
    last_time_ns: Option<u64>,
    last_feedback_ns: Option<u64>,
    /// The last mouth position seen (capture ns, base x/y) and the filtered mouth velocity.
    last_mouth: Option<(u64, Vector2<f64>)>,
    mouth_velocity: Vector2<f64>,
}

impl Controller {
    pub fn new(params: ControlParams) -> Self {
        Self { params, integral: Vector2::zeros(), last_output: Vector2::zeros(), last_time_ns: None, last_feedback_ns: None, last_mouth: None, mouth_velocity: Vector2::zeros() }
    }

    pub fn params(&self) -> &ControlParams {
        &self.params
    }

    fn hold(&mut self, now_ns: u64, reason: HoldReason, feedback_ns: Option<u64>) -> Command {
        self.integral = Vector2::zeros();
        self.last_output = Vector2::zeros();
        Command::hold(now_ns, self.params.command_lifetime_ns(), reason, feedback_ns)
    }

    /// One control step at time `now_ns` with the latest feedback (`None`: nothing new).
    pub fn update(&mut self, now_ns: u64, feedback: Option<&Feedback>) -> Command {
        let dt = match self.last_time_ns {
            Some(t) if now_ns < t => {
                return self.hold(now_ns, HoldReason::NonMonotonicTime, feedback.map(|f| f.stamp_ns));
            }
            Some(t) => (now_ns - t) as f64 * 1e-9,
            None => 0.0,
        };
        self.last_time_ns = Some(now_ns);
        let Some(fb) = feedback else {
            return match self.last_feedback_ns {
                Some(t) if now_ns.saturating_sub(t) <= self.params.feedback_timeout_ms * 1_000_000 => {
                    // Nothing new but not stale yet: keep the last output.
                    let v = self.last_output;
                    Command { stamp_ns: now_ns, deadline_ns: now_ns.saturating_add(self.params.command_lifetime_ns()), feedback_stamp_ns: Some(t), mode: CommandMode::Track, hold_reason: None, velocity_base_xy: [v.x, v.y], error_base_xy: None }
                }
                Some(t) => self.hold(now_ns, HoldReason::StaleFeedback, Some(t)),
                None => self.hold(now_ns, HoldReason::NoFeedback, None),
            };
        };
        if now_ns.saturating_sub(fb.stamp_ns) > self.params.feedback_timeout_ms * 1_000_000 {
            return self.hold(now_ns, HoldReason::StaleFeedback, Some(fb.stamp_ns));
        }
        let error = match (fb.valid, fb.offset_base_xy) {
            (true, Some(off)) => Vector2::new(off[0], off[1]),
            (_, _) => {
                let reason = fb.invalid_reason.unwrap_or(InvalidReason::NoTargetPose);
                self.last_feedback_ns = None;
                return self.hold(now_ns, HoldReason::InvalidFeedback(reason), Some(fb.stamp_ns));
            }
        };
        self.last_feedback_ns = Some(fb.stamp_ns);
        let v_target = self.update_mouth_velocity(fb);
        let p = &self.params;
        let feedforward = v_target * p.target_feedforward;
        // The landing point's velocity: the tracker's estimate, else the previous command.
        let v_landing = fb.track.and_then(|t| t.landing_velocity_base).map_or(self.last_output, |v| Vector2::new(v[0], v[1]));
        let predicted = error + (v_target - v_landing) * p.latency_compensation_s;
        let e = if predicted.norm() <= p.deadband_m { Vector2::zeros() } else { predicted };
        // Unsaturated PI output with the candidate integral.
        let candidate = self.integral + e * (p.ki * dt);
        let raw = e * p.kp + candidate + feedforward;
        let saturated = raw.norm() > p.max_speed_m_s;
        // Conditional integration: integrate unless saturated and the error pushes further out.
        if !(saturated && e.dot(&raw) > 0.0) {
            self.integral = candidate;
        }
        if self.integral.norm() > p.integral_limit_m_s {
            self.integral *= p.integral_limit_m_s / self.integral.norm();
        }
        let mut u = e * p.kp + self.integral + feedforward;
        if u.norm() > p.max_speed_m_s {
            u *= p.max_speed_m_s / u.norm();
        }
        let max_step = p.max_accel_m_s2 * dt;
        let step = u - self.last_output;
        if step.norm() > max_step {
            u = self.last_output + step * (max_step / step.norm());
        }
        self.last_output = u;
        Command {
            stamp_ns: now_ns,
            deadline_ns: now_ns.saturating_add(p.command_lifetime_ns()),
            feedback_stamp_ns: Some(fb.stamp_ns),
            mode: CommandMode::Track,
            hold_reason: None,
            velocity_base_xy: [u.x, u.y],
            error_base_xy: Some([error.x, error.y]),
        }
    }

    /// The low-passed velocity of the target mouth (base x/y) after this feedback; zero until two
    /// mouth positions less than the feedback timeout apart were seen, or when both corrections
    /// are off.
    fn update_mouth_velocity(&mut self, fb: &Feedback) -> Vector2<f64> {
        let p = &self.params;
        if p.target_feedforward == 0.0 && p.latency_compensation_s == 0.0 {
            return Vector2::zeros();
        }
        let Some(m) = fb.mouth_center_base.map(|m| Vector2::new(m[0], m[1])) else {
            self.last_mouth = None;
            self.mouth_velocity = Vector2::zeros();
            return self.mouth_velocity;
        };
        match self.last_mouth {
            Some((t, prev)) if fb.stamp_ns > t && fb.stamp_ns - t <= p.feedback_timeout_ms * 1_000_000 => {
                let dt = (fb.stamp_ns - t) as f64 * 1e-9;
                let alpha = dt / (p.target_velocity_tau_s + dt);
                self.mouth_velocity += ((m - prev) / dt - self.mouth_velocity) * alpha;
            }
            _ => self.mouth_velocity = Vector2::zeros(),
        }
        self.last_mouth = Some((fb.stamp_ns, m));
        self.mouth_velocity
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fb(stamp_ns: u64, offset: [f64; 2]) -> Feedback {
        let mut f = Feedback::invalid(stamp_ns, InvalidReason::NoLiquid, 1.0, 100);
        f.valid = true;
        f.invalid_reason = None;
        f.offset_base_xy = Some(offset);
        f.distance_m = Some((offset[0].powi(2) + offset[1].powi(2)).sqrt());
        f
    }

    /// A target mouth moving at a constant 3 cm/s, a plant that applies each command 3 frames
    /// (100 ms) late: the mean error over the last 2 s of a 4 s run, without and with the
    /// moving-target corrections.
    fn tracking_error(p: ControlParams) -> f64 {
        let mut c = Controller::new(p);
        let dt = 1.0 / 30.0;
        let v_mouth = Vector2::new(0.03, 0.0);
        let mut mouth = Vector2::new(0.60, 0.10);
        let mut landing = Vector2::new(0.60, 0.10);
        let mut queue = std::collections::VecDeque::from(vec![Vector2::zeros(); 3]);
        let mut errors = Vec::new();
        for k in 0..120u64 {
            let now = k * 33_333_333;
            let off = mouth - landing;
            let mut f = fb(now, [off.x, off.y]);
            f.mouth_center_base = Some([mouth.x, mouth.y, 0.8]);
            let cmd = c.update(now, Some(&f));
            queue.push_back(Vector2::from(cmd.velocity_base_xy));
            let applied = queue.pop_front().unwrap_or_default();
            landing += applied * dt;
            mouth += v_mouth * dt;
            errors.push((mouth - landing).norm());
        }
        errors[60..].iter().sum::<f64>() / 60.0
    }

    #[test]
    fn feedforward_and_latency_prediction_follow_a_moving_target() {
        let plain = tracking_error(ControlParams::default());
        let corrected = tracking_error(ControlParams { target_feedforward: 1.0, latency_compensation_s: 0.1, ..ControlParams::default() });
        eprintln!("mean tracking error: PI {plain:.4} m, with feed-forward and prediction {corrected:.4} m");
        // PI alone lags a ramp (its integrator is clamped and the deadband freezes it); with the
        // target's velocity fed forward the remaining error is within the deadband plus 2 mm.
        assert!(corrected < ControlParams::default().deadband_m + 0.002, "corrected {corrected}");
        assert!(corrected < 0.5 * plain, "plain {plain}, corrected {corrected}");
        // Off by default: the default controller ignores the mouth's motion entirely.
        let mut c = Controller::new(ControlParams::default());
        let mut f = fb(0, [0.0, 0.0]);
        f.mouth_center_base = Some([0.0, 0.0, 0.8]);
        c.update(0, Some(&f));
        let mut f = fb(33_333_333, [0.0, 0.0]);
        f.mouth_center_base = Some([0.01, 0.0, 0.8]);
        assert_eq!(c.update(33_333_333, Some(&f)).velocity_base_xy, [0.0, 0.0]);
    }

    /// Closed loop against a plant in which the landing point moves with the commanded velocity
    /// (plus a 1-frame transport delay, as the camera sees the stream one frame later).
    #[test]
    fn closed_loop_converges_within_limits() {
        let p = ControlParams::default();
        let mut c = Controller::new(p);
        let mouth = Vector2::new(0.60, 0.10);
        let mut landing = Vector2::new(0.52, 0.16); // 10 cm away
        let dt_ns = 33_333_333u64; // 30 Hz
        let mut prev_u = Vector2::zeros();
        let mut pending = Vector2::zeros();
        let mut max_speed: f64 = 0.0;
        let mut max_accel: f64 = 0.0;
        let mut errors = Vec::new();
        for k in 0..300u64 {
            let now = k * dt_ns;
            let off = mouth - landing;
            let cmd = c.update(now, Some(&fb(now, [off.x, off.y])));
            assert_eq!(cmd.mode, CommandMode::Track);
            let u = Vector2::from(cmd.velocity_base_xy);
            max_speed = max_speed.max(u.norm());
            if k > 0 {
                max_accel = max_accel.max((u - prev_u).norm() / (dt_ns as f64 * 1e-9));
            }
            prev_u = u;
            landing += pending * (dt_ns as f64 * 1e-9);
            pending = u;
            errors.push((mouth - landing).norm());
        }
        assert!(max_speed <= p.max_speed_m_s + 1e-12, "speed {max_speed}");
        assert!(max_accel <= p.max_accel_m_s2 + 1e-9, "accel {max_accel}");
        // Converged to within the deadband (plus a little) within 5 s and stays there.
        let settled = errors.iter().position(|&e| e < p.deadband_m + 0.002).unwrap();
        assert!(settled < 150, "settled at frame {settled}");
        assert!(errors[settled..].iter().all(|&e| e < p.deadband_m + 0.002), "left the band");
        let final_err = errors[errors.len() - 1];
        assert!(final_err < p.deadband_m + 0.002);
        // It really moved: closing 10 cm to within the band (at least 9.5 cm) at <= max_speed_m_s
        // takes at least 0.095 / 0.12 = 0.79 s, 24 frames at 30 Hz.
        let min_frames = ((0.10 - (p.deadband_m + 0.002)) / p.max_speed_m_s * 30.0).floor() as usize;
        assert_eq!(min_frames, 23, "the bound assumes the default limits");
        assert!(settled > min_frames, "settled impossibly fast at frame {settled}");
    }

    #[test]
    fn overshoot_is_bounded() {
        // Track the signed error along the approach direction: it must not go beyond -deadband - 2 mm.
        let p = ControlParams::default();
        let mut c = Controller::new(p);
        let mouth = Vector2::new(0.0, 0.0);
        let start = Vector2::new(-0.08, 0.0);
        let mut landing = start;
        for k in 0..300u64 {
            let now = k * 33_333_333;
            let off = mouth - landing;
            let cmd = c.update(now, Some(&fb(now, [off.x, off.y])));
            landing += Vector2::from(cmd.velocity_base_xy) * 0.033_333_333;
            assert!(landing.x <= p.deadband_m + 0.002, "overshoot to {} at frame {k}", landing.x);
        }
    }

    #[test]
    fn invalid_or_stale_feedback_holds_and_resets() {
        let mut c = Controller::new(ControlParams::default());
        let t0 = 1_000_000_000u64;
        let cmd = c.update(t0, Some(&fb(t0, [0.05, 0.0])));
        assert_eq!(cmd.mode, CommandMode::Track);
        // Stale: captured 300 ms before now.
        let now = t0 + 400_000_000;
        let cmd = c.update(now, Some(&fb(now - 300_000_000, [0.05, 0.0])));
        assert_eq!(cmd.mode, CommandMode::Hold);
        assert_eq!(cmd.hold_reason, Some(HoldReason::StaleFeedback));
        assert_eq!(cmd.velocity_base_xy, [0.0, 0.0]);
        // Invalid.
        let now = now + 33_000_000;
        let cmd = c.update(now, Some(&Feedback::invalid(now, InvalidReason::NoLiquid, 0.1, 0)));
        assert_eq!(cmd.hold_reason, Some(HoldReason::InvalidFeedback(InvalidReason::NoLiquid)));
        // Time going backwards.
        let cmd = c.update(now - 1, Some(&fb(now - 1, [0.05, 0.0])));
        assert_eq!(cmd.hold_reason, Some(HoldReason::NonMonotonicTime));
    }

    #[test]
    fn no_new_feedback_holds_after_the_timeout_only() {
        let mut c = Controller::new(ControlParams::default());
        assert_eq!(c.update(0, None).hold_reason, Some(HoldReason::NoFeedback));
        let t0 = 10_000_000_000u64;
        c.update(t0, Some(&fb(t0, [0.02, 0.0])));
        assert_eq!(c.update(t0 + 150_000_000, None).mode, CommandMode::Track);
        assert_eq!(c.update(t0 + 200_000_000, None).mode, CommandMode::Track);
        let h = c.update(t0 + 200_000_001, None);
        assert_eq!(h.hold_reason, Some(HoldReason::StaleFeedback));
        assert_eq!(overdue(Some(t0), t0 + 200_000_001, 200_000_000), Some(HoldReason::StaleFeedback));
        assert_eq!(overdue(Some(t0), t0 + 200_000_000, 200_000_000), None);
        assert_eq!(overdue(None, 0, 1), Some(HoldReason::NoFeedback));
    }

    #[test]
    fn deadband_gives_zero_velocity() {
        let mut c = Controller::new(ControlParams::default());
        for k in 0..10u64 {
            let now = k * 33_000_000;
            let cmd = c.update(now, Some(&fb(now, [0.002, -0.001])));
            assert_eq!(cmd.velocity_base_xy, [0.0, 0.0]);
        }
    }

    #[test]
    fn integral_removes_offset_of_moving_target() {
        // Target moving at 1 cm/s: P-only lags by v/kp; PI catches up.
        let p = ControlParams::default();
        let mut c = Controller::new(p);
        let mut landing = Vector2::new(0.0, 0.0);
        let dt = 1.0 / 30.0;
        let mut last_err = 1.0;
        for k in 0..900u64 {
            let t = k as f64 * dt;
            let mouth = Vector2::new(0.01 * t, 0.0);
            let off = mouth - landing;
            let now = (t * 1e9) as u64;
            let cmd = c.update(now, Some(&fb(now, [off.x, off.y])));
            landing += Vector2::from(cmd.velocity_base_xy) * dt;
            last_err = off.norm();
        }
        assert!(last_err < p.deadband_m + 0.002, "lag {last_err} (P-only would lag v / kp = 4 mm)");
    }

    /// Feedback at `t_s` with the mouth and the landing point on constant-velocity paths, and, if
    /// `track`, the tracker's estimate carrying the landing point's velocity.
    fn moving_feedback(t_s: f64, track: bool) -> Feedback {
        let (m, l) = (MOUTH0 + V_MOUTH * t_s, LANDING0 + V_LANDING * t_s);
        let now = (t_s * 1e9).round() as u64;
        let off = m - l;
        let mut f = fb(now, [off.x, off.y]);
        f.mouth_center_base = Some([m.x, m.y, 0.8]);
        if track {
            f.track = Some(crate::track::TrackEstimate {
                state: crate::track::TrackState::Observed,
                landing_base: Some([l.x, l.y, 0.1]),
                lowest_base: Some([l.x, l.y, 0.15]),
                landing_velocity_base: Some([V_LANDING.x, V_LANDING.y, -0.02]),
                landing_variance_m2: Some([1e-5; 3]),
                gated: false,
            });
        }
        f
    }
    const MOUTH0: Vector2<f64> = Vector2::new(0.60, 0.10);
    const LANDING0: Vector2<f64> = Vector2::new(0.55, 0.12);
    const V_MOUTH: Vector2<f64> = Vector2::new(0.03, -0.01);
    const V_LANDING: Vector2<f64> = Vector2::new(0.01, 0.02);

    /// A P-only controller without limits (`u = e_acted`), so the command reads back the error
    /// acted on.
    fn transparent(latency_s: f64) -> ControlParams {
        ControlParams { kp: 1.0, ki: 0.0, deadband_m: 0.0, max_speed_m_s: 1e3, max_accel_m_s2: 1e6, latency_compensation_s: latency_s, ..ControlParams::default() }
    }

    /// Latency compensation with a track: the mouth and the landing point move at constant
    /// (different) velocities; with the true latency L the error acted on is the true error at
    /// t + L, `(m0 + v_m (t + L)) - (l0 + v_l (t + L))`, once the low-passed mouth velocity has
    /// converged (after 3 s its residual is `|v_m| (1 - dt / (tau + dt))^89`, about 5e-10 m/s,
    /// times L).
    #[test]
    fn latency_compensation_with_a_track_acts_on_the_future_error() {
        let latency = 0.1;
        let mut c = Controller::new(transparent(latency));
        let mut last = None;
        for k in 0..=90u64 {
            let t = k as f64 / 30.0;
            let cmd = c.update((t * 1e9).round() as u64, Some(&moving_feedback(t, true)));
            last = Some((t, cmd));
        }
        let (t, cmd) = last.unwrap();
        let future = (MOUTH0 + V_MOUTH * (t + latency)) - (LANDING0 + V_LANDING * (t + latency));
        let acted = Vector2::from(cmd.velocity_base_xy);
        assert!((acted - future).norm() < 1e-9, "acted on {acted:?}, the error at t + L is {future:?}");
        // The command still reports the measured error.
        let now = (MOUTH0 + V_MOUTH * t) - (LANDING0 + V_LANDING * t);
        assert!((Vector2::from(cmd.error_base_xy.unwrap()) - now).norm() < 1e-12);
        // Off (L = 0): the measured error itself (on the second step: the first has dt = 0, and
        // the acceleration limit allows no change from rest).
        let mut c = Controller::new(transparent(0.0));
        c.update(0, Some(&moving_feedback(0.0, true)));
        let f = moving_feedback(1.0 / 30.0, true);
        assert_eq!(c.update(f.stamp_ns, Some(&f)).velocity_base_xy, f.offset_base_xy.unwrap());
    }

    /// Without a track the landing velocity is taken as the previous command (the landing point
    /// moves with the source container): the error acted on is `e + (v_m - u_prev) L`.
    #[test]
    fn latency_compensation_without_a_track_uses_the_previous_command() {
        let latency = 0.1;
        let mut c = Controller::new(transparent(latency));
        let mut u_prev = Vector2::zeros();
        for k in 0..=90u64 {
            let t = k as f64 / 30.0;
            let f = moving_feedback(t, false);
            let u = Vector2::from(c.update((t * 1e9).round() as u64, Some(&f)).velocity_base_xy);
            if k == 90 {
                let e = Vector2::from(f.offset_base_xy.unwrap());
                let expected = e + (V_MOUTH - u_prev) * latency;
                assert!((u - expected).norm() < 1e-9, "acted on {u:?}, expected {expected:?}");
                // u_prev is not the landing velocity here, so this is not the future error.
                let future = (MOUTH0 + V_MOUTH * (t + latency)) - (LANDING0 + V_LANDING * (t + latency));
                assert!((u - future).norm() > 1e-3);
            }
            u_prev = u;
        }
    }
}
