//! `pourit-cli`: a thin shell over the pourit crates. Each subcommand lives in `commands/`;
//! `replay`, `infer` and `bench` run the runtime's frame processor (the daemon's frame path),
//! `lift` runs core's pipeline on a given mask, the session tools use pourit-session and the
//! network tools pourit-transport.

mod commands;
mod files;
mod input_error;
mod live_view;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "pourit-cli", version, about = "PourIt! tools: replay sessions, run the CAM model, lift masks to 3D, benchmark, sessions and Zenoh tools")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Lift a liquid mask to 3D with the container pose and gravity; print JSON.
    Lift(commands::lift::LiftArgs),
    /// Run the CAM model and the whole pipeline on one image; overlay picture and JSON.
    Infer(commands::infer::InferArgs),
    /// Per-stage latency of the whole frame path over folders of frames.
    Bench(commands::bench::BenchArgs),
    /// Validate a robot.toml and print the effective configuration.
    CheckConfig(commands::check_config::CheckConfigArgs),
    /// Build a session (MCAP, format v1) from a folder of frames.
    MakeSession(commands::make_session::MakeSessionArgs),
    /// Replay a session through the live code path: output MCAP, JSON lines, overlays, summary.
    Replay(commands::replay::ReplayArgs),
    /// Channels, counts, time span and what is missing in a session.
    Info(commands::info::InfoArgs),
    /// Publish a session's inputs over Zenoh with their original timing (camera + pose estimator).
    Publish(commands::publish::PublishArgs),
    /// Record a robot's pourit keys from Zenoh into a session.
    Record(commands::record::RecordArgs),
    /// Query the status of running pourit daemons over Zenoh.
    Status(commands::status::StatusArgs),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("POURIT_LOG").unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Lift(a) => commands::lift::run(a),
        Command::CheckConfig(a) => commands::check_config::run(a),
        Command::Infer(a) => commands::infer::run(a),
        Command::Bench(a) => commands::bench::run(a),
        Command::MakeSession(a) => commands::make_session::run(a),
        Command::Replay(a) => commands::replay::run(a),
        Command::Info(a) => commands::info::run(a),
        Command::Publish(a) => commands::publish::run(a),
        Command::Record(a) => commands::record::run(a),
        Command::Status(a) => commands::status::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", input_error::report(&e));
            // Bad user input (files, values) -> 2; interrupted replay -> 130; anything else -> 1.
            if e.chain().any(|c| c.is::<commands::replay::Interrupted>()) {
                ExitCode::from(130)
            } else if e.chain().any(|c| c.is::<input_error::InputError>()) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
