//! `pourit-cli lift`: the offline path of the reference's 3D demo. A mask plus calibration and the
//! source container pose in, the lifted stream as JSON out.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use nalgebra::Vector3;
use pourit_core::frames::{Calibration, ContainerPoses};
use pourit_core::lift::LiftedSet;
use pourit_core::pipeline::{FrameInput, NoStopwatch, Perception, Pipeline, PoseStatus};
use serde_json::json;

use crate::commands::scene::SceneArgs;
use crate::files;
use crate::input_error::InputError;

#[derive(Debug, Args)]
pub struct LiftArgs {
    /// Liquid mask image (PNG/JPEG; non-zero = liquid).
    #[arg(long)]
    pub mask: PathBuf,
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Apply the mask stage's component filter (minimum area, neck rule). Off by default: the
    /// reference lifts every mask pixel.
    #[arg(long)]
    pub filter_components: bool,
    /// Also write the JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

fn point_list(set: &LiftedSet, frame: fn(&pourit_core::lift::LiftedPoint) -> [f64; 3]) -> Vec<[f64; 3]> {
    set.points.iter().map(frame).collect()
}

fn mean(points: &[[f64; 3]]) -> Option<[f64; 3]> {
    if points.is_empty() {
        return None;
    }
    let s = points.iter().fold(Vector3::zeros(), |acc, p| acc + Vector3::from(*p)) / points.len() as f64;
    Some([s.x, s.y, s.z])
}

pub fn run(args: &LiftArgs) -> Result<()> {
    let limits = args.scene.limits()?;
    let mask = files::read_mask(&args.mask, &limits)?;
    let scene = args.scene.load(&args.mask, mask.width, mask.height)?;
    let camera_from_source = scene.camera_from_source.ok_or(InputError::MissingFlag { flags: "--object-pose" })?;
    let (calibration, params, camera_from_target) = (scene.calibration, scene.params, scene.camera_from_target);
    let mut pipeline = Pipeline::new(calibration, params).context("building the pipeline")?;
    let out = pipeline.process(
        FrameInput {
            stamp_ns: 0,
            perception: Perception::Mask { mask, filter: args.filter_components },
            poses: Some(ContainerPoses { camera_from_source, camera_from_target }),
            pose_status: PoseStatus::Fresh,
        },
        &NoStopwatch,
    )?;
    let report = report(&out, &calibration);
    let text = serde_json::to_string_pretty(&report)?;
    println!("{text}");
    if let Some(p) = &args.json {
        files::write_file(p, format!("{text}\n").as_bytes())?;
    }
    Ok(())
}

/// The JSON of one lifted frame (shared by `lift` and, later, `infer`).
pub fn report(out: &pourit_core::pipeline::FrameOutput, calibration: &Calibration) -> serde_json::Value {
    let g = calibration.up_in_camera();
    let cam_points = point_list(&out.mask_points, |p| p.camera);
    let base_points = point_list(&out.mask_points, |p| p.base);
    let lowest = out.feedback.lowest_point_base.and_then(|low| out.mask_points.points.iter().find(|p| p.base == low));
    let line = out.polyline.as_ref();
    json!({
        "mask_pixels": out.mask.mask.count(),
        "skeleton_pixels": out.skeleton.count(),
        "g_cam": [g.x, g.y, g.z],
        "plane_normal_cam": out.plane.map(|p| { let n = p.normal_raw_camera; [n.x, n.y, n.z] }),
        "plane_normal_cam_unit": out.plane.map(|p| { let n = p.normal_camera; [n.x, n.y, n.z] }),
        "neck_uv": out.neck_uv,
        "lowest_point_base": lowest.map(|p| p.base),
        "lowest_point_cam": lowest.map(|p| p.camera),
        "lowest_pixel_uv": lowest.map(|p| [p.uv[0] as i64, p.uv[1] as i64]),
        "mean_point_cam": mean(&cam_points),
        "mean_point_base": mean(&base_points),
        "rejected_points": {
            "grazing": out.mask_points.grazing,
            "behind_camera": out.mask_points.behind_camera,
            "out_of_range": out.mask_points.out_of_range,
        },
        "polyline": {
            "vertices_px": line.map(|l| l.vertices_px.clone()).unwrap_or_default(),
            "vertices_normalised": line.map(|l| l.vertices_normalised.clone()).unwrap_or_default(),
            "length_px": line.map(|l| l.length_px).unwrap_or(0.0),
            "points_cam": point_list(&out.polyline_points, |p| p.camera),
            "points_base": point_list(&out.polyline_points, |p| p.base),
        },
        "feedback": out.feedback,
        "command": out.command,
    })
}
