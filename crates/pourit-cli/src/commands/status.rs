//! `pourit-cli status`: the running daemons (liveliness tokens `<prefix>/*/alive`) and their
//! status documents (queryable `<prefix>/<robot>/status`), printed as one JSON array.

use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use pourit_transport::Transport;
use serde_json::{json, Value};

use crate::commands::publish::{runtime, NetArgs};

#[derive(Debug, Args)]
pub struct StatusArgs {
    /// Every robot under the prefix instead of --robot-id.
    #[arg(long)]
    pub all: bool,
    /// How long to wait for answers (ms).
    #[arg(long, default_value_t = 1000)]
    pub timeout_ms: u64,
    #[command(flatten)]
    pub net: NetArgs,
}

/// No daemon answered (exit code 1 with a message).
#[derive(Debug)]
pub struct NoDaemon(pub String);

impl std::fmt::Display for NoDaemon {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "no pourit-daemon answered on {}", self.0)
    }
}

impl std::error::Error for NoDaemon {}

pub fn run(args: &StatusArgs) -> Result<()> {
    runtime()?.block_on(status(args))
}

async fn status(args: &StatusArgs) -> Result<()> {
    let robot = if args.all { "*".to_string() } else { args.net.robot_id.clone() };
    let base = format!("{}/{robot}", args.net.prefix.trim_end_matches('/'));
    let transport = Transport::open(&args.net.zenoh_options()).await.context("opening the Zenoh session")?;
    let timeout = Duration::from_millis(args.timeout_ms);
    // Discovery of the other peers takes a moment after opening.
    let mut alive = Vec::new();
    let mut replies = Vec::new();
    let deadline = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < deadline {
        alive = transport.alive(&format!("{base}/alive"), timeout).await?;
        replies = transport.query(&format!("{base}/status"), timeout).await?;
        if !alive.is_empty() || !replies.is_empty() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    transport.close().await?;
    let docs: Vec<Value> = replies
        .iter()
        .map(|(key, text)| {
            let status = serde_json::from_str::<Value>(text).unwrap_or_else(|e| json!({ "unparsable": e.to_string(), "text": text }));
            let token = format!("{}/alive", key.trim_end_matches("/status"));
            json!({ "key": key, "alive": alive.contains(&token), "status": status })
        })
        .collect();
    let silent: Vec<&String> = alive.iter().filter(|a| !replies.iter().any(|(k, _)| format!("{}/alive", k.trim_end_matches("/status")) == **a)).collect();
    println!("{}", serde_json::to_string_pretty(&json!({ "daemons": docs, "alive_without_status": silent }))?);
    if docs.is_empty() && silent.is_empty() {
        return Err(NoDaemon(base).into());
    }
    Ok(())
}
