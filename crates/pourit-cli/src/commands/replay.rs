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
use pourit_core::control::Command;
use pourit_core::pipeline::Stopwatch;
use pourit_runtime::clock::Monotonic;
use pourit_runtime::frame_loop::{FrameDone, FrameLoop, InputCopy, LoopConfig, Schedule, Sink, SinkError};
use pourit_runtime::session_feed::{has_loop_events, loop_keys, recorded_timing, SessionFeed, LOOP_METADATA};
use pourit_runtime::stats::Summary;
use pourit_runtime::workers::PictureRequest;
use pourit_session::proto::LoopEvent;
use pourit_session::reader::SessionReader;
use pourit_session::topics::{SchemaDef, Topic};
use pourit_session::rosbag2::Rosbag2Writer;
use pourit_ros2::cell::Ros2Cell;
use pourit_ros2::inputs::Ros2Inputs;
use pourit_ros2::outputs::Ros2Outputs;
use pourit_session::writer::{metadata, OutMessage, SessionWriter};
use serde_json::json;

use pourit_shell::config::RobotConfig;
use pourit_shell::model_source::ModelArgs;
use pourit_shell::perceivers::Perceivers;

use crate::files;
use crate::input_error::InputError;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The session to replay (MCAP, session format v1).
    pub session: PathBuf,
    /// robot.toml (default: the config recorded in the session, else built-in defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Output session: the inputs plus mask, CAM, overlay, scene, feedback and command. With
    /// `--out-format ros2`, a new rosbag2 bag folder instead.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// `pourit` (default): --out is a pourit session (MCAP, protobuf). `ros2`: --out is a rosbag2
    /// bag folder (metadata.yaml + MCAP, CDR) that `ros2 bag play` takes, with the inputs and
    /// the outputs on their `[ros2]` topics (cmd_vel, landing and lowest points, markers,
    /// feedback).
    #[arg(long, value_enum, default_value_t = OutFormat::Pourit)]
    pub out_format: OutFormat,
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
    /// Workers of the frame loop (default: the config's `[frame_loop].jobs`, else the available
    /// cores): each decodes, infers with its own copy of the model and renders pictures. The
    /// outputs are written in session order and do not depend on it. Each copy uses `--threads` intra-op threads (default: the cores
    /// divided by the jobs).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub jobs: Option<u16>,
    /// Process every image even in a daemon's recording (default there: replay its loop events,
    /// which reproduces the daemon's dropped frames and watchdog HOLDs).
    #[arg(long)]
    pub every_frame: bool,
    /// Refuse a session that fails a CRC check (a corrupt chunk, a data-section, summary or
    /// attachment CRC mismatch): exit 2 instead of skipping the corrupt chunks' messages.
    #[arg(long)]
    pub strict: bool,
    /// Do not verify the session's CRCs: every chunk that parses is used, damaged or not (for
    /// measuring what verification costs).
    #[arg(long, conflicts_with = "strict")]
    pub no_verify_crc: bool,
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

/// What `--out` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OutFormat {
    Pourit,
    Ros2,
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
            let cfg = pourit_shell::config::parse(text).map_err(|source| InputError::RecordedConfig { session: args.session.clone(), source })?;
            Ok((Some(cfg), Some(text.clone()), "session metadata"))
        }
        None => Ok((None, None, "built-in defaults")),
    }
}

/// The cores this machine gives the process (1 if it cannot tell).
fn available_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// What the session's first records say about it: the robot.toml it was recorded with, its input
/// provenance, and the daemon's loop settings (with whether its loop events are replayed).
struct SessionHead {
    recorded_config: Option<String>,
    input_meta: Option<BTreeMap<String, String>>,
    loop_meta: Option<BTreeMap<String, String>>,
    recorded_loop: bool,
}

/// The frame loop replay drives, with what the outputs record about it.
struct Replayer {
    frame_loop: FrameLoop,
    schedule: Schedule,
    jobs: usize,
    model_meta: BTreeMap<String, String>,
}

