//! The run statistics of the frame loop: one type for a replay's summary and the daemon's
//! status. Frame counts, frames not processed by reason, input issues by kind, commands and the
//! watchdog's HOLDs by reason, distances, landing error against ground truth, per-step timing
//! medians, and (for the status) the loop-clock times of the last arrivals and the last frame's
//! latencies. Every sample series is bounded ([`MAX_SAMPLES`]), so a daemon that runs for weeks
//! keeps constant memory.

use std::collections::{BTreeMap, VecDeque};

use serde::Serialize;

use pourit_core::control::{Command, CommandMode};
use pourit_core::feedback::LandingModel;
use pourit_session::proto::GroundTruth;

use crate::processor::{FrameSkip, Processed};

/// Median and spread of a sample: the one summary statistic of every report (replay summary,
/// `bench`, `publish` latencies).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub n: usize,
    pub median: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
    pub mean: f64,
}

/// Nearest-rank percentile `q` in [0, 1] of a sorted, non-empty sample (`None` if empty).
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let i = ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
    Some(sorted[i])
}

/// Median (mean of the middle two for even n), p90 and p99 (nearest rank), max and mean of the
/// finite values; `None` if there are none.
pub fn spread<'a>(values: impl IntoIterator<Item = &'a f64>) -> Option<Spread> {
    let mut v: Vec<f64> = values.into_iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let (p90, p99, max) = (percentile(&v, 0.9)?, percentile(&v, 0.99)?, v[n - 1]);
    let median = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
    Some(Spread { n, median, p90, p99, max, mean: v.iter().sum::<f64>() / n as f64 })
}

/// Values kept per sample series at most: the statistics are over the last this many frames
/// (about 73 minutes at 30 Hz).
pub const MAX_SAMPLES: usize = 1 << 17;

/// The newest [`MAX_SAMPLES`] values of a series.
#[derive(Debug, Clone, Default)]
struct Samples(VecDeque<f64>);

impl Samples {
    fn push(&mut self, v: f64) {
        if self.0.len() == MAX_SAMPLES {
            self.0.pop_front();
        }
        self.0.push_back(v);
    }

    fn spread(&self) -> Option<Spread> {
        spread(self.0.iter())
    }
}

/// Latencies of the last processed frame (ns, the loop's stopwatch).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LastLatency {
    /// Image arrived at the loop -> its outputs handed to the sink (queue wait included).
    pub received_to_published_ns: u64,
    /// Waiting for a free worker (the latest-frame slot).
    pub slot_wait_ns: u64,
    pub decode_ns: u64,
    pub preprocess_ns: u64,
    pub inference_ns: u64,
    pub pipeline_ns: u64,
    pub encode_ns: u64,
    /// The sink's own time for the frame (publishing, recording).
    pub publish_ns: u64,
}

/// Accumulates a run: what the loop saw and did.
#[derive(Debug, Clone, Default)]
pub struct RunStats {
    /// Images that reached the loop.
    pub images: u64,
    pub processed: u64,
    pub valid: u64,
    /// Valid feedback predicted by the stream tracker (a perception gap or a gated observation).
    pub predicted: u64,
    /// Images not processed, by [`crate::processor::FrameSkip::kind`] (`dropped`: a newer image
    /// arrived before a worker was free).
    pub skipped: BTreeMap<String, u64>,
    /// Input messages not used, by kind (decoding problems, rejected poses and calibrations,
    /// a full input queue, a recording's gaps).
    pub issues: BTreeMap<String, u64>,
    /// Inputs that reached the loop, by topic.
    pub received: BTreeMap<String, u64>,
    pub invalid_reasons: BTreeMap<String, u64>,
    /// Commands of processed frames that hold, by reason.
    pub holds: BTreeMap<String, u64>,
    /// Commands of processed frames that track.
    pub tracks: u64,
    /// The watchdog's HOLDs, by reason.
    pub watchdog_holds: BTreeMap<String, u64>,
    distances: Samples,
    landing_errors: Samples,
    gt_pouring_frames: u64,
    gt_pouring_valid: u64,
    timings: BTreeMap<&'static str, Samples>,
    pub first_stamp_ns: Option<u64>,
    pub last_stamp_ns: Option<u64>,
    /// Loop-clock time of the last arrival on each topic.
    pub last_arrival_ns: BTreeMap<String, u64>,
    /// Loop-clock time at which the last valid, tracking frame was finished.
    pub last_valid_at_ns: Option<u64>,
    /// The last command sent (a frame's or the watchdog's).
    pub last_command: Option<Command>,
    pub last_latency: Option<LastLatency>,
}

