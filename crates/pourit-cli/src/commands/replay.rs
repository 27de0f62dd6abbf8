//! `pourit-cli replay session.mcap`: a recorded session through the live code path (the
//! runtime's frame processor, as the daemon runs it), with the session's capture stamps as the
//! clock. Writes the
//! output MCAP (inputs + outputs), JSON lines of feedback and command, overlay pictures and a
//! summary. Output files are byte-identical across runs: stage timings go to the summary only.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Args;
use pourit_core::config::RobotConfig;
use pourit_core::pipeline::Stopwatch;
use pourit_runtime::clock::Monotonic;
use pourit_model::{CamModel, Inference, ModelError};
use pourit_runtime::processor::{perceive, Decoded, FrameProcessor, NoModel, Perceiver, Processed, Rejection};
use pourit_session::proto::GroundTruth;
use pourit_runtime::stats::{RunStats, Summary};
use pourit_session::inputs::Input;
use pourit_session::outputs::OutputOptions;
use pourit_session::reader::{decode_record, SessionReader};
use pourit_session::topics::SchemaDef;
use pourit_session::writer::{metadata, OutMessage, SessionWriter};
use serde_json::json;

use crate::commands::infer::ModelArgs;
use crate::files::{self, InputError};

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The session to replay (MCAP, session format v1).
    pub session: PathBuf,
    /// robot.toml (default: the config recorded in the session, else built-in defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Output session: the inputs plus mask, CAM, overlay, scene, feedback and command.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// JSON lines: one {stamp_ns, feedback, command, pairing} per processed frame.
    #[arg(long)]
    pub jsonl: Option<PathBuf>,
    /// Folder for overlay pictures (NNNNNN.png per processed frame).
    #[arg(long)]
    pub overlays: Option<PathBuf>,
    /// Summary as JSON (timings included: not byte-stable).
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// Leave the mask and CAM pictures out of the output session.
    #[arg(long)]
    pub no_images: bool,
    /// Take each frame's liquid mask from the session's /camera/mask (an oracle's) instead of
    /// running the model, as `pourit-daemon --oracle-mask` does.
    #[arg(long)]
    pub oracle_mask: bool,
    /// Frames inferred at once, each by its own copy of the model on its own thread (default 1).
    /// The outputs are written in session order and do not depend on it; each copy uses
    /// `--threads` intra-op threads, so jobs x threads should not exceed the cores.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub jobs: u16,
    /// Serve the replay live on ADDR (e.g. 127.0.0.1:8765) to the Foxglove app or Lichtblick
    /// (Foxglove WebSocket protocol): camera, overlay, 3D scene, tf, feedback, command, status,
    /// paced by --rate. It has NO AUTHENTICATION: an address other than loopback also needs
    /// --viewer-allow-remote. Output files are the same with or without it.
    #[arg(long, value_name = "ADDR")]
    pub viewer: Option<String>,
    /// Allow a --viewer address that other hosts can reach.
    #[arg(long, requires = "viewer")]
    pub viewer_allow_remote: bool,
    /// With --viewer: session time per wall-clock time (1 = as recorded, 0.5 = half speed, 0 = as
    /// fast as possible).
    #[arg(long, default_value_t = 1.0, requires = "viewer")]
    pub rate: f64,
    /// With --viewer: wait up to this many seconds for a viewer to connect before starting
    /// (0 = start at once).
    #[arg(long, default_value_t = 300.0, requires = "viewer")]
    pub viewer_wait_s: f64,
}

/// Warnings per kind printed before going quiet (all are counted in the summary).
const WARN_LIMIT: usize = 3;

fn config_source(args: &ReplayArgs, recorded: Option<&String>) -> Result<(Option<RobotConfig>, Option<String>, &'static str)> {
    if let Some(p) = &args.config {
        let cfg = files::read_config(p)?;
        return Ok((Some(cfg), Some(files::read_text(p)?), "--config"));
    }
    match recorded {
        Some(text) => {
            let cfg = pourit_runtime::config::parse(text).map_err(|e| InputError(format!("{}: the config recorded in the session (metadata pourit.config) is invalid: {e}", args.session.display())))?;
            Ok((Some(cfg), Some(text.clone()), "session metadata"))
        }
        None => Ok((None, None, "built-in defaults")),
    }
}

