//! `cargo run -p pourit-arm --example arm_watch -- --robot-id robot1 [--zenoh-config FILE]
//! [--connect EP] [--clock synced|arrival] [--jsonl OUT] [--duration S]`
//!
//! The Rust arm client as an arm would run it: every received command's decision, every
//! liveliness change and every change of the order (polled at `--poll-hz`) as one JSON line, in
//! the same format as the Python `pourit-arm watch` (docs/arm.md), then a summary line. A real
//! arm calls [`ArmClient::order`] from its control cycle instead of printing.

use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use clap::Parser;
use pourit_arm::client::Event;
use pourit_arm::gate::Mode;
use pourit_arm::{ArmClient, ClockMode, Decision, GateConfig, Order};
use pourit_transport::ZenohOptions;
use serde_json::{json, Value};

#[derive(Debug, Parser)]
struct Args {
    #[arg(long)]
    robot_id: String,
    #[arg(long, default_value = "pourit/v1")]
    prefix: String,
    /// Zenoh JSON5 file (endpoints, credentials).
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    #[arg(long)]
    mode: Option<pourit_transport::Mode>,
    /// Endpoint to connect to (repeatable; default tcp/127.0.0.1:7447 without a file).
    #[arg(long)]
    connect: Vec<String>,
    /// synced (chrony/PTP) or arrival (no clock sync).
    #[arg(long, default_value = "synced")]
    clock: ClockMode,
    #[arg(long, default_value_t = 1000)]
    max_lifetime_ms: u64,
    #[arg(long, default_value_t = 200)]
    drift_ppm: u64,
    #[arg(long, default_value_t = 200.0)]
    poll_hz: f64,
    /// Declare the subscribers again while the daemon's token is missing this long (s; 0: never).
    #[arg(long, default_value_t = 1.0)]
    resubscribe_s: f64,
    /// JSON lines here (default: standard output).
    #[arg(long)]
    jsonl: Option<PathBuf>,
    /// Stop after this many seconds (default: at SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
}

type Lines = Arc<Mutex<Box<dyn Write + Send>>>;

fn write(lines: &Lines, v: Value) {
    let mut w = match lines.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    };
    let _ = writeln!(w, "{v}");
    let _ = w.flush();
}

struct Clocks {
    t0: Instant,
    mono0_ns: i128,
}

impl Clocks {
    fn stamp(&self) -> (i128, i128) {
        let wall = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i128);
        (wall, self.mono0_ns + self.t0.elapsed().as_nanos() as i128)
    }
}

fn mode_name(m: Mode) -> String {
    match m {
        Mode::Track => "TRACK".into(),
        Mode::Hold => "HOLD".into(),
        Mode::Other(v) => format!("UNKNOWN_{v}"),
    }
}

fn event_line(e: &Event, clocks: &Clocks) -> Value {
    let (wall, mono) = clocks.stamp();
    match e {
        Event::Command { command: c, decision, at_ns, local_deadline_ns } => json!({
            "kind": "command", "wall_ns": wall, "monotonic_ns": mono, "now_ns": at_ns, "stamp_ns": c.stamp_ns, "deadline_ns": c.deadline_ns,
            "mode": mode_name(c.mode), "hold_reason": if c.hold_reason.is_empty() { "UNSPECIFIED" } else { c.hold_reason.as_str() },
            "velocity": c.velocity, "decision": if *decision == Decision::Accepted { "accepted" } else { "rejected" },
            "reason": match decision { Decision::Accepted => Value::Null, Decision::Rejected(r) => json!(r.name()) },
            "local_deadline_ns": local_deadline_ns, "error": Value::Null,
        }),
        Event::Daemon { alive, at_ns } => json!({ "kind": "daemon", "wall_ns": wall, "monotonic_ns": mono, "now_ns": at_ns, "alive": alive }),
        Event::Undecodable { error, at_ns } => json!({
            "kind": "command", "wall_ns": wall, "monotonic_ns": mono, "now_ns": at_ns, "stamp_ns": null, "deadline_ns": null, "mode": null,
            "hold_reason": null, "velocity": null, "decision": "rejected", "reason": "undecodable", "local_deadline_ns": null, "error": error.to_string(),
        }),
    }
}

