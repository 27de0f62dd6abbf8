//! `pourit-daemon --config robot.toml`: the live form of pourit.
//!
//! Subscribes to `<prefix>/<robot_id>/{camera/image, camera/calibration, tf/base_from_camera,
//! pose/source, pose/target}` over Zenoh (through `pourit-transport`), runs the same frame
//! processor as `pourit-cli replay` on a blocking thread (latest frame wins), and publishes
//! `feedback` (pourit.v1.Feedback), `feedback/json`, `command` (pourit.v1.Command) and `overlay`
//! (foxglove.ImageAnnotations). A watchdog publishes HOLD at a fixed rate whenever there is no
//! fresh valid feedback. Liveliness token `.../alive`, status queryable `.../status` (JSON).
//! SIGINT/SIGTERM stop it cleanly (the `--record` session is finished) with exit code 0.

mod recorder;
mod status;
mod worker;

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use clap::Parser;
use pourit_core::config::RobotConfig;
use pourit_core::control::{Command, CommandMode, HoldReason};
use pourit_core::pipeline::Pipeline;
use pourit_model::{CamModel, ModelOptions, Provider};
use pourit_session::inputs::{decode, Input};
use pourit_session::outputs::{command_message, OutputOptions};
use pourit_session::processor::FrameProcessor;
use pourit_session::reader::{ChannelInfo, RawMessage};
use pourit_session::topics::SchemaDef;
use pourit_transport::keys::{self, Keys};
use pourit_transport::{Payload, SessionOptions, Traffic, Transport};
use serde_json::json;
use tokio::sync::watch;

use crate::recorder::{RecordTx, Recorder};
use crate::status::Status;
use crate::worker::{Outputs, Slot};

/// How often the watchdog checks.
const WATCHDOG_TICK: Duration = Duration::from_millis(10);
/// HOLD rate while there is no fresh valid feedback (20 Hz).
const HOLD_PERIOD: Duration = Duration::from_millis(50);

#[derive(Debug, Parser)]
#[command(name = "pourit-daemon", version, about = "PourIt! live perception and pour-control daemon (Zenoh)")]
struct Args {
    /// The robot configuration.
    #[arg(long)]
    config: PathBuf,
    /// Validate the configuration, build the pipeline, print a summary and exit.
    #[arg(long)]
    check_config: bool,
    /// Zenoh JSON5 configuration file (default: robot.toml's zenoh.config_file).
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Zenoh mode: peer (default), client or router.
    #[arg(long)]
    mode: Option<String>,
    /// Endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Turn multicast scouting off (loopback tests, routed deployments).
    #[arg(long)]
    no_multicast_scouting: bool,
    /// Robot id (default: robot.toml's topics.robot_id).
    #[arg(long)]
    robot_id: Option<String>,
    /// Record inputs and outputs into this session (MCAP, session format v1).
    #[arg(long)]
    record: Option<PathBuf>,
    /// ONNX model (default: robot.toml's model.path, relative to the file).
    #[arg(long)]
    model: Option<PathBuf>,
    /// ONNX Runtime shared library (default: robot.toml's model.onnxruntime_lib, else ORT_DYLIB_PATH).
    #[arg(long)]
    onnxruntime_lib: Option<PathBuf>,
    /// Intra-op threads (default: robot.toml's model.intra_threads).
    #[arg(long)]
    threads: Option<usize>,
}

/// A configuration problem (exit code 2).
#[derive(Debug)]
struct ConfigError(String);

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ConfigError {}

fn load_config(path: &Path) -> Result<(RobotConfig, String)> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError(format!("{}: cannot read: {e}", path.display())))?;
    let cfg = RobotConfig::from_toml_str(&text).map_err(|e| ConfigError(format!("{}: {e}", path.display())))?;
    let cal = cfg.calibration().map_err(|e| ConfigError(format!("{}: {e}", path.display())))?;
    Pipeline::new(cal, cfg.stage_params()).map_err(|e| ConfigError(format!("{}: building the pipeline: {e}", path.display())))?;
    Ok((cfg, text))
}

