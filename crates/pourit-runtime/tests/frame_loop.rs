//! The frame loop against hand-computed schedules: every-frame replay (every image processed,
//! the watchdog on the inputs' clock), the latest-frame slot (a newer image replaces a waiting
//! one, inputs that arrive behind a waiting image are used after it), and a live run with a slow
//! perceiver replayed from the events it recorded: the same commands, HOLDs included.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pourit_core::cam::{Cam, CamGeometry, CamOutput};
use pourit_core::camera::Intrinsics;
use pourit_core::config::{StageParams, ValidParams};
use pourit_core::control::{Command, CommandMode, HoldReason};
use pourit_core::feedback::InvalidReason;
use pourit_core::frames::Calibration;
use pourit_core::nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use pourit_core::pipeline::Stopwatch;
use pourit_core::preprocess::RgbView;
use pourit_model::{Inference, ModelError};
use pourit_runtime::clock::Monotonic;
use pourit_runtime::frame_loop::{Arrival, FrameDone, FrameLoop, InputCopy, LoopConfig, Schedule, Sink, SinkError, WatchdogTiming};
use pourit_runtime::processor::{FrameProcessor, Perceiver};
use pourit_runtime::session_feed::SessionFeed;
use pourit_session::inputs::{ImageMsg, Input};
use pourit_session::outputs::{self, OutputOptions};
use pourit_session::proto::LoopEvent;
use pourit_session::reader::SessionReader;
use pourit_session::topics::Topic;
use pourit_session::writer::{OutMessage, SessionWriter};

const MS: u64 = 1_000_000;

/// A perceiver that sees no liquid, after `delay`.
struct NoLiquid {
    delay: Duration,
}

impl Perceiver for NoLiquid {
    fn perceive(&mut self, rgb: &RgbView<'_>, _: &Calibration, _: Option<&Isometry3<f64>>, _: &dyn Stopwatch) -> Result<Inference, ModelError> {
        std::thread::sleep(self.delay);
        let cam = Cam::new(4, 4, vec![0.0; 16]).map_err(|e| ModelError::Inference { path: "no-liquid".into(), source: pourit_model::InferenceError::Cam(e) })?;
        Ok(Inference { output: CamOutput { cam, logit: -3.0, geometry: CamGeometry::full(rgb.width, rgb.height) }, preprocess_ns: 0, inference_ns: 0 })
    }
}

fn calibration() -> Calibration {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0));
    Calibration { intrinsics: Intrinsics::new(100.0, 100.0, 15.5, 11.5, 32, 24).unwrap(), base_from_camera: Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::from_rotation_matrix(&r)) }
}

fn png() -> Vec<u8> {
    outputs::png(32, 24, &vec![90u8; 32 * 24 * 3], image::ExtendedColorType::Rgb8).unwrap()
}

fn image(stamp_ns: u64, png: &[u8]) -> Arrival {
    let msg = ImageMsg { raw: None, stamp_ns, format: "png".into(), data: png.to_vec() };
    let data = outputs::compressed_image(stamp_ns, "png", png.to_vec());
    let copy = InputCopy { message: OutMessage { topic: Topic::Image, log_time: stamp_ns, data: pourit_session::writer::encode(&data).unwrap() }, schema: None };
    Arrival { input: Input::Image(msg), copy: Some(copy) }
}

fn pose(stamp_ns: u64) -> Arrival {
    let camera_from_source = Isometry3::translation(0.0, 0.0, 0.5);
    let tf = outputs::frame_transform(stamp_ns, "camera", "source", &camera_from_source);
    let copy = InputCopy { message: OutMessage { topic: Topic::SourcePose, log_time: stamp_ns, data: pourit_session::writer::encode(&tf).unwrap() }, schema: None };
    Arrival { input: Input::SourcePose { stamp_ns, camera_from_source }, copy: Some(copy) }
}

/// What reached the sink, in order.
#[derive(Debug, Clone, PartialEq)]
enum Seen {
    Input(Topic, u64),
    Event(LoopEvent),
    /// A frame's command (and its feedback's invalid reason).
    Frame(Command, Option<InvalidReason>),
    Hold(Command),
}

