//! `pourit-cli info session.mcap`: channels, schemas, counts, time span, metadata, and what a
//! replay would miss.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use pourit_session::inputs::Input;
use pourit_ros2::cell::decode_record;
use pourit_session::reader::SessionReader;
use pourit_session::integrity::SectionCrc;
use pourit_ros2::cell::{Chain, Released, Ros2Cell};
use pourit_ros2::inputs::RosInput;
use pourit_session::topics;
use serde_json::json;

use crate::input_error::InputError;

#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The session (MCAP).
    pub session: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// robot.toml whose `[ros2]` maps a rosbag2 recording's topics (default: the built-in
    /// `[ros2]` topic names).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Do not verify the CRCs (every chunk that parses is counted, damaged or not).
    #[arg(long)]
    pub no_verify_crc: bool,
}

/// Counts what the decoder released: valid inputs by kind, issues by kind (with the first of each).
fn count_released(r: Released, good: &mut BTreeMap<&'static str, usize>, issues: &mut BTreeMap<String, usize>, first_issue: &mut BTreeMap<String, String>) {
    for input in r.inputs {
        let k = match input {
            Input::Image(_) => "images",
            Input::Calibration(_) => "calibration",
            Input::HandEye { .. } => "hand_eye",
            Input::SourcePose { .. } => "source_poses",
            Input::TargetPose { .. } => "target_poses",
            Input::GroundTruth(_) => "ground_truth",
            Input::OracleMask(_) => "oracle_masks",
        };
        *good.entry(k).or_default() += 1;
    }
    for e in r.issues {
        *issues.entry(e.kind().into()).or_default() += 1;
        first_issue.entry(e.kind().into()).or_insert_with(|| e.to_string());
    }
}

/// What one pass over the file counted.
struct Scan {
    messages: usize,
    t0: u64,
    t1: u64,
    /// topic -> (schema, count, first, last)
    channels: BTreeMap<String, (String, usize, u64, u64)>,
    issues: BTreeMap<String, usize>,
    first_issue: BTreeMap<String, String>,
    good: BTreeMap<&'static str, usize>,
    rosbag: bool,
}

pub fn run(args: &InfoArgs) -> Result<()> {
    // Streamed: memory does not grow with the file's length.
    let ros2_section = match &args.config {
        Some(p) => crate::files::read_config(p)?.ros2,
        None => Default::default(),
    };
    let mut ros2 = Ros2Cell::new(&ros2_section);
    let mut s = SessionReader::open(&args.session).map_err(InputError::from)?;
    if args.no_verify_crc {
        s = s.without_crc_checks();
    }
    s.peek_start();
    if !s.has_pending() && s.read_error.is_some() {
        return Err(InputError::NotASession { path: args.session.clone(), reason: s.read_error.unwrap_or_default() }.into());
    }
    let scan = scan(&mut s, &mut ros2);
    let missing = missing_inputs(&scan, &ros2_section, &ros2, s.metadata.contains_key("pourit.config"));
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report_json(args, &s, &scan, &ros2, &missing))?);
    } else {
        print_report(args, &s, &scan, &missing);
    }
    Ok(())
}

/// Reads every message: channels, time span, and what decodes into valid inputs (through the ROS
/// cell for rosbag2 records).
fn scan<R: std::io::Read>(s: &mut SessionReader<R>, ros2: &mut Ros2Cell) -> Scan {
    let mut scan = Scan { messages: 0, t0: u64::MAX, t1: 0, channels: BTreeMap::new(), issues: BTreeMap::new(), first_issue: BTreeMap::new(), good: BTreeMap::new(), rosbag: false };
    for m in s.by_ref() {
        scan.messages += 1;
        scan.t0 = scan.t0.min(m.log_time);
        scan.t1 = scan.t1.max(m.log_time);
        let m = &m;
        let schema = m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_else(|| "(none)".into());
        let e = scan.channels.entry(m.channel.topic.clone()).or_insert((schema, 0, m.log_time, m.log_time));
        e.1 += 1;
        e.2 = e.2.min(m.log_time);
        e.3 = e.3.max(m.log_time);
        if m.channel.message_encoding == pourit_session::rosbag2::CDR_ENCODING {
            scan.rosbag = true;
        }
        count_released(decode_record(m, ros2), &mut scan.good, &mut scan.issues, &mut scan.first_issue);
    }
    count_released(ros2.finish(), &mut scan.good, &mut scan.issues, &mut scan.first_issue);
    scan.t0 = scan.t0.min(scan.t1);
    scan
}