pub fn run(args: &ReplayArgs) -> Result<()> {
    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        // A second handler cannot be installed in one process; that only matters in tests.
        let _ = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst));
    }
    let clock = Monotonic::start();
    let head = open_head(args)?;
    let (config, config_text, config_from) = config_source(args, head.recorded_config.as_ref())?;
    let mut replayer = start_loop(args, &head, config.as_ref(), clock)?;
    let ros2_section = config.as_ref().map(|c| c.ros2.clone()).unwrap_or_default();
    let outputs = Outputs { config_text: config_text.as_deref(), config_from, model_meta: &replayer.model_meta, ros2: &ros2_section };
    let (files, request) = open_outputs(args, &head, config.as_ref(), outputs, interrupted.clone())?;

    let file = std::fs::File::open(&args.session).map_err(|source| InputError::Read { path: args.session.clone(), source })?;
    let total_bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
    let read_bytes = Arc::new(AtomicU64::new(0));
    let reader = SessionReader::new(std::io::BufReader::with_capacity(1 << 20, Counting { inner: file, n: read_bytes.clone() }));
    let reader = if args.no_verify_crc { reader.without_crc_checks() } else { reader };
    // A daemon's recording replays in the order its loop saw the messages.
    let mut session = if head.recorded_loop { reader.in_file_order() } else { reader };
    let bar = progress_bar(std::io::stderr().is_terminal(), total_bytes);
    let t_start = clock.now_ns();
    // The loop runs on this thread (its workers decode, infer and render); the output thread
    // writes, in the loop's order, so the bytes depend neither on timing nor on --jobs.
    let (tx, rx) = std::sync::mpsc::sync_channel::<ToWrite>(16);
    let output = std::thread::Builder::new()
        .name("replay-output".into())
        .spawn(move || -> Result<Files> {
            let mut files = files;
            for job in rx {
                files.write(job)?;
            }
            Ok(files)
        })
        .context("starting the output thread")?;
    let mut sink = ReplaySink { tx, request, warned: BTreeMap::new(), bar: bar.as_ref(), last_stamp: 0, copy_events: head.recorded_loop };
    let mut feed = SessionFeed::new(replayer.schedule, Ros2Cell::new(&ros2_section));
    let progress = Progress { bar: bar.as_ref(), read_bytes: &read_bytes, clock, t_start };
    let (fed, messages, was_interrupted) = feed_all(args, &mut session, &mut feed, &mut replayer.frame_loop, &mut sink, &interrupted, &progress);
    let stats = replayer.frame_loop.stop();
    drop(sink);
    let files = output.join().map_err(|_| anyhow::anyhow!("the output thread panicked"))??;
    // A write error stopped the loop: the output thread's own error said why.
    fed.context("replaying")?;
    let stats = stats?;
    let wall_s = (clock.now_ns() - t_start) as f64 / 1e9;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    files.finish()?;
    let mut summary = stats.summary();
    summary.integrity = integrity_summary(&session.integrity, &Ros2Inputs::new(&ros2_section));
    report(args, &session, messages, was_interrupted, &mut summary)?;
    let schedule = if head.recorded_loop { "the recording's loop events" } else { "every frame" };
    print_summary(&summary, wall_s, &args.session, was_interrupted, schedule);
    if let Some(p) = &args.summary_json {
        write_summary_json(p, &summary, wall_s, was_interrupted, config_from, head.recorded_loop, replayer.jobs)?;
    }
    if was_interrupted {
        return Err(Interrupted.into());
    }
    if summary.processed == 0 {
        let why = summary.skipped.iter().max_by_key(|(_, n)| **n).map(|(k, n)| format!("{n} frames skipped: {k}")).unwrap_or_else(|| "the session has no /camera/image messages".into());
        return Err(InputError::NoFrameProcessed { path: args.session.clone(), reason: why }.into());
    }
    Ok(())
}

