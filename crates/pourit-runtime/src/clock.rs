//! The clock the shells inject: monotonic nanoseconds since the clock was started. It is the one
//! time source of the live path (stage timings, arrival times, the watchdog schedule); the
//! pipeline itself only sees capture stamps and this clock through
//! [`pourit_core::pipeline::Stopwatch`].

use pourit_core::pipeline::Stopwatch;

/// Monotonic nanoseconds: since [`Monotonic::start`], or since the Unix epoch as the system clock
/// read it at [`Monotonic::anchored`] (it never jumps when the system clock does afterwards).
#[derive(Debug, Clone, Copy)]
pub struct Monotonic {
    start: std::time::Instant,
    origin_ns: u64,
}

impl Monotonic {
    /// Reads 0 now.
    pub fn start() -> Self {
        Self { start: std::time::Instant::now(), origin_ns: 0 }
    }

    /// Reads the Unix time now, then runs monotonically: the daemon's loop clock, so that its
    /// HOLDs before any image and its recorded loop events carry times a person can read.
    pub fn anchored() -> Self {
        Self { start: std::time::Instant::now(), origin_ns: wall_ns() }
    }
}

impl Stopwatch for Monotonic {
    fn now_ns(&self) -> u64 {
        self.origin_ns.saturating_add(u64::try_from(self.start.elapsed().as_nanos()).unwrap_or(u64::MAX))
    }
}

/// A simulated clock, like ROS's `use_sim_time`: it reads the latest time a simulator published
/// (`pourit-daemon --clock sim`), 0 before the first. It never goes back: an earlier reading is
/// refused ([`SimClock::advance`] says so) and the clock keeps its time. Clones share the time.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    now_ns: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

/// A simulated time earlier than the clock's (the clock keeps its time).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the simulated clock went back from {now_ns} ns to {got_ns} ns; kept {now_ns} ns")]
pub struct ClockBackwards {
    pub now_ns: u64,
    pub got_ns: u64,
}

impl SimClock {
    /// A clock at 0 (not started).
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets the time to `ns`; an earlier time than the clock's is refused. The same time again is fine.
    pub fn advance(&self, ns: u64) -> Result<(), ClockBackwards> {
        use std::sync::atomic::Ordering;
        let prev = self.now_ns.fetch_max(ns, Ordering::SeqCst);
        if ns < prev {
            return Err(ClockBackwards { now_ns: prev, got_ns: ns });
        }
        Ok(())
    }

    /// Whether a time was ever published.
    pub fn started(&self) -> bool {
        self.now_ns.load(std::sync::atomic::Ordering::SeqCst) > 0
    }
}

impl Stopwatch for SimClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.load(std::sync::atomic::Ordering::SeqCst)
    }
}

/// Nanoseconds since the Unix epoch (0 if the system clock is before it).
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back() {
        let c = Monotonic::start();
        let mut last = c.now_ns();
        for _ in 0..1000 {
            let t = c.now_ns();
            assert!(t >= last);
            last = t;
        }
        assert!(wall_ns() > 1_600_000_000_000_000_000, "the system clock is before 2020");
        let a = Monotonic::anchored();
        let (w, t) = (wall_ns(), a.now_ns());
        assert!(t.abs_diff(w) < 1_000_000_000, "anchored {t} vs wall {w}");
    }

    #[test]
    fn sim_clock_reads_what_was_published_and_never_goes_back() {
        let c = SimClock::new();
        let shared = c.clone();
        assert_eq!((c.now_ns(), c.started()), (0, false));
        shared.advance(1_000_000_000).unwrap();
        assert_eq!((c.now_ns(), c.started()), (1_000_000_000, true));
        shared.advance(1_000_000_000).unwrap();
        assert_eq!(shared.advance(999_999_999), Err(ClockBackwards { now_ns: 1_000_000_000, got_ns: 999_999_999 }));
        assert_eq!(c.now_ns(), 1_000_000_000);
        shared.advance(1_033_333_333).unwrap();
        assert_eq!(c.now_ns(), 1_033_333_333);
    }
}
