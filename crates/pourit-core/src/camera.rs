//! The camera model: pinhole intrinsics with an optional lens distortion (the models ROS's
//! CameraInfo and OpenCV define: plumb_bob, rational_polynomial, equidistant).
//!
//! Pixel convention: pixel (u, v) is column u, row v, and its centre sits at image coordinate
//! (u, v) — the OpenCV convention the intrinsics of the reference data use. Without distortion
//! the ray of the pixel centre is `K^-1 [u, v, 1]^T`, exactly the reference implementation's
//! lifting ray. With distortion, [`Intrinsics::project`] distorts the normalised coordinates
//! before K (OpenCV's `projectPoints` / `fisheye::projectPoints`), and [`Intrinsics::ray`]
//! undoes it (Newton's method on the distortion, to 1e-12 in normalised coordinates).

use nalgebra::{Matrix2, Matrix3, Point2, Point3, Vector2, Vector3};
use pourit_config::{KeyError, Section};
use serde::{Deserialize, Serialize};

use crate::error::{Error, IntrinsicsError, Result};

/// A lens distortion model and its coefficients, in ROS's order (CameraInfo `D`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Distortion {
    /// No distortion (a rectified image, or an ideal lens).
    #[default]
    None,
    /// `plumb_bob` (Brown-Conrady, OpenCV's 5 coefficients): k1, k2, p1, p2, k3.
    PlumbBob([f64; 5]),
    /// `rational_polynomial` (OpenCV's 8 coefficients): k1, k2, p1, p2, k3, k4, k5, k6.
    RationalPolynomial([f64; 8]),
    /// `equidistant` (OpenCV's fisheye model): k1, k2, k3, k4 on the angle of incidence.
    Equidistant([f64; 4]),
}

/// The distortion model names, as ROS's `sensor_msgs/distortion_models.hpp` spells them.
pub const DISTORTION_MODELS: [&str; 3] = ["plumb_bob", "rational_polynomial", "equidistant"];

impl Distortion {
    /// A model from its ROS name and coefficients. All-zero (or empty) coefficients give
    /// [`Distortion::None`]; plumb_bob takes 4 or 5 coefficients, rational_polynomial 8 (or more
    /// when the extra ones, a thin-prism or tilt model pourit does not apply, are zero),
    /// equidistant 4.
    pub fn from_ros(model: &str, d: &[f64]) -> std::result::Result<Self, IntrinsicsError> {
        if let Some(v) = d.iter().find(|v| !v.is_finite()) {
            return Err(IntrinsicsError::NonFinite { name: "distortion coefficient", value: *v });
        }
        if d.iter().all(|v| *v == 0.0) {
            return Ok(Distortion::None);
        }
        let wrong = |expected: &'static str| IntrinsicsError::DistortionCoefficients { model: model.to_string(), expected, got: d.len() };
        let take = |n: usize| -> Vec<f64> { let mut v = d.to_vec(); v.resize(n, 0.0); v };
        match model {
            "plumb_bob" => match d.len() {
                4 | 5 => Ok(Distortion::PlumbBob(take(5).try_into().map_err(|_| wrong("4 or 5"))?)),
                _ => Err(wrong("4 or 5 (k1 k2 p1 p2 [k3])")),
            },
            "rational_polynomial" => {
                if d.len() < 8 || d[8..].iter().any(|v| *v != 0.0) {
                    return Err(wrong("8 (k1 k2 p1 p2 k3 k4 k5 k6; further ones must be zero)"));
                }
                Ok(Distortion::RationalPolynomial(d[..8].try_into().map_err(|_| wrong("8"))?))
            }
            "equidistant" => match d.len() {
                4 => Ok(Distortion::Equidistant(take(4).try_into().map_err(|_| wrong("4"))?)),
                _ => Err(wrong("4 (k1 k2 k3 k4)")),
            },
            other => Err(IntrinsicsError::UnknownDistortionModel(other.to_string())),
        }
    }