pub fn run(args: &ReplayArgs) -> Result<()> {
    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        // A second handler cannot be installed in one process; that only matters in tests.
        let _ = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst));
    }
    let clock = Monotonic::start();
    // The session streams: memory does not grow with its length. A first look at its start
    // gives the metadata pourit writes before the messages (format, config, input provenance).
    let open = || SessionReader::open(&args.session).map_err(|e| InputError(e.to_string()));
    let mut head = open()?;
    head.peek_start();
    if !head.has_pending() {
        let why = head.read_error.clone().unwrap_or_else(|| "it holds no messages".into());
        return Err(InputError(format!("{}: nothing to replay: {why}", args.session.display())).into());
    }
    let session = head;
    match session.session_format() {
        Some(v) if v == pourit_session::SESSION_FORMAT.to_string() => {}
        Some(v) => eprintln!("warning: {}: session format {v}, this pourit reads format {}", args.session.display(), pourit_session::SESSION_FORMAT),
        None => eprintln!("warning: {}: no pourit session_format metadata; reading it as format {}", args.session.display(), pourit_session::SESSION_FORMAT),
    }
    let recorded = session.metadata.get(metadata::CONFIG).and_then(|m| m.get("robot.toml")).cloned();
    let input_meta = session.metadata.get(metadata::POURIT).cloned();
    drop(session);
    let recorded = recorded.as_ref();
    let (config, config_text, config_from) = config_source(args, recorded)?;
    let params = config.as_ref().map(|c| c.stage_params()).unwrap_or_default();
    let fallback = match &config {
        Some(c) => Some(c.calibration().map_err(|e| InputError(format!("config calibration: {e}")))?),
        None => None,
    };
    let model_cfg = args.config.as_deref().zip(config.as_ref());
    // Pictures are encoded on the output thread (below), everything else in the processor.
    let images = !args.no_images;
    let options = OutputOptions::live();
    // The perceivers: none with oracle masks, else one model per job. With one job the model
    // runs on this thread; with more, each on a worker thread of its own.
    let (mut processor, model_meta, mut workers): (FrameProcessor<Box<dyn Perceiver>>, BTreeMap<String, String>, Vec<CamModel>) = if args.oracle_mask {
        let p = FrameProcessor::new(Box::new(NoModel) as Box<dyn Perceiver>, params, fallback, options).with_oracle_masks();
        (p, [("perception".to_string(), "oracle_mask".to_string())].into(), Vec::new())
    } else {
        let model = args.model.load(model_cfg)?;
        let mut meta: BTreeMap<String, String> = model.spec().metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        meta.insert("file".into(), model.path().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        if args.jobs > 1 {
            let mut models = vec![model];
            for _ in 1..args.jobs {
                models.push(args.model.load(model_cfg)?);
            }
            (FrameProcessor::new(Box::new(NoModel) as Box<dyn Perceiver>, params, fallback, options), meta, models)
        } else {
            (FrameProcessor::new(Box::new(model) as Box<dyn Perceiver>, params, fallback, options), meta, Vec::new())
        }
    };

    let writer = match &args.out {
        Some(p) => {
            let mut w = SessionWriter::create_session(p, "pourit-cli replay", &[("config_from", config_from.to_string())]).with_context(|| format!("{}: cannot create the output session", p.display()))?;
            if let Some(text) = &config_text {
                w.config_text(text)?;
            }
            w.metadata(metadata::MODEL, model_meta)?;
            if let Some(input) = &input_meta {
                w.metadata(metadata::INPUT, input.clone())?;
            }
            Some(w)
        }
        None => None,
    };
    let jsonl = match &args.jsonl {
        Some(p) => {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create folder", dir.display()))?;
            }
            Some(std::io::BufWriter::new(std::fs::File::create(p).with_context(|| format!("{}: cannot create", p.display()))?))
        }
        None => None,
    };
    if let Some(d) = &args.overlays {
        std::fs::create_dir_all(d).with_context(|| format!("{}: cannot create folder", d.display()))?;
    }
    let view = match &args.viewer {
        Some(addr) => {
            if !(args.viewer_wait_s.is_finite() && args.viewer_wait_s >= 0.0) {
                return Err(InputError(format!("--viewer-wait-s must be a finite number >= 0, got {}", args.viewer_wait_s)).into());
            }
            let section = config.as_ref().map(|c| c.viewer.clone()).unwrap_or_default();
            let req = crate::live_view::ViewRequest { addr, allow_remote: args.viewer_allow_remote, rate: args.rate, wait: std::time::Duration::from_secs_f64(args.viewer_wait_s), section: &section, session: args.session.display().to_string() };
            Some(crate::live_view::LiveView::start(req, interrupted.clone())?)
        }
        None => None,
    };
    let mut sink = Sink { writer, jsonl, overlays: args.overlays.clone(), images, frames: 0, view };

    let file = std::fs::File::open(&args.session).map_err(|e| InputError(format!("{}: cannot read: {e}", args.session.display())))?;
    let total_bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
    let read_bytes = Arc::new(AtomicU64::new(0));
    let mut session = SessionReader::new(std::io::BufReader::with_capacity(1 << 20, Counting { inner: file, n: read_bytes.clone() }));
    let terminal = std::io::stderr().is_terminal();
    let bar = progress_bar(terminal, total_bytes);
    let mut stats = RunStats::default();
    let mut warned: BTreeMap<String, usize> = BTreeMap::new();
    let mut warn = |kind: &str, text: &dyn std::fmt::Display| {
        let n = warned.entry(kind.to_string()).or_default();
        *n += 1;
        if *n <= WARN_LIMIT {
            let line = format!("warning: {text}{}", if *n == WARN_LIMIT { " (further ones of this kind are only counted)" } else { "" });
            match &bar {
                Some(b) => b.suspend(|| eprintln!("{line}")),
                None => eprintln!("{line}"),
            }
        }
    };
    let t_start = clock.now_ns();
    let mut was_interrupted = false;
    // Three stages: this thread reads, decodes and pairs (sequential state), the perceivers infer
    // (here, or on worker threads with --jobs), this thread runs the pipeline on the frames in
    // decode order, and the output thread encodes pictures and writes. Every output goes through
    // one queue in session order, so the bytes do not depend on timing or on --jobs.
    let (tx, rx) = std::sync::mpsc::sync_channel::<Job>(4);
    let output = std::thread::Builder::new()
        .name("replay-output".into())
        .spawn(move || -> Result<Sink> {
            for job in rx {
                sink.handle(job)?;
            }
            Ok(sink)
        })
        .context("starting the output thread")?;
    let pool = Pool::start(std::mem::take(&mut workers), clock)?;
    let mut order = Order::default();
    let mut messages = 0usize;
    let mut first_stamp: Option<u64> = None;
    let mut stopped = false;
    for msg in session.by_ref() {
        messages += 1;
        if interrupted.load(Ordering::SeqCst) {
            was_interrupted = true;
            break;
        }
        let input = match decode_record(&msg) {
            Ok(Some(i)) => i,
            Ok(None) => continue,
            Err(e) => {
                stats.issue(e.kind());
                warn(e.kind(), &e);
                continue;
            }
        };
        if let Some(schema) = msg.channel.schema.as_ref() {
            order.events.push_back(Event::Out(Job::Raw { topic: msg.channel.topic.clone(), schema: schema.clone(), log_time: msg.log_time, data: msg.data }));
        }
        let Input::Image(img) = input else {
            if let Err(d) = processor.handle(input) {
                let kind = d.kind();
                match d {
                    Rejection::Pose(_) => stats.pose_drop(kind),
                    Rejection::CalibrationTooLarge { .. } => stats.issue(kind),
                }
                warn(kind, &format!("{}: message at log time {} ns: {d}", msg.channel.topic, msg.log_time));
            }
            if !order.drain(&mut processor, &pool, &mut stats, &mut warn, &tx, &clock, false) {
                stopped = true;
                break;
            }
            continue;
        };
        stats.image(img.stamp_ns);
        let first = *first_stamp.get_or_insert(img.stamp_ns);
        match processor.decode(&img, &clock) {
            Ok(d) => {
                let gt = processor.ground_truth.get(&img.stamp_ns).cloned();
                let epoch = processor.calibration_epoch();
                let seq = order.next_seq();
                if !d.needs_perception() {
                    order.ready.insert(seq, (d, None));
                } else if pool.is_empty() {
                    let r = perceive(processor.perceiver_mut(), &d, &clock);
                    order.ready.insert(seq, (d, Some(r)));
                } else {
                    if !pool.send(seq, d) {
                        stopped = true;
                        break;
                    }
                    order.in_flight += 1;
                }
                order.events.push_back(Event::Frame { seq, epoch, gt: Box::new(gt) });
            }
            Err(skip) => {
                stats.skip(skip.kind());
                warn(skip.kind(), &skip);
                order.events.push_back(Event::Skip { stamp_ns: img.stamp_ns, epoch: processor.calibration_epoch() });
            }
        }
        // At most two frames per job in flight: memory stays bounded.
        let block = order.in_flight >= 2 * pool.len().max(1);
        if !order.drain(&mut processor, &pool, &mut stats, &mut warn, &tx, &clock, block) {
            stopped = true;
            break;
        }
        if let Some(b) = &bar {
            let wall_s = (clock.now_ns() - t_start) as f64 / 1e9;
            b.set_position(read_bytes.load(Ordering::Relaxed));
            b.set_message(format!("{} frames, {:.2}x real time", stats.images, (img.stamp_ns - first) as f64 / 1e9 / wall_s.max(1e-9)));
        }
    }
    if !stopped {
        order.finish(&mut processor, &pool, &mut stats, &mut warn, &tx, &clock);
    }
    drop(tx);
    pool.stop()?;
    let sink = output.join().map_err(|_| anyhow::anyhow!("the output thread panicked"))??;
    let wall_s = (clock.now_ns() - t_start) as f64 / 1e9;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    sink.finish()?;
    if let Some(e) = &session.read_error {
        eprintln!("warning: {}: truncated or corrupt after {messages} complete messages ({e}); replayed those", args.session.display());
    } else if !session.finished && !was_interrupted {
        eprintln!("warning: {}: no summary/footer (its writer did not finish); every message was read", args.session.display());
    }
    if session.yielded_out_of_order > 0 {
        eprintln!("warning: {}: {} messages more than {} out of log-time order were replayed in file order", args.session.display(), session.yielded_out_of_order, pourit_session::reader::REORDER_WINDOW);
    }
    let summary = stats.summary();
    print_summary(&summary, wall_s, &args.session, was_interrupted);
    if let Some(p) = &args.summary_json {
        let mut v = serde_json::to_value(&summary)?;
        if let Some(o) = v.as_object_mut() {
            o.insert("wall_s".into(), json!(wall_s));
            o.insert("frames_per_s".into(), json!(summary.processed as f64 / wall_s.max(1e-9)));
            o.insert("x_real_time".into(), json!(summary.session_duration_s / wall_s.max(1e-9)));
            o.insert("interrupted".into(), json!(was_interrupted));
            o.insert("config_from".into(), json!(config_from));
        }
        files::write_file(p, format!("{}\n", serde_json::to_string_pretty(&v)?).as_bytes())?;
    }
    if was_interrupted {
        return Err(Interrupted.into());
    }
    if summary.processed == 0 {
        let why = summary.skipped.iter().max_by_key(|(_, n)| **n).map(|(k, n)| format!("{n} frames skipped: {k}")).unwrap_or_else(|| "the session has no /camera/image messages".into());
        return Err(InputError(format!("{}: no frame could be processed ({why})", args.session.display())).into());
    }
    Ok(())
}

