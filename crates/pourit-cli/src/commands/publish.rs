//! `pourit-cli publish session.mcap [--rate R] [--loop]`: publishes a recorded session's inputs
//! over Zenoh with their original timing, as a camera and a pose estimator would. Capture stamps
//! are moved to the wall clock (`--keep-stamps`: the recorded ones; looping then shifts each pass
//! by the session's span so time never runs backwards); only the stamp field is rewritten, every
//! other value is sent bit for bit. Calibration and hand-eye are repeated every second so late
//! subscribers get them. `--measure` subscribes to the daemon's JSON feedback and reports the
//! transport overhead: image published -> feedback received, minus the daemon's own time.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use foxglove::schemas::{CameraCalibration, CompressedImage, FrameTransform, RawImage};
use foxglove::{Decode, Encode};
use pourit_shell::channels::Channel;
use pourit_runtime::clock::wall_ns;
use pourit_runtime::stats;
use pourit_session::reader::read_session;
use pourit_session::topics::{self, Topic};
use pourit_transport::keys::Keys;
use pourit_transport::{Payload, Publisher, ZenohOptions, Traffic, Transport};
use serde_json::json;

use crate::files;
use crate::input_error::InputError;

/// Zenoh session and key-space options shared by publish, record and status.
#[derive(Debug, Clone, Args)]
pub struct NetArgs {
    #[command(flatten)]
    pub zenoh: pourit_shell::config::ZenohOverrides,
    /// Turn multicast scouting on (off by default).
    #[arg(long, conflicts_with = "no_multicast_scouting")]
    pub multicast_scouting: bool,
    /// Key prefix.
    #[arg(long, default_value = "pourit/v1")]
    pub prefix: String,
    /// Robot id.
    #[arg(long, default_value = "robot1")]
    pub robot_id: String,
}

impl NetArgs {
    /// The session: the given endpoints, else (without a Zenoh file) the daemon's default
    /// loopback endpoint; multicast scouting only when asked for.
    pub fn zenoh_options(&self) -> ZenohOptions {
        let z = &self.zenoh;
        let unconfigured = z.connect.is_empty() && z.listen.is_empty() && z.config_file.is_none();
        ZenohOptions {
            config_file: z.config_file.clone(),
            mode: z.mode,
            connect: if unconfigured { vec![pourit_transport::section::DEFAULT_LISTEN.to_string()] } else { z.connect.clone() },
            listen: z.listen.clone(),
            multicast_scouting: Some(self.multicast_scouting),
            // The always-on check still applies (TLS certificates next to a plain endpoint).
            require: Vec::new(),
            // Without a file: the daemon's link defaults ([zenoh] lease_ms, ...).
            link: z.config_file.is_none().then(|| pourit_transport::section::ZenohSection::default().link()),
        }
    }

    pub fn keys(&self) -> Keys {
        Keys::new(&self.prefix, &self.robot_id)
    }
}

/// A multi-threaded async runtime for the network tools.
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().context("starting the async runtime")
}

#[derive(Debug, Args)]
pub struct PublishArgs {
    /// The session whose inputs to publish (MCAP, session format v1).
    pub session: PathBuf,
    /// Playback speed factor (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Start again at the end, until interrupted (or --duration).
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Send the recorded capture stamps instead of wall-clock ones.
    #[arg(long)]
    pub keep_stamps: bool,
    /// Wait this long after opening the session before publishing (discovery), seconds.
    #[arg(long, default_value_t = 1.0)]
    pub warmup: f64,
    /// Fault injection: stop publishing poses after this many seconds (images go on), as a pose
    /// estimator that fails; prints when the last pose was published (Unix time).
    #[arg(long)]
    pub stop_poses_after: Option<f64>,
    /// Publish only these inputs (repeatable): camera (image, oracle mask, calibration), pose
    /// (source and target poses), tf (hand-eye). Default: all. For deployments where the camera
    /// and the pose estimator are separate identities (docs/hardening.md).
    #[arg(long, value_enum)]
    pub only: Vec<InputGroup>,
    /// Measure the transport overhead against the daemon's JSON feedback; print a JSON summary.
    #[arg(long)]
    pub measure: bool,
    /// Also write the measurement summary to this file.
    #[arg(long)]
    pub measure_json: Option<PathBuf>,
    #[command(flatten)]
    pub net: NetArgs,
}

