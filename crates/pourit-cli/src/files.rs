//! Reading pourit's file formats from disk: mask PNGs, the example files' 3x3 / 4x4 whitespace
//! matrices, and robot.toml. Every error names the file.

use std::path::Path;

use anyhow::{Context, Result};
use nalgebra::{Isometry3, Matrix3};
use pourit_core::config::{LimitsParams, RobotConfig};
use pourit_core::frames::{camera_matrix_from_text, isometry_from_text};
use pourit_core::mask::Mask;

/// An error caused by the user's input (missing or malformed file, bad value): exit code 2.
#[derive(Debug)]
pub struct InputError(pub String);

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

fn input_err(path: &Path, what: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(InputError(format!("{}: {what}", path.display())))
}

pub fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| input_err(path, format!("cannot read: {e}")))
}

/// The size an image file's header claims (nothing is decompressed).
pub fn image_dimensions(path: &Path) -> Result<(u32, u32)> {
    image::ImageReader::open(path)
        .map_err(|e| input_err(path, format!("cannot read: {e}")))?
        .with_guessed_format()
        .map_err(|e| input_err(path, format!("cannot read: {e}")))?
        .into_dimensions()
        .map_err(|e| input_err(path, format!("cannot decode image header: {e}")))
}

/// Fails naming the file when a `width` x `height` picture is above `limits.max_image_pixels`.
pub fn check_image_size(path: &Path, (width, height): (u32, u32), limits: &LimitsParams) -> Result<()> {
    if limits.allows(width, height) {
        Ok(())
    } else {
        Err(input_err(path, format!("{width}x{height} is above limits.max_image_pixels = {}", limits.max_image_pixels)))
    }
}

/// A mask image: any PNG/JPEG, converted to 8-bit grey; non-zero = liquid. Its header is checked
/// against `limits` before it is decoded.
pub fn read_mask(path: &Path, limits: &LimitsParams) -> Result<Mask> {
    check_image_size(path, image_dimensions(path)?, limits)?;
    let img = image::open(path).map_err(|e| input_err(path, format!("cannot decode mask image: {e}")))?;
    let grey = img.to_luma8();
    Mask::from_bytes(grey.width(), grey.height(), grey.as_raw()).map_err(|e| input_err(path, e))
}

pub fn read_camera_matrix(path: &Path) -> Result<Matrix3<f64>> {
    camera_matrix_from_text(&read_text(path)?, &path.display().to_string()).map_err(|e| input_err(path, e))
}

pub fn read_transform(path: &Path) -> Result<Isometry3<f64>> {
    isometry_from_text(&read_text(path)?, &path.display().to_string()).map_err(|e| input_err(path, e))
}

/// Reads and validates robot.toml (every section, each by its owner).
pub fn read_config(path: &Path) -> Result<RobotConfig> {
    let text = read_text(path)?;
    pourit_runtime::config::parse(&text).map_err(|e| input_err(path, e))
}

/// Writes a file, creating its folder, naming the path on error.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create folder", dir.display()))?;
    }
    std::fs::write(path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}
