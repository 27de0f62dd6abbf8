//! `pourit-daemon --config robot.toml`: the live form of pourit.
//!
//! Subscribes to `<prefix>/<robot_id>/{camera/image, camera/calibration, tf/base_from_camera,
//! pose/source, pose/target}` over Zenoh (through `pourit-transport`), runs the same frame
//! processor as `pourit-cli replay` on a blocking thread (latest frame wins), and publishes
//! `feedback` (pourit.v1.Feedback), `feedback/json`, `command` (pourit.v1.Command) and `overlay`
//! (foxglove.ImageAnnotations). A watchdog publishes HOLD at a fixed rate whenever there is no
//! fresh valid feedback. Liveliness token `.../alive`, status queryable `.../status` (JSON).
//! `--viewer ADDR` also serves all of it, inputs included, to Foxglove (pourit-viewer).
//! SIGINT/SIGTERM stop it cleanly (the `--record` session is finished) with exit code 0.

mod recorder;
mod ros2_node;
mod sim_clock;
mod sink;
mod status;
mod tap;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use pourit_core::pipeline::Pipeline;
use pourit_model::CamModel;
use pourit_runtime::clock::{wall_ns, Monotonic, SimClock};
use pourit_runtime::frame_loop::{Arrival, FrameLoop, InputCopy, Intake, LoopConfig, Schedule};
use pourit_runtime::processor::{FrameProcessor, Perceiver};
use pourit_runtime::session_feed::loop_metadata;
use pourit_session::inputs::{decode, InputIssue};
use pourit_session::outputs::OutputOptions;
use pourit_ros2::cell::{Released, Ros2Cell};
use pourit_ros2::inputs::{own_message_from_input, RosInput};
use pourit_session::writer::OutMessage;
use pourit_shell::channels::Channel;
use pourit_shell::config::{RobotToml, ZenohOverrides};
use pourit_shell::model_source::ModelArgs;
use pourit_transport::keys::{self, Keys};
use pourit_transport::{Payload, SessionOptions, Traffic, Transport};
use serde_json::json;
use tokio::sync::watch;

use crate::recorder::Recorder;
use crate::ros2_node::Ros2Node;
use crate::sink::{LiveSink, Outputs};
use crate::status::{IssueLog, Status};
use crate::tap::Tap;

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
    /// Turn multicast scouting off (already the default unless robot.toml turns it on).
    #[arg(long)]
    no_multicast_scouting: bool,
    /// Robot id (default: robot.toml's topics.robot_id).
    #[arg(long)]
    robot_id: Option<String>,
    /// Record inputs and outputs into this session (MCAP, session format v1).
    #[arg(long)]
    record: Option<PathBuf>,
    /// With --record: close the open chunk and flush the file at least this often (ms), so a
    /// crash loses at most about this much of the recording.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..=60_000))]
    record_flush_ms: u64,
    #[command(flatten)]
    model: ModelArgs,
    /// Serve the live view on ADDR (e.g. 127.0.0.1:8765): a Foxglove WebSocket server the
    /// Foxglove app or Lichtblick connects to (default: robot.toml's [viewer], off). It has NO
    /// AUTHENTICATION: anyone who reaches the port sees the camera, so an address other than
    /// loopback also needs --viewer-allow-remote.
    #[arg(long, value_name = "ADDR")]
    viewer: Option<String>,
    /// Allow a --viewer (or viewer.bind) address that other hosts can reach.
    #[arg(long)]
    viewer_allow_remote: bool,
    /// Take each frame's liquid mask from the `camera/mask` key (an oracle: a simulator's or a
    /// labeller's ground truth, PNG, paired by capture stamp) instead of running the model; the
    /// mask still goes through the component filter, lifting, feedback and control.
    #[arg(long)]
    oracle_mask: bool,
    /// The loop's clock: `system` (the machine's monotonic clock) or `sim`: the time a simulator
    /// publishes on `<prefix>/<robot_id>/clock` (google.protobuf.Timestamp), like ROS's
    /// use_sim_time. With `sim`, arrival times, the watchdog's ticks and HOLD stamps, staleness
    /// and the controller's time follow the simulated time; nothing ticks before its first sample.
    #[arg(long, value_enum, default_value_t = ClockSource::System)]
    clock: ClockSource,
}

/// Where the frame loop's time comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ClockSource {
    System,
    Sim,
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

