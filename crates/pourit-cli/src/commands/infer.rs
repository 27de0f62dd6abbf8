//! `pourit-cli infer`: one image plus calibration and container pose through the shipped (or a
//! given) ONNX model and the whole pipeline: overlay picture and JSON.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use pourit_core::frames::ContainerPoses;
use pourit_core::pipeline::{FrameInput, Perception, Pipeline, PoseStatus, Stopwatch};
use pourit_core::preprocess::RgbView;
use pourit_model::{CamModel, ModelOptions, Provider};
use serde_json::json;

use pourit_session::processor::Monotonic;
use crate::commands::scene::SceneArgs;
use crate::files::{self, InputError};

/// The shipped model, relative to the repository root.
pub const SHIPPED_MODEL: &str = "models/pourit-lite0.onnx";

#[derive(Debug, Args)]
pub struct ModelArgs {
    /// ONNX model (default: robot.toml's model.path, else the shipped models/pourit-lite0.onnx).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// ONNX Runtime shared library (default: robot.toml's model.onnxruntime_lib, else ORT_DYLIB_PATH).
    #[arg(long)]
    pub onnxruntime_lib: Option<PathBuf>,
    /// Intra-op threads (default: robot.toml's model.intra_threads, else 2).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Execution provider: cpu or cuda (falls back to CPU with a warning).
    #[arg(long)]
    pub provider: Option<String>,
    /// Horizontal-flip test-time augmentation.
    #[arg(long)]
    pub flip_tta: bool,
}

