//! `pourit-cli check-config robot.toml`: validate a configuration and print it with every default
//! filled in, so what the daemon will run with is visible before deployment.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use pourit_shell::model_source::ModelArgs;

use crate::files::read_config;
use crate::input_error::InputError;

#[derive(Debug, Args)]
pub struct CheckConfigArgs {
    /// The robot.toml to check.
    pub config: PathBuf,
}

pub fn run(args: &CheckConfigArgs) -> Result<()> {
    let cfg = read_config(&args.config)?;
    // What the daemon would load: its model with the ONNX Runtime library, and the Zenoh file.
    let model = ModelArgs::default().load(Some((&args.config, &cfg.model))).map_err(InputError::from)?;
    // The Zenoh configuration the daemon would build, with its security requirements checked.
    pourit_shell::config::zenoh_options(&args.config, &cfg.zenoh, &Default::default())
        .zenoh_config()
        .map_err(|source| InputError::Zenoh { path: args.config.clone(), source })?;
    println!("# model {} loads ({})", model.path().display(), model.spec().backbone);
    let effective = toml_like(&serde_json::to_value(&cfg)?);
    println!("# {}: valid. Effective configuration (defaults filled in):", args.config.display());
    print!("{effective}");
    Ok(())
}

/// Renders the effective configuration as TOML-style sections (JSON values on the right).
fn toml_like(v: &serde_json::Value) -> String {
    let mut out = String::new();
    if let serde_json::Value::Object(sections) = v {
        for (name, body) in sections {
            out.push_str(&format!("\n[{name}]\n"));
            if let serde_json::Value::Object(fields) = body {
                for (k, val) in fields {
                    out.push_str(&format!("{k} = {val}\n"));
                }
            }
        }
    }
    out
}
