//! `pourit-cli lift`: the offline path of the reference's 3D demo. A mask plus calibration and the
//! source container pose in, the lifted stream as JSON out.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use nalgebra::Vector3;
use pourit_core::camera::Intrinsics;
use pourit_core::frames::{Calibration, ContainerPoses};
use pourit_core::lift::LiftedSet;
use pourit_core::pipeline::{FrameInput, NoStopwatch, Perception, Pipeline, PoseStatus};
use serde_json::json;

use crate::files::{self, InputError};

#[derive(Debug, Args)]
pub struct LiftArgs {
    /// Liquid mask image (PNG/JPEG; non-zero = liquid).
    #[arg(long)]
    pub mask: PathBuf,
    /// Camera matrix, 3x3 whitespace text (`*_camK.txt`). Overrides the config's [camera].
    #[arg(long)]
    pub intrinsics: Option<PathBuf>,
    /// Source container pose, object -> camera, 4x4 (`*_Tobj2cam.txt`).
    #[arg(long)]
    pub object_pose: PathBuf,
    /// Hand-eye transform, camera -> base, 4x4 (`*_Tcam2base.txt`). Overrides the config's [hand_eye].
    #[arg(long)]
    pub hand_eye: Option<PathBuf>,
    /// Target container pose, target -> camera, 4x4: adds the landing point and distance.
    #[arg(long)]
    pub target_pose: Option<PathBuf>,
    /// robot.toml for the processing parameters (and calibration when the files are not given).
    #[arg(long)]
    pub config: Option<PathBuf>,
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
    let mask = files::read_mask(&args.mask)?;
    let config = args.config.as_deref().map(files::read_config).transpose()?;
    let params = config.as_ref().map(|c| c.stage_params()).unwrap_or_default();
    let intrinsics = match (&args.intrinsics, &config) {
        (Some(p), _) => {
            let k = files::read_camera_matrix(p)?;
            Intrinsics::from_matrix(&k, mask.width, mask.height).map_err(|e| InputError(format!("{}: {e}", p.display())))?
        }
        (None, Some(c)) => c.intrinsics()?,
        (None, None) => return Err(InputError("--intrinsics or --config is required".into()).into()),
    };
    if (intrinsics.width, intrinsics.height) != (mask.width, mask.height) {
        return Err(InputError(format!(
            "{}: mask is {}x{} but the camera is {}x{}",
            args.mask.display(),
            mask.width,
            mask.height,
            intrinsics.width,
            intrinsics.height
        ))
        .into());
    }
    let base_from_camera = match (&args.hand_eye, &config) {
        (Some(p), _) => files::read_transform(p)?,
        (None, Some(c)) => c.base_from_camera()?,
        (None, None) => return Err(InputError("--hand-eye or --config is required".into()).into()),
    };
    let camera_from_source = files::read_transform(&args.object_pose)?;
    let camera_from_target = args.target_pose.as_deref().map(files::read_transform).transpose()?;
    let calibration = Calibration { intrinsics, base_from_camera };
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
