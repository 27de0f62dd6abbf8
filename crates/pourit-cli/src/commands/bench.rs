//! `pourit-cli bench`: per-stage latency of the whole frame path (decode, preprocess, inference,
//! post-processing, lift/feedback/control) over a folder of frames in the example-file layout,
//! with the given model and thread count. Prints JSON (median and p99 per stage, frames/s).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use pourit_core::camera::Intrinsics;
use pourit_core::config::StageParams;
use pourit_core::frames::{Calibration, ContainerPoses};
use pourit_core::pipeline::{FrameInput, Perception, Pipeline, PoseStatus, Stopwatch};
use pourit_core::preprocess::RgbView;
use serde_json::json;

use pourit_session::processor::Monotonic;
use crate::commands::infer::{load_model, ModelArgs};
use crate::files::{self, InputError};

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Folders with frames `<stem>_rgb.png` + `<stem>_camK.txt`, `_Tobj2cam.txt`, `_Tcam2base.txt`.
    #[arg(long, required = true, num_args = 1..)]
    pub frames: Vec<PathBuf>,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Timed repetitions per frame (after one warm-up).
    #[arg(long, default_value_t = 20)]
    pub repeats: usize,
    /// At most this many frames per folder.
    #[arg(long, default_value_t = 50)]
    pub max_frames: usize,
    /// Also write the JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

struct Frame {
    name: String,
    png: Vec<u8>,
    calibration: Calibration,
    camera_from_source: pourit_core::nalgebra::Isometry3<f64>,
}

fn load_frames(dir: &Path, max: usize) -> Result<Vec<Frame>> {
    let mut stems: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| InputError(format!("{}: cannot list: {e}", dir.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| p.to_str().and_then(|s| s.strip_suffix("_rgb.png")).map(PathBuf::from))
        .filter(|s| PathBuf::from(format!("{}_Tobj2cam.txt", s.display())).is_file())
        .collect();
    stems.sort();
    stems.truncate(max);
    let mut frames = Vec::new();
    for s in stems {
        let p = |suffix: &str| PathBuf::from(format!("{}_{suffix}", s.display()));
        let png = std::fs::read(p("rgb.png")).with_context(|| format!("{}", p("rgb.png").display()))?;
        let (w, h) = image::load_from_memory(&png).map_err(|e| InputError(format!("{}: {e}", p("rgb.png").display())))?.to_rgb8().dimensions();
        let intrinsics = Intrinsics::from_matrix(&files::read_camera_matrix(&p("camK.txt"))?, w, h).map_err(|e| InputError(format!("{}: {e}", p("camK.txt").display())))?;
        let calibration = Calibration { intrinsics, base_from_camera: files::read_transform(&p("Tcam2base.txt"))? };
        frames.push(Frame { name: s.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), png, calibration, camera_from_source: files::read_transform(&p("Tobj2cam.txt"))? });
    }
    if frames.is_empty() {
        return Err(InputError(format!("{}: no frames (<stem>_rgb.png with _camK/_Tobj2cam/_Tcam2base.txt)", dir.display())).into());
    }
    Ok(frames)
}

fn stats(v: &mut [f64]) -> serde_json::Value {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    json!({"median_ms": q(0.5), "p99_ms": q(0.99), "mean_ms": v.iter().sum::<f64>() / v.len() as f64})
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let mut frames = Vec::new();
    for d in &args.frames {
        frames.extend(load_frames(d, args.max_frames)?);
    }
    let mut model = load_model(&args.model, None)?;
    let clock = Monotonic::start();
    let now = || clock.now_ns();
    let names = ["decode", "preprocess", "inference", "postprocess", "lift_feedback_control", "total"];
    let mut samples: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for f in &frames {
        let mut pipeline = Pipeline::new(f.calibration, StageParams::default())?;
        for rep in 0..=args.repeats {
            let t0 = clock.now_ns();
            let rgb = image::load_from_memory(&f.png).map_err(|e| InputError(format!("{}: {e}", f.name)))?.to_rgb8();
            let t_decode = clock.now_ns() - t0;
            let view = RgbView { width: rgb.width(), height: rgb.height(), data: rgb.as_raw() };
            let inf = model.infer(&view, &f.calibration, Some(&f.camera_from_source), &now).map_err(|e| anyhow::anyhow!(e))?;
            let out = pipeline.process(
                FrameInput {
                    stamp_ns: rep as u64 * 33_333_333,
                    perception: Perception::Cam(inf.output),
                    poses: Some(ContainerPoses { camera_from_source: f.camera_from_source, camera_from_target: None }),
                    pose_status: PoseStatus::Fresh,
                },
                &clock,
            )?;
            let total = clock.now_ns() - t0;
            if rep == 0 {
                continue; // warm-up
            }
            let t = out.timings;
            let ms = |ns: u64| ns as f64 / 1e6;
            for (k, v) in [t_decode, inf.preprocess_ns, inf.inference_ns, t.cam_ns + t.mask_ns + t.skeleton_ns + t.stream_ns, t.lift_ns + t.feedback_ns + t.control_ns, total].into_iter().enumerate() {
                samples[k].push(ms(v));
            }
        }
    }
    let mut stages = serde_json::Map::new();
    for (k, name) in names.iter().enumerate() {
        stages.insert(name.to_string(), stats(&mut samples[k]));
    }
    let total_median = stages["total"]["median_ms"].as_f64().unwrap_or(f64::NAN);
    let report = json!({
        "model": model.path().display().to_string(),
        "backbone": model.spec().backbone,
        "input_size": [model.spec().input_width, model.spec().input_height],
        "threads": args.model.threads.unwrap_or(2),
        "frames": frames.len(),
        "repeats": args.repeats,
        "stages": stages,
        "fps_median": 1000.0 / total_median,
    });
    let text = serde_json::to_string_pretty(&report)?;
    println!("{text}");
    if let Some(p) = &args.json {
        files::write_file(p, format!("{text}\n").as_bytes())?;
    }
    Ok(())
}
