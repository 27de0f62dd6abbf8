//! Coordinate frames and rigid transforms.
//!
//! Frames: `camera` (optical frame: x right, y down, z forward), `base` (robot base, +z up,
//! opposite to gravity), `source` (the pouring container, as the pose estimator defines it),
//! `target` (the receiving container). A transform `a_from_b` maps coordinates in frame b to
//! frame a: `p_a = a_from_b * p_b`. The example files name them `Tobj2cam` (= `camera_from_source`)
//! and `Tcam2base` (= `base_from_camera`).

use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Tolerance on `R^T R - I` (max abs entry) and on `det R - 1` for rotations read from files.
/// The example files hold rotations orthonormal to ~1e-15; 1e-4 accepts values printed with
/// 6 decimals while rejecting scaled or sheared matrices.
pub const DEFAULT_ORTHONORMAL_TOLERANCE: f64 = 1e-4;

/// Builds a rigid transform from a homogeneous 4x4 matrix, validating it.
///
/// `name` is used in errors (for example the file name or `hand_eye.base_from_camera`).
/// The rotation is re-orthonormalised after validation so that downstream math is exact.
pub fn isometry_from_matrix(m: &Matrix4<f64>, name: &str, tolerance: f64) -> Result<Isometry3<f64>> {
    let err = |reason: String| Error::Transform { name: name.to_string(), reason };
    if let Some((i, v)) = m.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(err(format!("entry {} (row {}, col {}) is not finite ({v})", i, i % 4, i / 4)));
    }
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last[0].abs() > tolerance || last[1].abs() > tolerance || last[2].abs() > tolerance || (last[3] - 1.0).abs() > tolerance {
        return Err(err(format!("last row must be [0, 0, 0, 1], got {last:?}")));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rotation = rotation_from_matrix(&r, name, tolerance)?;
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&rotation)))
}

/// Validates a 3x3 rotation matrix (orthonormal within `tolerance`, determinant +1).
pub fn rotation_from_matrix(r: &Matrix3<f64>, name: &str, tolerance: f64) -> Result<Rotation3<f64>> {
    let err = |reason: String| Error::Transform { name: name.to_string(), reason };
    if r.iter().any(|v| !v.is_finite()) {
        return Err(err("rotation has non-finite entries".into()));
    }
    let dev = (r.transpose() * r - Matrix3::identity()).abs().max();
    if dev > tolerance {
        return Err(err(format!("rotation is not orthonormal: max |R^T R - I| = {dev:.3e} > {tolerance:.1e}")));
    }
    let det = r.determinant();
    if (det - 1.0).abs() > tolerance.max(1e-9) * 3.0 {
        return Err(err(format!("rotation determinant is {det:.6}, expected +1 (a reflection?)")));
    }
    // Nearest rotation, so later products stay orthonormal.
    Ok(Rotation3::from_matrix_eps(r, 1e-12, 100, Rotation3::identity()))
}

/// The homogeneous matrix of a transform (for output and files).
pub fn matrix_from_isometry(iso: &Isometry3<f64>) -> Matrix4<f64> {
    iso.to_homogeneous()
}

/// Parses a whitespace-separated matrix of `rows` x `cols` numbers (the example files' format:
/// `numpy.savetxt` output, one row per line). `name` is used in errors.
pub fn parse_matrix_text(text: &str, rows: usize, cols: usize, name: &str) -> Result<Vec<f64>> {
    let err = |reason: String| Error::Transform { name: name.to_string(), reason };
    let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).collect();
    if lines.len() != rows {
        return Err(err(format!("expected {rows} rows of {cols} numbers, found {} non-empty lines", lines.len())));
    }
    let mut out = Vec::with_capacity(rows * cols);
    for (r, line) in lines.iter().enumerate() {
        let vals: Vec<&str> = line.split(|c: char| c.is_whitespace() || c == ',').filter(|s| !s.is_empty()).collect();
        if vals.len() != cols {
            return Err(err(format!("row {} has {} numbers, expected {cols}", r + 1, vals.len())));
        }
        for (c, v) in vals.iter().enumerate() {
            let x: f64 = v.parse().map_err(|_| err(format!("row {}, column {}: {v:?} is not a number", r + 1, c + 1)))?;
            out.push(x);
        }
    }
    Ok(out)
}

/// Parses a 4x4 homogeneous transform in the example files' format and validates it.
pub fn isometry_from_text(text: &str, name: &str) -> Result<Isometry3<f64>> {
    let v = parse_matrix_text(text, 4, 4, name)?;
    isometry_from_matrix(&Matrix4::from_row_slice(&v), name, DEFAULT_ORTHONORMAL_TOLERANCE)
}

/// Parses a 3x3 camera matrix in the example files' format.
pub fn camera_matrix_from_text(text: &str, name: &str) -> Result<Matrix3<f64>> {
    let v = parse_matrix_text(text, 3, 3, name)?;
    Ok(Matrix3::from_row_slice(&v))
}

/// Fixed calibration of one camera on one robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub intrinsics: crate::camera::Intrinsics,
    /// Hand-eye result: camera frame to robot base (`Tcam2base`).
    pub base_from_camera: Isometry3<f64>,
}

