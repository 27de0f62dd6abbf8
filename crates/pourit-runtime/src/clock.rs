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
}
