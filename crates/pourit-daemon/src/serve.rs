//! The daemon around the frame loop: the Zenoh session, the frame loop's thread, the outputs and
//! inputs, the recorder and the live view, until SIGINT/SIGTERM; then each stopped in order (inputs
//! first, the loop drained, the recording finished, the session closed).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use pourit_runtime::clock::{wall_ns, Monotonic, SimClock};
use pourit_runtime::frame_loop::{FrameLoop, LoopConfig, Schedule};
use pourit_runtime::processor::FrameProcessor;
use pourit_runtime::session_feed::loop_metadata;
use pourit_shell::channels::Channel;
use pourit_shell::config::RobotConfig;
use pourit_shell::perceivers::Perceivers;
use pourit_transport::keys::{self, Keys};
use pourit_transport::{Payload, Traffic, Transport};
use tokio::sync::watch;

use crate::intake::ZenohIntake;
use crate::recorder::Recorder;
use crate::ros2_node::Ros2Node;
use crate::sink::{LiveSink, Outputs};
use crate::status::{IssueLog, Status};
use crate::tap::Tap;
use crate::{zenoh_options, viewer_options, Args, ClockSource, ConfigError};

/// Runs the daemon around the frame loop until SIGINT/SIGTERM.
pub(crate) async fn serve(args: Args, cfg: RobotConfig, config_text: String, processor: FrameProcessor, perceivers: Perceivers, clock: Monotonic) -> Result<()> {
    let robot_id = args.robot_id.clone().unwrap_or_else(|| cfg.topics.robot_id.clone());
    let keys = Keys::new(&cfg.topics.prefix, &robot_id);
    let opts = zenoh_options(&args, &cfg);
    // Refused here (exit 2) rather than by the session: a configuration that asks for security
    // it would not get is a configuration error.
    opts.zenoh_config().map_err(ConfigError::new)?;
    let loop_cfg = LoopConfig {
        schedule: Schedule::Live,
        jobs: perceivers.perceivers.len(),
        watchdog: cfg.watchdog.timing(&cfg.core.control),
        accept_input_calibration: cfg.zenoh.accept_network_calibration,
        intake_capacity: cfg.frame_loop.intake_queue,
    };
    let frame_loop = FrameLoop::start(loop_cfg, processor, perceivers.perceivers, Arc::new(clock)).context("starting the frame loop")?;
    let transport = Transport::open(&opts).await.context("opening the Zenoh session")?;
    let stats = frame_loop.stats();
    let status = Arc::new(Status::new(clock, robot_id.clone(), perceivers.model_json, transport.id(), stats.clone()));
    let log = Arc::new(IssueLog::new(clock));
    let viewer = match viewer_options(&args, &cfg)? {
        Some(o) => Some(start_viewer(o, &cfg, &robot_id, &perceivers.model_meta)?),
        None => None,
    };
    if let Some(v) = &viewer {
        status.attach_viewer(v.clone());
    }
    let (recorder, record) = match &args.record {
        Some(p) => {
            let flush = Duration::from_millis(args.record_flush_ms);
            let (r, tx) = Recorder::start(p, &config_text, perceivers.model_meta, loop_metadata(frame_loop.config()), status.clone(), flush)?;
            (Some(r), Some(tx))
        }
        None => (None, None),
    };
    let tap = Tap { record, viewer: viewer.clone() };
    // Inputs are decoded on Zenoh's receiving thread (cheap: pictures are decompressed by the
    // workers) and handed to the loop's intake, which never blocks.
    let stop = Arc::new(AtomicBool::new(false));
    let sim_clock = (args.clock == ClockSource::Sim).then(SimClock::new);
    let copy_inputs = tap.record.is_some() || tap.viewer.is_some();
    let intake = Arc::new(ZenohIntake::new(&keys, frame_loop.intake(), log.clone(), copy_inputs, sim_clock.clone(), &cfg.ros2));
    let outputs = Arc::new(open_outputs(&transport, &keys, &cfg, &intake, &stop).await?);
    let inputs = Inputs::open(&transport, &keys, &intake, &stop, &status).await?;
    let sink = LiveSink::new(outputs.clone(), tap.clone(), log.clone(), stats);
    let frame_thread = spawn_frame_loop(frame_loop, sink, sim_clock, clock, stop.clone())?;
    let (stop_tx, stop_rx) = watch::channel(false);
    let viewer_task = viewer.clone().map(|v| tokio::spawn(status_to_viewer(v, status.clone(), Duration::from_millis(cfg.viewer.status_period_ms), stop_rx)));
    tracing::info!(keys = keys.base(), clock = ?args.clock, zenoh_id = transport.id(), mode = ?opts.mode, listen = ?opts.listen, connect = ?opts.connect, "pourit-daemon running");

    let sig = shutdown_signal().await?;
    tracing::info!("{sig}: stopping");
    status.set_stopping();
    let _ = stop_tx.send(true);
    stop.store(true, Ordering::SeqCst);
    drop(inputs.subscriber);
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
    drop(inputs.services);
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

/// The publishers of the daemon's outputs, and with `[ros2]` the ROS 2 node (its subscriptions
/// feed `intake`; an expiry task releases images whose tf wait is over even if /tf falls silent).
async fn open_outputs(transport: &Transport, keys: &Keys, cfg: &RobotConfig, intake: &Arc<ZenohIntake>, stop: &Arc<AtomicBool>) -> Result<Outputs> {
    let publisher = |def: keys::KeyDef, traffic: Traffic| {
        let payload = Channel::of_key(def).and_then(|c| c.schema()).map_or(Payload::Json, Payload::Protobuf);
        let key = keys.key(&def);
        async move { transport.publisher(&key, payload, traffic).await }
    };
    let ros2 = if cfg.ros2.enabled {
        {
            let (intake, stop) = (intake.clone(), stop.clone());
            let period = Duration::from_millis((cfg.ros2.tf_wait_ms / 5).clamp(1, 10));
            tokio::spawn(async move {
                let mut every = tokio::time::interval(period);
                while !stop.load(Ordering::SeqCst) {
                    every.tick().await;
                    intake.expire_ros2();
                }
            });
        }
        let (intake, stop) = (intake.clone(), stop.clone());
        let on_sample = Arc::new(move |role, r| {
            if !stop.load(Ordering::SeqCst) {
                intake.on_ros2_sample(role, r);
            }
        });
        let node = Ros2Node::start(transport, &cfg.ros2, on_sample).await.context("declaring the ROS 2 node ([ros2])")?;
        tracing::info!(node = %node.tokens[0], entities = node.tokens.len() - 1, "ROS 2 node declared (rmw_zenoh)");
        Some(node)
    } else {
        None
    };
    Ok(Outputs {
        feedback: publisher(keys::FEEDBACK, Traffic::Latest).await?,
        feedback_json: if cfg.topics.json_mirror { Some(publisher(keys::FEEDBACK_JSON, Traffic::Latest).await?) } else { None },
        command: publisher(keys::COMMAND, Traffic::Command).await?,
        overlay: publisher(keys::OVERLAY, Traffic::Bulk).await?,
        ros2,
    })
}

/// What reaches the daemon from the network: the wildcard subscriber of its inputs, and the
/// status queryable and liveliness token (services, dropped after the loop has stopped).
struct Inputs {
    subscriber: pourit_transport::CallbackSubscriber,
    services: (pourit_transport::Queryable, pourit_transport::Alive),
}

impl Inputs {
    async fn open(transport: &Transport, keys: &Keys, intake: &Arc<ZenohIntake>, stop: &Arc<AtomicBool>, status: &Arc<Status>) -> Result<Self> {
        let (intake, stop) = (intake.clone(), stop.clone());
        let subscriber = transport
            .subscriber_callback(&keys.all(), move |r| {
                if !stop.load(Ordering::SeqCst) {
                    intake.on_sample(r);
                }
            })
            .await?;
        let status = status.clone();
        let queryable = transport.json_queryable(&keys.status(), move || status.to_json().to_string()).await?;
        let alive = transport.liveliness(&keys.alive()).await?;
        Ok(Self { subscriber, services: (queryable, alive) })
    }
}

/// The frame loop on its own thread, on the simulated clock when `--clock sim`.
fn spawn_frame_loop(mut frame_loop: FrameLoop, mut sink: LiveSink, sim_clock: Option<SimClock>, clock: Monotonic, stop: Arc<AtomicBool>) -> Result<std::thread::JoinHandle<Result<(), pourit_runtime::frame_loop::LoopError>>> {
    let loop_clock: Box<dyn pourit_core::pipeline::Stopwatch + Send> = match sim_clock {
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
        .context("starting the frame loop's thread")
}

/// Starts the live view with robot.toml's calibration and hand-eye as its first (latched)
/// messages, so a viewer has the tf tree before any frame.
fn start_viewer(o: pourit_viewer::ServerOptions, cfg: &RobotConfig, robot_id: &str, model_meta: &std::collections::BTreeMap<String, String>) -> Result<Arc<pourit_viewer::Viewer>> {
    use pourit_session::topics::{self, Topic};
    let metadata = [("robot_id".to_string(), robot_id.to_string()), ("model".to_string(), model_meta.get("file").cloned().unwrap_or_default())].into();
    let viewer = Arc::new(pourit_shell::viewer::start_viewer(o, "pourit-daemon", metadata, &tokio::runtime::Handle::current()).map_err(ConfigError::new)?);
    let cal = cfg.core.calibration().map_err(ConfigError::new)?;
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

async fn shutdown_signal() -> Result<&'static str> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    Ok(tokio::select! {
        _ = term.recv() => "SIGTERM",
        _ = int.recv() => "SIGINT",
    })
}