fn load_config(path: &Path) -> Result<(RobotToml, String)> {
    let (cfg, text) = pourit_shell::config::read(path).map_err(|e| match e {
        e @ pourit_shell::config::ConfigError::Read { .. } => ConfigError(e.to_string()),
        e => ConfigError(format!("{}: {e}", path.display())),
    })?;
    let cal = cfg.core.calibration().map_err(|e| ConfigError(format!("{}: {e}", path.display())))?;
    Pipeline::new(cal, cfg.core.stage_params()).map_err(|e| ConfigError(format!("{}: building the pipeline: {e}", path.display())))?;
    Ok((cfg, text))
}

fn session_options(args: &Args, cfg: &RobotToml) -> SessionOptions {
    let o = ZenohOverrides { config_file: args.zenoh_config.clone(), mode: args.mode.clone(), connect: args.connect.clone(), listen: args.listen.clone(), no_multicast_scouting: args.no_multicast_scouting };
    pourit_shell::config::session_options(&args.config, &cfg.zenoh, &o)
}

/// The live view's options, `None` when it is off (robot.toml's [viewer] with --viewer's address).
fn viewer_options(args: &Args, cfg: &RobotToml) -> Result<Option<pourit_viewer::ServerOptions>> {
    pourit_shell::viewer::viewer_options(&cfg.viewer, args.viewer.as_deref(), args.viewer_allow_remote).map_err(|e| ConfigError(format!("{}: {e}", args.config.display())).into())
}

/// Starts the live view with robot.toml's calibration and hand-eye as its first (latched)
/// messages, so a viewer has the tf tree before any frame.
fn start_viewer(o: pourit_viewer::ServerOptions, cfg: &RobotToml, robot_id: &str, model_meta: &std::collections::BTreeMap<String, String>) -> Result<Arc<pourit_viewer::Viewer>> {
    use pourit_session::topics::{self, Topic};
    let metadata = [("robot_id".to_string(), robot_id.to_string()), ("model".to_string(), model_meta.get("file").cloned().unwrap_or_default())].into();
    let viewer = Arc::new(pourit_shell::viewer::start_viewer(o, "pourit-daemon", metadata, &tokio::runtime::Handle::current()).map_err(|e| ConfigError(e.to_string()))?);
    let cal = cfg.core.calibration().map_err(|e| ConfigError(e.to_string()))?;
    let k = pourit_session::outputs::calibration(0, &cal.intrinsics);
    let tf = pourit_session::outputs::frame_transform(0, topics::BASE_FRAME, topics::CAMERA_FRAME, &cal.base_from_camera);
    viewer.send(topics::CALIBRATION, &Topic::Calibration.schema(), 0, &pourit_session::writer::encode(&k)?);
    viewer.send(topics::HAND_EYE, &Topic::HandEye.schema(), 0, &pourit_session::writer::encode(&tf)?);
    Ok(viewer)
}

/// An interval that skips missed ticks (a late tick is not made up in a burst).
fn ticker(period: Duration) -> tokio::time::Interval {
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tick
}

/// Waits for the next tick; `false` once `stop` fires.
async fn next_tick(tick: &mut tokio::time::Interval, stop: &mut watch::Receiver<bool>) -> bool {
    tokio::select! {
        _ = tick.tick() => true,
        _ = stop.changed() => false,
    }
}

/// Sends the status document to the live view every `period`.
async fn status_to_viewer(viewer: Arc<pourit_viewer::Viewer>, status: Arc<Status>, period: Duration, mut stop: watch::Receiver<bool>) {
    let schema = pourit_viewer::status_schema();
    let mut tick = ticker(period);
    while next_tick(&mut tick, &mut stop).await {
        viewer.send(pourit_viewer::STATUS_TOPIC, &schema, wall_ns(), status.to_json().to_string().as_bytes());
    }
}

fn model(args: &Args, cfg: &RobotToml) -> Result<CamModel> {
    args.model.load(Some((&args.config, &cfg.model))).map_err(|e| ConfigError(e.to_string()).into())
}

/// The Zenoh callback's side of the frame loop: decodes each sample by its key's channel, its
/// schema and its bytes, and hands it to the loop's intake.
struct ZenohIntake {
    keys: Keys,
    intake: Intake,
    log: Arc<IssueLog>,
    /// The latest capture stamp seen: the stamp of messages that carry none (calibration).
    last_stamp: Mutex<u64>,
    /// Whether the recorder or the live view want the inputs' bytes.
    copy_inputs: bool,
    /// `--clock sim`: the simulated clock the `clock` key sets.
    sim_clock: Option<SimClock>,
    clock_key: String,
    /// `[ros2]`'s input topics and the tf buffer their images wait in (samples come through
    /// [`ZenohIntake::on_ros2_sample`]).
    ros2: Mutex<Ros2Cell>,
    /// The clock the tf wait is measured on (monotonic; the wait is about arrival, not capture).
    started: std::time::Instant,
}

