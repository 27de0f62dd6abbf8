//! The watchdog (the one thing of that name): while no valid feedback is fresh, a HOLD goes out
//! at a fixed rate, whether frames arrive or not. Freshness is core's one feedback-timeout rule
//! ([`pourit_core::control::overdue`]) on the camera's capture clock, the command is core's
//! [`Command::hold`], and time comes in as values (the frame loop's clock), so every decision is
//! testable without waiting and replays exactly.
//!
//! The capture clock "now" is the latest image's capture stamp plus the loop-clock time since it
//! arrived: it keeps running when the camera stops, so a dead camera is a stale feedback, and it
//! needs no agreement between the camera's clock and this machine's. Before the first image it is
//! the loop clock itself.
//!
//! [`Watchdog::poll`] changes nothing when it returns `None`, so a recording needs only the
//! polls that produced a HOLD to replay every decision.

use pourit_core::control::{overdue, Command, HoldReason};

/// The watchdog's state.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Watchdog {
    timeout_ns: u64,
    period_ns: u64,
    /// Capture stamp of the last frame whose feedback was valid and tracked.
    last_valid_ns: Option<u64>,
    /// The latest image's capture stamp and its arrival (monotonic ns).
    capture: Option<(u64, u64)>,
    /// When the next HOLD is due (monotonic ns) while feedback is not fresh.
    next_hold_ns: Option<u64>,
    /// How long a HOLD may act (its deadline is its stamp plus this).
    lifetime_ns: u64,
}

impl Watchdog {
    /// `timeout_ns`: valid feedback older than this (capture time) is stale; `period_ns`: the
    /// HOLD period while it is; `lifetime_ns`: how long each HOLD may act.
    pub fn new(timeout_ns: u64, period_ns: u64, lifetime_ns: u64) -> Self {
        Self { timeout_ns, period_ns: period_ns.max(1), last_valid_ns: None, capture: None, next_hold_ns: None, lifetime_ns }
    }

    /// An image with capture stamp `stamp_ns` arrived at `arrival_ns` (loop clock).
    pub fn image(&mut self, stamp_ns: u64, arrival_ns: u64) {
        self.capture = Some((stamp_ns, arrival_ns));
    }

    /// A frame of capture stamp `stamp_ns` was processed; `valid`: its feedback was valid and
    /// its command tracks.
    pub fn frame(&mut self, stamp_ns: u64, valid: bool) {
        if valid {
            self.last_valid_ns = Some(self.last_valid_ns.map_or(stamp_ns, |t| t.max(stamp_ns)));
        }
    }

    /// The capture clock at loop-clock `now_ns` (`None` before the first image).
    pub fn capture_now_ns(&self, now_ns: u64) -> Option<u64> {
        self.capture.map(|(stamp, at)| stamp.saturating_add(now_ns.saturating_sub(at)))
    }

    /// Capture stamp of the last valid frame.
    pub fn last_valid_ns(&self) -> Option<u64> {
        self.last_valid_ns
    }

    /// The HOLD due at loop-clock `now_ns`, if any; `None` leaves the state as it was.
    pub fn poll(&mut self, now_ns: u64) -> Option<Command> {
        let capture_now = self.capture_now_ns(now_ns).unwrap_or(now_ns);
        let reason = overdue(self.last_valid_ns, capture_now, self.timeout_ns)?;
        if self.next_hold_ns.is_some_and(|t| now_ns < t) {
            return None;
        }
        // A fixed-rate schedule: the next HOLD one period after this one was due, unless this
        // one is late by a period or more (then one period from now). A schedule left over from
        // an earlier stale spell is more than a period old (fresh feedback lasts the timeout),
        // so it restarts from now.
        self.next_hold_ns = Some(match self.next_hold_ns {
            Some(t) if now_ns - t < self.period_ns => t + self.period_ns,
            _ => now_ns + self.period_ns,
        });
        Some(Command::hold(capture_now, self.lifetime_ns, reason, self.last_valid_ns))
    }
}

