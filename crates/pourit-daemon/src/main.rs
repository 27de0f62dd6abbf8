//! `pourit-daemon --config robot.toml`.
//!
//! This release validates the configuration and builds the pipeline from it (`--check-config`),
//! so a deployment's robot.toml can be verified on the robot. The live Zenoh transport is not in
//! this release: started without `--check-config`, the daemon says so and exits with code 2
//! instead of pretending to run.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use pourit_core::config::RobotConfig;
use pourit_core::pipeline::Pipeline;

#[derive(Debug, Parser)]
#[command(name = "pourit-daemon", version, about = "PourIt! live perception and pour-control daemon")]
struct Args {
    /// The robot configuration.
    #[arg(long)]
    config: PathBuf,
    /// Validate the configuration, build the pipeline, print a summary and exit.
    #[arg(long)]
    check_config: bool,
}

fn check(path: &PathBuf) -> Result<RobotConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let cfg = RobotConfig::from_toml_str(&text).with_context(|| format!("{}", path.display()))?;
    Pipeline::new(cfg.calibration()?, cfg.stage_params()).with_context(|| format!("{}: building the pipeline", path.display()))?;
    Ok(cfg)
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("POURIT_LOG").unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    match check(&args.config) {
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
        Ok(cfg) if args.check_config => {
            println!(
                "{}: valid; camera {}x{}, model {}, keys under {}/{}",
                args.config.display(),
                cfg.camera.width,
                cfg.camera.height,
                cfg.model.path,
                cfg.topics.prefix,
                cfg.topics.robot_id
            );
            ExitCode::SUCCESS
        }
        Ok(_) => {
            eprintln!("error: the live Zenoh transport is not part of this release; run with --check-config to validate {}", args.config.display());
            ExitCode::from(2)
        }
    }
}