/// A progress bar on a terminal (by bytes read: frames, x real time, time left), none otherwise.
fn progress_bar(terminal: bool, total_bytes: u64) -> Option<indicatif::ProgressBar> {
    if !terminal || total_bytes == 0 {
        return None;
    }
    let bar = indicatif::ProgressBar::new(total_bytes);
    let style = indicatif::ProgressStyle::with_template("replay {msg} {wide_bar} {percent:>3}% {elapsed} elapsed, {eta} left").unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    Some(bar)
}

/// A reader that counts the bytes read (for the progress bar).
struct Counting {
    inner: std::fs::File,
    n: Arc<AtomicU64>,
}

impl std::io::Read for Counting {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let k = self.inner.read(buf)?;
        self.n.fetch_add(k as u64, Ordering::Relaxed);
        Ok(k)
    }
}

/// The inference workers of `--jobs N` (N > 1): each owns a model; frames go to whichever is
/// free and come back with their sequence number.
struct Pool {
    work: Option<std::sync::mpsc::SyncSender<(u64, Decoded)>>,
    results: std::sync::mpsc::Receiver<(u64, Decoded, Result<Inference, ModelError>)>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Pool {
    fn start(models: Vec<CamModel>, clock: Monotonic) -> Result<Self> {
        let (work_tx, work_rx) = std::sync::mpsc::sync_channel::<(u64, Decoded)>(models.len().max(1));
        let work_rx = Arc::new(std::sync::Mutex::new(work_rx));
        let (res_tx, results) = std::sync::mpsc::channel();
        let mut threads = Vec::new();
        for (i, mut model) in models.into_iter().enumerate() {
            let (work_rx, res_tx) = (work_rx.clone(), res_tx.clone());
            let t = std::thread::Builder::new()
                .name(format!("replay-infer-{i}"))
                .spawn(move || loop {
                    let job = match work_rx.lock() {
                        Ok(rx) => rx.recv(),
                        Err(_) => return,
                    };
                    let Ok((seq, d)) = job else { return };
                    let r = perceive(&mut model, &d, &clock);
                    if res_tx.send((seq, d, r)).is_err() {
                        return;
                    }
                })
                .context("starting an inference thread")?;
            threads.push(t);
        }
        Ok(Self { work: Some(work_tx), results, threads })
    }

    fn is_empty(&self) -> bool {
        self.threads.is_empty()
    }

    fn len(&self) -> usize {
        self.threads.len()
    }

    fn send(&self, seq: u64, d: Decoded) -> bool {
        self.work.as_ref().is_some_and(|w| w.send((seq, d)).is_ok())
    }

    fn stop(mut self) -> Result<()> {
        self.work = None;
        for t in self.threads.drain(..) {
            t.join().map_err(|_| anyhow::anyhow!("an inference thread panicked"))?;
        }
        Ok(())
    }
}

/// What happens next, in session order.
enum Event {
    /// Straight to the output thread.
    Out(Job),
    /// A decoded frame, finished once perceived.
    Frame { seq: u64, epoch: u64, gt: Box<Option<GroundTruth>> },
    /// A skipped image: the watchdog's HOLD, if due, under the calibration of that moment.
    Skip { stamp_ns: u64, epoch: u64 },
}

/// The watchdog's HOLD for a skipped frame at `stamp_ns`, if due, counted and ready to write.
fn watchdog_hold(processor: &mut FrameProcessor<Box<dyn Perceiver>>, stats: &mut RunStats, stamp_ns: u64, epoch: u64) -> Option<Job> {
    let c = processor.watchdog_under(stamp_ns, epoch)?;
    stats.command(&c);
    Some(Job::Message(pourit_session::outputs::command_message(&c)))
}

/// The queue between decoding and finishing frames.
#[derive(Default)]
struct Order {
    events: std::collections::VecDeque<Event>,
    /// Perceived frames by sequence number, waiting for their turn.
    ready: BTreeMap<u64, (Decoded, Option<Result<Inference, ModelError>>)>,
    in_flight: usize,
    seq: u64,
}

impl Order {
    fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq
    }

