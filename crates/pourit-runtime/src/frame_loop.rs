//! The frame loop: the one loop around the frame processor that the daemon and replay both run.
//! It owns what happens between frames: the latest-frame slot and the workers (which image is
//! perceived, on which thread, and in which order frames are finished), the watchdog, and the
//! run statistics. Time comes in as values, from the driver: the daemon's monotonic clock, a
//! session's log times, or a recording's own loop clock. Outputs go to a [`Sink`] (a Zenoh
//! publisher, an MCAP writer, JSON lines, the live view), in one total order.
//!
//! Three steps per event, each in order:
//!
//! 1. *intake*, as the event comes: poses and calibration into the processor, an image into the
//!    slot (a newer one replaces a waiting one: `dropped`), an image out of the slot to a free
//!    worker ([`FrameProcessor::admit`]: pairing by capture time);
//! 2. *logic*, in event order: the watchdog learns of images and frames, frames are finished in
//!    admission order ([`FrameProcessor::finish`]: pipeline, controller), the watchdog's ticks;
//! 3. *output*, in the same order: input copies, loop events, frames (with the pictures the
//!    workers rendered) and the watchdog's HOLDs go to the sink.
//!
//! What is not deterministic in a live run (when each input arrived, when a worker was free,
//! when the watchdog's timer fired) is decided by the [`Schedule`], and every such decision is a
//! [`LoopEvent`] the sink records. Replaying those events with [`Schedule::Recorded`] feeds the
//! same loop the same decisions, so a recording replays to the same commands, the watchdog's
//! HOLDs included (copper-rs records its clock for the same reason).

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;

use pourit_core::control::{Command, CommandMode};
use pourit_core::pipeline::Stopwatch;
use pourit_session::inputs::{ImageMsg, Input, InputIssue};
use pourit_session::outputs::command_message;
use pourit_session::proto::{GroundTruth, LoopEvent, LoopEventKind};
use pourit_session::topics::{SchemaDef, Topic};
use pourit_session::writer::OutMessage;
use pourit_session::SessionError;

use crate::processor::{FrameProcessor, FrameSkip, Perceived, Perceiver, Processed};
use crate::stats::{lock, LastLatency, RunStats, SharedStats};
use crate::watchdog::Watchdog;
use crate::workers::{Done, PictureRequest, Rendered, Work, Workers};

/// How the loop decides when a frame is perceived and when the watchdog ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Schedule {
    /// A live run ([`FrameLoop::run_live`]): an image goes to a worker when one is free (a newer
    /// image replaces one that waits), a frame is finished when its worker returns it, the
    /// watchdog ticks on the loop clock; each decision is a [`LoopEvent`] for the sink.
    Live,
    /// Every image is processed, as if perception took no time: each frame is finished before
    /// the next input, and the watchdog ticks every tick period of the inputs' own clock. What
    /// the daemon would do with a machine fast enough; the replay of a session without loop
    /// events.
    EveryFrame,
    /// A recording's loop events make the decisions ([`FrameLoop::dispatch`],
    /// [`FrameLoop::perceived`], [`FrameLoop::tick`]); the loop emits the events it replays, so
    /// a faithful replay's events equal the recording's.
    Recorded,
}

/// The watchdog's timing (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogTiming {
    /// How often the watchdog checks (live: the timer; every-frame replay: the tick grid).
    pub tick_ns: u64,
    /// HOLD period while no valid feedback is fresh.
    pub hold_period_ns: u64,
    /// Valid feedback older than this is stale (`control.feedback_timeout_ms` less one tick, so
    /// that the HOLD is out within the timeout).
    pub timeout_ns: u64,
    /// How long a HOLD may act (`control.command_lifetime_ms`): its deadline is its stamp plus this.
    pub command_lifetime_ns: u64,
}

impl WatchdogTiming {
    /// From the configuration's values (ms).
    pub fn from_ms(tick_ms: u64, hold_period_ms: u64, feedback_timeout_ms: u64, command_lifetime_ms: u64) -> Self {
        let tick_ns = tick_ms.max(1) * 1_000_000;
        Self {
            tick_ns,
            hold_period_ns: hold_period_ms.max(1) * 1_000_000,
            timeout_ns: (feedback_timeout_ms * 1_000_000).saturating_sub(tick_ns),
            command_lifetime_ns: command_lifetime_ms.saturating_mul(1_000_000),
        }
    }
}