/// A first look at the session's start: the metadata pourit writes before the messages (format,
/// config, input provenance, the daemon's loop settings). The session streams after it: memory
/// does not grow with its length.
fn open_head(args: &ReplayArgs) -> Result<SessionHead> {
    let mut head = SessionReader::open(&args.session).map_err(|e| InputError::from(e).into_anyhow())?;
    head.peek_start();
    if !head.has_pending() {
        let why = head.read_error.clone().or_else(|| head.integrity.is_corrupt().then(|| head.integrity.problems().join("; "))).unwrap_or_else(|| "it holds no messages".into());
        return Err(InputError::NothingToReplay { path: args.session.clone(), reason: why }.into());
    }
    match head.session_format() {
        _ if head.has_cdr_channel() => {}
        Some(v) if v == pourit_session::SESSION_FORMAT.to_string() => {}
        Some(v) => eprintln!("warning: {}: session format {v}, this pourit reads format {}", args.session.display(), pourit_session::SESSION_FORMAT),
        None => eprintln!("warning: {}: no pourit session_format metadata; reading it as format {}", args.session.display(), pourit_session::SESSION_FORMAT),
    }
    Ok(SessionHead {
        recorded_config: head.metadata.get(metadata::CONFIG).and_then(|m| m.get("robot.toml")).cloned(),
        input_meta: head.metadata.get(metadata::POURIT).cloned(),
        loop_meta: head.metadata.get(LOOP_METADATA).cloned(),
        recorded_loop: has_loop_events(&head.metadata) && !args.every_frame,
    })
}

/// The frame loop over the session: the perceivers (oracle masks, or one model per job with the
/// cores split between them unless --threads says otherwise), the recording's loop timing when its
/// loop events are replayed, else the config's `[watchdog]` (or its defaults).
fn start_loop(args: &ReplayArgs, head: &SessionHead, config: Option<&RobotConfig>, clock: Monotonic) -> Result<Replayer> {
    let params = config.map(|c| c.core.params()).unwrap_or_default();
    let fallback = match config {
        Some(c) => Some(c.core.calibration().map_err(|source| InputError::ConfigCalibration { source })?),
        None => None,
    };
    let watchdog = config.map(|c| c.watchdog).unwrap_or_default();
    let model_cfg = args.config.as_deref().zip(config.map(|c| &c.model));
    // --jobs, else the config's [frame_loop].jobs, else one per core.
    let jobs = args.jobs.map(usize::from).or(config.and_then(|c| c.frame_loop.jobs)).unwrap_or_else(available_cores).max(1);
    let perceivers = if args.oracle_mask {
        Perceivers::oracle_masks(jobs)
    } else {
        let mut model_args = args.model.clone();
        model_args.threads = model_args.threads.or(Some((available_cores() / jobs).max(1)));
        Perceivers::models(jobs, || model_args.load(model_cfg))?
    };
    let processor = perceivers.processor(params, fallback);
    let recorded = head.loop_meta.as_ref().filter(|_| head.recorded_loop);
    let accept_input_calibration = recorded.is_none_or(|m| m.get(loop_keys::ACCEPT_INPUT_CALIBRATION).is_none_or(|v| v == "true"));
    // A recording replays with the timing its loop ran with.
    let timing = match recorded {
        Some(m) => recorded_timing(m, params.control.command_lifetime_ns()).map_err(|source| InputError::LoopMetadata { path: args.session.clone(), source })?,
        None => None,
    };
    let schedule = if head.recorded_loop { Schedule::Recorded } else { Schedule::EveryFrame };
    let loop_cfg = LoopConfig { schedule, jobs, watchdog: timing.unwrap_or_else(|| watchdog.timing(&params.control)), accept_input_calibration, intake_capacity: 1 };
    let frame_loop = FrameLoop::start(loop_cfg, processor, perceivers.perceivers, Arc::new(clock)).context("starting the frame loop")?;
    Ok(Replayer { frame_loop, schedule, jobs, model_meta: perceivers.model_meta })
}

/// What the outputs record beside the frames.
struct Outputs<'a> {
    config_text: Option<&'a str>,
    config_from: &'static str,
    model_meta: &'a BTreeMap<String, String>,
    ros2: &'a pourit_ros2::section::Ros2Section,
}