/// What the summary prints.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub images: u64,
    pub processed: u64,
    pub valid_feedback: u64,
    pub valid_feedback_percent: f64,
    /// Of the valid feedback, how much the stream tracker predicted.
    pub predicted_feedback: u64,
    pub skipped: BTreeMap<String, u64>,
    pub input_issues: BTreeMap<String, u64>,
    pub invalid_feedback: BTreeMap<String, u64>,
    pub commands_track: u64,
    pub holds: BTreeMap<String, u64>,
    pub watchdog_holds: BTreeMap<String, u64>,
    pub distance_m: Option<Spread>,
    /// Horizontal distance between replayed and true landing points (frames with both).
    pub landing_error_m: Option<Spread>,
    pub ground_truth_pouring_frames: u64,
    pub ground_truth_pouring_frames_with_valid_feedback: u64,
    pub session_duration_s: f64,
    pub timing_median_ms: BTreeMap<&'static str, f64>,
    /// What the input file's CRC checks found (filled by the reader's owner: a replay).
    pub integrity: IntegritySummary,
}

/// The input file's integrity in a summary: what was lost to corrupt chunks (whose messages
/// were skipped, never used) and what could not be verified.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct IntegritySummary {
    /// Whether CRCs were verified.
    pub crc_verified: bool,
    pub corrupt_chunks: u64,
    pub messages_lost_to_corruption: u64,
    /// Camera images in corrupt chunks (also counted in `skipped` as `corrupt_chunk`).
    pub frames_lost_to_corruption: u64,
    /// Chunks written without a CRC (used, but unverifiable).
    pub unverifiable_chunks: u64,
    /// One line per problem (corrupt chunks, section and attachment CRC mismatches).
    pub problems: Vec<String>,
}

fn bump(map: &mut BTreeMap<String, u64>, kind: &str) {
    match map.get_mut(kind) {
        Some(n) => *n += 1,
        None => {
            map.insert(kind.to_string(), 1);
        }
    }
}

impl RunStats {
    /// An image that was not processed.
    pub fn skip(&mut self, kind: &str) {
        bump(&mut self.skipped, kind);
    }

    /// An input message that was not used (or another problem of the run's inputs).
    pub fn issue(&mut self, kind: &str) {
        bump(&mut self.issues, kind);
    }

    /// An input reached the loop at `at_ns` (loop clock); `stamp_ns`: an image's capture stamp.
    pub fn arrival(&mut self, topic: &str, at_ns: u64, image_stamp_ns: Option<u64>) {
        bump(&mut self.received, topic);
        self.last_arrival_ns.insert(topic.to_string(), at_ns);
        if let Some(stamp_ns) = image_stamp_ns {
            self.images += 1;
            self.first_stamp_ns = Some(self.first_stamp_ns.map_or(stamp_ns, |t| t.min(stamp_ns)));
            self.last_stamp_ns = Some(self.last_stamp_ns.map_or(stamp_ns, |t| t.max(stamp_ns)));
        }
    }

    /// A HOLD of the watchdog.
    pub fn watchdog_hold(&mut self, c: &Command) {
        bump(&mut self.watchdog_holds, &c.hold_reason.map_or_else(|| "none".to_string(), |r| r.name()));
        self.last_command = Some(*c);
    }

