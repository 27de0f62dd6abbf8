//! `pourit-cli infer`: one image plus calibration and container pose through the shipped (or a
//! given) ONNX model and the whole pipeline: overlay picture and JSON.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use pourit_core::preprocess::RgbView;
use pourit_model::CamModel;
use pourit_runtime::clock::Monotonic;
use pourit_runtime::processor::{FrameProcessor, Processed};
use pourit_session::inputs::{ImageMsg, Input};
use pourit_session::outputs::OutputOptions;
use serde_json::json;

use crate::commands::scene::SceneArgs;
use pourit_shell::model_source::ModelArgs;

use crate::files;
use crate::input_error::{ImageStep, InputError};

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

/// An image file as the camera would send it: its bytes and format, capture stamp `stamp_ns`.
pub fn image_message(path: &Path, bytes: Vec<u8>, stamp_ns: u64) -> Result<ImageMsg> {
    let format = match image::guess_format(&bytes) {
        Ok(image::ImageFormat::Png) => "png",
        Ok(image::ImageFormat::Jpeg) => "jpeg",
        Ok(format) => return Err(InputError::ImageFormat { path: path.to_path_buf(), format }.into()),
        Err(source) => return Err(InputError::Image { path: path.to_path_buf(), step: ImageStep::Picture, source }.into()),
    };
    Ok(ImageMsg { raw: None, stamp_ns, format: format.into(), data: bytes })
}

pub fn run(args: &InferArgs) -> Result<()> {
    let clock = Monotonic::start();
    let bytes = std::fs::read(&args.image).map_err(|source| InputError::Read { path: args.image.clone(), source })?;
    let (width, height) = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|source| InputError::Read { path: args.image.clone(), source })?
        .into_dimensions()
        .map_err(|source| InputError::Image { path: args.image.clone(), step: ImageStep::Picture, source })?;
    let scene = args.scene.load(&args.image, width, height)?;
    let calibration = scene.calibration;
    let mut model = args.model.load(scene.config.as_ref().map(|(p, c)| (p.as_path(), &c.model))).map_err(InputError::from)?;
    // The frame path of the daemon and replay: one frame at capture time 0 with its poses.
    let mut processor = FrameProcessor::new(scene.params, Some(calibration), OutputOptions::live());
    if let Some(camera_from_source) = scene.camera_from_source {
        processor.handle(Input::SourcePose { stamp_ns: 0, camera_from_source }).map_err(|e| InputError::PoseFlag { flag: "--object-pose", kind: e.kind() })?;
    }
    if let Some(camera_from_target) = scene.camera_from_target {
        processor.handle(Input::TargetPose { stamp_ns: 0, camera_from_target }).map_err(|e| InputError::PoseFlag { flag: "--target-pose", kind: e.kind() })?;
    }
    let msg = image_message(&args.image, bytes, 0)?;
    let p = processor.process_image(&msg, &mut model, &clock).map_err(|source| InputError::Frame { frame: args.image.display().to_string(), source })?;
    let model = &model;
    if let Some(dir) = &args.dump {
        dump(dir, model, &p, args.model.flip_tta)?;
    }
    let Processed { output: out, timings: t, cam, .. } = &p;
    let cam = cam.as_ref().ok_or_else(|| anyhow::anyhow!("the processor ran no model"))?;
    let crop = cam.geometry.crop;
    let s = &t.pipeline;
    let ms = |ns: u64| ns as f64 / 1e6;
    let mut report = crate::commands::lift::report(out, &calibration);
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
    obj.insert("logit".into(), json!(cam.logit));
    obj.insert("liquid_probability".into(), json!(out.liquid_probability));
    obj.insert("pose_status".into(), json!(p.pairing.status));
    obj.insert("timings_ms".into(), json!({
        "decode": ms(t.decode_ns),
        "preprocess": ms(t.preprocess_ns),
        "inference": ms(t.inference_ns),
        "postprocess": ms(s.cam_ns + s.mask_ns + s.skeleton_ns + s.stream_ns),
        "lift_feedback_control": ms(s.lift_ns + s.feedback_ns + s.control_ns),
        "encode_outputs": ms(t.encode_ns),
        "stages": s,
    }));
    let text = serde_json::to_string_pretty(&report)?;
    println!("{text}");
    if let Some(path) = &args.json {
        files::write_file(path, format!("{text}\n").as_bytes())?;
    }
    if let Some(path) = &args.out {
        let picture = pourit_core::overlay::draw(&p.rgb, out, &calibration);
        let mut png = Vec::new();
        picture.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).context("encoding the overlay")?;
        files::write_file(path, &png)?;
    }
    Ok(())
}

/// The intermediate arrays of one processed frame, for parity checks.
fn dump(dir: &Path, model: &CamModel, p: &Processed, flip_tta: bool) -> Result<()> {
    let (w, h) = p.rgb.dimensions();
    let cam = p.cam.as_ref().ok_or_else(|| anyhow::anyhow!("the processor ran no model"))?;
    let crop = cam.geometry.crop;
    let view = RgbView { width: w, height: h, data: p.rgb.as_raw() };
    let input = model.input_tensor(&view, &crop).map_err(|e| anyhow::anyhow!(e))?;
    files::write_file(&dir.join("input.f32"), &f32_bytes(&input))?;
    files::write_file(&dir.join("cam_raw.f32"), &f32_bytes(&cam.cam.values))?;
    let image_cam = pourit_core::cam::cam_to_image(cam, w, h)?;
    files::write_file(&dir.join("image_cam.f32"), &f32_bytes(&image_cam.values))?;
    let mask: Vec<u8> = p.output.mask.mask.data.iter().map(|&b| u8::from(b)).collect();
    files::write_file(&dir.join("mask.u8"), &mask)?;
    let index = json!({
        "input": {"file": "input.f32", "shape": [3, model.spec().input_height, model.spec().input_width]},
        "cam_raw": {"file": "cam_raw.f32", "shape": [cam.cam.height, cam.cam.width]},
        "image_cam": {"file": "image_cam.f32", "shape": [h, w]},
        "mask": {"file": "mask.u8", "shape": [h, w]},
        "crop_box": [crop.x0, crop.y0, crop.w, crop.h],
        "logit": cam.logit,
        "flip_tta": flip_tta,
    });
    files::write_file(&dir.join("dump.json"), serde_json::to_string_pretty(&index)?.as_bytes())
}
