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

mod intake;
mod recorder;
mod ros2_node;
mod serve;
mod sim_clock;
mod sink;
mod status;
mod tap;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use pourit_model::CamModel;
use pourit_runtime::clock::Monotonic;
use pourit_shell::config::{RobotConfig, ZenohOverrides};
use pourit_shell::model_source::ModelArgs;
use pourit_shell::perceivers::Perceivers;
use pourit_transport::ZenohOptions;

#[derive(Debug, Parser)]
#[command(name = "pourit-daemon", version, about = "PourIt! live perception and pour-control daemon (Zenoh)")]
struct Args {
    /// The robot configuration.
    #[arg(long)]
    config: PathBuf,
    /// Validate the configuration, build the pipeline, print a summary and exit.
    #[arg(long)]
    check_config: bool,
    #[command(flatten)]
    zenoh: ZenohOverrides,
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

/// A configuration problem (exit code 2): the refusing owner's typed error, kept whole as the
/// source (`at` adds the file it is about as context).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
struct ConfigError(Box<dyn std::error::Error + Send + Sync>);

impl ConfigError {
    fn new(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self(Box::new(e))
    }

    /// `e`, about the file at `path`.
    fn at(path: &Path, e: impl std::error::Error + Send + Sync + 'static) -> anyhow::Error {
        anyhow::Error::new(Self::new(e)).context(path.display().to_string())
    }
}

fn load_config(path: &Path) -> Result<(RobotConfig, String)> {
    let (cfg, text) = pourit_shell::config::read(path).map_err(|e| match e {
        e @ pourit_shell::config::ConfigError::Read { .. } => anyhow::Error::new(ConfigError::new(e)),
        e => ConfigError::at(path, e),
    })?;
    // Every section was validated by its owner while loading (the stage parameters into
    // `cfg.core.params()`, the calibration by `cfg.core.calibration()`'s checks): nothing to
    // build on trial here.
    Ok((cfg, text))
}

fn zenoh_options(args: &Args, cfg: &RobotConfig) -> ZenohOptions {
    pourit_shell::config::zenoh_options(&args.config, &cfg.zenoh, &args.zenoh)
}

/// The live view's options, `None` when it is off (robot.toml's [viewer] with --viewer's address).
fn viewer_options(args: &Args, cfg: &RobotConfig) -> Result<Option<pourit_viewer::ServerOptions>> {
    pourit_shell::viewer::viewer_options(&cfg.viewer, args.viewer.as_deref(), args.viewer_allow_remote).map_err(|e| ConfigError::at(&args.config, e))
}

fn model(args: &Args, cfg: &RobotConfig) -> Result<CamModel> {
    args.model.load(Some((&args.config, &cfg.model))).map_err(|e| ConfigError::new(e).into())
}

async fn run(args: Args, cfg: RobotConfig, config_text: String) -> Result<()> {
    let calibration = cfg.core.calibration().map_err(|e| ConfigError::at(&args.config, e))?;
    let perceivers = if args.oracle_mask { Perceivers::oracle_masks(cfg.frame_loop.daemon_jobs()) } else { Perceivers::models(cfg.frame_loop.daemon_jobs(), || model(&args, &cfg))? };
    let processor = perceivers.processor(cfg.core.params(), Some(calibration));
    serve::serve(args, cfg, config_text, processor, perceivers, Monotonic::anchored()).await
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
        let loaded = viewer_options(&args, &cfg).and_then(|_| zenoh_options(&args, &cfg).zenoh_config().map_err(|e| anyhow::Error::new(ConfigError::new(e)))).and_then(|_| {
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