/// The inputs a replay needs that the file gave no valid message of, each with the topic it reads
/// (and for a rosbag2, what the tf tree says of the chain).
fn missing_inputs(scan: &Scan, r: &pourit_ros2::section::Ros2Section, ros2: &Ros2Cell, has_config: bool) -> Vec<String> {
    let either = |a: &str, b: &str| if b.is_empty() { a.to_string() } else if a.is_empty() { b.to_string() } else { format!("{a} or {b}") };
    let names: [(&str, String); 5] = if scan.rosbag {
        [
            ("images", either(&r.image_topic, &r.compressed_image_topic)),
            ("calibration", r.camera_info_topic.clone()),
            ("hand_eye", format!("{} {} -> {}", either(&r.tf_static_topic, &r.tf_topic), r.base_frame, r.camera_frame)),
            ("source_poses", either(&r.source_pose_topic, &r.tf_topic)),
            ("target_poses", either(&r.target_pose_topic, &r.tf_topic)),
        ]
    } else {
        [
            ("images", topics::IMAGE.into()),
            ("calibration", topics::CALIBRATION.into()),
            ("hand_eye", topics::HAND_EYE.into()),
            ("source_poses", topics::SOURCE_POSE.into()),
            ("target_poses", topics::TARGET_POSE.into()),
        ]
    };
    let name = |k: &str| names.iter().find(|(n, _)| *n == k).map(|(_, t)| t.clone()).unwrap_or_default();
    // a chain the tree should give: what it says of it (the missing link)
    let tree = |k: &str| -> String {
        let chain = match k {
            "hand_eye" => Chain::HandEye,
            "source_poses" => Chain::Source,
            "target_poses" => Chain::Target,
            _ => return String::new(),
        };
        if scan.rosbag { format!("; tf: {}", ros2.describe(chain)) } else { String::new() }
    };
    let mut missing = Vec::new();
    for (k, what) in [
        ("images", format!("{} (camera images)", name("images"))),
        ("calibration", format!("{} (intrinsics{})", name("calibration"), if has_config { "; the recorded config has them" } else { "" })),
        ("hand_eye", format!("{} (hand-eye base_from_camera{})", name("hand_eye"), if has_config { "; the recorded config has it" } else { "" })),
        ("source_poses", format!("{} (source container poses: feedback would be invalid)", name("source_poses"))),
        ("target_poses", format!("{} (target poses: no landing distance)", name("target_poses"))),
    ] {
        if !scan.good.contains_key(k) {
            missing.push(format!("{what}{}", tree(k)));
        }
    }
    missing
}