/// The outputs the flags ask for (a session or a rosbag2, feedback JSON Lines, overlay pictures,
/// the live view) and which pictures the workers render for them.
fn open_outputs(args: &ReplayArgs, head: &SessionHead, config: Option<&RobotConfig>, o: Outputs, interrupted: Arc<AtomicBool>) -> Result<(Files, PictureRequest)> {
    let bag = match (&args.out, args.out_format) {
        (Some(p), OutFormat::Ros2) => Some(RosBagOut {
            writer: Rosbag2Writer::create(p).with_context(|| format!("{}: cannot create the rosbag2 output", p.display()))?,
            inputs: Ros2Inputs::new(o.ros2),
            outputs: Ros2Outputs::new(o.ros2),
        }),
        _ => None,
    };
    let writer = match (&args.out, args.out_format) {
        (_, OutFormat::Ros2) | (None, _) => None,
        (Some(p), OutFormat::Pourit) => {
            let mut w = SessionWriter::create_session(p, "pourit-cli replay", &[("config_from", o.config_from.to_string())]).with_context(|| format!("{}: cannot create the output session", p.display()))?;
            if let Some(text) = o.config_text {
                w.config_text(text)?;
            }
            w.metadata(metadata::MODEL, o.model_meta.clone())?;
            if let Some(input) = &head.input_meta {
                w.metadata(metadata::INPUT, input.clone())?;
            }
            if let (Some(m), true) = (&head.loop_meta, head.recorded_loop) {
                // The output is itself a recording to replay event by event.
                w.metadata(LOOP_METADATA, m.clone())?;
            }
            Some(w)
        }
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
                return Err(InputError::FlagValue { flag: "--viewer-wait-s", expected: "a finite number >= 0", got: args.viewer_wait_s }.into());
            }
            let section = config.map(|c| c.viewer.clone()).unwrap_or_default();
            let req = crate::live_view::ViewRequest { addr, allow_remote: args.viewer_allow_remote, rate: args.rate, wait: std::time::Duration::from_secs_f64(args.viewer_wait_s), section: &section, session: args.session.display().to_string() };
            Some(crate::live_view::LiveView::start(req, interrupted)?)
        }
        None => None,
    };
    let request = PictureRequest { pictures: !args.no_images && (writer.is_some() || view.is_some()), overlay: args.overlays.is_some() };
    Ok((Files { writer, bag, jsonl, overlays: args.overlays.clone(), frames: 0, view }, request))
}

/// The progress bar's view of the replay.
struct Progress<'a> {
    bar: Option<&'a indicatif::ProgressBar>,
    read_bytes: &'a AtomicU64,
    clock: Monotonic,
    t_start: u64,
}

impl Progress<'_> {
    fn show(&self, frame_loop: &FrameLoop) {
        let Some(b) = self.bar else { return };
        let wall_s = (self.clock.now_ns() - self.t_start) as f64 / 1e9;
        let s = frame_loop.snapshot();
        let session_s = match (s.first_stamp_ns, s.last_stamp_ns) {
            (Some(a), Some(z)) => (z - a) as f64 / 1e9,
            _ => 0.0,
        };
        b.set_position(self.read_bytes.load(Ordering::Relaxed));
        b.set_message(format!("{} frames, {:.2}x real time", s.processed, session_s / wall_s.max(1e-9)));
    }
}

/// Feeds every message of the session to the loop (until Ctrl-C, a sink's error, or with
/// --strict the first corrupt chunk), then the end of the session. -> (how it went, messages
/// read, whether it was interrupted).
fn feed_all<R: std::io::Read>(
    args: &ReplayArgs,
    session: &mut SessionReader<R>,
    feed: &mut SessionFeed,
    frame_loop: &mut FrameLoop,
    sink: &mut ReplaySink,
    interrupted: &AtomicBool,
    progress: &Progress,
) -> (Result<(), pourit_runtime::frame_loop::LoopError>, usize, bool) {
    let (mut messages, mut last_log_time, mut fed, mut was_interrupted) = (0usize, 0u64, Ok(()), false);
    while let Some(msg) = session.next() {
        messages += 1;
        last_log_time = last_log_time.max(msg.log_time);
        if interrupted.load(Ordering::SeqCst) {
            was_interrupted = true;
            break;
        }
        fed = feed.message(&msg, frame_loop, sink);
        if fed.is_err() || (args.strict && session.integrity.is_corrupt()) {
            break;
        }
        if messages % 16 == 0 {
            progress.show(frame_loop);
        }
    }
    if fed.is_ok() && !was_interrupted {
        fed = feed.finish(last_log_time, frame_loop, sink);
    }
    if fed.is_ok() {
        fed = frame_loop.finish(sink);
    }
    (fed, messages, was_interrupted)
}