    /// Runs the events at the front whose frames are perceived (waiting for the front frame
    /// when `block`); false when the output thread is gone.
    fn drain(&mut self, processor: &mut FrameProcessor<Box<dyn Perceiver>>, pool: &Pool, stats: &mut RunStats, warn: &mut dyn FnMut(&str, &dyn std::fmt::Display), tx: &std::sync::mpsc::SyncSender<Job>, clock: &Monotonic, mut block: bool) -> bool {
        loop {
            while let Ok((seq, d, r)) = pool.results.try_recv() {
                self.in_flight -= 1;
                self.ready.insert(seq, (d, Some(r)));
            }
            let Some(front) = self.events.front() else { return true };
            if let Event::Frame { seq, .. } = front {
                if !self.ready.contains_key(seq) {
                    if !block || self.in_flight == 0 {
                        return true;
                    }
                    match pool.results.recv() {
                        Ok((seq, d, r)) => {
                            self.in_flight -= 1;
                            self.ready.insert(seq, (d, Some(r)));
                        }
                        Err(_) => return false,
                    }
                    continue;
                }
            }
            let Some(event) = self.events.pop_front() else { return true };
            let job = match event {
                Event::Out(job) => Some(job),
                Event::Frame { seq, epoch, gt } => {
                    // Blocking was for the front frame only.
                    block = false;
                    let Some((d, r)) = self.ready.remove(&seq) else { return true };
                    let stamp_ns = d.stamp_ns;
                    match processor.finish(d, r, clock) {
                        Ok(p) => {
                            stats.frame(&p, gt.as_ref().as_ref());
                            Some(Job::Frame(Box::new(p)))
                        }
                        Err(skip) => {
                            stats.skip(skip.kind());
                            warn(skip.kind(), &skip);
                            watchdog_hold(processor, stats, stamp_ns, epoch)
                        }
                    }
                }
                Event::Skip { stamp_ns, epoch } => watchdog_hold(processor, stats, stamp_ns, epoch),
            };
            if let Some(job) = job {
                if tx.send(job).is_err() {
                    return false;
                }
            }
        }
    }

