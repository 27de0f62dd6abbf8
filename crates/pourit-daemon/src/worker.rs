//! The latest-frame slot and the processing thread.
//!
//! Inputs arrive on the async side and go into [`Slot`]: images into a single slot (a newer image
//! replaces a waiting one, which is counted as dropped), poses and calibration into a bounded queue
//! in arrival order. The processing thread takes the waiting image together with the inputs that
//! arrived before it, so poses are paired exactly as replay pairs them, runs the runtime's
//! [`FrameProcessor`] (decode -> pair -> infer -> pipeline) and routes its typed outputs to the
//! publishers the recorder and the live view.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};

use pourit_core::control::CommandMode;
use pourit_core::pipeline::Stopwatch;
use pourit_runtime::clock::Monotonic;
use pourit_runtime::processor::{FrameProcessor, FrameSkip, Perceiver};
use pourit_runtime::watchdog::Watchdog;
use pourit_session::inputs::{ImageMsg, Input};
use pourit_session::topics::Topic;
use pourit_session::writer::OutMessage;
use pourit_transport::Publisher;
use serde_json::json;

use crate::tap::Tap;
use crate::status::{LastLatency, Status};

/// Non-image inputs waiting at most (poses at 30 Hz: over a minute).
const MAX_PENDING_INPUTS: usize = 4096;

/// An image waiting for the processing thread.
pub struct PendingImage {
    seq: u64,
    pub image: ImageMsg,
    /// Arrival (monotonic ns).
    pub received: u64,
}

#[derive(Default)]
struct Queue {
    seq: u64,
    image: Option<PendingImage>,
    others: VecDeque<(u64, Input)>,
    stop: bool,
}

/// What the processing thread takes at once.
struct Batch {
    before: Vec<Input>,
    image: Option<PendingImage>,
}

/// The single image slot plus the bounded input queue.
#[derive(Default)]
pub struct Slot {
    queue: Mutex<Queue>,
    ready: Condvar,
}

impl Slot {
    fn with<R>(&self, f: impl FnOnce(&mut Queue) -> R) -> R {
        let mut g = match self.queue.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let r = f(&mut g);
        self.ready.notify_one();
        r
    }

    /// Puts an image; `true` when it replaced (dropped) a waiting one.
    pub fn put_image(&self, image: ImageMsg, received: u64) -> bool {
        self.with(|q| {
            q.seq += 1;
            q.image.replace(PendingImage { seq: q.seq, image, received }).is_some()
        })
    }

    /// Queues a non-image input; `false` when the queue was full and its oldest entry was dropped.
    pub fn put_input(&self, input: Input) -> bool {
        self.with(|q| {
            q.seq += 1;
            let seq = q.seq;
            q.others.push_back((seq, input));
            if q.others.len() > MAX_PENDING_INPUTS {
                q.others.pop_front();
                false
            } else {
                true
            }
        })
    }

    pub fn stop(&self) {
        self.with(|q| q.stop = true);
    }

    /// Blocks until there is work; `None` once stopped.
    fn take(&self) -> Option<Batch> {
        let mut g = match self.queue.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        loop {
            if g.stop {
                return None;
            }
            if g.image.is_some() || !g.others.is_empty() {
                break;
            }
            g = match self.ready.wait(g) {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
        }
        let image = g.image.take();
        let limit = image.as_ref().map_or(u64::MAX, |i| i.seq);
        let mut before = Vec::new();
        while g.others.front().is_some_and(|(s, _)| *s < limit) {
            if let Some((_, i)) = g.others.pop_front() {
                before.push(i);
            }
        }
        Some(Batch { before, image })
    }
}

/// The daemon's output publishers.
pub struct Outputs {
    pub feedback: Publisher,
    pub feedback_json: Option<Publisher>,
    pub command: Publisher,
    pub overlay: Publisher,
}

impl Outputs {
    fn put(&self, p: &Publisher, data: Vec<u8>, status: &Status) {
        if let Err(e) = p.put_blocking(data) {
            status.bad_message("publish_error", &e);
        }
    }

    /// The publisher of a typed output (`None`: not published live, e.g. pictures and the scene).
    fn publisher(&self, topic: Topic) -> Option<&Publisher> {
        match topic {
            Topic::Feedback => Some(&self.feedback),
            Topic::Command => Some(&self.command),
            Topic::Overlay => Some(&self.overlay),
            _ => None,
        }
    }

