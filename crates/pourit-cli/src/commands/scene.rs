//! The command-line description of one scene, shared by `lift` and `infer`: calibration from the
//! example files or robot.toml, container poses, and the processing parameters.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;
use pourit_core::camera::Intrinsics;
use pourit_core::config::{LimitsParams, ValidParams};
use pourit_core::frames::Calibration;
use pourit_core::nalgebra::Isometry3;

use pourit_shell::config::RobotConfig;

use crate::files;
use crate::input_error::InputError;

#[derive(Debug, Args)]
pub struct SceneArgs {
    /// Camera matrix, 3x3 whitespace text (`*_camK.txt`). Overrides the config's [camera].
    #[arg(long)]
    pub intrinsics: Option<PathBuf>,
    /// Source container pose, object -> camera, 4x4 (`*_Tobj2cam.txt`).
    #[arg(long)]
    pub object_pose: Option<PathBuf>,
    /// Hand-eye transform, camera -> base, 4x4 (`*_Tcam2base.txt`). Overrides the config's [hand_eye].
    #[arg(long)]
    pub hand_eye: Option<PathBuf>,
    /// Target container pose, target -> camera, 4x4: adds the landing point and distance.
    #[arg(long)]
    pub target_pose: Option<PathBuf>,
    /// robot.toml: processing parameters (and calibration when the files are not given).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// A resolved scene.
pub struct Scene {
    pub config: Option<(PathBuf, RobotConfig)>,
    pub params: ValidParams,
    pub calibration: Calibration,
    pub camera_from_source: Option<Isometry3<f64>>,
    pub camera_from_target: Option<Isometry3<f64>>,
}

impl SceneArgs {
    /// The input limits: the config's `[limits]`, else the defaults.
    pub fn limits(&self) -> Result<LimitsParams> {
        Ok(match &self.config {
            Some(p) => files::read_config(p)?.core.limits,
            None => LimitsParams::default(),
        })
    }

    /// Reads every file; `image` names the picture whose size the camera must have.
    pub fn load(&self, image: &Path, width: u32, height: u32) -> Result<Scene> {
        let config = self.config.as_deref().map(|p| files::read_config(p).map(|c| (p.to_path_buf(), c))).transpose()?;
        let cfg = config.as_ref().map(|(_, c)| &c.core);
        files::check_image_size(image, (width, height), &cfg.map(|c| c.limits).unwrap_or_default())?;
        let params = cfg.map(|c| c.params()).unwrap_or_default();
        let intrinsics = match (&self.intrinsics, cfg) {
            (Some(p), _) => Intrinsics::from_matrix(&files::read_camera_matrix(p)?, width, height).map_err(|source| InputError::Content { path: p.clone(), source })?,
            (None, Some(c)) => c.intrinsics()?,
            (None, None) => return Err(InputError::MissingFlag { flags: "--intrinsics or --config" }.into()),
        };
        if (intrinsics.width, intrinsics.height) != (width, height) {
            return Err(InputError::ImageSize { path: image.to_path_buf(), width, height, camera_width: intrinsics.width, camera_height: intrinsics.height }.into());
        }
        let base_from_camera = match (&self.hand_eye, cfg) {
            (Some(p), _) => files::read_transform(p)?,
            (None, Some(c)) => c.base_from_camera()?,
            (None, None) => return Err(InputError::MissingFlag { flags: "--hand-eye or --config" }.into()),
        };
        Ok(Scene {
            params,
            calibration: Calibration { intrinsics, base_from_camera },
            camera_from_source: self.object_pose.as_deref().map(files::read_transform).transpose()?,
            camera_from_target: self.target_pose.as_deref().map(files::read_transform).transpose()?,
            config,
        })
    }
}