/// What the reader found about the file (truncation, order, corruption, unverifiable chunks),
/// printed as warnings and counted in the summary; with --strict a corrupt session is an error.
fn report<R: std::io::Read>(args: &ReplayArgs, session: &SessionReader<R>, messages: usize, was_interrupted: bool, summary: &mut Summary) -> Result<()> {
    let path = args.session.display();
    if let Some(e) = &session.read_error {
        eprintln!("warning: {path}: truncated or corrupt after {messages} complete messages ({e}); replayed those");
    } else if !session.finished && !was_interrupted {
        eprintln!("warning: {path}: no summary/footer (its writer did not finish); every message was read");
    }
    if session.yielded_out_of_order > 0 {
        eprintln!("warning: {path}: {} messages more than {} out of log-time order were replayed in file order", session.yielded_out_of_order, pourit_session::reader::REORDER_WINDOW);
    }
    if args.strict && session.integrity.is_corrupt() {
        return Err(InputError::Corrupt { path: args.session.clone(), problems: session.integrity.problems().join("; ") }.into());
    }
    if summary.integrity.frames_lost_to_corruption > 0 {
        *summary.skipped.entry("corrupt_chunk".into()).or_default() += summary.integrity.frames_lost_to_corruption;
    }
    for p in &summary.integrity.problems {
        eprintln!("warning: {path}: {p}");
    }
    if !session.integrity.unverifiable_chunks.is_empty() {
        eprintln!("note: {path}: {} of {} chunks were written without CRCs: unverifiable", session.integrity.unverifiable_chunks.len(), session.integrity.chunks);
    }
    Ok(())
}

/// `--summary-json`: the summary with the run's wall time, speed and settings.
fn write_summary_json(p: &Path, summary: &Summary, wall_s: f64, was_interrupted: bool, config_from: &str, recorded_loop: bool, jobs: usize) -> Result<()> {
    let mut v = serde_json::to_value(summary)?;
    if let Some(o) = v.as_object_mut() {
        o.insert("wall_s".into(), json!(wall_s));
        o.insert("frames_per_s".into(), json!(summary.processed as f64 / wall_s.max(1e-9)));
        o.insert("x_real_time".into(), json!(summary.session_duration_s / wall_s.max(1e-9)));
        o.insert("interrupted".into(), json!(was_interrupted));
        o.insert("config_from".into(), json!(config_from));
        o.insert("schedule".into(), json!(if recorded_loop { "recorded" } else { "every_frame" }));
        o.insert("jobs".into(), json!(jobs));
    }
    files::write_file(p, format!("{}\n", serde_json::to_string_pretty(&v)?).as_bytes())
}

fn integrity_summary(i: &pourit_session::integrity::Integrity, ros2: &Ros2Inputs) -> pourit_runtime::stats::IntegritySummary {
    use pourit_ros2::inputs::RosInput;
    let is_image = |t: &str| t == Topic::Image.name() || matches!(ros2.role(t), Some(RosInput::Image | RosInput::CompressedImage));
    pourit_runtime::stats::IntegritySummary {
        crc_verified: i.verified,
        corrupt_chunks: i.corrupt_chunks.len() as u64,
        messages_lost_to_corruption: i.messages_lost() as u64,
        frames_lost_to_corruption: i.lost_on(is_image) as u64,
        unverifiable_chunks: i.unverifiable_chunks.len() as u64,
        problems: i.problems(),
    }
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

/// Work for the output thread, in the loop's order.
enum ToWrite {
    /// An input message copied to the output session.
    Raw { topic: &'static str, schema: SchemaDef, log_time: u64, data: Vec<u8> },
    /// A processed frame: its messages (pictures first), its JSON line, its overlay file.
    Frame { messages: Vec<OutMessage>, json: serde_json::Value, overlay_png: Option<Vec<u8>> },
    /// A lone message (the watchdog's HOLD, a loop event).
    Message(OutMessage),
}

/// The replay's side of the frame loop: forwards what the loop puts out to the output thread
/// and prints the first warnings of each kind.
struct ReplaySink<'a> {
    tx: std::sync::mpsc::SyncSender<ToWrite>,
    request: PictureRequest,
    warned: BTreeMap<String, usize>,
    bar: Option<&'a indicatif::ProgressBar>,
    /// The latest input log time: the log time of loop events in the output.
    last_stamp: u64,
    /// Whether loop events go to the output (a replayed recording stays one).
    copy_events: bool,
}

impl ReplaySink<'_> {
    fn send(&self, job: ToWrite) -> Result<(), SinkError> {
        self.tx.send(job).map_err(|_| "the output thread stopped".into())
    }
}