/// `data` with its timestamp field set to `stamp_ns` (everything else unchanged).
fn restamp(topic: Topic, raw: bool, data: &[u8], stamp_ns: u64) -> Result<Vec<u8>, String> {
    let ts = topics::timestamp(stamp_ns).ok_or_else(|| format!("stamp {stamp_ns} ns out of range"))?;
    let mut out = Vec::with_capacity(data.len() + 16);
    let r = match topic {
        Topic::Image if raw => RawImage::decode(data).map_err(|e| e.to_string()).map(|mut m| {
            m.timestamp = Some(ts);
            m.encode(&mut out)
        }),
        Topic::Image | Topic::OracleMask => CompressedImage::decode(data).map_err(|e| e.to_string()).map(|mut m| {
            m.timestamp = Some(ts);
            m.encode(&mut out)
        }),
        Topic::Calibration => CameraCalibration::decode(data).map_err(|e| e.to_string()).map(|mut m| {
            m.timestamp = Some(ts);
            m.encode(&mut out)
        }),
        _ => FrameTransform::decode(data).map_err(|e| e.to_string()).map(|mut m| {
            m.timestamp = Some(ts);
            m.encode(&mut out)
        }),
    };
    r?.map_err(|e| e.to_string())?;
    Ok(out)
}

/// A group of input keys, by the first chunk of the key suffix (`camera/...`, `pose/...`, `tf/...`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputGroup {
    Camera,
    Pose,
    Tf,
}

impl InputGroup {
    fn holds(self, suffix: &str) -> bool {
        let head = match self {
            InputGroup::Camera => "camera/",
            InputGroup::Pose => "pose/",
            InputGroup::Tf => "tf/",
        };
        suffix.starts_with(head)
    }
}

/// A session topic that has a live input key (the oracle mask included, ground truth not) in
/// one of `only`'s groups (all when empty).
fn live_input(t: Topic, only: &[InputGroup]) -> bool {
    Channel::of_topic(t).is_some_and(|c| c.key.input && (only.is_empty() || only.iter().any(|g| g.holds(c.key.suffix))))
}

/// The runtime's spread of a sample as JSON (`{"n": 0}` when empty).
fn spread(v: &[f64]) -> serde_json::Value {
    stats::spread(v).and_then(|s| serde_json::to_value(s).ok()).unwrap_or_else(|| json!({ "n": 0 }))
}

struct Message {
    topic: Topic,
    /// A `foxglove.RawImage` on `/camera/image` (published with that schema).
    raw: bool,
    log_time: u64,
    data: Vec<u8>,
}

/// What `--measure` collects: three series of latencies (ms).
type Measured = (Vec<f64>, Vec<f64>, Vec<f64>);

pub fn run(args: &PublishArgs) -> Result<()> {
    if !(args.rate > 0.0 && args.rate.is_finite()) {
        return Err(InputError::FlagValue { flag: "--rate", expected: "> 0", got: args.rate }.into());
    }
    let bytes = std::fs::read(&args.session).map_err(|source| InputError::Read { path: args.session.clone(), source })?;
    let session = read_session(&bytes);
    drop(bytes);
    let messages: Vec<Message> = session
        .messages
        .iter()
        .filter_map(|m| Topic::from_name(&m.channel.topic).filter(|t| live_input(*t, &args.only)).map(|topic| Message { topic, raw: m.channel.schema.as_ref().is_some_and(|s| s.name == topics::RAW_IMAGE_SCHEMA), log_time: m.log_time, data: m.data.clone() }))
        .collect();
    let (Some(first), Some(last)) = (messages.first(), messages.last()) else {
        return Err(InputError::NoInputs { path: args.session.clone() }.into());
    };
    let (t_first, span) = (first.log_time, last.log_time - first.log_time);
    let period = messages.iter().filter(|m| m.topic == Topic::Image).map(|m| m.log_time).collect::<Vec<_>>().windows(2).map(|w| w[1] - w[0]).min().unwrap_or(33_333_333);
    runtime()?.block_on(publish(args, messages, t_first, span + period))
}

