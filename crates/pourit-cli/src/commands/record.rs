//! `pourit-cli record --out live.mcap`: records a robot's pourit keys (inputs and the daemon's
//! outputs) into a session (format v1), each message at its capture stamp. Stops on SIGINT /
//! SIGTERM or after `--duration`, finishes the file and exits 0. Payloads whose schema is not the
//! key's are counted and left out.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use pourit_session::inputs::{decode, Input};
use pourit_session::proto;
use pourit_session::reader::{ChannelInfo, RawMessage};
use pourit_session::topics::{self, SchemaDef};
use pourit_session::writer::SessionWriter;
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

/// The capture stamp a payload carries (`None`: undecodable).
fn stamp_of(topic: &str, schema: &str, data: &[u8]) -> Option<u64> {
    match topic {
        topics::FEEDBACK => prost::Message::decode(data).ok().map(|f: proto::Feedback| f.stamp_ns),
        topics::COMMAND => prost::Message::decode(data).ok().map(|c: proto::Command| c.stamp_ns),
        topics::OVERLAY => None,
        _ => {
            let channel = ChannelInfo { topic: topic.into(), message_encoding: "protobuf".into(), schema: Some(SchemaDef { name: schema.into(), encoding: "protobuf".into(), data: Default::default() }) };
            match decode(&RawMessage { channel: channel.into(), log_time: 0, data: data.to_vec() }).ok()?? {
                Input::Image(i) => Some(i.stamp_ns),
                Input::SourcePose { stamp_ns, .. } | Input::TargetPose { stamp_ns, .. } | Input::HandEye { stamp_ns, .. } => Some(stamp_ns),
                Input::Calibration(_) => None,
                Input::GroundTruth(g) => Some(g.stamp_ns),
            }
        }
    }
}

pub fn run(args: &RecordArgs) -> Result<()> {
    runtime()?.block_on(record(args))
}

async fn record(args: &RecordArgs) -> Result<()> {
    let keys = args.net.keys();
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create folder", dir.display()))?;
    }
    let mut w = SessionWriter::create(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let mut meta = BTreeMap::new();
    meta.insert("session_format".to_string(), pourit_session::SESSION_FORMAT.to_string());
    meta.insert("pourit_version".to_string(), pourit_session::POURIT_VERSION.to_string());
    meta.insert("producer".to_string(), "pourit-cli record".to_string());
    meta.insert("keys".to_string(), keys.all());
    w.metadata("pourit", meta)?;
    let transport = Transport::open(&args.net.session_options()).await.context("opening the Zenoh session")?;
    let sub = transport.subscriber(&keys.all()).await?;
    let start = Instant::now();
    let stop_at = args.duration.map(|d| start + Duration::from_secs_f64(d.max(0.0)));
    let mut counts: BTreeMap<&'static str, u64> = BTreeMap::new();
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
        let (Some(topic), Some(schema)) = (def.topic, def.schema) else { continue };
        if r.schema != schema || r.encoding != "application/protobuf" {
            *rejected.entry(format!("{}: wrong schema {:?}", def.suffix, r.schema)).or_default() += 1;
            continue;
        }
        let stamp = match stamp_of(topic, schema, &r.payload) {
            Some(s) => s,
            None if matches!(topic, topics::OVERLAY | topics::CALIBRATION) => last_stamp,
            None => {
                *rejected.entry(format!("{}: undecodable", def.suffix)).or_default() += 1;
                continue;
            }
        };
        last_stamp = last_stamp.max(stamp);
        w.write(&pourit_session::writer::OutMessage { topic, log_time: stamp, data: r.payload })?;
        *counts.entry(topic).or_default() += 1;
    }
    w.finish().with_context(|| format!("{}: finishing", args.out.display()))?;
    drop(sub);
    transport.close().await?;
    eprintln!("recorded {} messages in {:.1} s to {}: {counts:?}{}", counts.values().sum::<u64>(), start.elapsed().as_secs_f64(), args.out.display(), if rejected.is_empty() { String::new() } else { format!("; rejected {rejected:?}") });
    Ok(())
}
