//! The clock the shells inject: monotonic nanoseconds since the clock was started. It is the one
//! time source of the live path (stage timings, arrival times, the watchdog schedule); the
//! pipeline itself only sees capture stamps and this clock through
//! [`pourit_core::pipeline::Stopwatch`].

use pourit_core::pipeline::Stopwatch;

/// Monotonic nanoseconds since [`Monotonic::start`].
#[derive(Debug, Clone, Copy)]
pub struct Monotonic(std::time::Instant);

impl Monotonic {
    pub fn start() -> Self {
        Self(std::time::Instant::now())
    }
}

impl Stopwatch for Monotonic {
    fn now_ns(&self) -> u64 {
        u64::try_from(self.0.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }
}

/// Nanoseconds since the Unix epoch (0 if the system clock is before it): only for stamping a
/// HOLD before any image gave the capture clock.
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
    }
}