fn order_line(o: &Order, now_ns: i128, clocks: &Clocks) -> Value {
    let (wall, mono) = clocks.stamp();
    match o {
        Order::Move { velocity, until_ns } => json!({ "kind": "order", "wall_ns": wall, "monotonic_ns": mono, "now_ns": now_ns, "order": "move", "reason": null, "hold_reason": null, "velocity": velocity, "until_ns": until_ns }),
        Order::Stop(r) => {
            let hold = match r {
                pourit_arm::StopReason::Hold(h) if !h.is_empty() => json!(h),
                _ => Value::Null,
            };
            json!({ "kind": "order", "wall_ns": wall, "monotonic_ns": mono, "now_ns": now_ns, "order": "stop", "reason": r.name(), "hold_reason": hold, "velocity": null, "until_ns": null })
        }
    }
}

async fn run(a: Args) -> Result<()> {
    let out: Box<dyn Write + Send> = match &a.jsonl {
        Some(p) => Box::new(std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?),
        None => Box::new(std::io::stdout()),
    };
    let lines: Lines = Arc::new(Mutex::new(out));
    let clocks = Arc::new(Clocks { t0: Instant::now(), mono0_ns: 0 });
    let unconfigured = a.connect.is_empty() && a.zenoh_config.is_none();
    let opts = ZenohOptions {
        config_file: a.zenoh_config.clone(),
        mode: a.mode,
        connect: if unconfigured { vec![pourit_transport::section::DEFAULT_LISTEN.to_string()] } else { a.connect.clone() },
        multicast_scouting: Some(false),
        link: a.zenoh_config.is_none().then(|| pourit_transport::section::ZenohSection::default().link()),
        ..Default::default()
    };
    let cfg = GateConfig { clock: a.clock, max_lifetime_ns: a.max_lifetime_ms * 1_000_000, drift_ppm: a.drift_ppm };
    let observer = {
        let (lines, clocks) = (lines.clone(), clocks.clone());
        Box::new(move |e: &Event| write(&lines, event_line(e, &clocks)))
    };
    let mut client = ArmClient::connect(&opts, &a.prefix, &a.robot_id, cfg, Some(observer)).await.context("connecting the arm client")?;
    // (a negative, NaN or unrepresentable value: never)
    let resubscribe_after = Duration::try_from_secs_f64(a.resubscribe_s).unwrap_or(Duration::ZERO);
    let started = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / a.poll_hz.max(1.0)));
    let mut last: Option<Order> = None;
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).context("SIGTERM handler")?;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = term.recv() => break,
            _ = tokio::signal::ctrl_c() => break,
        }
        let order = client.order();
        if last.as_ref() != Some(&order) {
            write(&lines, order_line(&order, client.now_ns(), &clocks));
            last = Some(order);
        }
        if let Err(e) = client.maintain(resubscribe_after).await {
            tracing::warn!("declaring the subscribers again failed: {e}");
        }
        if a.duration.is_some_and(|d| started.elapsed().as_secs_f64() >= d) {
            break;
        }
    }
    let counts = client.counts();
    let summary = json!({
        "kind": "summary", "robot_id": a.robot_id, "clock": format!("{:?}", a.clock).to_lowercase(), "duration_s": started.elapsed().as_secs_f64(),
        "undecodable": client.undecodable(), "resubscribed": client.resubscribed(), "gate": { "accepted": counts.accepted, "rejected": counts.rejected },
    });
    write(&lines, summary.clone());
    if a.jsonl.is_some() {
        println!("{summary}");
    }
    client.close().await?;
    Ok(())
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::try_from_env("POURIT_LOG").unwrap_or_else(|_| "warn".into())).with_writer(std::io::stderr).init();
    let a = Args::parse();
    let rt = match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: {e}");
            return std::process::ExitCode::from(1);
        }
    };
    match rt.block_on(run(a)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