/// The loop's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopConfig {
    pub schedule: Schedule,
    /// Frames perceived at once: live, an image waits in the slot while this many are.
    pub jobs: usize,
    pub watchdog: WatchdogTiming,
    /// Whether calibration and hand-eye inputs are used (`false`: counted, copied, not used).
    pub accept_input_calibration: bool,
    /// Inputs waiting in the live intake at most (more are dropped and counted).
    pub intake_capacity: usize,
}

/// An input as it reached the loop, with its bytes for the sinks that copy inputs.
#[derive(Debug, Clone)]
pub struct Arrival {
    pub input: Input,
    pub copy: Option<InputCopy>,
}

/// An input's bytes as received: its topic's message, and the schema when it is not the topic's
/// own (a `foxglove.RawImage` on `/camera/image`).
#[derive(Debug, Clone, PartialEq)]
pub struct InputCopy {
    pub message: OutMessage,
    pub schema: Option<SchemaDef>,
}

/// What reaches the loop's channel: live inputs and the workers' results.
pub enum LoopMsg {
    Arrival(Box<Arrival>),
    Done(Done),
}

impl From<Done> for LoopMsg {
    fn from(d: Done) -> Self {
        LoopMsg::Done(d)
    }
}

/// A finished frame for the sink.
#[derive(Debug)]
pub struct FrameDone {
    pub processed: Box<Processed>,
    /// What the sink's [`Sink::pictures`] asked the workers to render.
    pub rendered: Rendered,
    pub ground_truth: Option<GroundTruth>,
    /// Stopwatch time from the image's arrival at the loop to its hand-over to the sink.
    pub received_to_sink_ns: u64,
}

/// A sink's failure (a file that cannot be written): it stops the loop.
pub type SinkError = Box<dyn std::error::Error + Send + Sync>;

/// Where the loop's outputs go, in one total order. Every method but [`Sink::issue`] may fail,
/// which stops the run.
pub trait Sink {
    /// An input as it reached the loop (recorders, viewers and replay's output session copy it).
    fn input(&mut self, copy: &InputCopy) -> Result<(), SinkError>;
    /// A decision of the loop (live runs: the recorder writes it on `/pourit/loop`).
    fn loop_event(&mut self, event: &LoopEvent) -> Result<(), SinkError>;
    /// A processed frame.
    fn frame(&mut self, frame: FrameDone) -> Result<(), SinkError>;
    /// A HOLD of the watchdog (its command message).
    fn hold(&mut self, command: &Command, message: &OutMessage) -> Result<(), SinkError>;
    /// Something not used (an input issue, a frame not processed), already counted in the
    /// statistics: for logs.
    fn issue(&mut self, kind: &str, detail: &dyn std::fmt::Display);
    /// What the workers should render for each frame before it reaches [`Sink::frame`].
    fn pictures(&self) -> PictureRequest {
        PictureRequest::default()
    }
}

