//! Pinhole camera model.
//!
//! Pixel convention: pixel (u, v) is column u, row v, and its centre sits at image coordinate
//! (u, v) — the OpenCV convention the intrinsics of the reference data use. So the ray of the
//! pixel centre is `K^-1 [u, v, 1]^T`, exactly the reference implementation's lifting ray.

use nalgebra::{Matrix3, Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, IntrinsicsError, Result};

/// Pinhole intrinsics without distortion (the images are rectified upstream). Also robot.toml's
/// `[camera]` section (required, no defaults; checked by [`Intrinsics::validate`] at load).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Intrinsics {
    /// Builds validated intrinsics.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Result<Self> {
        let k = Self { fx, fy, cx, cy, width, height };
        k.validate()?;
        Ok(k)
    }

    /// Builds intrinsics from a 3x3 camera matrix `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`.
    /// Skew must be zero and the last row must be `[0, 0, 1]`.
    pub fn from_matrix(k: &Matrix3<f64>, width: u32, height: u32) -> Result<Self> {
        if k.iter().any(|x| !x.is_finite()) {
            return Err(Error::Intrinsics(IntrinsicsError::NonFiniteMatrix));
        }
        let tol = 1e-9;
        if k[(1, 0)].abs() > tol
            || k[(2, 0)].abs() > tol
            || k[(2, 1)].abs() > tol
            || (k[(2, 2)] - 1.0).abs() > tol
        {
            return Err(Error::Intrinsics(IntrinsicsError::NotPinhole { last_rows: [k[(1, 0)], k[(2, 0)], k[(2, 1)], k[(2, 2)]] }));
        }
        if k[(0, 1)].abs() > tol {
            return Err(Error::Intrinsics(IntrinsicsError::Skew(k[(0, 1)])));
        }
        Self::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], width, height)
    }

    /// Checks focal lengths, principal point and image size.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [("fx", self.fx), ("fy", self.fy), ("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(Error::Intrinsics(IntrinsicsError::NonFinite { name, value: v }));
            }
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(Error::Intrinsics(IntrinsicsError::NonPositiveFocal { fx: self.fx, fy: self.fy }));
        }
        if self.width == 0 || self.height == 0 {
            return Err(Error::Intrinsics(IntrinsicsError::EmptyImage { width: self.width, height: self.height }));
        }
        Ok(())
    }

    /// The camera matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The (unnormalised) ray direction `K^-1 [u, v, 1]^T` of image coordinate (u, v).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Projects a camera-frame point to image coordinates; `None` at or behind the camera plane.
    pub fn project(&self, p_camera: &Point3<f64>) -> Option<Point2<f64>> {
        if p_camera.z <= 0.0 || !p_camera.z.is_finite() {
            return None;
        }
        Some(Point2::new(
            self.fx * p_camera.x / p_camera.z + self.cx,
            self.fy * p_camera.y / p_camera.z + self.cy,
        ))
    }

    /// Whether image coordinate (u, v) lies inside the image (pixel centres 0..width-1).
    pub fn contains(&self, uv: &Point2<f64>) -> bool {
        uv.x >= -0.5
            && uv.y >= -0.5
            && uv.x < self.width as f64 - 0.5
            && uv.y < self.height as f64 - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Intrinsics {
        Intrinsics::new(606.0, 605.9, 237.6, 249.4, 480, 480).unwrap()
    }

    #[test]
    fn project_then_ray_round_trips() {
        let k = k();
        let p = Point3::new(0.1, -0.05, 0.6);
        let uv = k.project(&p).unwrap();
        let d = k.ray(uv.x, uv.y);
        let back = d * p.z;
        assert!((back - p.coords).norm() < 1e-12);
    }

    #[test]
    fn principal_point_ray_is_optical_axis() {
        let k = k();
        assert_eq!(k.ray(k.cx, k.cy), Vector3::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn behind_camera_does_not_project() {
        assert!(k().project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        assert!(k().project(&Point3::new(0.0, 0.0, 0.0)).is_none());
    }

    #[test]
    fn rejects_bad_values() {
        assert!(Intrinsics::new(0.0, 600.0, 240.0, 240.0, 480, 480).is_err());
        assert!(Intrinsics::new(600.0, -1.0, 240.0, 240.0, 480, 480).is_err());
        assert!(Intrinsics::new(f64::NAN, 600.0, 240.0, 240.0, 480, 480).is_err());
        assert!(Intrinsics::new(600.0, 600.0, f64::INFINITY, 240.0, 480, 480).is_err());
        assert!(Intrinsics::new(600.0, 600.0, 240.0, 240.0, 0, 480).is_err());
    }

    #[test]
    fn from_matrix_checks_form() {
        let good = Matrix3::new(600.0, 0.0, 240.0, 0.0, 601.0, 241.0, 0.0, 0.0, 1.0);
        let k = Intrinsics::from_matrix(&good, 480, 480).unwrap();
        assert_eq!(k.matrix(), good);
        let skew = Matrix3::new(600.0, 1.0, 240.0, 0.0, 601.0, 241.0, 0.0, 0.0, 1.0);
        assert!(Intrinsics::from_matrix(&skew, 480, 480).is_err());
        let bad_row = Matrix3::new(600.0, 0.0, 240.0, 0.0, 601.0, 241.0, 0.0, 0.0, 2.0);
        assert!(Intrinsics::from_matrix(&bad_row, 480, 480).is_err());
    }
}