    /// Runs every remaining event.
    fn finish(&mut self, processor: &mut FrameProcessor<Box<dyn Perceiver>>, pool: &Pool, stats: &mut RunStats, warn: &mut dyn FnMut(&str, &dyn std::fmt::Display), tx: &std::sync::mpsc::SyncSender<Job>, clock: &Monotonic) {
        while !self.events.is_empty() {
            if !self.drain(processor, pool, stats, warn, tx, clock, true) {
                return;
            }
            if self.in_flight == 0 && self.events.front().is_some_and(|e| matches!(e, Event::Frame { seq, .. } if !self.ready.contains_key(seq))) {
                // A frame that can no longer arrive (its worker stopped).
                self.events.pop_front();
            }
        }
    }
}

/// Work for the output thread.
enum Job {
    /// An input message copied to the output session.
    Raw { topic: String, schema: SchemaDef, log_time: u64, data: Vec<u8> },
    /// A processed frame: pictures, its messages, a JSON line, an overlay.
    Frame(Box<Processed>),
    /// A lone message (the watchdog's HOLD).
    Message(OutMessage),
}

/// Where replay output goes (owned by the output thread).
struct Sink {
    writer: Option<SessionWriter<std::io::BufWriter<std::fs::File>>>,
    jsonl: Option<std::io::BufWriter<std::fs::File>>,
    overlays: Option<PathBuf>,
    images: bool,
    frames: usize,
    view: Option<crate::live_view::LiveView>,
}

