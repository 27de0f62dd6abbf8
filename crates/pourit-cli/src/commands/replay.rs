//! `pourit-cli replay session.mcap`: a recorded session through the live code path (the
//! runtime's frame processor, as the daemon runs it), with the session's capture stamps as the
//! clock. Writes the
//! output MCAP (inputs + outputs), JSON lines of feedback and command, overlay pictures and a
//! summary. Output files are byte-identical across runs: stage timings go to the summary only.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Args;
use pourit_core::config::RobotConfig;
use pourit_core::pipeline::Stopwatch;
use pourit_runtime::clock::Monotonic;
use pourit_runtime::processor::{FrameProcessor, NoModel, Perceiver, Processed, Rejection};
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
    let (mut processor, model_meta): (FrameProcessor<Box<dyn Perceiver>>, BTreeMap<String, String>) = if args.oracle_mask {
        let p = FrameProcessor::new(Box::new(NoModel) as Box<dyn Perceiver>, params, fallback, options).with_oracle_masks();
        (p, [("perception".to_string(), "oracle_mask".to_string())].into())
    } else {
        let model = args.model.load(model_cfg)?;
        let mut meta: BTreeMap<String, String> = model.spec().metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        meta.insert("file".into(), model.path().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        (FrameProcessor::new(Box::new(model) as Box<dyn Perceiver>, params, fallback, options), meta)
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
    let mut sink = Sink { writer, jsonl, overlays: args.overlays.clone(), images, frames: 0 };

    let mut session = open()?;
    let progress = std::io::stderr().is_terminal();
    let mut stats = RunStats::default();
    let mut warned: BTreeMap<String, usize> = BTreeMap::new();
    let mut warn = |kind: &str, text: &dyn std::fmt::Display| {
        let n = warned.entry(kind.to_string()).or_default();
        *n += 1;
        if *n <= WARN_LIMIT {
            eprintln!("{}warning: {text}{}", if progress { "\r\x1b[K" } else { "" }, if *n == WARN_LIMIT { " (further ones of this kind are only counted)" } else { "" });
        }
    };
    let t_start = clock.now_ns();
    let mut was_interrupted = false;
    // Two stages: this thread decodes, pairs, infers and runs the pipeline; the output thread
    // encodes pictures and writes, in the order it receives jobs (so the bytes do not depend on
    // timing). The bounded channel keeps at most a few frames in flight.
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
    let send = |job: Job| tx.send(job).is_ok();
    let mut messages = 0usize;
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
            if !send(Job::Raw { topic: msg.channel.topic.clone(), schema: schema.clone(), log_time: msg.log_time, data: msg.data }) {
                break;
            }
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
            continue;
        };
        stats.image(img.stamp_ns);
        match processor.process_image(&img, &clock) {
            Ok(p) => {
                let gt = processor.ground_truth.get(&img.stamp_ns).cloned();
                stats.frame(&p, gt.as_ref());
                if !send(Job::Frame(Box::new(p))) {
                    break;
                }
            }
            Err(skip) => {
                stats.skip(skip.kind());
                warn(skip.kind(), &skip);
                if let Some(c) = processor.watchdog(img.stamp_ns) {
                    stats.command(&c);
                    if !send(Job::Message(pourit_session::outputs::command_message(&c))) {
                        break;
                    }
                }
            }
        }
        if progress {
            eprint!("\rreplay: {} frames", stats.images);
        }
    }
    drop(tx);
    let sink = output.join().map_err(|_| anyhow::anyhow!("the output thread panicked"))??;
    let wall_s = (clock.now_ns() - t_start) as f64 / 1e9;
    if progress {
        eprint!("\r\x1b[K");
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
}

impl Sink {
    fn handle(&mut self, job: Job) -> Result<()> {
        match job {
            Job::Raw { topic, schema, log_time, data } => {
                if let Some(w) = self.writer.as_mut() {
                    w.write_raw(&topic, &schema, log_time, &data)?;
                }
            }
            Job::Message(m) => {
                if let Some(w) = self.writer.as_mut() {
                    w.write(&m)?;
                }
            }
            Job::Frame(p) => {
                if let Some(w) = self.writer.as_mut() {
                    if self.images {
                        for m in pourit_session::outputs::image_messages(&p.output, &OutputOptions::default())? {
                            w.write(&m)?;
                        }
                    }
                    for m in &p.messages {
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
