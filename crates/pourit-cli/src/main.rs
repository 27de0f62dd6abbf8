//! `pourit-cli`: thin shell over pourit-core. Each subcommand lives in `commands/`.

mod clock;
mod commands;
mod files;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "pourit-cli", version, about = "PourIt! tools: run the CAM model, lift masks to 3D, check configurations")]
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
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // Bad user input (files, values) -> 2; anything else -> 1.
            if e.chain().any(|c| c.is::<files::InputError>()) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
