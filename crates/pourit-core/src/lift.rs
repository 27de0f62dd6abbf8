//! 2D -> 3D: intersect camera rays with the gravity-aligned plane of the source container
//! (PourIt! section 3.5; docs/method.md section 2).
//!
//! * ray of pixel (u, v): `d = K^-1 [u, v, 1]^T` (pixel centres at integer coordinates);
//! * gravity axis in the camera frame: `g = R_camera_from_base * e_z`;
//! * plane through the container origin `t`, normal `n = a - (a . g) g` normalised, where `a` is the
//!   container axis chosen as the plane normal (the reference: the object's z column);
//! * intersection `kappa = (t . n) / (d . n)`, `P_camera = kappa d`, `P_base = base_from_camera P_camera`.

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use pourit_config::{KeyError, Section};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::config_check::{in_open_unit, positive};
use crate::error::{Error, Result};
use crate::frames::Calibration;

/// Which axis of the source container's frame is normal to the stream plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

/// Parameters of the lift stage (robot.toml `[lift]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiftParams {
    /// Container axis normal to the plane (reference: z).
    pub plane_normal_axis: Axis,
    /// Smallest allowed |a - (a.g) g| (the sine of the angle between the chosen axis and gravity).
    /// Below it the plane's orientation is undefined: the pose says the axis is (nearly) vertical.
    pub min_axis_gravity_sine: f64,
    /// Smallest allowed |cos| between a (unit) ray and the plane normal; grazing rays are flagged
    /// because a pixel of error moves their intersection by metres.
    pub min_ray_plane_cosine: f64,
    /// Intersections farther than this from the camera are flagged as out of range.
    pub max_range_m: f64,
}

impl Default for LiftParams {
    fn default() -> Self {
        Self { plane_normal_axis: Axis::Z, min_axis_gravity_sine: 0.1, min_ray_plane_cosine: 0.02, max_range_m: 5.0 }
    }
}

impl Section for LiftParams {
    const NAME: &'static str = "lift";

    fn validate(&self) -> Result<(), KeyError> {
        in_open_unit("lift.min_axis_gravity_sine", self.min_axis_gravity_sine)?;
        in_open_unit("lift.min_ray_plane_cosine", self.min_ray_plane_cosine)?;
        positive("lift.max_range_m", self.max_range_m)
    }
}

/// The stream plane in the camera frame: `n . p = offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamPlane {
    /// Unit normal (horizontal: perpendicular to gravity).
    pub normal_camera: Unit<Vector3<f64>>,
    /// `a - (a . g) g` before normalisation (what the reference reports as the plane normal; its
    /// length is the sine of the angle between the container axis and gravity).
    pub normal_raw_camera: Vector3<f64>,
    /// `n . t`, with t the container origin in the camera frame.
    pub offset: f64,
    /// Gravity's axis (base +z) in the camera frame.
    pub up_camera: Unit<Vector3<f64>>,
}

impl StreamPlane {
    /// Builds the plane from calibration and the source container pose.
    pub fn new(calibration: &Calibration, camera_from_source: &Isometry3<f64>, p: &LiftParams) -> Result<Self> {
        let g = Unit::new_normalize(calibration.up_in_camera());
        let axis = camera_from_source.rotation.to_rotation_matrix().matrix().column(p.plane_normal_axis.index()).into_owned();
        let n = axis - g.into_inner() * axis.dot(&g);
        let sine = n.norm();
        if !sine.is_finite() || sine < p.min_axis_gravity_sine {
            return Err(Error::Degenerate(format!(
                "source container {:?} axis is within {:.1} deg of gravity (|a - (a.g)g| = {sine:.4} < lift.min_axis_gravity_sine = {})",
                p.plane_normal_axis,
                sine.clamp(-1.0, 1.0).asin().to_degrees(),
                p.min_axis_gravity_sine
            )));
        }
        let normal = Unit::new_normalize(n);
        let t = camera_from_source.translation.vector;
        Ok(Self { normal_camera: normal, normal_raw_camera: n, offset: normal.dot(&t), up_camera: g })
    }
}

