//! Reading pourit's file formats from disk: mask PNGs, the example files' 3x3 / 4x4 whitespace
//! matrices, and robot.toml. Every error names the file.

use std::path::Path;

use anyhow::{Context, Result};
use nalgebra::{Isometry3, Matrix3};
use pourit_core::config::LimitsParams;
use pourit_core::frames::{camera_matrix_from_text, isometry_from_text};
use pourit_core::mask::Mask;
use pourit_shell::config::RobotConfig;

use crate::input_error::{ImageStep, InputError};

fn read_err(path: &Path) -> impl FnOnce(std::io::Error) -> anyhow::Error + '_ {
    move |source| InputError::Read { path: path.to_path_buf(), source }.into_anyhow()
}

fn content_err(path: &Path) -> impl FnOnce(pourit_core::Error) -> anyhow::Error + '_ {
    move |source| InputError::Content { path: path.to_path_buf(), source }.into_anyhow()
}

fn image_err(path: &Path, step: ImageStep) -> impl FnOnce(image::ImageError) -> anyhow::Error + '_ {
    move |source| InputError::Image { path: path.to_path_buf(), step, source }.into_anyhow()
}

pub fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(read_err(path))
}

/// The size an image file's header claims (nothing is decompressed).
pub fn image_dimensions(path: &Path) -> Result<(u32, u32)> {
    image::ImageReader::open(path).map_err(read_err(path))?.with_guessed_format().map_err(read_err(path))?.into_dimensions().map_err(image_err(path, ImageStep::Header))
}

/// Fails naming the file when a `width` x `height` picture is above `limits.max_image_pixels`.
pub fn check_image_size(path: &Path, (width, height): (u32, u32), limits: &LimitsParams) -> Result<()> {
    if limits.allows(width, height) {
        Ok(())
    } else {
        Err(InputError::ImageTooLarge { path: path.to_path_buf(), width, height, max_pixels: limits.max_image_pixels }.into())
    }
}

/// A mask image: any PNG/JPEG, converted to 8-bit grey; non-zero = liquid. Its header is checked
/// against `limits` before it is decoded.
pub fn read_mask(path: &Path, limits: &LimitsParams) -> Result<Mask> {
    check_image_size(path, image_dimensions(path)?, limits)?;
    let img = image::open(path).map_err(image_err(path, ImageStep::Mask))?;
    let grey = img.to_luma8();
    Mask::from_bytes(grey.width(), grey.height(), grey.as_raw()).map_err(content_err(path))
}

pub fn read_camera_matrix(path: &Path) -> Result<Matrix3<f64>> {
    camera_matrix_from_text(&read_text(path)?, &path.display().to_string()).map_err(content_err(path))
}

pub fn read_transform(path: &Path) -> Result<Isometry3<f64>> {
    isometry_from_text(&read_text(path)?, &path.display().to_string()).map_err(content_err(path))
}

/// Reads and validates robot.toml (every section, each by its owner).
pub fn read_config(path: &Path) -> Result<RobotConfig> {
    let text = read_text(path)?;
    pourit_shell::config::parse(&text).map_err(|source| InputError::Config { path: path.to_path_buf(), source }.into())
}

/// Writes a file, creating its folder, naming the path on error.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create folder", dir.display()))?;
    }
    std::fs::write(path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}
