//! The shell's monotonic clock, injected into the pure pipeline for stage timings.

use std::time::Instant;

use pourit_core::pipeline::Stopwatch;

/// Nanoseconds since creation.
#[derive(Debug, Clone, Copy)]
pub struct Monotonic(Instant);

impl Monotonic {
    pub fn start() -> Self {
        Self(Instant::now())
    }
}

impl Stopwatch for Monotonic {
    fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}