impl Sink for ReplaySink<'_> {
    fn input(&mut self, c: &InputCopy) -> Result<(), SinkError> {
        self.last_stamp = self.last_stamp.max(c.message.log_time);
        let schema = c.schema.clone().unwrap_or_else(|| c.message.topic.schema());
        self.send(ToWrite::Raw { topic: c.message.topic.name(), schema, log_time: c.message.log_time, data: c.message.data.clone() })
    }

    fn loop_event(&mut self, e: &LoopEvent) -> Result<(), SinkError> {
        if !self.copy_events {
            return Ok(());
        }
        self.send(ToWrite::Message(OutMessage { topic: Topic::Loop, log_time: self.last_stamp, data: prost::Message::encode_to_vec(e) }))
    }

    fn frame(&mut self, f: FrameDone) -> Result<(), SinkError> {
        let json = f.processed.feedback_json();
        let mut messages = f.rendered.pictures;
        messages.extend(f.processed.messages);
        self.send(ToWrite::Frame { messages, json, overlay_png: f.rendered.overlay_png })
    }

    fn hold(&mut self, _c: &Command, m: &OutMessage) -> Result<(), SinkError> {
        self.send(ToWrite::Message(m.clone()))
    }

    fn issue(&mut self, kind: &str, detail: &dyn std::fmt::Display) {
        let n = self.warned.entry(kind.to_string()).or_default();
        *n += 1;
        if *n <= WARN_LIMIT {
            let line = format!("warning: {detail}{}", if *n == WARN_LIMIT { " (further ones of this kind are only counted)" } else { "" });
            match self.bar {
                Some(b) => b.suspend(|| eprintln!("{line}")),
                None => eprintln!("{line}"),
            }
        }
    }

    fn pictures(&self) -> PictureRequest {
        self.request
    }
}

/// Where replay output goes (owned by the output thread).
struct Files {
    writer: Option<SessionWriter<std::io::BufWriter<std::fs::File>>>,
    bag: Option<RosBagOut>,
    jsonl: Option<std::io::BufWriter<std::fs::File>>,
    overlays: Option<PathBuf>,
    frames: usize,
    view: Option<crate::live_view::LiveView>,
}

