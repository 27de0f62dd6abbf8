//! `pourit-cli bench`: per-stage latency of the whole frame path (decode, preprocess, inference,
//! post-processing, lift/feedback/control, output encoding) over a folder of frames in the
//! example-file layout, with the given model and thread count, through the runtime's frame
//! processor exactly as the daemon runs it. Prints JSON (median and p99 per stage, frames/s).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use pourit_core::camera::Intrinsics;
use pourit_core::config::ValidParams;
use pourit_core::frames::Calibration;
use pourit_core::pipeline::Stopwatch;
use pourit_runtime::clock::Monotonic;
use pourit_runtime::processor::FrameProcessor;
use pourit_runtime::stats::spread;
use pourit_session::inputs::Input;
use pourit_session::outputs::OutputOptions;
use pourit_shell::model_source::ModelArgs;
use serde_json::json;

use crate::commands::infer::image_message;
use crate::files;
use crate::input_error::{ImageStep, InputError};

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
        .map_err(|source| InputError::List { path: dir.to_path_buf(), source })?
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
        let (w, h) = image::load_from_memory(&png).map_err(|source| InputError::Image { path: p("rgb.png"), step: ImageStep::Picture, source })?.to_rgb8().dimensions();
        let intrinsics = Intrinsics::from_matrix(&files::read_camera_matrix(&p("camK.txt"))?, w, h).map_err(|source| InputError::Content { path: p("camK.txt"), source })?;
        let calibration = Calibration { intrinsics, base_from_camera: files::read_transform(&p("Tcam2base.txt"))? };
        frames.push(Frame { name: s.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), png, calibration, camera_from_source: files::read_transform(&p("Tobj2cam.txt"))? });
    }
    if frames.is_empty() {
        return Err(InputError::NoFrames { path: dir.to_path_buf() }.into());
    }
    Ok(frames)
}

fn stats(v: &[f64]) -> serde_json::Value {
    match spread(v) {
        Some(s) => json!({"median_ms": s.median, "p99_ms": s.p99, "mean_ms": s.mean}),
        None => json!({}),
    }
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let mut frames = Vec::new();
    for d in &args.frames {
        frames.extend(load_frames(d, args.max_frames)?);
    }
    let mut model = args.model.load(None).map_err(InputError::from)?;
    let clock = Monotonic::start();
    let names = ["decode", "preprocess", "inference", "postprocess", "lift_feedback_control", "encode_outputs", "total"];
    let mut samples: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    let mut model_info = None;
    for f in &frames {
        // One processor per frame (each has its own calibration), one model for all.
        let mut processor = FrameProcessor::new(ValidParams::default(), Some(f.calibration), OutputOptions::live());
        for rep in 0..=args.repeats {
            let stamp_ns = rep as u64 * 33_333_333;
            processor.handle(Input::SourcePose { stamp_ns, camera_from_source: f.camera_from_source }).map_err(|e| InputError::FramePose { frame: f.name.clone(), kind: e.kind() })?;
            let msg = image_message(Path::new(&f.name), f.png.clone(), stamp_ns)?;
            let t0 = clock.now_ns();
            let p = processor.process_image(&msg, &mut model, &clock).map_err(|source| InputError::Frame { frame: f.name.clone(), source })?;
            let total = clock.now_ns() - t0;
            if rep == 0 {
                continue; // warm-up
            }
            let (t, s) = (p.timings, p.timings.pipeline);
            let ms = |ns: u64| ns as f64 / 1e6;
            for (k, v) in [t.decode_ns, t.preprocess_ns, t.inference_ns, s.cam_ns + s.mask_ns + s.skeleton_ns + s.stream_ns, s.lift_ns + s.feedback_ns + s.control_ns, t.encode_ns, total].into_iter().enumerate() {
                samples[k].push(ms(v));
            }
        }
        let m = &model;
        model_info.get_or_insert_with(|| json!({"model": m.path().display().to_string(), "backbone": m.spec().backbone, "input_size": [m.spec().input_width, m.spec().input_height]}));
    }
    let mut stages = serde_json::Map::new();
    for (k, name) in names.iter().enumerate() {
        stages.insert(name.to_string(), stats(&samples[k]));
    }
    let total_median = stages["total"]["median_ms"].as_f64().unwrap_or(f64::NAN);
    let info = model_info.unwrap_or_default();
    let report = json!({
        "model": info["model"],
        "backbone": info["backbone"],
        "input_size": info["input_size"],
        "threads": args.model.threads.unwrap_or(2),
        "frames": frames.len(),
        "repeats": args.repeats,
        "output_options": "live (annotations, feedback, command; no pictures)",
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