impl ZenohIntake {
    fn bad(&self, kind: &str, detail: &dyn std::fmt::Display) {
        self.intake.bad_input(kind);
        self.log.log(kind, detail);
    }

    fn on_sample(&self, r: pourit_transport::Received) {
        if r.key == self.clock_key {
            if let Err(issue) = sim_clock::take(self.sim_clock.as_ref(), &r.encoding, &r.schema, &r.payload) {
                self.bad(issue.kind(), &issue);
            }
            return;
        }
        let Some(def) = self.keys.def_of(&r.key) else {
            if !self.keys.is_service(&r.key) {
                self.bad("unknown_key", &r.key);
            }
            return;
        };
        // Our own outputs come back through the wildcard subscriber.
        let Some(topic) = Channel::of_key(def).filter(|_| def.input).and_then(|c| c.topic) else { return };
        let mut last_stamp = match self.last_stamp.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let decoded = if r.encoding == "application/protobuf" {
            decode(topic, &r.schema, &r.payload, *last_stamp)
        } else {
            Err(InputIssue::WrongSchema { topic, expected: topic.schema_name(), got: format!("{} ({})", r.schema, r.encoding) })
        };
        let input = match decoded {
            Ok(Some(i)) => i,
            Ok(None) => return,
            Err(issue) => {
                drop(last_stamp);
                self.bad(issue.kind(), &issue);
                return;
            }
        };
        let stamp = input.stamp_ns();
        if let Some(s) = stamp {
            *last_stamp = (*last_stamp).max(s);
        }
        let log_time = stamp.unwrap_or(*last_stamp);
        drop(last_stamp);
        let copy = self.copy_inputs.then(|| InputCopy { schema: topic.other_schema(&r.schema), message: OutMessage { topic, log_time, data: r.payload } });
        self.arrive(Arrival { input, copy });
    }

    fn arrive(&self, a: Arrival) {
        if !self.intake.send(a) {
            self.log.log("input_queue_full", &"the frame loop's intake is full: input dropped");
        }
    }

    /// A sample of a `[ros2]` input topic: checked (attachment, type, hash), decoded by the same
    /// decoder as rosbag2 replay, through the same tf buffer, and kept in the own format for the
    /// recorder and the viewer.
    fn on_ros2_sample(&self, role: RosInput, r: pourit_transport::Received) {
        let mut cell = match self.ros2.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        if let Err(problem) = ros2_node::check_sample(role, &r) {
            let issue = problem.on(cell.inputs().topic(role));
            drop(cell);
            self.bad(issue.kind(), &issue);
            return;
        }
        let last = *self.last_stamp.lock().unwrap_or_else(|p| p.into_inner());
        let released = cell.message(role, role.type_name(), &r.payload, last, self.now_ns());
        drop(cell);
        self.take_ros2(released);
    }