/// `--json`: the whole report.
fn report_json<R: std::io::Read>(args: &InfoArgs, s: &SessionReader<R>, scan: &Scan, ros2: &Ros2Cell, missing: &[String]) -> serde_json::Value {
    let (t0, t1) = (scan.t0, scan.t1);
    json!({
        "file": args.session.display().to_string(),
        "session_format": s.session_format(),
        "rosbag2": scan.rosbag,
        "messages": scan.messages,
        "start_ns": t0, "end_ns": t1, "duration_s": (t1 - t0) as f64 / 1e9,
        "channels": scan.channels.iter().map(|(t, (schema, n, a, b))| json!({"topic": t, "schema": schema, "messages": n, "first_ns": a, "last_ns": b})).collect::<Vec<_>>(),
        "valid_inputs": scan.good,
        "tf_chains": if scan.rosbag { json!(Chain::ALL.iter().map(|c| { let (a, b) = ros2.frames(*c); (c.name().to_string(), json!({"target_frame": a, "source_frame": b, "tree": ros2.describe(*c)})) }).collect::<BTreeMap<_, _>>()) } else { json!(null) },
        "input_issues": scan.issues,
        "first_issue": scan.first_issue,
        "metadata": s.metadata.iter().map(|(k, v)| (k.clone(), v.keys().cloned().collect::<Vec<_>>())).collect::<BTreeMap<_, _>>(),
        "missing": missing,
        "read_error": s.read_error,
        "finished": s.finished,
        "log_time_regressions": s.log_time_regressions,
        "integrity": {
            "corrupt": s.integrity.is_corrupt(),
            "messages_lost": s.integrity.messages_lost(),
            "images_lost": s.integrity.lost_on(|t| t == topics::IMAGE || matches!(ros2.inputs().role(t), Some(RosInput::Image | RosInput::CompressedImage))),
            "unverifiable": s.integrity.has_unverifiable(),
            "problems": s.integrity.problems(),
            "checks": &s.integrity,
        },
    })
}

/// The report as text.
fn print_report<R: std::io::Read>(args: &InfoArgs, s: &SessionReader<R>, scan: &Scan, missing: &[String]) {
    let (t0, t1) = (scan.t0, scan.t1);
    let format = if scan.rosbag { "rosbag2 (ROS 2 CDR)".to_string() } else { format!("session format {}", s.session_format().unwrap_or("(unknown)")) };
    println!("{}: {format}, {} messages over {:.3} s", args.session.display(), scan.messages, (t1 - t0) as f64 / 1e9);
    if let Some(e) = &s.read_error {
        println!("  READ ERROR (file truncated or corrupt; messages before it are listed): {e}");
    } else if !s.finished {
        println!("  INCOMPLETE: no summary/footer (the writer did not finish; every message is readable)");
    }
    let integrity = &s.integrity;
    for p in integrity.problems() {
        println!("  {p}");
    }
    let mut unverifiable = Vec::new();
    if !integrity.unverifiable_chunks.is_empty() {
        unverifiable.push(format!("{} of {} chunks", integrity.unverifiable_chunks.len(), integrity.chunks));
    }
    if integrity.unverified_truncated_chunk_messages > 0 {
        unverifiable.push(format!("{} messages of the chunk the end of the file cuts off", integrity.unverified_truncated_chunk_messages));
    }
    if integrity.data_section == SectionCrc::Unverifiable {
        unverifiable.push("the data section".into());
    }
    if integrity.summary_section == SectionCrc::Unverifiable {
        unverifiable.push("the summary".into());
    }
    if !unverifiable.is_empty() {
        println!("  unverifiable (written without CRCs): {}", unverifiable.join(", "));
    } else if !integrity.is_corrupt() && integrity.chunks > 0 {
        println!("  CRCs: {} chunks, data section and summary verified", integrity.chunks);
    }
    for (t, (schema, n, a, b)) in &scan.channels {
        println!("  {t:<28} {schema:<28} {n:>6} msgs  {:.3} .. {:.3} s", *a as f64 / 1e9, *b as f64 / 1e9);
    }
    for (name, keys) in &s.metadata {
        println!("  metadata {name}: {}", keys.keys().cloned().collect::<Vec<_>>().join(", "));
    }
    for (k, n) in &scan.issues {
        println!("  {n} bad input messages ({k}), first: {}", scan.first_issue.get(k).map(String::as_str).unwrap_or(""));
    }
    if s.log_time_regressions > 0 {
        println!("  {} messages out of log-time order in the file (replay sorts them)", s.log_time_regressions);
    }
    if missing.is_empty() && integrity.is_corrupt() {
        println!("  nothing missing from the readable part, but {} messages were in corrupt chunks and are lost", integrity.messages_lost());
    } else if missing.is_empty() {
        println!("  nothing missing");
    }
    for m in missing {
        println!("  missing: {m}");
    }
}