#[derive(Debug, Args)]
pub struct InferArgs {
    /// Colour image (PNG/JPEG, RGB).
    #[arg(long)]
    pub image: PathBuf,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Overlay picture to write (PNG).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// JSON to write (also printed).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the intermediate arrays (network input, raw CAM, image CAM, mask) to this folder as
    /// little-endian float32 / 0-1 bytes with a `dump.json` index, for parity checks.
    #[arg(long)]
    pub dump: Option<PathBuf>,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Resolves the model path: flag, then config (relative to the config file), then the shipped
/// model relative to the working directory or to the repository the binary was built in.
pub fn model_path(flag: Option<&Path>, config: Option<(&Path, &pourit_core::config::RobotConfig)>) -> PathBuf {
    if let Some(p) = flag {
        return p.to_path_buf();
    }
    if let Some((cfg_path, cfg)) = config {
        let p = Path::new(&cfg.model.path);
        return if p.is_absolute() { p.to_path_buf() } else { cfg_path.parent().unwrap_or(Path::new(".")).join(p) };
    }
    let here = PathBuf::from(SHIPPED_MODEL);
    if here.is_file() {
        return here;
    }
    let built_in = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(SHIPPED_MODEL);
    if built_in.is_file() {
        return built_in;
    }
    here
}

/// Loads the model from flags and config.
pub fn load_model(args: &ModelArgs, config: Option<(&Path, &pourit_core::config::RobotConfig)>) -> Result<CamModel> {
    let path = model_path(args.model.as_deref(), config);
    let cfg_model = config.map(|(_, c)| &c.model);
    let lib = args.onnxruntime_lib.clone().or_else(|| {
        let (cfg_path, c) = config?;
        (!c.model.onnxruntime_lib.is_empty()).then(|| {
            let p = Path::new(&c.model.onnxruntime_lib);
            if p.is_absolute() { p.to_path_buf() } else { cfg_path.parent().unwrap_or(Path::new(".")).join(p) }
        })
    });
    let provider: Provider = match args.provider.as_deref().or(cfg_model.map(|m| m.execution_provider.as_str())) {
        Some(p) => p.parse().map_err(|e: String| InputError(format!("--provider: {e}")))?,
        None => Provider::Cpu,
    };
    let opts = ModelOptions {
        onnxruntime_lib: lib,
        intra_threads: args.threads.or(cfg_model.map(|m| m.intra_threads)).unwrap_or(2),
        provider,
        flip_tta: args.flip_tta || cfg_model.is_some_and(|m| m.flip_tta),
    };
    CamModel::load(&path, &opts).map_err(|e| anyhow::Error::new(InputError(e.to_string())))
}

pub fn run(args: &InferArgs) -> Result<()> {
    let clock = Monotonic::start();
    let t0 = clock.now_ns();
    let rgb = image::open(&args.image).map_err(|e| InputError(format!("{}: cannot decode image: {e}", args.image.display())))?.to_rgb8();
    let t_decode = clock.now_ns() - t0;
    let scene = args.scene.load(&args.image, rgb.width(), rgb.height())?;
    let (calibration, params) = (scene.calibration, scene.params);
    let (camera_from_source, camera_from_target) = (scene.camera_from_source, scene.camera_from_target);
    let mut model = load_model(&args.model, scene.config.as_ref().map(|(p, c)| (p.as_path(), c)))?;
    let mut pipeline = Pipeline::new(calibration, params).context("building the pipeline")?;

    let view = RgbView { width: rgb.width(), height: rgb.height(), data: rgb.as_raw() };
    let now = || clock.now_ns();
    let inference = model.infer(&view, &calibration, camera_from_source.as_ref(), &now).map_err(|e| anyhow::anyhow!(e))?;
    if let Some(dir) = &args.dump {
        let crop = inference.output.geometry.crop;
        let input = model.input_tensor(&view, &crop).map_err(|e| anyhow::anyhow!(e))?;
        files::write_file(&dir.join("input.f32"), &f32_bytes(&input))?;
        files::write_file(&dir.join("cam_raw.f32"), &f32_bytes(&inference.output.cam.values))?;
        let image_cam = pourit_core::cam::cam_to_image(&inference.output, rgb.width(), rgb.height())?;
        files::write_file(&dir.join("image_cam.f32"), &f32_bytes(&image_cam.values))?;
        let index = json!({
            "input": {"file": "input.f32", "shape": [3, model.spec().input_height, model.spec().input_width]},
            "cam_raw": {"file": "cam_raw.f32", "shape": [inference.output.cam.height, inference.output.cam.width]},
            "image_cam": {"file": "image_cam.f32", "shape": [rgb.height(), rgb.width()]},
            "mask": {"file": "mask.u8", "shape": [rgb.height(), rgb.width()]},
            "crop_box": [crop.x0, crop.y0, crop.w, crop.h],
            "logit": inference.output.logit,
            "flip_tta": args.model.flip_tta,
        });
        files::write_file(&dir.join("dump.json"), serde_json::to_string_pretty(&index)?.as_bytes())?;
    }
    let crop = inference.output.geometry.crop;
    let logit = inference.output.logit;
    let out = pipeline.process(
        FrameInput {
            stamp_ns: 0,
            perception: Perception::Cam(inference.output),
            poses: camera_from_source.map(|camera_from_source| ContainerPoses { camera_from_source, camera_from_target }),
            pose_status: PoseStatus::Fresh,
        },
        &clock,
    )?;
    let t = out.timings;
    let ms = |ns: u64| ns as f64 / 1e6;
    let mut report = crate::commands::lift::report(&out, &calibration);
    let obj = report.as_object_mut().ok_or_else(|| anyhow::anyhow!("report is not an object"))?;
    obj.insert("image".into(), json!(args.image.display().to_string()));
    obj.insert("model".into(), json!({
        "path": model.path().display().to_string(),
        "backbone": model.spec().backbone,
        "input_size": [model.spec().input_width, model.spec().input_height],
        "preprocessing": model.spec().preprocessing,
        "provider": model.provider(),
        "crop_box": [crop.x0, crop.y0, crop.w, crop.h],
    }));
    obj.insert("logit".into(), json!(logit));
    obj.insert("liquid_probability".into(), json!(out.liquid_probability));
    obj.insert("timings_ms".into(), json!({
        "decode": ms(t_decode),
        "preprocess": ms(inference.preprocess_ns),
        "inference": ms(inference.inference_ns),
        "postprocess": ms(t.cam_ns + t.mask_ns + t.skeleton_ns + t.stream_ns),
        "lift_feedback_control": ms(t.lift_ns + t.feedback_ns + t.control_ns),
        "stages": t,
    }));
    if let Some(dir) = &args.dump {
        let bytes: Vec<u8> = out.mask.mask.data.iter().map(|&b| u8::from(b)).collect();
        files::write_file(&dir.join("mask.u8"), &bytes)?;
    }
    let text = serde_json::to_string_pretty(&report)?;
    println!("{text}");
    if let Some(p) = &args.json {
        files::write_file(p, format!("{text}\n").as_bytes())?;
    }
    if let Some(p) = &args.out {
        let picture = pourit_core::overlay::draw(&rgb, &out, &calibration);
        let mut png = Vec::new();
        picture.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).context("encoding the overlay")?;
        files::write_file(p, &png)?;
    }
    Ok(())
}