#[derive(Default)]
struct Capture {
    seen: Vec<Seen>,
    /// Everything as a recorder would write it: (topic, log time, bytes).
    records: Vec<(Topic, u64, Vec<u8>)>,
}

#[derive(Clone, Default)]
struct TestSink(Arc<Mutex<Capture>>);

impl TestSink {
    fn take(&self) -> Capture {
        std::mem::take(&mut *self.0.lock().unwrap())
    }
}

impl Sink for TestSink {
    fn input(&mut self, c: &InputCopy) -> Result<(), SinkError> {
        let mut g = self.0.lock().unwrap();
        g.seen.push(Seen::Input(c.message.topic, c.message.log_time));
        g.records.push((c.message.topic, c.message.log_time, c.message.data.clone()));
        Ok(())
    }

    fn loop_event(&mut self, e: &LoopEvent) -> Result<(), SinkError> {
        let mut g = self.0.lock().unwrap();
        g.seen.push(Seen::Event(e.clone()));
        g.records.push((Topic::Loop, 0, prost::Message::encode_to_vec(e)));
        Ok(())
    }

    fn frame(&mut self, f: FrameDone) -> Result<(), SinkError> {
        let mut g = self.0.lock().unwrap();
        g.seen.push(Seen::Frame(f.processed.output.command, f.processed.output.feedback.invalid_reason));
        for m in &f.processed.messages {
            g.records.push((m.topic, m.log_time, m.data.clone()));
        }
        Ok(())
    }

    fn hold(&mut self, c: &Command, m: &OutMessage) -> Result<(), SinkError> {
        let mut g = self.0.lock().unwrap();
        g.seen.push(Seen::Hold(*c));
        g.records.push((m.topic, m.log_time, m.data.clone()));
        Ok(())
    }

    fn issue(&mut self, _: &str, _: &dyn std::fmt::Display) {}
}

fn config(schedule: Schedule, jobs: usize) -> LoopConfig {
    LoopConfig { schedule, jobs, watchdog: WatchdogTiming::from_ms(10, 50, 200, 200), accept_input_calibration: true, intake_capacity: 1024 }
}

fn start(schedule: Schedule, jobs: usize, delay: Duration, clock: Monotonic) -> FrameLoop {
    // every frame a classifier negative, NO_LIQUID (the onset stage, which relaxes the gate while
    // the source is tilted, is pourit-core's to test)
    let params = StageParams { onset: pourit_core::onset::OnsetParams { enabled: false, ..Default::default() }, ..StageParams::default() };
    let processor = FrameProcessor::new(ValidParams::new(params).unwrap(), Some(calibration()), OutputOptions::live());
    let perceivers: Vec<Option<Box<dyn Perceiver>>> = (0..jobs).map(|_| Some(Box::new(NoLiquid { delay }) as Box<dyn Perceiver>)).collect();
    FrameLoop::start(config(schedule, jobs), processor, perceivers, Arc::new(clock)).unwrap()
}

fn commands(seen: &[Seen]) -> Vec<Command> {
    seen.iter()
        .filter_map(|s| match s {
            Seen::Frame(c, _) | Seen::Hold(c) => Some(*c),
            _ => None,
        })
        .collect()
}