impl Calibration {
    /// Gravity's axis in the camera frame: the robot base's +z axis seen from the camera,
    /// `g_cam = R_camera_from_base * [0, 0, 1]^T` (docs/method.md section 2; its sign does not matter
    /// for the plane). Unit length by construction.
    pub fn up_in_camera(&self) -> Vector3<f64> {
        self.base_from_camera.rotation.inverse() * Vector3::z()
    }

    /// Maps a camera-frame point to the base frame.
    pub fn base_from_camera_point(&self, p: &Point3<f64>) -> Point3<f64> {
        self.base_from_camera * p
    }
}

/// Container poses for one frame, in the camera frame, with their capture time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContainerPoses {
    /// Pose of the source (pouring) container: `Tobj2cam`.
    pub camera_from_source: Isometry3<f64>,
    /// Pose of the target container, when known.
    pub camera_from_target: Option<Isometry3<f64>>,
}

/// A 4x4 row-major matrix as written in robot.toml and JSON.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct RowMajor4(pub [[f64; 4]; 4]);

impl RowMajor4 {
    pub fn to_matrix(&self) -> Matrix4<f64> {
        Matrix4::from_fn(|r, c| self.0[r][c])
    }
    pub fn from_matrix(m: &Matrix4<f64>) -> Self {
        let mut a = [[0.0; 4]; 4];
        for (r, row) in a.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = m[(r, c)];
            }
        }
        Self(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;

    // The digits are the example file's, verbatim (more than an f64 holds).
    #[allow(clippy::excessive_precision)]
    fn example_tcam2base() -> Matrix4<f64> {
        // The real example frames' hand-eye transform.
        Matrix4::new(
            1.104005639247118697e-02, 3.235810323898867802e-01, -9.461360539755085952e-01, 9.100163756093732070e-01,
            9.998828702535235147e-01, 6.458025570411751737e-03, 1.387586679481833674e-02, -2.792491413806108547e-04,
            1.060013813243437797e-02, -9.461784236512832402e-01, -3.234718344591172023e-01, 9.810014811647256305e-01,
            0.0, 0.0, 0.0, 1.0,
        )
    }

    #[test]
    fn accepts_real_hand_eye_and_round_trips() {
        let m = example_tcam2base();
        let iso = isometry_from_matrix(&m, "Tcam2base", DEFAULT_ORTHONORMAL_TOLERANCE).unwrap();
        let back = matrix_from_isometry(&iso);
        assert!((back - m).abs().max() < 1e-9);
    }

    #[test]
    fn gravity_axis_matches_reference() {
        // reference_lift.json: g_cam = [0.0106, -0.946178, -0.323472]
        let iso = isometry_from_matrix(&example_tcam2base(), "Tcam2base", 1e-4).unwrap();
        let cal = Calibration {
            intrinsics: crate::camera::Intrinsics::new(606.0, 606.0, 240.0, 240.0, 480, 480).unwrap(),
            base_from_camera: iso,
        };
        let g = cal.up_in_camera();
        assert!((g - Vector3::new(0.0106, -0.946178, -0.323472)).abs().max() < 1e-4);
        assert!((g.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_non_finite() {
        let mut m = example_tcam2base();
        m[(1, 3)] = f64::NAN;
        let e = isometry_from_matrix(&m, "pose", 1e-4).unwrap_err();
        assert!(e.to_string().contains("pose") && e.to_string().contains("not finite"), "{e}");
    }

    #[test]
    fn rejects_scaled_sheared_and_reflected_rotations() {
        let mut scaled = example_tcam2base();
        for r in 0..3 {
            for c in 0..3 {
                scaled[(r, c)] *= 1.01;
            }
        }
        assert!(isometry_from_matrix(&scaled, "s", 1e-4).unwrap_err().to_string().contains("orthonormal"));
        let mut reflected = Matrix4::identity();
        reflected[(0, 0)] = -1.0;
        assert!(isometry_from_matrix(&reflected, "r", 1e-4).unwrap_err().to_string().contains("determinant"));
        let mut sheared = Matrix4::identity();
        sheared[(0, 1)] = 0.01;
        assert!(isometry_from_matrix(&sheared, "h", 1e-4).is_err());
    }

    #[test]
    fn rejects_bad_last_row() {
        let mut m = Matrix4::identity();
        m[(3, 0)] = 0.5;
        assert!(isometry_from_matrix(&m, "x", 1e-4).unwrap_err().to_string().contains("last row"));
    }

    #[test]
    fn parses_example_text_and_names_errors() {
        let text = "1 0 0 0.5\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
        let iso = isometry_from_text(text, "T.txt").unwrap();
        assert_eq!(iso.translation.vector.x, 0.5);
        let e = isometry_from_text("1 0 0\n", "T.txt").unwrap_err().to_string();
        assert!(e.contains("T.txt") && e.contains("rows"), "{e}");
        let e = isometry_from_text("1 0 0 x\n0 1 0 0\n0 0 1 0\n0 0 0 1", "T.txt").unwrap_err().to_string();
        assert!(e.contains("\"x\" is not a number"), "{e}");
        let e = camera_matrix_from_text("1 0 0\n0 1 0 0\n0 0 1", "K.txt").unwrap_err().to_string();
        assert!(e.contains("row 2 has 4 numbers"), "{e}");
    }

    #[test]
    fn row_major_round_trip() {
        let m = example_tcam2base();
        assert_eq!(RowMajor4::from_matrix(&m).to_matrix(), m);
    }
}