    fn now_ns(&self) -> u64 {
        u64::try_from(self.started.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    /// Releases the images whose tf wait is over although no ROS message came (a silent /tf).
    fn expire_ros2(&self) {
        let mut cell = match self.ros2.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        if cell.waiting() == 0 {
            return;
        }
        let released = cell.expire(self.now_ns());
        drop(cell);
        self.take_ros2(released);
    }

    fn take_ros2(&self, released: Released) {
        for issue in &released.issues {
            self.bad(issue.kind(), issue);
        }
        let mut last_stamp = match self.last_stamp.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let mut arrivals = Vec::with_capacity(released.inputs.len());
        for input in released.inputs {
            if let Some(s) = input.stamp_ns() {
                *last_stamp = (*last_stamp).max(s);
            }
            let log_time = input.stamp_ns().unwrap_or(*last_stamp);
            let copy = if self.copy_inputs { own_message_from_input(&input, log_time).map(|(message, schema)| InputCopy { message, schema }) } else { None };
            arrivals.push(Arrival { input, copy });
        }
        drop(last_stamp);
        for a in arrivals {
            self.arrive(a);
        }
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

async fn run(args: Args, cfg: RobotToml, config_text: String) -> Result<()> {
    let clock = Monotonic::anchored();
    let calibration = cfg.core.calibration().map_err(|e| ConfigError(format!("{}: {e}", args.config.display())))?;
    let jobs = cfg.frame_loop.jobs;
    if args.oracle_mask {
        let model_json = json!({ "perception": "oracle_mask" });
        let meta = [("perception".to_string(), "oracle_mask".to_string())].into();
        let processor = FrameProcessor::new(cfg.core.stage_params(), Some(calibration), OutputOptions::live()).with_oracle_masks();
        serve(args, cfg, config_text, processor, (0..jobs).map(|_| None).collect(), model_json, meta, clock).await
    } else {
        let mut perceivers: Vec<Option<Box<dyn Perceiver>>> = Vec::new();
        let first = model(&args, &cfg)?;
        let model_file = first.path().display().to_string();
        let mut meta = first.spec().metadata.clone();
        meta.insert("file".into(), first.path().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        let model_json = json!({ "path": model_file, "backbone": first.spec().backbone, "input": [first.spec().input_width, first.spec().input_height], "metadata": meta });
        perceivers.push(Some(Box::new(first)));
        for _ in 1..jobs {
            perceivers.push(Some(Box::new(model(&args, &cfg)?)));
        }
        let processor = FrameProcessor::new(cfg.core.stage_params(), Some(calibration), OutputOptions::live());
        serve(args, cfg, config_text, processor, perceivers, model_json, meta, clock).await
    }
}

/// Runs the daemon around the frame loop until SIGINT/SIGTERM.
#[allow(clippy::too_many_arguments)]
async fn serve(
    args: Args,
    cfg: RobotToml,
    config_text: String,
    processor: FrameProcessor,
    perceivers: Vec<Option<Box<dyn Perceiver>>>,
    model_json: serde_json::Value,
    model_meta: std::collections::BTreeMap<String, String>,
    clock: Monotonic,
) -> Result<()> {
    let robot_id = args.robot_id.clone().unwrap_or_else(|| cfg.topics.robot_id.clone());
    let keys = Keys::new(&cfg.topics.prefix, &robot_id);
    let opts = session_options(&args, &cfg);
    // Refused here (exit 2) rather than by the session: a configuration that asks for security
    // it would not get is a configuration error.
    opts.zenoh_config().map_err(|e| ConfigError(e.to_string()))?;
    let loop_cfg = LoopConfig {
        schedule: Schedule::Live,
        jobs: perceivers.len(),
        watchdog: cfg.watchdog.timing(&cfg.core.control),
        accept_input_calibration: cfg.zenoh.accept_network_calibration,
        intake_capacity: cfg.frame_loop.intake_queue,
    };
    let mut frame_loop = FrameLoop::start(loop_cfg, processor, perceivers, Arc::new(clock)).context("starting the frame loop")?;
    let transport = Transport::open(&opts).await.context("opening the Zenoh session")?;
    let stats = frame_loop.stats();
    let status = Arc::new(Status::new(clock, robot_id.clone(), model_json, transport.id(), stats.clone()));
    let log = Arc::new(IssueLog::new(clock));
    let viewer = match viewer_options(&args, &cfg)? {
        Some(o) => Some(start_viewer(o, &cfg, &robot_id, &model_meta)?),
        None => None,
    };
    let loop_meta = loop_metadata(frame_loop.config());
    let (recorder, record) = match &args.record {
        Some(p) => {
            let (r, tx) = Recorder::start(p, &config_text, model_meta, loop_meta, status.clone(), Duration::from_millis(args.record_flush_ms))?;
            (Some(r), Some(tx))
        }
        None => (None, None),
    };
    if let Some(v) = &viewer {
        status.attach_viewer(v.clone());
    }
    let tap = Tap { record, viewer: viewer.clone() };
    let publisher = |def: keys::KeyDef, traffic: Traffic| {
        let payload = Channel::of_key(def).and_then(|c| c.schema()).map_or(Payload::Json, Payload::Protobuf);
        let key = keys.key(&def);
        let transport = &transport;
        async move { transport.publisher(&key, payload, traffic).await }
    };
    // Inputs are decoded on Zenoh's receiving thread (cheap: pictures are decompressed by the
    // workers) and handed to the loop's intake, which never blocks.
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sim_clock = (args.clock == ClockSource::Sim).then(SimClock::new);
    let intake = {
        Arc::new(ZenohIntake {
            keys: keys.clone(),
            intake: frame_loop.intake(),
            log: log.clone(),
            last_stamp: Mutex::new(0),
            copy_inputs: tap.record.is_some() || tap.viewer.is_some(),
            sim_clock: sim_clock.clone(),
            clock_key: keys.clock(),
            ros2: Mutex::new(Ros2Cell::new(&cfg.ros2)),
            started: std::time::Instant::now(),
        })
    };
    let ros2_node = if cfg.ros2.enabled {
        // Images waiting for transforms go out when their wait is over even if /tf falls silent.
        {
            let intake = intake.clone();
            let stop = stop.clone();
            let period = std::time::Duration::from_millis((cfg.ros2.tf_wait_ms / 5).clamp(1, 10));
            tokio::spawn(async move {
                let mut every = tokio::time::interval(period);
                while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                    every.tick().await;
                    intake.expire_ros2();
                }
            });
        }
        let intake = intake.clone();
        let stop = stop.clone();
        let on_sample = Arc::new(move |role, r| {
            if !stop.load(std::sync::atomic::Ordering::SeqCst) {
                intake.on_ros2_sample(role, r);
            }
        });
        let node = Ros2Node::start(&transport, &cfg.ros2, on_sample).await.context("declaring the ROS 2 node ([ros2])")?;
        tracing::info!(node = %node.tokens[0], entities = node.tokens.len() - 1, "ROS 2 node declared (rmw_zenoh)");
        Some(node)
    } else {
        None
    };
    let outputs = Arc::new(Outputs {
        feedback: publisher(keys::FEEDBACK, Traffic::Latest).await?,
        feedback_json: if cfg.topics.json_mirror { Some(publisher(keys::FEEDBACK_JSON, Traffic::Latest).await?) } else { None },
        command: publisher(keys::COMMAND, Traffic::Command).await?,
        overlay: publisher(keys::OVERLAY, Traffic::Bulk).await?,
        ros2: ros2_node,
    });
    let sub = {
        let intake = intake.clone();
        let stop = stop.clone();
        transport
            .subscriber_callback(&keys.all(), move |r| {
                if !stop.load(std::sync::atomic::Ordering::SeqCst) {
                    intake.on_sample(r);
                }
            })
            .await?
    };
    let q_status = status.clone();
    let queryable = transport.json_queryable(&keys.status(), move || q_status.to_json().to_string()).await?;
    let alive = transport.liveliness(&keys.alive()).await?;

    let frame_thread = {
        let mut sink = LiveSink::new(outputs.clone(), tap.clone(), log.clone(), stats.clone());
        let stop = stop.clone();
        let loop_clock: Box<dyn pourit_core::pipeline::Stopwatch + Send> = match sim_clock.clone() {
            Some(c) => Box::new(c),
            None => Box::new(clock),
        };
        std::thread::Builder::new()
            .name("pourit-loop".into())
            .spawn(move || {
                let result = frame_loop.run_live(loop_clock.as_ref(), &stop, &mut sink);
                let stopped = frame_loop.stop();
                result.and(stopped.map(|_| ()))
            })
            .context("starting the frame loop's thread")?
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let viewer_task = viewer.clone().map(|v| tokio::spawn(status_to_viewer(v, status.clone(), Duration::from_millis(cfg.viewer.status_period_ms), stop_rx.clone())));
    tracing::info!(keys = keys.base(), clock = ?args.clock, zenoh_id = transport.id(), mode = ?opts.mode, listen = ?opts.listen, connect = ?opts.connect, "pourit-daemon running");

    let sig = shutdown_signal().await?;
    tracing::info!("{sig}: stopping");
    status.set_stopping();
    let _ = stop_tx.send(true);
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    drop(sub);
    match tokio::task::spawn_blocking(move || frame_thread.join()).await {
        Ok(Ok(Ok(()))) => {}
        Ok(Ok(Err(e))) => tracing::error!("the frame loop stopped: {e}"),
        _ => tracing::error!("the frame loop's thread panicked"),
    }
    if let Some(t) = viewer_task {
        let _ = t.await;
    }
    if let Some(v) = &viewer {
        v.shutdown();
    }
    drop(tap);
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
        // What the daemon would load: the Zenoh configuration and (unless oracle masks replace
        // it) the model with its ONNX Runtime library.
        let loaded = viewer_options(&args, &cfg).and_then(|_| session_options(&args, &cfg).zenoh_config().map_err(|e| anyhow::Error::new(ConfigError(e.to_string())))).and_then(|_| {
            if args.oracle_mask {
                Ok("oracle masks (no model)".to_string())
            } else {
                model(&args, &cfg).map(|m| m.path().display().to_string())
            }
        });
        let perception = match loaded {
            Ok(p) => p,
            Err(e) => {
                eprintln!("error: {e:#}");
                return ExitCode::from(2);
            }
        };
        println!("{}: valid; camera {}x{}, perception {perception}, keys under {}/{}", args.config.display(), cfg.core.camera.width, cfg.core.camera.height, cfg.topics.prefix, cfg.topics.robot_id);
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
