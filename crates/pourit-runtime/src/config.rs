//! The runtime's own sections of robot.toml: `[frame_loop]` (the daemon's frame loop) and
//! `[watchdog]` (the live HOLD schedule). Defaults are documented on each field and in
//! config/robot.toml; their [`Section::validate`] (and [`WatchdogSection::validate_against`]) run at
//! load (pourit-shell's robot.toml loader), so a bad value stops a shell before it starts.

use serde::{Deserialize, Serialize};

use crate::frame_loop::WatchdogTiming;

/// Most perception workers a frame loop may run (each holds its own copy of the model).
pub const MAX_JOBS: usize = 64;

pub use pourit_config::{KeyError, Section};

/// Perception workers of the daemon's frame loop when `[frame_loop].jobs` is not set.
pub const DAEMON_JOBS: usize = 1;

/// `[frame_loop]`: the frame loop of the daemon and of `pourit-cli replay`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrameLoopSection {
    /// Perception workers, 1..=[`MAX_JOBS`]; each loads its own copy of the model. Unset: the
    /// daemon runs [`DAEMON_JOBS`] (1), replay one per core (`--jobs` overrides either way).
    pub jobs: Option<usize>,
    /// Inputs waiting in the live intake at most (>= 1; more are dropped and counted). Default 1024.
    pub intake_queue: usize,
}

impl Default for FrameLoopSection {
    fn default() -> Self {
        Self { jobs: None, intake_queue: 1024 }
    }
}

impl FrameLoopSection {
    /// The daemon's perception workers: `jobs`, else [`DAEMON_JOBS`].
    pub fn daemon_jobs(&self) -> usize {
        self.jobs.unwrap_or(DAEMON_JOBS)
    }

}

impl Section for FrameLoopSection {
    const NAME: &'static str = "frame_loop";

    fn validate(&self) -> Result<(), KeyError> {
        if let Some(jobs) = self.jobs.filter(|j| !(1..=MAX_JOBS).contains(j)) {
            return Err(KeyError::value("frame_loop.jobs", jobs, format!("must be in 1..={MAX_JOBS}")));
        }
        if self.intake_queue == 0 {
            return Err(KeyError::value("frame_loop.intake_queue", self.intake_queue, "must be >= 1"));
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

impl Section for WatchdogSection {
    const NAME: &'static str = "watchdog";

    /// Checks the values against each other ([`WatchdogSection::validate_against`] adds core's
    /// feedback timeout).
    fn validate(&self) -> Result<(), KeyError> {
        if self.tick_ms == 0 {
            return Err(KeyError::value("watchdog.tick_ms", self.tick_ms, "must be >= 1"));
        }
        if self.hold_period_ms < self.tick_ms {
            return Err(KeyError::value("watchdog.hold_period_ms", self.hold_period_ms, format!("must be >= watchdog.tick_ms = {}", self.tick_ms)));
        }
        Ok(())
    }
}

impl WatchdogSection {
    /// Checks the values against each other and against core's `control.feedback_timeout_ms`.
    pub fn validate_against(&self, feedback_timeout_ms: u64) -> Result<(), KeyError> {
        self.validate()?;
        if self.tick_ms >= feedback_timeout_ms {
            let rule = format!("must be below control.feedback_timeout_ms = {feedback_timeout_ms} (the HOLD must be out within the timeout)");
            return Err(KeyError::value("watchdog.tick_ms", self.tick_ms, rule));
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
        assert_eq!((f.daemon_jobs(), f.intake_queue, w.tick_ms, w.hold_period_ms), (1, 1024, 10, 50));
        f.validate().unwrap();
        w.validate_against(200).unwrap();
        assert_eq!(w.timing(&pourit_core::control::ControlParams::default()), WatchdogTiming { tick_ns: 10_000_000, hold_period_ns: 50_000_000, timeout_ns: 190_000_000, command_lifetime_ns: 200_000_000 });
    }

    #[test]
    fn out_of_range_values_name_their_key() {
        let cases: [(Result<(), KeyError>, &str); 7] = [
            (FrameLoopSection { jobs: Some(0), ..Default::default() }.validate(), "frame_loop.jobs"),
            (FrameLoopSection { jobs: Some(65), ..Default::default() }.validate(), "frame_loop.jobs"),
            (FrameLoopSection { intake_queue: 0, ..Default::default() }.validate(), "frame_loop.intake_queue"),
            (WatchdogSection { tick_ms: 0, hold_period_ms: 50 }.validate_against(200), "watchdog.tick_ms"),
            (WatchdogSection { tick_ms: 20, hold_period_ms: 10 }.validate_against(200), "watchdog.hold_period_ms"),
            (WatchdogSection { tick_ms: 200, hold_period_ms: 200 }.validate_against(200), "watchdog.tick_ms"),
            (WatchdogSection { tick_ms: 250, hold_period_ms: 300 }.validate_against(200), "watchdog.tick_ms"),
        ];
        for (r, key) in cases {
            let e = r.unwrap_err();
            assert_eq!(e.key, key);
            assert!(e.to_string().contains(key), "{e}");
        }
        assert!(FrameLoopSection { jobs: Some(MAX_JOBS), intake_queue: 1 }.validate().is_ok());
        assert!(WatchdogSection { tick_ms: 199, hold_period_ms: 199 }.validate_against(200).is_ok());
    }
}