/// Why a ray gave no point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LiftMiss {
    /// The ray is (nearly) parallel to the plane.
    GrazingRay,
    /// The intersection lies behind the camera.
    BehindCamera,
    /// The intersection is farther than `max_range_m`.
    OutOfRange,
}

/// One lifted point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LiftedPoint {
    /// Image coordinates the point came from.
    pub uv: [f64; 2],
    pub camera: [f64; 3],
    pub base: [f64; 3],
}

/// Lifted points plus rejection counts.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LiftedSet {
    pub points: Vec<LiftedPoint>,
    pub grazing: usize,
    pub behind_camera: usize,
    pub out_of_range: usize,
}

impl LiftedSet {
    pub fn rejected(&self) -> usize {
        self.grazing + self.behind_camera + self.out_of_range
    }
}

/// Intersects the ray of image coordinate (u, v) with the plane.
pub fn lift_uv(
    intrinsics: &Intrinsics,
    base_from_camera: &Isometry3<f64>,
    plane: &StreamPlane,
    u: f64,
    v: f64,
    p: &LiftParams,
) -> std::result::Result<LiftedPoint, LiftMiss> {
    let d = intrinsics.ray(u, v);
    let dn = d.dot(&plane.normal_camera);
    // NaN compares false: a NaN ray or bound is a miss too.
    if dn.abs().partial_cmp(&(p.min_ray_plane_cosine * d.norm())).is_none_or(|o| o.is_lt()) {
        return Err(LiftMiss::GrazingRay);
    }
    let kappa = plane.offset / dn;
    if kappa.is_nan() || kappa <= 0.0 {
        return Err(LiftMiss::BehindCamera);
    }
    let pc = d * kappa;
    if pc.norm().partial_cmp(&p.max_range_m).is_none_or(|o| o.is_gt()) {
        return Err(LiftMiss::OutOfRange);
    }
    let pb = base_from_camera * Point3::from(pc);
    Ok(LiftedPoint { uv: [u, v], camera: [pc.x, pc.y, pc.z], base: [pb.x, pb.y, pb.z] })
}