impl Sink {
    fn handle(&mut self, job: Job) -> Result<()> {
        match job {
            Job::Raw { topic, schema, log_time, data } => {
                if let Some(v) = self.view.as_mut() {
                    v.pace(log_time);
                    v.send(&topic, &schema, log_time, &data);
                }
                if let Some(w) = self.writer.as_mut() {
                    w.write_raw(&topic, &schema, log_time, &data)?;
                }
            }
            Job::Message(m) => {
                if let Some(v) = self.view.as_mut() {
                    v.pace(m.log_time);
                    v.send(m.topic.name(), &m.topic.schema(), m.log_time, &m.data);
                }
                if let Some(w) = self.writer.as_mut() {
                    w.write(&m)?;
                }
            }
            Job::Frame(p) => {
                let pictures = if self.images && (self.writer.is_some() || self.view.is_some()) { pourit_session::outputs::image_messages(&p.output, &OutputOptions::default())? } else { Vec::new() };
                if let Some(v) = self.view.as_mut() {
                    v.pace(p.output.stamp_ns);
                    for m in pictures.iter().chain(&p.messages) {
                        v.send(m.topic.name(), &m.topic.schema(), m.log_time, &m.data);
                    }
                    v.frame_done();
                }
                if let Some(w) = self.writer.as_mut() {
                    for m in pictures.iter().chain(&p.messages) {
                        w.write(m)?;
                    }
                }
                if let Some(j) = self.jsonl.as_mut() {
                    writeln!(j, "{}", p.feedback_json()).context("writing the JSON lines")?;
                }
                if let Some(d) = &self.overlays {
                    let picture = pourit_core::overlay::draw(&p.rgb, &p.output, &p.calibration);
                    let path = d.join(format!("{:06}.png", self.frames));
                    picture.save_with_format(&path, image::ImageFormat::Png).with_context(|| format!("{}: cannot write", path.display()))?;
                }
                self.frames += 1;
            }
        }
        Ok(())
    }

