//! The runtime's own sections of robot.toml: `[frame_loop]` (the daemon's frame loop) and
//! `[watchdog]` (the live HOLD schedule). Defaults are documented on each field and in
//! config/robot.toml; [`FrameLoopSection::validate`] and [`WatchdogSection::validate`] run at
//! load (pourit-shell's robot.toml loader), so a bad value stops a shell before it starts.

use serde::{Deserialize, Serialize};

use crate::frame_loop::WatchdogTiming;

/// Most perception workers a frame loop may run (each holds its own copy of the model).
pub const MAX_JOBS: usize = 64;

/// A runtime section's value out of range; names the key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SectionError {
    #[error("config key `frame_loop.jobs`: must be in 1..={MAX_JOBS}, got {got}")]
    Jobs { got: usize },
    #[error("config key `frame_loop.intake_queue`: must be >= 1, got {got}")]
    IntakeQueue { got: usize },
    #[error("config key `watchdog.tick_ms`: must be >= 1, got {got}")]
    Tick { got: u64 },
    #[error("config key `watchdog.hold_period_ms`: must be >= watchdog.tick_ms = {tick_ms}, got {got}")]
    HoldPeriod { got: u64, tick_ms: u64 },
    #[error("config key `watchdog.tick_ms`: must be below control.feedback_timeout_ms = {feedback_timeout_ms} (the HOLD must be out within the timeout), got {got}")]
    TickNotBelowTimeout { got: u64, feedback_timeout_ms: u64 },
}

impl SectionError {
    /// The dotted key of the offending value.
    pub fn key(&self) -> &'static str {
        match self {
            SectionError::Jobs { .. } => "frame_loop.jobs",
            SectionError::IntakeQueue { .. } => "frame_loop.intake_queue",
            SectionError::Tick { .. } | SectionError::TickNotBelowTimeout { .. } => "watchdog.tick_ms",
            SectionError::HoldPeriod { .. } => "watchdog.hold_period_ms",
        }
    }
}

/// `[frame_loop]`: the daemon's frame loop (replay sizes its own from `--jobs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrameLoopSection {
    /// Perception workers, 1..=[`MAX_JOBS`]; each loads its own copy of the model. Default 1.
    pub jobs: usize,
    /// Inputs waiting in the live intake at most (>= 1; more are dropped and counted). Default 1024.
    pub intake_queue: usize,
}

impl Default for FrameLoopSection {
    fn default() -> Self {
        Self { jobs: 1, intake_queue: 1024 }
    }
}

impl FrameLoopSection {
    pub fn validate(&self) -> Result<(), SectionError> {
        if !(1..=MAX_JOBS).contains(&self.jobs) {
            return Err(SectionError::Jobs { got: self.jobs });
        }
        if self.intake_queue == 0 {
            return Err(SectionError::IntakeQueue { got: self.intake_queue });
        }
        Ok(())
    }
}

/// `[watchdog]`: the HOLD schedule while no valid feedback is fresh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogSection {
    /// How often the watchdog checks (ms, >= 1, below `control.feedback_timeout_ms`). Default 10.
    pub tick_ms: u64,
    /// HOLD period while there is no fresh valid feedback (ms, >= `tick_ms`). Default 50 (20 Hz).
    pub hold_period_ms: u64,
}

impl Default for WatchdogSection {
    fn default() -> Self {
        Self { tick_ms: 10, hold_period_ms: 50 }
    }
}

impl WatchdogSection {
    /// Checks the values against each other and against core's `control.feedback_timeout_ms`.
    pub fn validate(&self, feedback_timeout_ms: u64) -> Result<(), SectionError> {
        if self.tick_ms == 0 {
            return Err(SectionError::Tick { got: self.tick_ms });
        }
        if self.hold_period_ms < self.tick_ms {
            return Err(SectionError::HoldPeriod { got: self.hold_period_ms, tick_ms: self.tick_ms });
        }
        if self.tick_ms >= feedback_timeout_ms {
            return Err(SectionError::TickNotBelowTimeout { got: self.tick_ms, feedback_timeout_ms });
        }
        Ok(())
    }

    /// The frame loop's watchdog timing with core's feedback timeout and command lifetime.
    pub fn timing(&self, control: &pourit_core::control::ControlParams) -> WatchdogTiming {
        WatchdogTiming::from_ms(self.tick_ms, self.hold_period_ms, control.feedback_timeout_ms, control.command_lifetime_ms)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_daemons_former_constants_and_valid() {
        let (f, w) = (FrameLoopSection::default(), WatchdogSection::default());
        assert_eq!((f.jobs, f.intake_queue, w.tick_ms, w.hold_period_ms), (1, 1024, 10, 50));
        f.validate().unwrap();
        w.validate(200).unwrap();
        assert_eq!(w.timing(&pourit_core::control::ControlParams::default()), WatchdogTiming { tick_ns: 10_000_000, hold_period_ns: 50_000_000, timeout_ns: 190_000_000, command_lifetime_ns: 200_000_000 });
    }

    #[test]
    fn out_of_range_values_name_their_key() {
        let cases: [(Result<(), SectionError>, &str); 7] = [
            (FrameLoopSection { jobs: 0, ..Default::default() }.validate(), "frame_loop.jobs"),
            (FrameLoopSection { jobs: 65, ..Default::default() }.validate(), "frame_loop.jobs"),
            (FrameLoopSection { intake_queue: 0, ..Default::default() }.validate(), "frame_loop.intake_queue"),
            (WatchdogSection { tick_ms: 0, hold_period_ms: 50 }.validate(200), "watchdog.tick_ms"),
            (WatchdogSection { tick_ms: 20, hold_period_ms: 10 }.validate(200), "watchdog.hold_period_ms"),
            (WatchdogSection { tick_ms: 200, hold_period_ms: 200 }.validate(200), "watchdog.tick_ms"),
            (WatchdogSection { tick_ms: 250, hold_period_ms: 300 }.validate(200), "watchdog.tick_ms"),
        ];
        for (r, key) in cases {
            let e = r.unwrap_err();
            assert_eq!(e.key(), key);
            assert!(e.to_string().contains(key), "{e}");
        }
        assert!(FrameLoopSection { jobs: MAX_JOBS, intake_queue: 1 }.validate().is_ok());
        assert!(WatchdogSection { tick_ms: 199, hold_period_ms: 199 }.validate(200).is_ok());
    }
}