impl Files {
    fn write(&mut self, job: ToWrite) -> Result<()> {
        match job {
            ToWrite::Raw { topic, schema, log_time, data } => {
                if let Some(v) = self.view.as_mut() {
                    v.pace(log_time);
                    v.send(topic, &schema, log_time, &data);
                }
                if let Some(w) = self.writer.as_mut() {
                    w.write_raw(topic, &schema, log_time, &data)?;
                }
                if let Some(b) = self.bag.as_mut() {
                    b.input(topic, &schema, log_time, &data)?;
                }
            }
            ToWrite::Message(m) => {
                if let Some(v) = self.view.as_mut() {
                    v.pace(m.log_time);
                    v.send(m.topic.name(), &m.topic.schema(), m.log_time, &m.data);
                }
                if let Some(w) = self.writer.as_mut() {
                    w.write(&m)?;
                }
                if let Some(b) = self.bag.as_mut() {
                    b.output(&m)?;
                }
            }
            ToWrite::Frame { messages, json, overlay_png } => {
                if let Some(v) = self.view.as_mut() {
                    if let Some(first) = messages.first() {
                        v.pace(first.log_time);
                    }
                    for m in &messages {
                        v.send(m.topic.name(), &m.topic.schema(), m.log_time, &m.data);
                    }
                    v.frame_done();
                }
                if let Some(w) = self.writer.as_mut() {
                    for m in &messages {
                        w.write(m)?;
                    }
                }
                if let Some(b) = self.bag.as_mut() {
                    for m in &messages {
                        b.output(m)?;
                    }
                }
                if let Some(j) = self.jsonl.as_mut() {
                    writeln!(j, "{json}").context("writing the JSON lines")?;
                }
                if let (Some(d), Some(png)) = (&self.overlays, overlay_png) {
                    let path = d.join(format!("{:06}.png", self.frames));
                    std::fs::write(&path, png).with_context(|| format!("{}: cannot write", path.display()))?;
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
        if let Some(b) = self.bag {
            b.writer.finish().context("finishing the rosbag2 output")?;
        }
        if let Some(mut j) = self.jsonl {
            j.flush().context("writing the JSON lines")?;
        }
        Ok(())
    }
}

/// A rosbag2 output: inputs and outputs translated to their `[ros2]` topics.
struct RosBagOut {
    writer: Rosbag2Writer,
    inputs: Ros2Inputs,
    outputs: Ros2Outputs,
}

impl RosBagOut {
    /// An input copy (own format) as the ROS message of its `[ros2]` topic.
    fn input(&mut self, topic: &str, schema: &SchemaDef, log_time: u64, data: &[u8]) -> Result<()> {
        let Some(t) = Topic::from_name(topic) else { return Ok(()) };
        let Ok(Some(input)) = pourit_session::inputs::decode(t, &schema.name, data, log_time) else { return Ok(()) };
        if let Some((role, cdr)) = self.inputs.message_from_input(&input) {
            self.writer.write(self.inputs.topic(role), role.type_name(), role.type_hash(), &role.definition(), role.transient_local(), log_time, &cdr)?;
        }
        Ok(())
    }

    /// An output message as its ROS messages.
    fn output(&mut self, m: &OutMessage) -> Result<()> {
        for r in self.outputs.translate(m)? {
            self.writer.write(self.outputs.topic(r.kind), r.kind.type_name(), r.kind.type_hash(), &r.kind.definition(), false, r.log_time, &r.data)?;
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

fn print_summary(s: &Summary, wall_s: f64, session: &Path, interrupted: bool, schedule: &str) {
    let mut out = String::new();
    let mut line = |t: String| {
        out.push_str(&t);
        out.push('\n');
    };
    line(format!("replay {} ({schedule}){}", session.display(), if interrupted { " (INTERRUPTED)" } else { "" }));
    line(format!("  frames: {} images, {} processed, skipped {:?}", s.images, s.processed, s.skipped));
    line(format!("  valid feedback: {} ({:.1} %), {} of them predicted by the tracker; invalid {:?}", s.valid_feedback, s.valid_feedback_percent, s.predicted_feedback, s.invalid_feedback));
    line(format!("  commands: {} track, holds {:?}", s.commands_track, s.holds));
    line(format!("  watchdog: {} HOLDs {:?}", s.watchdog_holds.values().sum::<u64>(), s.watchdog_holds));
    if !s.input_issues.is_empty() {
        line(format!("  inputs not used: {:?}", s.input_issues));
    }
    let i = &s.integrity;
    if !i.crc_verified {
        line("  integrity: CRCs not verified (--no-verify-crc)".into());
    } else if i.corrupt_chunks > 0 || !i.problems.is_empty() {
        line(format!("  integrity: CORRUPT: {} chunks skipped, {} messages lost to corruption, {} of them frames", i.corrupt_chunks, i.messages_lost_to_corruption, i.frames_lost_to_corruption));
    } else if i.unverifiable_chunks > 0 {
        line(format!("  integrity: {} chunks unverifiable (written without CRCs), no CRC mismatch", i.unverifiable_chunks));
    } else {
        line("  integrity: every CRC checked out".into());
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
