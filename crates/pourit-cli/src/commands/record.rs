//! `pourit-cli record --out live.mcap`: records a robot's pourit keys (inputs and the daemon's
//! outputs) into a session (format v1), each message at its capture stamp. Stops on SIGINT /
//! SIGTERM or after `--duration`, finishes the file and exits 0. Payloads whose schema is not the
//! key's are counted and left out.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use pourit_shell::channels::Channel;
use pourit_session::inputs::decode;
use pourit_session::proto;
use pourit_session::topics::Topic;
use pourit_session::writer::{OutMessage, SessionWriter};
use pourit_transport::Transport;

use crate::commands::publish::{runtime, NetArgs};

#[derive(Debug, Args)]
pub struct RecordArgs {
    /// The session to write (replaced if it exists).
    #[arg(long)]
    pub out: PathBuf,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub net: NetArgs,
}

/// The capture stamp a payload carries (`None`: undecodable, or a message without one).
fn stamp_of(topic: Topic, schema: &str, data: &[u8]) -> Option<u64> {
    match topic {
        Topic::Feedback => prost::Message::decode(data).ok().map(|f: proto::Feedback| f.stamp_ns),
        Topic::Command => prost::Message::decode(data).ok().map(|c: proto::Command| c.stamp_ns),
        Topic::Overlay => None,
        _ => decode(topic, schema, data, 0).ok()??.stamp_ns(),
    }
}

pub fn run(args: &RecordArgs) -> Result<()> {
    runtime()?.block_on(record(args))
}

async fn record(args: &RecordArgs) -> Result<()> {
    let keys = args.net.keys();
    let mut w = SessionWriter::create_session(&args.out, "pourit-cli record", &[("keys", keys.all())]).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let transport = Transport::open(&args.net.zenoh_options()).await.context("opening the Zenoh session")?;
    let sub = transport.subscriber(&keys.all()).await?;
    let start = Instant::now();
    let stop_at = args.duration.map(|d| start + Duration::from_secs_f64(d.max(0.0)));
    let mut counts: BTreeMap<Topic, u64> = BTreeMap::new();
    let mut rejected: BTreeMap<String, u64> = BTreeMap::new();
    let mut last_stamp = 0u64;
    let mut stop = Box::pin(async {
        use tokio::signal::unix::{signal, SignalKind};
        match (signal(SignalKind::terminate()), signal(SignalKind::interrupt())) {
            (Ok(mut t), Ok(mut i)) => {
                tokio::select! { _ = t.recv() => {}, _ = i.recv() => {} }
            }
            _ => std::future::pending::<()>().await,
        }
    });
    let sleep_until = async move {
        match stop_at {
            Some(t) => tokio::time::sleep_until(t.into()).await,
            None => std::future::pending::<()>().await,
        }
    };
    tokio::pin!(sleep_until);
    loop {
        let r = tokio::select! {
            r = sub.recv() => match r { Some(r) => r, None => break },
            _ = &mut stop => break,
            _ = &mut sleep_until => break,
        };
        let Some(def) = keys.def_of(&r.key) else { continue };
        let Some(topic) = Channel::of_key(def).and_then(|c| c.topic) else { continue };
        if !topic.accepts_schema(&r.schema) || r.encoding != "application/protobuf" {
            *rejected.entry(format!("{}: wrong schema {:?}", def.suffix, r.schema)).or_default() += 1;
            continue;
        }
        let stamp = match stamp_of(topic, &r.schema, &r.payload) {
            Some(s) => s,
            None if matches!(topic, Topic::Overlay | Topic::Calibration) => last_stamp,
            None => {
                *rejected.entry(format!("{}: undecodable", def.suffix)).or_default() += 1;
                continue;
            }
        };
        last_stamp = last_stamp.max(stamp);
        match topic.other_schema(&r.schema) {
            Some(schema) => w.write_raw(topic.name(), &schema, stamp, &r.payload)?,
            None => w.write(&OutMessage { topic, log_time: stamp, data: r.payload })?,
        }
        *counts.entry(topic).or_default() += 1;
    }
    w.finish().with_context(|| format!("{}: finishing", args.out.display()))?;
    drop(sub);
    transport.close().await?;
    let counts: BTreeMap<&str, u64> = counts.into_iter().map(|(t, n)| (t.name(), n)).collect();
    eprintln!("recorded {} messages in {:.1} s to {}: {counts:?}{}", counts.values().sum::<u64>(), start.elapsed().as_secs_f64(), args.out.display(), if rejected.is_empty() { String::new() } else { format!("; rejected {rejected:?}") });
    Ok(())
}