    /// The ROS model name and the coefficients (`("", [])` for none).
    pub fn to_ros(&self) -> (&'static str, Vec<f64>) {
        match self {
            Distortion::None => ("", Vec::new()),
            Distortion::PlumbBob(d) => ("plumb_bob", d.to_vec()),
            Distortion::RationalPolynomial(d) => ("rational_polynomial", d.to_vec()),
            Distortion::Equidistant(d) => ("equidistant", d.to_vec()),
        }
    }

    pub fn is_none(&self) -> bool {
        *self == Distortion::None
    }

    /// Distorts normalised coordinates (x, y) = (X/Z, Y/Z) as OpenCV does.
    pub fn distort(&self, x: f64, y: f64) -> Vector2<f64> {
        match self {
            Distortion::None => Vector2::new(x, y),
            Distortion::PlumbBob([k1, k2, p1, p2, k3]) => brown(x, y, [*k1, *k2, *k3, 0.0, 0.0, 0.0], *p1, *p2),
            Distortion::RationalPolynomial([k1, k2, p1, p2, k3, k4, k5, k6]) => brown(x, y, [*k1, *k2, *k3, *k4, *k5, *k6], *p1, *p2),
            Distortion::Equidistant([k1, k2, k3, k4]) => {
                let r = (x * x + y * y).sqrt();
                if r < 1e-15 {
                    return Vector2::new(x, y);
                }
                let t = r.atan();
                let t2 = t * t;
                let td = t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
                Vector2::new(x * td / r, y * td / r)
            }
        }
    }

    /// The normalised coordinates whose distortion is (xd, yd) (`None`: no convergence, a
    /// point outside the lens model's valid field).
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<Vector2<f64>> {
        let target = Vector2::new(xd, yd);
        if self.is_none() || !(xd.is_finite() && yd.is_finite()) {
            return target.iter().all(|v| v.is_finite()).then_some(target);
        }
        if let Distortion::Equidistant([k1, k2, k3, k4]) = self {
            // theta_d = theta (1 + k1 theta^2 + ...): Newton on theta, then r = tan(theta).
            let rd = (xd * xd + yd * yd).sqrt();
            if rd < 1e-15 {
                return Some(target);
            }
            let mut t = rd.min(std::f64::consts::FRAC_PI_2 - 1e-6);
            for _ in 0..50 {
                let t2 = t * t;
                let f = t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - rd;
                let df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
                if df <= 0.0 {
                    return None;
                }
                let step = f / df;
                t -= step;
                if step.abs() < 1e-15 {
                    break;
                }
            }
            if !(0.0..std::f64::consts::FRAC_PI_2).contains(&t) {
                return None;
            }
            let r = t.tan();
            return Some(target * (r / rd));
        }
        // Newton's method on distort(p) = target from p = target, a numerical Jacobian.
        let mut p = target;
        for _ in 0..50 {
            let f = self.distort(p.x, p.y) - target;
            if f.norm() < 1e-14 {
                return Some(p);
            }
            let h = 1e-7;
            let jx = (self.distort(p.x + h, p.y) - self.distort(p.x - h, p.y)) / (2.0 * h);
            let jy = (self.distort(p.x, p.y + h) - self.distort(p.x, p.y - h)) / (2.0 * h);
            let step = Matrix2::from_columns(&[jx, jy]).try_inverse()? * f;
            p -= step;
            if !p.iter().all(|v| v.is_finite()) {
                return None;
            }
        }
        ((self.distort(p.x, p.y) - target).norm() < 1e-12).then_some(p)
    }
}

/// OpenCV's radial (rational) and tangential model: k = [k1, k2, k3, k4, k5, k6].
fn brown(x: f64, y: f64, k: [f64; 6], p1: f64, p2: f64) -> Vector2<f64> {
    let r2 = x * x + y * y;
    let num = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]));
    let den = 1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5]));
    let radial = num / den;
    Vector2::new(x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x), y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)
}