fn relative_to(config: &Path, p: &str) -> PathBuf {
    let p = Path::new(p);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        config.parent().unwrap_or(Path::new(".")).join(p)
    }
}

fn session_options(args: &Args, cfg: &RobotConfig) -> SessionOptions {
    let file = args.zenoh_config.clone().or_else(|| (!cfg.zenoh.config_file.is_empty()).then(|| relative_to(&args.config, &cfg.zenoh.config_file)));
    let from_toml = file.is_none();
    SessionOptions {
        mode: args.mode.clone().or_else(|| from_toml.then(|| cfg.zenoh.mode.clone())),
        connect: if args.connect.is_empty() { cfg.zenoh.connect.clone() } else { args.connect.clone() },
        listen: if args.listen.is_empty() { cfg.zenoh.listen.clone() } else { args.listen.clone() },
        multicast_scouting: if args.no_multicast_scouting { Some(false) } else { from_toml.then_some(cfg.zenoh.multicast_scouting) },
        config_file: file,
    }
}

fn load_model(args: &Args, cfg: &RobotConfig) -> Result<CamModel> {
    let path = args.model.clone().unwrap_or_else(|| relative_to(&args.config, &cfg.model.path));
    let lib = args.onnxruntime_lib.clone().or_else(|| (!cfg.model.onnxruntime_lib.is_empty()).then(|| relative_to(&args.config, &cfg.model.onnxruntime_lib)));
    let provider: Provider = cfg.model.execution_provider.parse().map_err(|e: String| ConfigError(format!("model.execution_provider: {e}")))?;
    let opts = ModelOptions { onnxruntime_lib: lib, intra_threads: args.threads.unwrap_or(cfg.model.intra_threads), provider, flip_tta: cfg.model.flip_tta };
    CamModel::load(&path, &opts).map_err(|e| ConfigError(format!("{}: {e}", path.display())).into())
}

fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Decodes one received sample and hands it to the slot (images) or the input queue.
fn on_input(r: pourit_transport::Received, keys: &Keys, slot: &Slot, status: &Status, record: Option<&RecordTx>, last_stamp: &mut u64) {
    let Some(def) = keys.def_of(&r.key) else {
        if !r.key.ends_with(keys::ALIVE) && !r.key.ends_with(keys::STATUS) {
            status.bad_message("unknown_key", &r.key);
        }
        return;
    };
    // Our own outputs come back through the wildcard subscriber.
    let (true, Some(topic)) = (def.input, def.topic) else { return };
    let received = Instant::now();
    let message_encoding = if r.encoding == "application/protobuf" { "protobuf".to_string() } else { r.encoding.clone() };
    let channel = ChannelInfo { topic: topic.to_string(), message_encoding, schema: Some(SchemaDef { name: r.schema.clone(), encoding: "protobuf".into(), data: Cow::Borrowed(&[]) }) };
    let copy = record.map(|_| r.payload.clone());
    let raw = RawMessage { channel: Arc::new(channel), log_time: *last_stamp, data: r.payload };
    let input = match decode(&raw) {
        Ok(Some(i)) => i,
        Ok(None) => return,
        Err(issue) => {
            status.bad_message(issue.kind(), &issue);
            return;
        }
    };
    // Counted once decoded: bad messages are counted by kind instead.
    status.received(def.suffix);
    let stamp = match &input {
        Input::Image(i) => Some(i.stamp_ns),
        Input::SourcePose { stamp_ns, .. } | Input::TargetPose { stamp_ns, .. } | Input::HandEye { stamp_ns, .. } => Some(*stamp_ns),
        _ => None,
    };
    if let Some(s) = stamp {
        *last_stamp = (*last_stamp).max(s);
    }
    if let (Some(rec), Some(data)) = (record, copy) {
        rec.send(topic, stamp.unwrap_or(*last_stamp), data);
    }
    match input {
        Input::Image(img) => {
            status.image_stamp(img.stamp_ns);
            if slot.put_image(img, received) {
                status.frame_dropped();
            }
        }
        other => {
            if !slot.put_input(other) {
                status.bad_message("input_queue_full", &"oldest pending pose/calibration dropped");
            }
        }
    }
}