#[test]
fn every_frame_processes_each_image_and_the_watchdog_ticks_on_the_inputs_clock() {
    let png = png();
    let mut l = start(Schedule::EveryFrame, 2, Duration::ZERO, Monotonic::start());
    let mut sink = TestSink::default();
    // 30 images 33 ms apart from t = 0, each with a pose 1 ms before it.
    for k in 0..30u64 {
        let t = k * 33 * MS;
        if k > 0 {
            l.arrive(t - MS, pose(t - MS), &mut sink).unwrap();
        }
        l.arrive(t, image(t, &png), &mut sink).unwrap();
    }
    l.finish(&mut sink).unwrap();
    let stats = l.stop().unwrap();
    let seen = sink.take().seen;
    let frames: Vec<&Seen> = seen.iter().filter(|s| matches!(s, Seen::Frame(..))).collect();
    assert_eq!(frames.len(), 30);
    assert_eq!(stats.processed, 30);
    assert!(stats.skipped.is_empty(), "{:?}", stats.skipped);
    // The first frame has no pose; the others pair with theirs and see no liquid.
    assert!(matches!(frames[0], Seen::Frame(c, Some(InvalidReason::NoSourcePose)) if c.mode == CommandMode::Hold));
    assert!(frames[1..].iter().all(|f| matches!(f, Seen::Frame(_, Some(InvalidReason::NoLiquid)))));
    // Nothing is ever valid: the watchdog holds NO_FEEDBACK every 50 ms of the inputs' clock,
    // from the first input (0 ms) to the last (957 ms).
    let holds: Vec<Command> = seen.iter().filter_map(|s| if let Seen::Hold(c) = s { Some(*c) } else { None }).collect();
    assert_eq!(holds.iter().map(|c| c.stamp_ns).collect::<Vec<_>>(), (0..20u64).map(|k| k * 50 * MS).collect::<Vec<_>>());
    assert!(holds.iter().all(|c| c.hold_reason == Some(HoldReason::NoFeedback)));
    assert_eq!(stats.watchdog_holds.get("no_feedback"), Some(&20));
    // In the inputs' order: the HOLD at 0 ms before the first image (a tick and an input at the
    // same time: the tick first), the one at 50 ms after the frame at 33 ms.
    let pos = |pred: &dyn Fn(&Seen) -> bool| seen.iter().position(pred).unwrap();
    assert!(pos(&|s| matches!(s, Seen::Hold(c) if c.stamp_ns == 0)) < pos(&|s| matches!(s, Seen::Frame(c, _) if c.stamp_ns == 0)));
    assert!(pos(&|s| matches!(s, Seen::Frame(c, _) if c.stamp_ns == 33 * MS)) < pos(&|s| matches!(s, Seen::Hold(c) if c.stamp_ns == 50 * MS)));
    // No loop events without a live schedule.
    assert!(!seen.iter().any(|s| matches!(s, Seen::Event(_))));
}

#[test]
fn a_newer_image_replaces_a_waiting_one_and_inputs_behind_it_wait() {
    let png = png();
    let mut l = start(Schedule::Recorded, 1, Duration::ZERO, Monotonic::start());
    let mut sink = TestSink::default();
    // Image A goes to the worker; B waits; a pose arrives behind B; C replaces B.
    l.arrive(0, image(100 * MS, &png), &mut sink).unwrap();
    l.dispatch(MS, Some(100 * MS), &mut sink).unwrap();
    l.arrive(10 * MS, image(133 * MS, &png), &mut sink).unwrap();
    l.arrive(20 * MS, pose(140 * MS), &mut sink).unwrap();
    l.arrive(30 * MS, image(166 * MS, &png), &mut sink).unwrap();
    l.perceived(40 * MS, 0, &mut sink).unwrap();
    l.dispatch(41 * MS, Some(166 * MS), &mut sink).unwrap();
    l.perceived(60 * MS, 1, &mut sink).unwrap();
    l.finish(&mut sink).unwrap();
    let stats = l.stop().unwrap();
    assert_eq!(stats.dropped(), 1);
    assert_eq!((stats.images, stats.processed), (3, 2));
    let seen = sink.take().seen;
    let frames: Vec<(u64, Option<InvalidReason>)> = seen.iter().filter_map(|s| if let Seen::Frame(c, r) = s { Some((c.stamp_ns, *r)) } else { None }).collect();
    // A had no pose; C pairs with the pose that arrived before it (26 ms apart).
    assert_eq!(frames, vec![(100 * MS, Some(InvalidReason::NoSourcePose)), (166 * MS, Some(InvalidReason::NoLiquid))]);
    // The loop re-emits the events it was given, numbered in order.
    let events: Vec<u64> = seen.iter().filter_map(|s| if let Seen::Event(e) = s { Some(e.index) } else { None }).collect();
    assert_eq!(events, (0..events.len() as u64).collect::<Vec<_>>());
    assert_eq!(events.len(), 4 + 2 + 2, "4 arrivals, 2 dispatches, 2 perceived");
}