    /// A processed frame, finished at `at_ns` (loop clock).
    pub fn frame(&mut self, p: &Processed, ground_truth: Option<&GroundTruth>, at_ns: u64) {
        self.processed += 1;
        let fb = &p.output.feedback;
        let c = &p.output.command;
        let predicted = fb.landing_model == Some(LandingModel::Predicted);
        if fb.valid {
            self.valid += 1;
            self.predicted += u64::from(predicted);
        }
        if fb.valid && c.mode == CommandMode::Track {
            self.last_valid_at_ns = Some(at_ns);
        }
        if let Some(r) = fb.invalid_reason {
            bump(&mut self.invalid_reasons, r.name());
        }
        match c.hold_reason {
            None => self.tracks += 1,
            Some(r) => bump(&mut self.holds, &r.name()),
        }
        self.last_command = Some(*c);
        if let Some(d) = fb.distance_m {
            self.distances.push(d);
        }
        if let Some(gt) = ground_truth.filter(|g| g.pouring) {
            self.gt_pouring_frames += 1;
            if fb.valid {
                self.gt_pouring_valid += 1;
            }
            // The landing error measures perception: observed frames only.
            if let (Some(l), Some(t), false) = (fb.landing_point_base, gt.landing_point_base, predicted) {
                self.landing_errors.push((l[0] - t.x).hypot(l[1] - t.y));
            }
        }
        let t = &p.timings;
        let s = &t.pipeline;
        for (name, ns) in [
            ("decode", t.decode_ns),
            ("preprocess", t.preprocess_ns),
            ("inference", t.inference_ns),
            ("cam", s.cam_ns),
            ("mask", s.mask_ns),
            ("skeleton", s.skeleton_ns),
            ("stream", s.stream_ns),
            ("lift", s.lift_ns),
            ("feedback", s.feedback_ns),
            ("control", s.control_ns),
            ("encode_outputs", t.encode_ns),
            ("total", t.decode_ns + t.preprocess_ns + t.inference_ns + s.total_ns() + t.encode_ns),
        ] {
            self.timings.entry(name).or_default().push(ns as f64 / 1e6);
        }
    }

    /// Images that arrived and were dropped for a newer one.
    pub fn dropped(&self) -> u64 {
        self.skipped.get(FrameSkip::DROPPED).copied().unwrap_or(0)
    }

    pub fn summary(&self) -> Summary {
        Summary {
            images: self.images,
            processed: self.processed,
            valid_feedback: self.valid,
            valid_feedback_percent: if self.processed == 0 { 0.0 } else { 100.0 * self.valid as f64 / self.processed as f64 },
            predicted_feedback: self.predicted,
            skipped: self.skipped.clone(),
            input_issues: self.issues.clone(),
            invalid_feedback: self.invalid_reasons.clone(),
            commands_track: self.tracks,
            holds: self.holds.clone(),
            watchdog_holds: self.watchdog_holds.clone(),
            distance_m: self.distances.spread(),
            landing_error_m: self.landing_errors.spread(),
            ground_truth_pouring_frames: self.gt_pouring_frames,
            ground_truth_pouring_frames_with_valid_feedback: self.gt_pouring_valid,
            session_duration_s: match (self.first_stamp_ns, self.last_stamp_ns) {
                (Some(a), Some(b)) => (b - a) as f64 / 1e9,
                _ => 0.0,
            },
            timing_median_ms: self.timings.iter().filter_map(|(k, v)| v.spread().map(|s| (*k, s.median))).collect(),
            integrity: IntegritySummary::default(),
        }
    }
}

/// The statistics shared between the loop's thread and readers (the daemon's status queryable).
pub type SharedStats = std::sync::Arc<std::sync::Mutex<RunStats>>;

/// Locks the shared statistics, also after a panic elsewhere (the state is plain counters).
pub fn lock(stats: &SharedStats) -> std::sync::MutexGuard<'_, RunStats> {
    match stats.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_matches_hand_computed_values() {
        let s = spread(&[3.0, 1.0, 2.0, 10.0, f64::NAN]).unwrap();
        assert_eq!((s.n, s.median, s.max, s.mean), (4, 2.5, 10.0, 4.0));
        assert_eq!((s.p90, s.p99), (10.0, 10.0));
        let s = spread(&[1.0, 2.0, 3.0]).unwrap();
        assert_eq!(s.median, 2.0);
        assert!(spread(&[]).is_none());
        assert!(spread(&[f64::NAN]).is_none());
        // Nearest rank on 1..=100: p90 is the 90th value, p99 the 99th.
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!((percentile(&v, 0.9), percentile(&v, 0.99), percentile(&v, 0.0), percentile(&v, 1.0)), (Some(90.0), Some(99.0), Some(1.0), Some(100.0)));
        assert_eq!(percentile(&[], 0.5), None);
    }

    #[test]
    fn sample_series_keep_only_the_newest_values() {
        let mut s = Samples::default();
        for k in 0..(MAX_SAMPLES + 10) {
            s.push(k as f64);
        }
        let sp = s.spread().unwrap();
        assert_eq!(sp.n, MAX_SAMPLES);
        // The ten oldest (0..10) are gone: the smallest kept value is 10.
        assert_eq!(s.0.front().copied(), Some(10.0));
        assert_eq!(sp.max, (MAX_SAMPLES + 9) as f64);
    }
}