async fn watchdog(outputs: Arc<Outputs>, status: Arc<Status>, timeout: Duration, record: Option<RecordTx>, mut stop: watch::Receiver<bool>) {
    let mut tick = tokio::time::interval(WATCHDOG_TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    // The next HOLD is due at this instant while feedback is not fresh (a fixed 20 Hz schedule).
    let mut next_hold: Option<Instant> = None;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.changed() => break,
        }
        // Fresh means from an image received within the timeout less one tick, so the HOLD is out
        // within the timeout of the last valid frame's arrival.
        let (fresh, last_valid) = status.feedback_fresh(timeout.saturating_sub(WATCHDOG_TICK));
        if fresh {
            next_hold = None;
            continue;
        }
        let now = Instant::now();
        if next_hold.is_some_and(|t| now < t) {
            continue;
        }
        next_hold = Some(match next_hold {
            Some(t) if now.duration_since(t) < HOLD_PERIOD => t + HOLD_PERIOD,
            _ => now + HOLD_PERIOD,
        });
        let reason = if last_valid.is_some() { HoldReason::StaleFeedback } else { HoldReason::NoFeedback };
        let stamp_ns = status.capture_now_ns().unwrap_or_else(wall_ns);
        let c = Command { stamp_ns, feedback_stamp_ns: last_valid, mode: CommandMode::Hold, hold_reason: Some(reason), velocity_base_xy: [0.0, 0.0], error_base_xy: None };
        let m = command_message(&c);
        if let Err(e) = outputs.command.put(m.data.clone()).await {
            status.bad_message("publish_error", &e);
        }
        if let Some(r) = &record {
            r.send(m.topic, m.log_time, m.data);
        }
        status.watchdog_hold(if last_valid.is_some() { "stale_feedback" } else { "no_feedback" });
    }
}

async fn shutdown_signal() -> Result<&'static str> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    Ok(tokio::select! {
        _ = term.recv() => "SIGTERM",
        _ = int.recv() => "SIGINT",
    })
}