/// Writes what a live loop's sink saw as a recording (the daemon's recorder writes the same),
/// then reads it back in file order.
fn as_recording(records: &[(Topic, u64, Vec<u8>)]) -> Vec<u8> {
    let mut w = SessionWriter::new(std::io::Cursor::new(Vec::new())).unwrap();
    for (topic, log_time, data) in records {
        w.write(&OutMessage { topic: *topic, log_time: *log_time, data: data.clone() }).unwrap();
    }
    w.finish().unwrap().into_inner()
}

#[test]
fn a_live_run_replays_from_its_events_to_the_same_commands() {
    let png = png();
    // Live: one worker that takes 45 ms per frame, images at 30 Hz: about every other image is
    // dropped, and a 400 ms camera gap leaves the watchdog holding.
    let clock = Monotonic::start();
    let mut live = start(Schedule::Live, 1, Duration::from_millis(45), clock);
    let intake = live.intake();
    let stop = Arc::new(AtomicBool::new(false));
    let sink = TestSink::default();
    let runner = {
        let (stop, mut sink) = (stop.clone(), sink.clone());
        std::thread::spawn(move || {
            live.run_live(&clock, &stop, &mut sink).unwrap();
            live.stop().unwrap()
        })
    };
    for k in 0..30u64 {
        if (12..24).contains(&k) {
            std::thread::sleep(Duration::from_millis(33));
            continue;
        }
        let t = 1_000 * MS + k * 33 * MS;
        assert!(intake.send(pose(t - MS)));
        assert!(intake.send(image(t, &png)));
        std::thread::sleep(Duration::from_millis(33));
    }
    std::thread::sleep(Duration::from_millis(300));
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let live_stats = runner.join().unwrap();
    let captured = sink.take();
    let live_commands = commands(&captured.seen);
    assert!(live_stats.dropped() >= 3, "the slow worker dropped frames: {:?}", live_stats.skipped);
    assert!(live_stats.watchdog_holds.values().sum::<u64>() >= 10, "{:?}", live_stats.watchdog_holds);

    // Replay the recording with a fast perceiver and two workers: the decisions come from the
    // events, not from this machine's timing.
    let bytes = as_recording(&captured.records);
    let mut replay = start(Schedule::Recorded, 2, Duration::ZERO, Monotonic::start());
    let mut out = TestSink::default();
    let mut feed = SessionFeed::new(Schedule::Recorded, Default::default());
    for msg in SessionReader::new(bytes.as_slice()).in_file_order() {
        feed.message(&msg, &mut replay, &mut out).unwrap();
    }
    replay.finish(&mut out).unwrap();
    let replay_stats = replay.stop().unwrap();
    let replayed = out.take();
    assert_eq!(replay_stats.issues.get("replay_divergence"), None, "{:?}", replay_stats.issues);
    assert_eq!(commands(&replayed.seen), live_commands);
    assert_eq!(replayed.seen, captured.seen, "inputs, events and commands in the same order");
    assert_eq!((replay_stats.processed, replay_stats.dropped()), (live_stats.processed, live_stats.dropped()));
    assert_eq!(replay_stats.watchdog_holds, live_stats.watchdog_holds);

    // Every frame instead: nothing dropped, more frames, other commands.
    let mut every = start(Schedule::EveryFrame, 2, Duration::ZERO, Monotonic::start());
    let mut feed = SessionFeed::new(Schedule::EveryFrame, Default::default());
    let mut out = TestSink::default();
    for msg in SessionReader::new(bytes.as_slice()) {
        feed.message(&msg, &mut every, &mut out).unwrap();
    }
    every.finish(&mut out).unwrap();
    let s = every.stop().unwrap();
    assert_eq!((s.processed, s.dropped()), (18, 0));
}