/// Why the loop stopped early.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error("{0}")]
    Sink(#[source] SinkError),
    #[error("rendering the pictures of the frame at {stamp_ns} ns: {source}")]
    Render { stamp_ns: u64, source: SessionError },
    #[error("the frame loop's workers stopped (one panicked)")]
    Workers,
    #[error("starting the frame loop's workers: {0}")]
    Start(#[source] std::io::Error),
}

/// Ticks synthesized over one gap of the inputs' clock at most ([`Schedule::EveryFrame`]); a
/// longer gap (a clock that jumps by years) skips ahead and is counted as `clock_jump`.
pub const MAX_GAP_TICKS: u64 = 100_000;

/// The sending side of the live intake: bounded by [`LoopConfig::intake_capacity`] (a full
/// intake drops and counts), never blocks the caller (Zenoh's receiving thread).
#[derive(Clone)]
pub struct Intake {
    tx: Sender<LoopMsg>,
    queued: Arc<AtomicUsize>,
    capacity: usize,
    stats: SharedStats,
}

impl Intake {
    /// Hands an input to the loop; `false` when the intake was full (counted as
    /// `input_queue_full`) or the loop is gone.
    pub fn send(&self, arrival: Arrival) -> bool {
        if self.queued.fetch_add(1, Ordering::SeqCst) >= self.capacity {
            self.queued.fetch_sub(1, Ordering::SeqCst);
            lock(&self.stats).issue("input_queue_full");
            return false;
        }
        self.tx.send(LoopMsg::Arrival(Box::new(arrival))).is_ok()
    }

    /// Counts an input that did not decode (by its kind).
    pub fn bad_input(&self, kind: &str) {
        lock(&self.stats).issue(kind);
    }
}

/// An image waiting in the slot for a free worker.
struct Waiting {
    image: ImageMsg,
    arrived_ns: u64,
    arrived_sw: u64,
}

/// A frame between admission and finishing.
struct InFlight {
    stamp_ns: u64,
    arrived_sw: u64,
    dispatched_ns: u64,
    arrived_ns: u64,
    result: Option<Result<Perceived, FrameSkip>>,
}

/// The logic step's queue.
enum Step {
    /// The watchdog learns of an image.
    Image { stamp_ns: u64, at_ns: u64 },
    /// Finish the frame of this number (waits for its worker).
    Finish(u64),
    /// The watchdog checks at this time.
    Tick(u64),
    /// Straight to the output queue.
    Out(Out),
}

/// The output step's queue.
enum Out {
    Copy(InputCopy),
    Event(LoopEvent),
    Hold(Command),
    /// A finished frame: here, or with a worker as render job `render`.
    Frame(Box<Finished>),
}

/// A finished frame on its way to the sink.
struct Finished {
    /// `None` while it is with a worker for rendering.
    processed: Option<Box<Processed>>,
    render: Option<u64>,
    ground_truth: Option<GroundTruth>,
    arrived_sw: u64,
    latency: LastLatency,
}

/// The loop.
pub struct FrameLoop {
    cfg: LoopConfig,
    processor: FrameProcessor,
    watchdog: Watchdog,
    workers: Workers,
    tx: Sender<LoopMsg>,
    rx: Receiver<LoopMsg>,
    queued: Arc<AtomicUsize>,
    stats: SharedStats,
    stopwatch: Arc<dyn Stopwatch + Send + Sync>,
    waiting: Option<Waiting>,
    /// Non-image inputs that arrived while an image waits: they are used after it is admitted
    /// (or dropped), so it pairs with what had arrived before it.
    behind: Vec<Input>,
    next_frame: u64,
    /// Frames admitted and not yet perceived (as the schedule sees it).
    busy: usize,
    perceived: BTreeSet<u64>,
    next_finish: u64,
    frames: BTreeMap<u64, InFlight>,
    steps: VecDeque<Step>,
    out: VecDeque<Out>,
    rendered: BTreeMap<u64, (Box<Processed>, Result<Rendered, SessionError>)>,
    next_render: u64,
    /// Jobs with the workers.
    at_workers: usize,
    event_index: u64,
    /// The latest loop-clock time seen.
    clock_ns: u64,
    /// [`Schedule::EveryFrame`]: the next tick of the synthesized grid.
    next_tick_ns: Option<u64>,
}

impl FrameLoop {
    /// Starts the loop and its workers: one per perceiver (`None`: a worker without a model, for
    /// oracle masks). `stopwatch` times the steps (statistics only, never outputs).
    pub fn start(cfg: LoopConfig, processor: FrameProcessor, perceivers: Vec<Option<Box<dyn Perceiver>>>, stopwatch: Arc<dyn Stopwatch + Send + Sync>) -> Result<Self, LoopError> {
        let (tx, rx) = channel();
        let mut perceivers = perceivers;
        if perceivers.is_empty() {
            perceivers.push(None);
        }
        let workers = Workers::start(perceivers, stopwatch.clone(), tx.clone()).map_err(LoopError::Start)?;
        let w = cfg.watchdog;
        Ok(Self {
            cfg: LoopConfig { jobs: cfg.jobs.max(1), ..cfg },
            processor,
            watchdog: Watchdog::new(w.timeout_ns, w.hold_period_ns, w.command_lifetime_ns),
            workers,
            tx,
            rx,
            queued: Arc::new(AtomicUsize::new(0)),
            stats: SharedStats::default(),
            stopwatch,
            waiting: None,
            behind: Vec::new(),
            next_frame: 0,
            busy: 0,
            perceived: BTreeSet::new(),
            next_finish: 0,
            frames: BTreeMap::new(),
            steps: VecDeque::new(),
            out: VecDeque::new(),
            rendered: BTreeMap::new(),
            next_render: 0,
            at_workers: 0,
            event_index: 0,
            clock_ns: 0,
            next_tick_ns: None,
        })
    }

    /// The run's statistics (shared: the daemon's status reads them while the loop runs).
    pub fn stats(&self) -> SharedStats {
        self.stats.clone()
    }

    /// A copy of the statistics now.
    pub fn snapshot(&self) -> RunStats {
        lock(&self.stats).clone()
    }

    pub fn config(&self) -> &LoopConfig {
        &self.cfg
    }

    /// The sending side for live inputs ([`Self::run_live`]).
    pub fn intake(&self) -> Intake {
        Intake { tx: self.tx.clone(), queued: self.queued.clone(), capacity: self.cfg.intake_capacity.max(1), stats: self.stats.clone() }
    }

    /// Runs a live loop until `stop` is set: inputs from the [`Intake`] and results from the
    /// workers as they come, the watchdog's timer on `clock` (the daemon's monotonic clock, or a
    /// simulated one: then the timer follows the simulated time, polled at least every tick period
    /// of wall time).
    pub fn run_live(&mut self, clock: &dyn Stopwatch, stop: &AtomicBool, sink: &mut dyn Sink) -> Result<(), LoopError> {
        let tick = self.cfg.watchdog.tick_ns;
        let mut next_tick = clock.now_ns();
        while !stop.load(Ordering::SeqCst) {
            let now = clock.now_ns();
            // 0 is a clock that has not started (a simulated clock before its first time): no tick.
            if now >= next_tick && now > 0 {
                self.tick(now, sink)?;
                // A late tick is not made up in a burst.
                next_tick = if now - next_tick >= tick { now + tick } else { next_tick + tick };
            }
            let wait = std::time::Duration::from_nanos(if now == 0 { tick } else { next_tick.saturating_sub(clock.now_ns()).min(tick) });
            match self.rx.recv_timeout(wait) {
                Ok(LoopMsg::Arrival(a)) => {
                    self.queued.fetch_sub(1, Ordering::SeqCst);
                    self.arrive(clock.now_ns(), *a, sink)?;
                }
                Ok(LoopMsg::Done(d)) => self.done(clock.now_ns(), d, sink)?,
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        Ok(())
    }

    fn event(&mut self, kind: LoopEventKind, at_ns: u64, topic: &str, stamp_ns: u64, frame: u64) -> LoopEvent {
        // The index is given when the event is handed to the sink (`flush`), so that indices follow
        // the order the recording holds them in even where an event waits behind a frame.
        LoopEvent { index: 0, clock_ns: at_ns, kind: kind as i32, topic: topic.to_string(), stamp_ns, frame }
    }

    /// Whether this schedule emits loop events.
    fn records(&self) -> bool {
        self.cfg.schedule != Schedule::EveryFrame
    }

    fn issue(&mut self, kind: &str, detail: &dyn std::fmt::Display, sink: &mut dyn Sink) {
        lock(&self.stats).issue(kind);
        sink.issue(kind, detail);
    }

    fn skip(&mut self, skip: &FrameSkip, sink: &mut dyn Sink) {
        lock(&self.stats).skip(skip.kind());
        sink.issue(skip.kind(), skip);
    }

    /// A replayed recording does not match what the loop decides (counted as
    /// `replay_divergence`).
    pub fn divergence(&mut self, what: &str, sink: &mut dyn Sink) {
        self.issue("replay_divergence", &format!("the recording's loop events do not match this replay: {what}"), sink);
    }

    /// A recording's loop events jump from index `expected` to `got` (its recorder lost some):
    /// counted as `recording_gap`.
    pub fn recording_gap(&mut self, expected: u64, got: u64, sink: &mut dyn Sink) {
        self.issue("recording_gap", &format!("loop events {expected}..{got} are missing from the recording; what follows may replay differently"), sink);
    }

    /// An input message that did not decode (counted by its kind).
    pub fn bad_input(&mut self, issue: &InputIssue, sink: &mut dyn Sink) {
        self.issue(issue.kind(), issue, sink);
    }

    /// [`Schedule::EveryFrame`]: the ticks of the grid due at or before `at_ns`, then the clock.
    fn advance(&mut self, at_ns: u64, sink: &mut dyn Sink) {
        if self.cfg.schedule == Schedule::EveryFrame {
            let tick = self.cfg.watchdog.tick_ns;
            let mut t = *self.next_tick_ns.get_or_insert(at_ns);
            if at_ns >= t && (at_ns - t) / tick > MAX_GAP_TICKS {
                let skip_to = at_ns - MAX_GAP_TICKS * tick;
                self.issue("clock_jump", &format!("the inputs' clock jumps from {t} ns to {at_ns} ns; the watchdog's ticks resume at {skip_to} ns"), sink);
                t = skip_to;
            }
            while t <= at_ns {
                self.steps.push_back(Step::Tick(t));
                t += tick;
            }
            self.next_tick_ns = Some(t);
        }
        self.clock_ns = self.clock_ns.max(at_ns);
    }

    /// An input reached the loop at `at_ns` (loop clock).
    pub fn arrive(&mut self, at_ns: u64, arrival: Arrival, sink: &mut dyn Sink) -> Result<(), LoopError> {
        self.advance(at_ns, sink);
        let topic = arrival.input.topic();
        let image_stamp = match &arrival.input {
            Input::Image(i) => Some(i.stamp_ns),
            _ => None,
        };
        lock(&self.stats).arrival(topic.name(), at_ns, image_stamp);
        if self.records() {
            let e = self.event(LoopEventKind::Arrival, at_ns, topic.name(), arrival.input.stamp_ns().unwrap_or(0), 0);
            self.steps.push_back(Step::Out(Out::Event(e)));
        }
        if let Some(copy) = arrival.copy {
            self.steps.push_back(Step::Out(Out::Copy(copy)));
        }
        let arrived_sw = self.stopwatch.now_ns();
        match arrival.input {
            Input::Image(image) => {
                self.steps.push_back(Step::Image { stamp_ns: image.stamp_ns, at_ns });
                if self.cfg.schedule == Schedule::EveryFrame {
                    self.admit(at_ns, image, at_ns, arrived_sw, sink)?;
                } else {
                    let newer_ns = image.stamp_ns;
                    if let Some(old) = self.waiting.replace(Waiting { image, arrived_ns: at_ns, arrived_sw }) {
                        let skip = FrameSkip::Dropped { stamp_ns: old.image.stamp_ns, newer_ns };
                        self.skip(&skip, sink);
                        // What arrived before the newer image is used before it.
                        for input in std::mem::take(&mut self.behind) {
                            self.handle(input, sink);
                        }
                    }
                    if self.cfg.schedule == Schedule::Live && self.busy < self.cfg.jobs {
                        self.dispatch_waiting(at_ns, None, sink)?;
                    }
                }
            }
            other if self.waiting.is_some() => self.behind.push(other),
            other => self.handle(other, sink),
        }
        self.settle(sink)
    }

    /// A non-image input into the processor.
    fn handle(&mut self, input: Input, sink: &mut dyn Sink) {
        if matches!(input, Input::Calibration(_) | Input::HandEye { .. }) && !self.cfg.accept_input_calibration {
            let issue = InputIssue::NetworkCalibrationIgnored { topic: input.topic() };
            self.issue(issue.kind(), &issue, sink);
            return;
        }
        if let Err(issue) = self.processor.handle(input) {
            self.issue(issue.kind(), &issue, sink);
        }
    }

    /// The waiting image goes to a worker ([`Schedule::Recorded`]: as the recording says;
    /// `stamp_ns`: the recorded image's stamp, checked).
    pub fn dispatch(&mut self, at_ns: u64, stamp_ns: Option<u64>, sink: &mut dyn Sink) -> Result<(), LoopError> {
        self.advance(at_ns, sink);
        self.dispatch_waiting(at_ns, stamp_ns, sink)?;
        self.settle(sink)
    }

    fn dispatch_waiting(&mut self, at_ns: u64, stamp_ns: Option<u64>, sink: &mut dyn Sink) -> Result<(), LoopError> {
        let Some(w) = self.waiting.take() else {
            self.divergence(&format!("a dispatch at {at_ns} ns with no image waiting"), sink);
            return Ok(());
        };
        if stamp_ns.is_some_and(|s| s != w.image.stamp_ns) {
            self.divergence(&format!("the dispatched image is at {} ns, the recording's at {} ns", w.image.stamp_ns, stamp_ns.unwrap_or(0)), sink);
        }
        if self.records() {
            let e = self.event(LoopEventKind::Dispatch, at_ns, Topic::Image.name(), w.image.stamp_ns, self.next_frame);
            self.steps.push_back(Step::Out(Out::Event(e)));
        }
        self.admit(at_ns, w.image, w.arrived_ns, w.arrived_sw, sink)?;
        for input in std::mem::take(&mut self.behind) {
            self.handle(input, sink);
        }
        Ok(())
    }

    fn admit(&mut self, at_ns: u64, image: ImageMsg, arrived_ns: u64, arrived_sw: u64, sink: &mut dyn Sink) -> Result<(), LoopError> {
        let stamp_ns = image.stamp_ns;
        match self.processor.admit(image) {
            Err(skip) => self.skip(&skip, sink),
            Ok(admitted) => {
                let frame = self.next_frame;
                self.next_frame += 1;
                self.busy += 1;
                self.frames.insert(frame, InFlight { stamp_ns, arrived_sw, dispatched_ns: at_ns, arrived_ns, result: None });
                if !self.workers.send(Work::Perceive { frame, admitted: Box::new(admitted) }) {
                    return Err(LoopError::Workers);
                }
                self.at_workers += 1;
                if self.cfg.schedule == Schedule::EveryFrame {
                    self.mark_perceived(at_ns, frame, sink)?;
                }
            }
        }
        Ok(())
    }

    /// A frame counts as perceived: it is finished once every earlier frame is; a waiting image
    /// then goes to the freed worker (live).
    fn mark_perceived(&mut self, at_ns: u64, frame: u64, sink: &mut dyn Sink) -> Result<(), LoopError> {
        if frame < self.next_finish || !self.frames.contains_key(&frame) || !self.perceived.insert(frame) {
            self.divergence(&format!("frame {frame} perceived at {at_ns} ns was never dispatched"), sink);
            return Ok(());
        }
        self.busy = self.busy.saturating_sub(1);
        while self.perceived.remove(&self.next_finish) {
            self.steps.push_back(Step::Finish(self.next_finish));
            self.next_finish += 1;
        }
        if self.cfg.schedule == Schedule::Live && self.waiting.is_some() && self.busy < self.cfg.jobs {
            self.dispatch_waiting(at_ns, None, sink)?;
        }
        Ok(())
    }

    /// [`Schedule::Recorded`]: the recording says frame number `frame` came back from its worker.
    pub fn perceived(&mut self, at_ns: u64, frame: u64, sink: &mut dyn Sink) -> Result<(), LoopError> {
        self.advance(at_ns, sink);
        let e = self.event(LoopEventKind::Perceived, at_ns, "", self.frames.get(&frame).map_or(0, |f| f.stamp_ns), frame);
        self.steps.push_back(Step::Out(Out::Event(e)));
        self.mark_perceived(at_ns, frame, sink)?;
        self.settle(sink)
    }

    /// The watchdog checks at `at_ns` (live: its timer; [`Schedule::Recorded`]: a recorded tick,
    /// which held then and must hold now).
    pub fn tick(&mut self, at_ns: u64, sink: &mut dyn Sink) -> Result<(), LoopError> {
        self.clock_ns = self.clock_ns.max(at_ns);
        self.steps.push_back(Step::Tick(at_ns));
        self.settle(sink)
    }

    /// A worker's result, received at `at_ns` (live).
    fn done(&mut self, at_ns: u64, done: Done, sink: &mut dyn Sink) -> Result<(), LoopError> {
        self.take(at_ns, done, sink)?;
        self.settle(sink)
    }

    /// Stores a worker's result; live, a perceived frame is a decision (an event).
    fn take(&mut self, at_ns: u64, done: Done, sink: &mut dyn Sink) -> Result<(), LoopError> {
        self.at_workers = self.at_workers.saturating_sub(1);
        match done {
            Done::Perceived { frame, result } => {
                let Some(f) = self.frames.get_mut(&frame) else { return Ok(()) };
                f.result = Some(*result);
                let stamp_ns = f.stamp_ns;
                if self.cfg.schedule == Schedule::Live {
                    let e = self.event(LoopEventKind::Perceived, at_ns, "", stamp_ns, frame);
                    self.steps.push_back(Step::Out(Out::Event(e)));
                    self.mark_perceived(at_ns, frame, sink)?;
                }
            }
            Done::Rendered { out, processed, rendered } => {
                self.rendered.insert(out, (processed, *rendered));
            }
        }
        Ok(())
    }

    /// Takes a worker's result from the channel (not live: a live loop's channel is read by
    /// [`Self::run_live`]); `block`: waits for one. `false` when there was none.
    fn pump(&mut self, block: bool, sink: &mut dyn Sink) -> Result<bool, LoopError> {
        if self.cfg.schedule == Schedule::Live {
            return Ok(false);
        }
        let msg = if block {
            self.rx.recv().map_err(|_| LoopError::Workers)?
        } else {
            match self.rx.try_recv() {
                Ok(m) => m,
                Err(_) => return Ok(false),
            }
        };
        match msg {
            LoopMsg::Done(d) => self.take(self.clock_ns, d, sink)?,
            // Only a live loop hands out an intake.
            LoopMsg::Arrival(_) => {
                self.queued.fetch_sub(1, Ordering::SeqCst);
                self.issue("input_queue_full", &"an input came through an intake of a loop that is not live", sink);
            }
        }
        Ok(true)
    }

    /// Runs the logic and output steps as far as they go without waiting; then, while more work
    /// is with the workers than the bound allows, waits for it. A live loop never waits: its
    /// frames reach the logic step only once perceived.
    fn settle(&mut self, sink: &mut dyn Sink) -> Result<(), LoopError> {
        self.run_steps(false, sink)?;
        let bound = 2 * self.workers.len().max(self.cfg.jobs);
        while self.cfg.schedule != Schedule::Live && self.at_workers >= bound {
            self.pump(true, sink)?;
            self.run_steps(false, sink)?;
        }
        Ok(())
    }

    /// Everything still queued, waiting for the workers as needed: the end of a replay. (Frames
    /// a recording dispatched but never saw perceived stay unfinished, as they did live.)
    pub fn finish(&mut self, sink: &mut dyn Sink) -> Result<(), LoopError> {
        self.run_steps(true, sink)
    }

    /// Stops the workers; returns the statistics.
    pub fn stop(mut self) -> Result<RunStats, LoopError> {
        let ok = self.workers.stop();
        let stats = self.snapshot();
        if ok {
            Ok(stats)
        } else {
            Err(LoopError::Workers)
        }
    }

    fn finish_ready(&self, k: u64) -> bool {
        self.frames.get(&k).is_none_or(|f| f.result.is_some())
    }

    fn render_ready(&self, id: u64) -> bool {
        self.rendered.contains_key(&id)
    }

    fn run_steps(&mut self, block: bool, sink: &mut dyn Sink) -> Result<(), LoopError> {
        loop {
            while self.pump(false, sink)? {}
            while let Some(step) = self.steps.front() {
                if let Step::Finish(k) = step {
                    if !self.finish_ready(*k) {
                        break;
                    }
                }
                let Some(step) = self.steps.pop_front() else { break };
                self.logic(step, sink)?;
            }
            self.flush(sink)?;
            let waiting = matches!(self.steps.front(), Some(Step::Finish(k)) if !self.finish_ready(*k)) || matches!(self.out.front(), Some(Out::Frame(f)) if f.render.is_some_and(|id| !self.render_ready(id)));
            if !block || !waiting || self.at_workers == 0 {
                return Ok(());
            }
            self.pump(true, sink)?;
        }
    }

    /// One logic step.
    fn logic(&mut self, step: Step, sink: &mut dyn Sink) -> Result<(), LoopError> {
        match step {
            Step::Image { stamp_ns, at_ns } => self.watchdog.image(stamp_ns, at_ns),
            Step::Out(o) => self.out.push_back(o),
            Step::Tick(at_ns) => match self.watchdog.poll(at_ns) {
                Some(c) => {
                    lock(&self.stats).watchdog_hold(&c);
                    if self.records() {
                        let e = self.event(LoopEventKind::Tick, at_ns, "", c.stamp_ns, 0);
                        self.out.push_back(Out::Event(e));
                    }
                    self.out.push_back(Out::Hold(c));
                }
                None if self.cfg.schedule == Schedule::Recorded => self.divergence(&format!("the recorded HOLD at {at_ns} ns is not due in this replay"), sink),
                None => {}
            },
            Step::Finish(k) => {
                let Some(InFlight { arrived_sw, dispatched_ns, arrived_ns, result: Some(result), .. }) = self.frames.remove(&k) else { return Ok(()) };
                match self.processor.finish(result, &*self.stopwatch) {
                    Err(skip) => self.skip(&skip, sink),
                    Ok(p) => {
                        let ground_truth = self.processor.ground_truth(p.output.stamp_ns).cloned();
                        lock(&self.stats).frame(&p, ground_truth.as_ref(), self.clock_ns);
                        let c = &p.output.command;
                        self.watchdog.frame(p.output.stamp_ns, p.output.feedback.valid && c.mode == CommandMode::Track);
                        let t = p.timings;
                        let latency = LastLatency {
                            slot_wait_ns: dispatched_ns.saturating_sub(arrived_ns),
                            decode_ns: t.decode_ns,
                            preprocess_ns: t.preprocess_ns,
                            inference_ns: t.inference_ns,
                            pipeline_ns: t.pipeline.total_ns(),
                            encode_ns: t.encode_ns,
                            ..LastLatency::default()
                        };
                        let request = sink.pictures();
                        let processed = Box::new(p);
                        let mut finished = Finished { processed: None, render: None, ground_truth, arrived_sw, latency };
                        if request.pictures || request.overlay {
                            // The frame travels with its render job and comes back with it.
                            let id = self.next_render;
                            self.next_render += 1;
                            if !self.workers.send(Work::Render { out: id, processed, request }) {
                                return Err(LoopError::Workers);
                            }
                            self.at_workers += 1;
                            finished.render = Some(id);
                        } else {
                            finished.processed = Some(processed);
                        }
                        self.out.push_back(Out::Frame(Box::new(finished)));
                    }
                }
            }
        }
        Ok(())
    }

    /// The output steps whose data is ready, in order (up to a frame still being rendered).
    fn flush(&mut self, sink: &mut dyn Sink) -> Result<(), LoopError> {
        while let Some(front) = self.out.front() {
            if let Out::Frame(f) = front {
                if f.render.is_some_and(|id| !self.render_ready(id)) {
                    break;
                }
            }
            let Some(o) = self.out.pop_front() else { break };
            match o {
                Out::Copy(c) => sink.input(&c).map_err(LoopError::Sink)?,
                Out::Event(mut e) => {
                    e.index = self.event_index;
                    self.event_index += 1;
                    sink.loop_event(&e).map_err(LoopError::Sink)?
                }
                Out::Hold(c) => sink.hold(&c, &command_message(&c)).map_err(LoopError::Sink)?,
                Out::Frame(f) => {
                    let Finished { processed, render, ground_truth, arrived_sw, mut latency } = *f;
                    let (processed, rendered) = match (processed, render.and_then(|id| self.rendered.remove(&id))) {
                        (Some(p), _) => (p, Rendered::default()),
                        (None, Some((p, r))) => {
                            let r = r.map_err(|source| LoopError::Render { stamp_ns: p.output.stamp_ns, source })?;
                            (p, r)
                        }
                        (None, None) => continue,
                    };
                    let t0 = self.stopwatch.now_ns();
                    sink.frame(FrameDone { processed, rendered, ground_truth, received_to_sink_ns: t0.saturating_sub(arrived_sw) }).map_err(LoopError::Sink)?;
                    let t1 = self.stopwatch.now_ns();
                    latency.publish_ns = t1.saturating_sub(t0);
                    latency.received_to_published_ns = t1.saturating_sub(arrived_sw);
                    lock(&self.stats).last_latency = Some(latency);
                }
            }
        }
        Ok(())
    }
}