async fn run(args: Args, cfg: RobotConfig, config_text: String) -> Result<()> {
    let robot_id = args.robot_id.clone().unwrap_or_else(|| cfg.topics.robot_id.clone());
    let keys = Keys::new(&cfg.topics.prefix, &robot_id);
    let model = load_model(&args, &cfg)?;
    let model_file = model.path().display().to_string();
    let mut model_meta = model.spec().metadata.clone();
    model_meta.insert("file".into(), model.path().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
    let model_json = json!({ "path": model_file, "backbone": model.spec().backbone, "input": [model.spec().input_width, model.spec().input_height], "metadata": model_meta });
    let calibration = cfg.calibration().map_err(|e| ConfigError(format!("{}: {e}", args.config.display())))?;
    let processor = FrameProcessor::new(model, cfg.stage_params(), Some(calibration), OutputOptions { images: false, annotations: true, ..OutputOptions::default() });

    let opts = session_options(&args, &cfg);
    let transport = Transport::open(&opts).await.context("opening the Zenoh session")?;
    let status = Arc::new(Status::new(robot_id.clone(), model_json, transport.id()));
    let (recorder, record) = match &args.record {
        Some(p) => {
            let (r, tx) = Recorder::start(p, &config_text, model_meta, status.clone())?;
            (Some(r), Some(tx))
        }
        None => (None, None),
    };
    let outputs = Arc::new(Outputs {
        feedback: transport.publisher(&keys.key(&keys::FEEDBACK), Payload::Protobuf("pourit.v1.Feedback"), Traffic::Control).await?,
        feedback_json: if cfg.topics.json_mirror { Some(transport.publisher(&keys.key(&keys::FEEDBACK_JSON), Payload::Json, Traffic::Control).await?) } else { None },
        command: transport.publisher(&keys.key(&keys::COMMAND), Payload::Protobuf("pourit.v1.Command"), Traffic::Control).await?,
        overlay: transport.publisher(&keys.key(&keys::OVERLAY), Payload::Protobuf("foxglove.ImageAnnotations"), Traffic::Bulk).await?,
    });
    let slot = Arc::new(Slot::default());
    // Inputs are decoded on Zenoh's receiving thread (cheap: images are decompressed by the
    // pipeline thread) and handed to the slot, without a queue or a task wake-up in between.
    let stopped = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sub = {
        let (keys, slot, status, record, stopped) = (keys.clone(), slot.clone(), status.clone(), record.clone(), stopped.clone());
        let last_stamp = std::sync::Mutex::new(0u64);
        transport
            .subscriber_callback(&keys.all(), move |r| {
                if stopped.load(std::sync::atomic::Ordering::SeqCst) {
                    return;
                }
                let mut last = match last_stamp.lock() {
                    Ok(g) => g,
                    Err(p) => p.into_inner(),
                };
                on_input(r, &keys, &slot, &status, record.as_ref(), &mut last);
            })
            .await?
    };
    let q_status = status.clone();
    let queryable = transport.json_queryable(&keys.status(), move || q_status.to_json().to_string()).await?;
    let alive = transport.liveliness(&keys.alive()).await?;

    let worker = {
        let (slot, outputs, status, record) = (slot.clone(), outputs.clone(), status.clone(), record.clone());
        std::thread::Builder::new().name("pipeline".into()).spawn(move || worker::run(slot, processor, outputs, status, record)).context("starting the pipeline thread")?
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let timeout = Duration::from_millis(cfg.control.feedback_timeout_ms);
    let dog = tokio::spawn(watchdog(outputs.clone(), status.clone(), timeout, record.clone(), stop_rx));
    tracing::info!(keys = keys.base(), zenoh_id = transport.id(), mode = ?opts.mode, listen = ?opts.listen, connect = ?opts.connect, "pourit-daemon running");

    let sig = shutdown_signal().await?;
    tracing::info!("{sig}: stopping");
    status.set_state("stopping");
    let _ = stop_tx.send(true);
    stopped.store(true, std::sync::atomic::Ordering::SeqCst);
    drop(sub);
    slot.stop();
    let _ = dog.await;
    let joined = tokio::task::spawn_blocking(move || worker.join()).await;
    if !matches!(joined, Ok(Ok(()))) {
        tracing::error!("the pipeline thread panicked");
    }
    drop(record);
    drop(alive);
    drop(queryable);
    let (received, processed, dropped) = status.frames();
    if let Some(r) = recorder {
        let path = args.record.clone().unwrap_or_default();
        let n = tokio::task::spawn_blocking(move || r.finish()).await.context("joining the recorder")??;
        tracing::info!("{}: {n} messages recorded", path.display());
    }
    drop(outputs);
    transport.close().await?;
    eprintln!("pourit-daemon: stopped ({sig}); frames received {received}, processed {processed}, dropped {dropped}");
    Ok(())
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("POURIT_LOG").unwrap_or_else(|_| "info,zenoh=warn".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let args = Args::parse();
    let (cfg, text) = match load_config(&args.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    if args.check_config {
        println!(
            "{}: valid; camera {}x{}, model {}, keys under {}/{}",
            args.config.display(),
            cfg.camera.width,
            cfg.camera.height,
            cfg.model.path,
            cfg.topics.prefix,
            cfg.topics.robot_id
        );
        return ExitCode::SUCCESS;
    }
    let rt = match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: starting the async runtime: {e}");
            return ExitCode::from(1);
        }
    };
    match rt.block_on(run(args, cfg, text)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.chain().any(|c| c.is::<ConfigError>()) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
