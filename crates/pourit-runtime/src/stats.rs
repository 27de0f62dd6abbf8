//! Run statistics of a replay (or a live run): frame counts, holds by reason, distances, landing
//! error against ground truth, and per-step timing medians.

use std::collections::BTreeMap;

use serde::Serialize;

use pourit_session::proto::GroundTruth;

use crate::processor::Processed;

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
pub fn spread(values: &[f64]) -> Option<Spread> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let (p90, p99, max) = (percentile(&v, 0.9)?, percentile(&v, 0.99)?, v[n - 1]);
    let median = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
    Some(Spread { n, median, p90, p99, max, mean: v.iter().sum::<f64>() / n as f64 })
}

/// Accumulates a run.
#[derive(Debug, Clone, Default)]
pub struct RunStats {
    pub images: usize,
    pub processed: usize,
    pub valid: usize,
    pub skipped: BTreeMap<String, usize>,
    pub input_issues: BTreeMap<String, usize>,
    pub pose_drops: BTreeMap<String, usize>,
    pub invalid_reasons: BTreeMap<String, usize>,
    pub holds: BTreeMap<String, usize>,
    pub tracks: usize,
    distances: Vec<f64>,
    landing_errors: Vec<f64>,
    gt_pouring_frames: usize,
    gt_pouring_valid: usize,
    timings: BTreeMap<&'static str, Vec<f64>>,
    pub first_stamp_ns: Option<u64>,
    pub last_stamp_ns: Option<u64>,
}

/// What the summary prints.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub images: usize,
    pub processed: usize,
    pub valid_feedback: usize,
    pub valid_feedback_percent: f64,
    pub skipped: BTreeMap<String, usize>,
    pub input_issues: BTreeMap<String, usize>,
    pub pose_drops: BTreeMap<String, usize>,
    pub invalid_feedback: BTreeMap<String, usize>,
    pub commands_track: usize,
    pub holds: BTreeMap<String, usize>,
    pub distance_m: Option<Spread>,
    /// Horizontal distance between replayed and true landing points (frames with both).
    pub landing_error_m: Option<Spread>,
    pub ground_truth_pouring_frames: usize,
    pub ground_truth_pouring_frames_with_valid_feedback: usize,
    pub session_duration_s: f64,
    pub timing_median_ms: BTreeMap<&'static str, f64>,
}

impl RunStats {
    pub fn skip(&mut self, kind: &str) {
        *self.skipped.entry(kind.into()).or_default() += 1;
    }

    pub fn issue(&mut self, kind: &str) {
        *self.input_issues.entry(kind.into()).or_default() += 1;
    }

    pub fn pose_drop(&mut self, kind: &str) {
        *self.pose_drops.entry(kind.into()).or_default() += 1;
    }

    pub fn image(&mut self, stamp_ns: u64) {
        self.images += 1;
        self.first_stamp_ns = Some(self.first_stamp_ns.map_or(stamp_ns, |t| t.min(stamp_ns)));
        self.last_stamp_ns = Some(self.last_stamp_ns.map_or(stamp_ns, |t| t.max(stamp_ns)));
    }

    /// A command that was not part of a processed frame (the watchdog's HOLD).
    pub fn command(&mut self, c: &pourit_core::control::Command) {
        match c.hold_reason {
            None => self.tracks += 1,
            Some(r) => *self.holds.entry(r.name()).or_default() += 1,
        }
    }

    pub fn frame(&mut self, p: &Processed, ground_truth: Option<&GroundTruth>) {
        self.processed += 1;
        let fb = &p.output.feedback;
        if fb.valid {
            self.valid += 1;
        }
        if let Some(r) = fb.invalid_reason {
            *self.invalid_reasons.entry(r.name().into()).or_default() += 1;
        }
        self.command(&p.output.command);
        if let Some(d) = fb.distance_m {
            self.distances.push(d);
        }
        if let Some(gt) = ground_truth.filter(|g| g.pouring) {
            self.gt_pouring_frames += 1;
            if fb.valid {
                self.gt_pouring_valid += 1;
            }
            if let (Some(l), Some(t)) = (fb.landing_point_base, gt.landing_point_base) {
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

    pub fn summary(&self) -> Summary {
        Summary {
            images: self.images,
            processed: self.processed,
            valid_feedback: self.valid,
            valid_feedback_percent: if self.processed == 0 { 0.0 } else { 100.0 * self.valid as f64 / self.processed as f64 },
            skipped: self.skipped.clone(),
            input_issues: self.input_issues.clone(),
            pose_drops: self.pose_drops.clone(),
            invalid_feedback: self.invalid_reasons.clone(),
            commands_track: self.tracks,
            holds: self.holds.clone(),
            distance_m: spread(&self.distances),
            landing_error_m: spread(&self.landing_errors),
            ground_truth_pouring_frames: self.gt_pouring_frames,
            ground_truth_pouring_frames_with_valid_feedback: self.gt_pouring_valid,
            session_duration_s: match (self.first_stamp_ns, self.last_stamp_ns) {
                (Some(a), Some(b)) => (b - a) as f64 / 1e9,
                _ => 0.0,
            },
            timing_median_ms: self.timings.iter().filter_map(|(k, v)| spread(v).map(|s| (*k, s.median))).collect(),
        }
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
}