/// Intrinsics with an optional lens distortion. Also robot.toml's `[camera]` section (required;
/// `distortion_model` and `d` optional, default none; checked by [`Intrinsics::validate`] at load).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "IntrinsicsToml", into = "IntrinsicsToml")]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The lens distortion of the images the model sees (none: rectified or ideal).
    pub distortion: Distortion,
}

/// `[camera]` as written: the distortion as its ROS model name and coefficient list.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct IntrinsicsToml {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    distortion_model: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    d: Vec<f64>,
}

impl TryFrom<IntrinsicsToml> for Intrinsics {
    type Error = String;
    fn try_from(t: IntrinsicsToml) -> std::result::Result<Self, String> {
        let distortion = if t.distortion_model.is_empty() && t.d.is_empty() {
            Distortion::None
        } else if t.distortion_model.is_empty() {
            return Err(format!("d is given without distortion_model (one of {})", DISTORTION_MODELS.join(", ")));
        } else {
            Distortion::from_ros(&t.distortion_model, &t.d).map_err(|e| format!("distortion_model / d: {e}"))?
        };
        Ok(Intrinsics { fx: t.fx, fy: t.fy, cx: t.cx, cy: t.cy, width: t.width, height: t.height, distortion })
    }
}

impl From<Intrinsics> for IntrinsicsToml {
    fn from(k: Intrinsics) -> Self {
        let (model, d) = k.distortion.to_ros();
        IntrinsicsToml { fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy, width: k.width, height: k.height, distortion_model: model.to_string(), d }
    }
}

impl Intrinsics {
    /// Builds validated intrinsics without distortion.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Result<Self> {
        let k = Self { fx, fy, cx, cy, width, height, distortion: Distortion::None };
        k.validate()?;
        Ok(k)
    }

    /// The same intrinsics with a lens distortion.
    pub fn with_distortion(self, distortion: Distortion) -> Self {
        Self { distortion, ..self }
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

    /// Checks focal lengths, principal point, image size and distortion coefficients.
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
        let (_, d) = self.distortion.to_ros();
        if let Some(v) = d.iter().find(|v| !v.is_finite()) {
            return Err(Error::Intrinsics(IntrinsicsError::NonFinite { name: "distortion coefficient", value: *v }));
        }
        Ok(())
    }

    /// The camera matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The (unnormalised, z = 1) ray direction of image coordinate (u, v): `K^-1 [u, v, 1]^T`,
    /// undistorted. A pixel outside the lens model's valid field gives a NaN ray (which every
    /// consumer treats as a miss).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let (xd, yd) = ((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        match self.distortion.undistort(xd, yd) {
            Some(p) => Vector3::new(p.x, p.y, 1.0),
            None => Vector3::new(f64::NAN, f64::NAN, 1.0),
        }
    }

    /// Projects a camera-frame point to image coordinates (distorted); `None` at or behind the
    /// camera plane.
    pub fn project(&self, p_camera: &Point3<f64>) -> Option<Point2<f64>> {
        if p_camera.z <= 0.0 || !p_camera.z.is_finite() {
            return None;
        }
        let xd = self.distortion.distort(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        let uv = Point2::new(self.fx * xd.x + self.cx, self.fy * xd.y + self.cy);
        uv.iter().all(|v| v.is_finite()).then_some(uv)
    }

    /// Whether image coordinate (u, v) lies inside the image (pixel centres 0..width-1).
    pub fn contains(&self, uv: &Point2<f64>) -> bool {
        uv.x >= -0.5
            && uv.y >= -0.5
            && uv.x < self.width as f64 - 0.5
            && uv.y < self.height as f64 - 0.5
    }
}

/// `[camera]`: [`Intrinsics::validate`]'s checks, the key the section itself (the message says
/// which value is wrong).
impl Section for Intrinsics {
    const NAME: &'static str = "camera";

    fn validate(&self) -> Result<(), KeyError> {
        Intrinsics::validate(self).map_err(|e| KeyError::new(Self::NAME, e.to_string()))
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