    /// Publishes a typed output on its key.
    pub fn route(&self, m: &OutMessage, status: &Status) {
        if let Some(p) = self.publisher(m.topic) {
            self.put(p, m.data.clone(), status);
        }
    }
}

/// Locks a mutex, also after a panic elsewhere (the state is a few plain values).
pub fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    match m.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

/// What the processing thread shares.
pub struct Shared {
    pub slot: Arc<Slot>,
    pub outputs: Arc<Outputs>,
    pub status: Arc<Status>,
    pub watchdog: Arc<Mutex<Watchdog>>,
    pub tap: Tap,
    pub clock: Monotonic,
}

/// The processing loop; returns when the slot is stopped.
pub fn run<P: Perceiver>(shared: Shared, mut processor: FrameProcessor<P>) {
    let Shared { slot, outputs, status, watchdog, tap, clock } = shared;
    while let Some(batch) = slot.take() {
        for input in batch.before {
            if let Err(d) = processor.handle(input) {
                status.bad_message(d.kind(), &d);
            }
        }
        let Some(pending) = batch.image else { continue };
        let taken = clock.now_ns();
        let img = &pending.image;
        match processor.process_image(img, &clock) {
            Ok(p) => {
                let t_pub = clock.now_ns();
                let received_to_published_ns = t_pub.saturating_sub(pending.received);
                for m in &p.messages {
                    outputs.route(m, &status);
                }
                if let Some(j) = &outputs.feedback_json {
                    let mut line = p.feedback_json();
                    line["daemon_latency_ns"] = json!(received_to_published_ns);
                    outputs.put(j, line.to_string().into_bytes(), &status);
                }
                let publish_ns = clock.now_ns().saturating_sub(t_pub);
                for m in &p.messages {
                    tap.send(m);
                }
                let t = p.timings;
                let latency = LastLatency {
                    received_to_published_ns,
                    slot_wait_ns: taken.saturating_sub(pending.received),
                    decode_ns: t.decode_ns,
                    preprocess_ns: t.preprocess_ns,
                    inference_ns: t.inference_ns,
                    pipeline_ns: t.pipeline.total_ns(),
                    encode_ns: t.encode_ns,
                    publish_ns,
                };
                let cmd = &p.output.command;
                let valid = p.output.feedback.valid && cmd.mode == CommandMode::Track;
                lock(&watchdog).frame(p.output.stamp_ns, valid);
                status.processed(pending.received, valid, cmd.hold_reason.map(|r| r.name()), latency);
            }
            Err(skip) => {
                match &skip {
                    FrameSkip::WrongImageSize { .. } | FrameSkip::CorruptImage { .. } | FrameSkip::NonMonotonic { .. } => status.bad_message(skip.kind(), &skip),
                    _ => {
                        status.frame_skipped(skip.kind());
                        status.bad_message(skip.kind(), &skip);
                    }
                }
                if let Some(c) = processor.watchdog(img.stamp_ns) {
                    let m = pourit_session::outputs::command_message(&c);
                    outputs.route(&m, &status);
                    tap.send(&m);
                    status.watchdog_hold("frame_skipped");
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pourit_core::nalgebra::Isometry3;

    fn image(stamp_ns: u64) -> ImageMsg {
        ImageMsg { raw: None, stamp_ns, format: "jpeg".into(), data: vec![] }
    }

    fn pose(stamp_ns: u64) -> Input {
        Input::SourcePose { stamp_ns, camera_from_source: Isometry3::identity() }
    }

    #[test]
    fn latest_image_wins_and_inputs_keep_arrival_order() {
        let slot = Slot::default();
        let t = 0;
        assert!(slot.put_input(pose(1)));
        assert!(!slot.put_image(image(10), t));
        assert!(slot.put_input(pose(2)));
        // A newer image replaces the waiting one (dropped).
        assert!(slot.put_image(image(20), t));
        assert!(slot.put_input(pose(3)));
        let b = slot.take().unwrap();
        assert_eq!(b.image.as_ref().map(|i| i.image.stamp_ns), Some(20));
        // Only the inputs that arrived before the taken image.
        assert_eq!(b.before, vec![pose(1), pose(2)]);
        let b = slot.take().unwrap();
        assert!(b.image.is_none());
        assert_eq!(b.before, vec![pose(3)]);
        slot.stop();
        assert!(slot.take().is_none());
    }

    #[test]
    fn the_input_queue_is_bounded() {
        let slot = Slot::default();
        for k in 0..MAX_PENDING_INPUTS as u64 {
            assert!(slot.put_input(pose(k)));
        }
        assert!(!slot.put_input(pose(u64::MAX)));
        let b = slot.take().unwrap();
        assert_eq!(b.before.len(), MAX_PENDING_INPUTS);
        assert_eq!(b.before[0], pose(1));
    }
}