/// The name a watchdog HOLD is counted under.
pub fn reason_name(c: &Command) -> String {
    c.hold_reason.map_or_else(|| "none".to_string(), HoldReason::name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pourit_core::control::CommandMode;

    const MS: u64 = 1_000_000;

    #[test]
    fn holds_at_a_fixed_rate_until_feedback_is_fresh() {
        let mut w = Watchdog::new(200 * MS, 50 * MS, 150 * MS);
        // No image yet: NO_FEEDBACK stamped with the loop clock.
        let h = w.poll(0).unwrap();
        assert_eq!((h.mode, h.hold_reason, h.stamp_ns, h.feedback_stamp_ns), (CommandMode::Hold, Some(HoldReason::NoFeedback), 0, None));
        assert_eq!(h.velocity_base_xy, [0.0, 0.0]);
        // Within the period: nothing; at the period: the next one.
        assert!(w.poll(49 * MS).is_none());
        assert!(w.poll(50 * MS).is_some());
        // An image at capture time 1000 ms arrives at 60 ms and is valid: fresh, no HOLD.
        w.image(1000 * MS, 60 * MS);
        w.frame(1000 * MS, true);
        assert!(w.poll(70 * MS).is_none());
        // 200 ms after its arrival it is still fresh (the rule is "older than"), 1 ns later stale.
        assert!(w.poll(260 * MS).is_none());
        let h = w.poll(260 * MS + 1).unwrap();
        assert_eq!(h.hold_reason, Some(HoldReason::StaleFeedback));
        assert_eq!(h.stamp_ns, 1200 * MS + 1, "stamped on the capture clock");
        assert_eq!(h.deadline_ns, 1350 * MS + 1, "may act for the lifetime after its stamp");
        assert_eq!(h.feedback_stamp_ns, Some(1000 * MS));
        // 20 Hz while stale: due at +50 ms, not before.
        assert!(w.poll(300 * MS).is_none());
        assert!(w.poll(310 * MS + 1).is_some());
        // Late by more than a period (a stalled loop): rescheduled from now.
        assert!(w.poll(500 * MS).is_some());
        assert!(w.poll(549 * MS).is_none());
        assert!(w.poll(550 * MS).is_some());
    }

    #[test]
    fn invalid_frames_do_not_refresh_and_new_images_keep_the_clock() {
        let mut w = Watchdog::new(100 * MS, 50 * MS, 200 * MS);
        w.image(5000 * MS, 0);
        w.frame(5000 * MS, true);
        // Images keep arriving but are invalid: stale once the last valid one is 100 ms old.
        for k in 1..=3u64 {
            w.image((5000 + 33 * k) * MS, 33 * k * MS);
            w.frame((5000 + 33 * k) * MS, false);
        }
        assert!(w.poll(99 * MS).is_none());
        assert_eq!(w.poll(101 * MS).unwrap().hold_reason, Some(HoldReason::StaleFeedback));
        assert_eq!(w.capture_now_ns(101 * MS), Some(5101 * MS));
        assert_eq!(reason_name(&w.poll(151 * MS).unwrap()), "stale_feedback");
    }

    /// The premise of recording only the ticks that HOLD: a watchdog polled every millisecond
    /// and one polled only when the first one held give the same HOLDs, through fresh and stale
    /// spells, a dead camera and a late loop.
    #[test]
    fn polls_without_a_hold_change_nothing() {
        let mut every = Watchdog::new(190 * MS, 50 * MS, 200 * MS);
        let mut only = every.clone();
        let mut holds = 0;
        // Images every 33 ms for 3 s, valid in 0.5..1.2 s and 2.0..2.3 s, none after 2.6 s; the
        // image clock starts at 10 s.
        for t in 0..4000u64 {
            let now = t * MS;
            if t % 33 == 0 && t < 2600 {
                let stamp = 10_000 * MS + now;
                every.image(stamp, now);
                only.image(stamp, now);
                let valid = (500..1200).contains(&t) || (2000..2300).contains(&t);
                every.frame(stamp, valid);
                only.frame(stamp, valid);
            }
            // A stalled loop: no polls between 3.0 and 3.3 s.
            if (3000..3300).contains(&t) {
                continue;
            }
            let before = every.clone();
            match every.poll(now) {
                Some(h) => {
                    holds += 1;
                    assert_eq!(only.poll(now), Some(h), "at {t} ms");
                }
                None => assert_eq!(every, before, "a poll without a HOLD changed the state at {t} ms"),
            }
            assert_eq!(every, only, "at {t} ms");
        }
        // NO_FEEDBACK in 0..0.53 s (11), stale in 1.38..2.01 s (13) and after 2.47 s less the
        // stall (11 + 14): about 49 HOLDs at 20 Hz.
        assert!((45..=53).contains(&holds), "{holds}");
    }
}