    fn finish(self) -> Result<()> {
        if let Some(v) = self.view {
            v.finish();
        }
        if let Some(w) = self.writer {
            w.finish().context("finishing the output session")?;
        }
        if let Some(mut j) = self.jsonl {
            j.flush().context("writing the JSON lines")?;
        }
        Ok(())
    }
}

/// Replay stopped by SIGINT (exit code 130); the outputs written so far are complete files.
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted: output files were finished and are valid up to the last processed frame")
    }
}

impl std::error::Error for Interrupted {}

fn print_summary(s: &Summary, wall_s: f64, session: &Path, interrupted: bool) {
    let mut out = String::new();
    let mut line = |t: String| {
        out.push_str(&t);
        out.push('\n');
    };
    line(format!("replay {}{}", session.display(), if interrupted { " (INTERRUPTED)" } else { "" }));
    line(format!("  frames: {} images, {} processed, skipped {:?}", s.images, s.processed, s.skipped));
    line(format!("  valid feedback: {} ({:.1} %); invalid {:?}", s.valid_feedback, s.valid_feedback_percent, s.invalid_feedback));
    line(format!("  commands: {} track, holds {:?}", s.commands_track, s.holds));
    if !s.input_issues.is_empty() || !s.pose_drops.is_empty() {
        line(format!("  bad inputs: {:?}, poses dropped: {:?}", s.input_issues, s.pose_drops));
    }
    if let Some(d) = s.distance_m {
        line(format!("  distance landing->mouth: median {:.1} mm, p90 {:.1} mm, max {:.1} mm (n={})", d.median * 1e3, d.p90 * 1e3, d.max * 1e3, d.n));
    }
    if s.ground_truth_pouring_frames > 0 {
        line(format!("  ground truth: {} pouring frames, {} with valid feedback", s.ground_truth_pouring_frames, s.ground_truth_pouring_frames_with_valid_feedback));
        if let Some(e) = s.landing_error_m {
            line(format!("  landing error vs ground truth: median {:.1} mm, p90 {:.1} mm, max {:.1} mm (n={})", e.median * 1e3, e.p90 * 1e3, e.max * 1e3, e.n));
        }
    }
    let timing: Vec<String> = s.timing_median_ms.iter().map(|(k, v)| format!("{k} {v:.2}")).collect();
    line(format!("  median ms: {}", timing.join(", ")));
    let fps = s.processed as f64 / wall_s.max(1e-9);
    line(format!("  speed: {:.2} s wall for {:.2} s of session: {:.1} frames/s, {:.2}x real time", wall_s, s.session_duration_s, fps, s.session_duration_s / wall_s.max(1e-9)));
    eprint!("{out}");
}