/// Lifts many image coordinates, counting rejections instead of producing NaN or infinity.
pub fn lift_all(
    calibration: &Calibration,
    plane: &StreamPlane,
    uvs: impl IntoIterator<Item = [f64; 2]>,
    p: &LiftParams,
) -> LiftedSet {
    let mut out = LiftedSet::default();
    for [u, v] in uvs {
        match lift_uv(&calibration.intrinsics, &calibration.base_from_camera, plane, u, v, p) {
            Ok(pt) => out.points.push(pt),
            Err(LiftMiss::GrazingRay) => out.grazing += 1,
            Err(LiftMiss::BehindCamera) => out.behind_camera += 1,
            Err(LiftMiss::OutOfRange) => out.out_of_range += 1,
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn calib() -> Calibration {
        // Camera 1 m above the table looking forward and 30 deg down; base z up.
        // camera axes in base: x_c = -y_b, y_c = down-ish, z_c = forward-ish.
        let pitch = 30f64.to_radians();
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            0.0, -pitch.sin(), pitch.cos(),
            -1.0, 0.0, 0.0,
            0.0, -pitch.cos(), -pitch.sin(),
        ));
        let base_from_camera = Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::from_rotation_matrix(&r));
        Calibration { intrinsics: Intrinsics::new(600.0, 600.0, 240.0, 240.0, 480, 480).unwrap(), base_from_camera }
    }

    fn source_pose(cal: &Calibration, axis_in_base: Vector3<f64>) -> Isometry3<f64> {
        // Container 0.6 m in front of the camera; its z axis along `axis_in_base`.
        let camera_from_base = cal.base_from_camera.inverse();
        let z = camera_from_base.rotation * axis_in_base.normalize();
        let x = z.cross(&Vector3::new(0.3, 0.5, 0.1)).normalize();
        let y = z.cross(&x);
        let r = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
        Isometry3::from_parts(Translation3::new(0.05, -0.02, 0.6), UnitQuaternion::from_rotation_matrix(&r))
    }

    #[test]
    fn analytic_points_on_plane_are_recovered_to_1e_9() {
        let cal = calib();
        let pose = source_pose(&cal, Vector3::new(1.0, 0.2, 0.3));
        let p = LiftParams::default();
        let plane = StreamPlane::new(&cal, &pose, &p).unwrap();
        // Normal is perpendicular to gravity.
        assert!(plane.normal_camera.dot(&plane.up_camera).abs() < 1e-12);
        // A ballistic curve in the plane through the container origin.
        let t = pose.translation.vector;
        let h = plane.normal_camera.cross(&plane.up_camera).normalize();
        for i in 0..50 {
            let s = i as f64 * 0.004;
            let q = t + h * s - plane.up_camera.into_inner() * (4.9 * s.powi(2));
            let uv = cal.intrinsics.project(&Point3::from(q)).unwrap();
            let lp = lift_uv(&cal.intrinsics, &cal.base_from_camera, &plane, uv.x, uv.y, &p).unwrap();
            let err = (Vector3::from(lp.camera) - q).norm();
            assert!(err <= 1e-9, "point {i}: error {err}");
            let qb = cal.base_from_camera * Point3::from(q);
            assert!((Vector3::from(lp.base) - qb.coords).norm() <= 1e-9);
        }
    }

    #[test]
    fn axis_parallel_to_gravity_is_degenerate() {
        let cal = calib();
        let pose = source_pose(&cal, Vector3::new(0.0, 0.01, 1.0));
        let e = StreamPlane::new(&cal, &pose, &LiftParams::default()).unwrap_err();
        assert!(matches!(e, Error::Degenerate(_)), "{e}");
        // Another axis of the same pose is fine.
        let p = LiftParams { plane_normal_axis: Axis::X, ..Default::default() };
        assert!(StreamPlane::new(&cal, &pose, &p).is_ok());
    }

    #[test]
    fn grazing_behind_and_far_rays_are_flagged_not_nan() {
        let cal = calib();
        let p = LiftParams::default();
        // A plane containing the camera centre's optical axis: every ray through its line grazes.
        let plane = StreamPlane {
            normal_camera: Unit::new_normalize(Vector3::new(1.0, 0.0, 0.0)),
            normal_raw_camera: Vector3::new(1.0, 0.0, 0.0),
            offset: 0.0,
            up_camera: Unit::new_normalize(Vector3::new(0.0, -1.0, 0.0)),
        };
        assert_eq!(lift_uv(&cal.intrinsics, &cal.base_from_camera, &plane, 240.0, 100.0, &p), Err(LiftMiss::GrazingRay));
        // Plane x = 0.2 in the camera frame: pixels left of the principal point hit it behind the camera.
        let plane = StreamPlane { offset: 0.2, ..plane };
        assert_eq!(lift_uv(&cal.intrinsics, &cal.base_from_camera, &plane, 100.0, 240.0, &p), Err(LiftMiss::BehindCamera));
        // Slightly right of the principal point: far away.
        let far = lift_uv(&cal.intrinsics, &cal.base_from_camera, &plane, 260.0, 240.0, &p);
        assert_eq!(far, Err(LiftMiss::OutOfRange));
        let near = lift_uv(&cal.intrinsics, &cal.base_from_camera, &plane, 470.0, 240.0, &p).unwrap();
        assert!((near.camera[0] - 0.2).abs() < 1e-12);
        let set = lift_all(&cal, &plane, [[100.0, 240.0], [260.0, 240.0], [470.0, 240.0], [240.0, 10.0]], &p);
        assert_eq!((set.points.len(), set.behind_camera, set.out_of_range, set.grazing), (1, 1, 1, 1));
        assert!(set.points.iter().all(|q| q.camera.iter().chain(q.base.iter()).all(|v| v.is_finite())));
    }
}