/// Image capture stamps with their publish instants, the last 256 (what `--measure` matches
/// feedback against).
type Sent = std::sync::Arc<std::sync::Mutex<VecDeque<(u64, Instant)>>>;

async fn publish(args: &PublishArgs, messages: Vec<Message>, t_first: u64, pass_ns: u64) -> Result<()> {
    let keys = args.net.keys();
    let transport = Transport::open(&args.net.zenoh_options()).await.context("opening the Zenoh session")?;
    let outlets = Outlets::open(args, &transport, &keys, &messages).await?;
    let sent: Sent = Default::default();
    let measured: std::sync::Arc<std::sync::Mutex<Measured>> = Default::default();
    let collector = if args.measure { Some(feedback_collector(&transport, &keys, sent.clone(), measured.clone()).await?) } else { None };
    tokio::time::sleep(Duration::from_secs_f64(args.warmup.max(0.0))).await;
    let played = play(args, &messages, t_first, pass_ns, &outlets, &sent).await?;
    if args.measure {
        // Let the last feedback arrive.
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    drop(collector);
    eprintln!("published {} messages ({} images) in {:.2} s{}", played.published, played.images, played.elapsed_s, if played.interrupted { " (interrupted)" } else { "" });
    if args.measure {
        let (e2e, daemon, overhead) = measured.lock().map(|m| m.clone()).unwrap_or_default();
        let summary = json!({
            "images_published": played.images,
            "feedback_matched": e2e.len(),
            "rate_hz": played.images as f64 / played.elapsed_s.max(1e-9),
            "published_to_feedback_ms": spread(&e2e),
            "daemon_ms": spread(&daemon),
            "transport_overhead_ms": spread(&overhead),
        });
        let text = serde_json::to_string_pretty(&summary)?;
        println!("{text}");
        if let Some(p) = &args.measure_json {
            files::write_file(p, format!("{text}\n").as_bytes())?;
        }
    }
    drop(outlets);
    transport.close().await?;
    Ok(())
}

/// A publisher per input topic `--only` keeps, and one for raw images when the session has them.
struct Outlets {
    publishers: Vec<(Topic, Publisher)>,
    raw_images: Option<Publisher>,
}

impl Outlets {
    async fn open(args: &PublishArgs, transport: &Transport, keys: &Keys, messages: &[Message]) -> Result<Self> {
        let mut publishers: Vec<(Topic, Publisher)> = Vec::new();
        for topic in Topic::ALL.into_iter().filter(|t| live_input(*t, &args.only)) {
            let channel = Channel::of_topic(topic).with_context(|| format!("no key for {topic}"))?;
            let traffic = if topic == Topic::Image { Traffic::Bulk } else { Traffic::Reliable };
            publishers.push((topic, transport.publisher(&keys.key(&channel.key), Payload::Protobuf(topic.schema_name()), traffic).await?));
        }
        let raw_images = match publishers.iter().any(|(t, _)| *t == Topic::Image) && messages.iter().any(|m| m.raw) {
            true => Some(transport.publisher(&keys.key(&pourit_transport::keys::IMAGE), Payload::Protobuf(topics::RAW_IMAGE_SCHEMA), Traffic::Bulk).await?),
            false => None,
        };
        Ok(Self { publishers, raw_images })
    }

    /// The publisher of this message, `None` when `--only` leaves its topic out.
    fn of(&self, m: &Message) -> Option<&Publisher> {
        match (&self.raw_images, m.raw) {
            (Some(p), true) => Some(p),
            _ => self.publishers.iter().find(|(t, _)| *t == m.topic).map(|(_, p)| p),
        }
    }

    /// Publishes the latched messages (calibration, hand-eye) again.
    async fn relatch(&self, latched: &[(Topic, Vec<u8>)]) -> Result<()> {
        for (t, d) in latched {
            if let Some((_, p)) = self.publishers.iter().find(|(pt, _)| pt == t) {
                p.put(d.clone()).await?;
            }
        }
        Ok(())
    }
}

/// `--measure`: the daemon's JSON feedback, matched by capture stamp to the publish instant; the
/// receipt instant is taken on Zenoh's receiving thread (callback subscriber).
async fn feedback_collector(transport: &Transport, keys: &Keys, sent: Sent, measured: std::sync::Arc<std::sync::Mutex<Measured>>) -> Result<pourit_transport::CallbackSubscriber> {
    Ok(transport
        .subscriber_callback(&keys.key(&pourit_transport::keys::FEEDBACK_JSON), move |r| {
            let now = Instant::now();
            let Ok(v) = serde_json::from_slice::<serde_json::Value>(&r.payload) else { return };
            let (Some(stamp), Some(daemon_ns)) = (v["stamp_ns"].as_u64(), v["daemon_latency_ns"].as_u64()) else { return };
            let at = sent.lock().ok().and_then(|s| s.iter().find(|(t, _)| *t == stamp).map(|(_, i)| *i));
            if let (Some(at), Ok(mut m)) = (at, measured.lock()) {
                let e2e_ms = now.duration_since(at).as_secs_f64() * 1e3;
                let daemon_ms = daemon_ns as f64 / 1e6;
                m.0.push(e2e_ms);
                m.1.push(daemon_ms);
                m.2.push(e2e_ms - daemon_ms);
            }
        })
        .await?)
}

/// What a run published.
struct Played {
    published: u64,
    images: u64,
    interrupted: bool,
    elapsed_s: f64,
}

/// Publishes the messages at their recorded pace (times `--rate`), restamped unless
/// `--keep-stamps`, pass after pass with `--repeat`, until `--duration` or SIGINT/SIGTERM; latched
/// messages again every second; poses stop after `--stop-poses-after`.
async fn play(args: &PublishArgs, messages: &[Message], t_first: u64, pass_ns: u64, outlets: &Outlets, sent: &Sent) -> Result<Played> {
    let start = Instant::now();
    let deadline = args.duration.map(|d| start + Duration::from_secs_f64(d.max(0.0)));
    let wall_start = wall_ns();
    let mut played = Played { published: 0, images: 0, interrupted: false, elapsed_s: 0.0 };
    let mut latched: Vec<(Topic, Vec<u8>)> = Vec::new();
    let mut last_latch = Instant::now();
    let poses_stop = args.stop_poses_after.map(|d| start + Duration::from_secs_f64(d.max(0.0)));
    let mut last_pose_unix: Option<f64> = None;
    let mut stop = Box::pin(async {
        use tokio::signal::unix::{signal, SignalKind};
        match (signal(SignalKind::terminate()), signal(SignalKind::interrupt())) {
            (Ok(mut t), Ok(mut i)) => {
                tokio::select! { _ = t.recv() => {}, _ = i.recv() => {} }
            }
            _ => std::future::pending::<()>().await,
        }
    });
    let mut pass = 0u64;
    'outer: loop {
        let pass_start = start + Duration::from_secs_f64((pass * pass_ns) as f64 / 1e9 / args.rate);
        for m in messages {
            let due = pass_start + Duration::from_secs_f64((m.log_time - t_first) as f64 / 1e9 / args.rate);
            if deadline.is_some_and(|d| due > d) {
                break 'outer;
            }
            tokio::select! {
                _ = tokio::time::sleep_until(due.into()) => {}
                _ = &mut stop => { played.interrupted = true; break 'outer; }
            }
            let offset_stamp = m.log_time - t_first + pass * pass_ns;
            let stamp = if args.keep_stamps { t_first + offset_stamp } else { wall_start + ((offset_stamp as f64) / args.rate) as u64 };
            let data = if stamp == m.log_time { m.data.clone() } else { restamp(m.topic, m.raw, &m.data, stamp).map_err(|reason| InputError::Restamp { path: args.session.clone(), topic: m.topic, log_time: m.log_time, reason })? };
            let is_pose = m.topic == Topic::SourcePose || m.topic == Topic::TargetPose;
            if is_pose && poses_stop.is_some_and(|t| Instant::now() >= t) {
                if let Some(t) = last_pose_unix.take() {
                    eprintln!("poses stopped: last pose published at unix {t:.6}");
                }
                continue;
            }
            let Some(p) = outlets.of(m) else { continue };
            if m.topic == Topic::Image {
                if let Ok(mut s) = sent.lock() {
                    s.push_back((stamp, Instant::now()));
                    if s.len() > 256 {
                        s.pop_front();
                    }
                }
                played.images += 1;
            }
            p.put(data.clone()).await?;
            played.published += 1;
            if is_pose && poses_stop.is_some() {
                last_pose_unix = Some(wall_ns() as f64 / 1e9);
            }
            if m.topic == Topic::Calibration || m.topic == Topic::HandEye {
                latched.retain(|(t, _)| *t != m.topic);
                latched.push((m.topic, data));
            }
            if last_latch.elapsed() >= Duration::from_secs(1) {
                last_latch = Instant::now();
                outlets.relatch(&latched).await?;
            }
        }
        pass += 1;
        if !args.repeat {
            break;
        }
    }
    played.elapsed_s = start.elapsed().as_secs_f64();
    Ok(played)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn restamp_changes_only_the_stamp() {
        let t = FrameTransform {
            timestamp: topics::timestamp(5),
            parent_frame_id: "camera".into(),
            child_frame_id: "source".into(),
            translation: Some(foxglove::schemas::Vector3 { x: 0.1, y: -0.2, z: 0.7 }),
            rotation: Some(foxglove::schemas::Quaternion { x: 0.1, y: 0.2, z: 0.3, w: (1.0f64 - 0.14).sqrt() }),
        };
        let mut data = Vec::new();
        t.encode(&mut data).unwrap();
        let out = restamp(Topic::SourcePose, false, &data, 1_765_700_000_123_456_789).unwrap();
        let back = FrameTransform::decode(out.as_slice()).unwrap();
        assert_eq!(back.timestamp.map(|ts| topics::nanos(&ts)), Some(1_765_700_000_123_456_789));
        assert_eq!((back.translation, back.rotation, back.parent_frame_id.as_str()), (t.translation, t.rotation, "camera"));
        assert!(restamp(Topic::Image, false, b"\xff\xff\xff", 1).is_err());
    }

    #[test]
    fn only_selects_input_groups() {
        let all = |only: &[InputGroup]| Topic::ALL.into_iter().filter(|t| live_input(*t, only)).collect::<Vec<_>>();
        let everything = all(&[]);
        assert!(everything.contains(&Topic::Image) && everything.contains(&Topic::HandEye) && everything.contains(&Topic::SourcePose));
        assert!(!everything.contains(&Topic::Feedback) && !everything.contains(&Topic::Command));
        let mut camera = all(&[InputGroup::Camera]);
        camera.sort_by_key(|t| t.name());
        assert_eq!(camera, {
            let mut v = vec![Topic::Image, Topic::OracleMask, Topic::Calibration];
            v.sort_by_key(|t| t.name());
            v
        });
        let poses = all(&[InputGroup::Pose, InputGroup::Tf]);
        assert_eq!(poses.len(), 3, "{poses:?}");
        assert!(poses.iter().all(|t| matches!(t, Topic::SourcePose | Topic::TargetPose | Topic::HandEye)));
    }

    #[test]
    fn spread_of_measurements() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = spread(&v);
        assert_eq!(s["n"], 100);
        assert_eq!(s["median"], 50.5);
        assert_eq!(s["p99"], 99.0);
        assert_eq!(s["max"], 100.0);
        assert_eq!(spread(&[]), json!({ "n": 0 }));
    }
}
