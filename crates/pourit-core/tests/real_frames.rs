//! Lifting on the two real example frames equals the reference implementation's results
//! (`reference_lift.json`) within 1e-4, and the full pipeline behaves sensibly on them.

mod common;

use common::{examples_dir, load_example, pseudo_cam, vec3, FRAMES};
use pourit_core::cam::{CamGeometry, CamOutput};
use pourit_core::config::ValidParams;
use pourit_core::frames::ContainerPoses;
use pourit_core::pipeline::{FrameInput, NoStopwatch, Perception, Pipeline, PoseStatus};

fn close(name: &str, got: [f64; 3], want: [f64; 3], tol: f64) {
    for i in 0..3 {
        assert!((got[i] - want[i]).abs() <= tol, "{name}[{i}]: got {} want {} (|diff| {:.2e} > {tol})", got[i], want[i], (got[i] - want[i]).abs());
    }
}

fn mean(points: impl Iterator<Item = [f64; 3]>) -> [f64; 3] {
    let (mut s, mut n) = ([0.0; 3], 0.0);
    for p in points {
        for i in 0..3 {
            s[i] += p[i];
        }
        n += 1.0;
    }
    [s[0] / n, s[1] / n, s[2] / n]
}

#[test]
fn lift_matches_reference_json() {
    let Some(dir) = examples_dir("lift_matches_reference_json") else { return };
    for frame in FRAMES {
        let ex = load_example(&dir, frame);
        let r = &ex.reference;
        let mut pipe = Pipeline::new(ex.calibration, ValidParams::default()).unwrap();
        let out = pipe
            .process(
                FrameInput {
                    stamp_ns: 0,
                    perception: Perception::Mask { mask: ex.mask.clone(), filter: false },
                    poses: Some(ContainerPoses { camera_from_source: ex.camera_from_source, camera_from_target: None }),
                    pose_status: PoseStatus::Fresh,
                },
                &NoStopwatch,
            )
            .unwrap();
        assert_eq!(out.mask.mask.count() as u64, r["mask_pixels"].as_u64().unwrap(), "{frame}: mask_pixels");
        assert_eq!(out.mask_points.points.len(), out.mask.mask.count(), "{frame}: rejected points");
        let g = ex.calibration.up_in_camera();
        close("g_cam", [g.x, g.y, g.z], vec3(&r["g_cam"]), 1e-4);
        let n = out.plane.unwrap().normal_raw_camera;
        close("plane_normal_cam", [n.x, n.y, n.z], vec3(&r["plane_normal_cam"]), 1e-4);
        let low = out.feedback.lowest_point_base.unwrap();
        close("lowest_point_base", low, vec3(&r["lowest_point_base"]), 1e-4);
        let lowest = out.mask_points.points.iter().find(|p| p.base == low).unwrap();
        close("lowest_point_cam", lowest.camera, vec3(&r["lowest_point_cam"]), 1e-4);
        assert_eq!([lowest.uv[0] as i64, lowest.uv[1] as i64], [r["lowest_pixel_uv"][0].as_i64().unwrap(), r["lowest_pixel_uv"][1].as_i64().unwrap()]);
        close("mean_point_cam", mean(out.mask_points.points.iter().map(|p| p.camera)), vec3(&r["mean_point_cam"]), 1e-4);
        close("mean_point_base", mean(out.mask_points.points.iter().map(|p| p.base)), vec3(&r["mean_point_base"]), 1e-4);
        // The stream polyline starts near the bottle's neck and runs down to the lowest point.
        let line = out.polyline.unwrap();
        let neck = out.neck_uv.unwrap();
        let start = line.vertices_px[0];
        let end = *line.vertices_px.last().unwrap();
        let d = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        assert!(d(start, neck) < d(end, neck), "{frame}: polyline not oriented from the neck");
        assert!(end[1] > start[1] + 50.0, "{frame}: stream should fall down the image: {start:?} -> {end:?}");
    }
}

#[test]
fn pipeline_from_pseudo_cam_lands_near_reference_lowest_point() {
    let Some(dir) = examples_dir("pipeline_from_pseudo_cam") else { return };
    for frame in FRAMES {
        let ex = load_example(&dir, frame);
        let cam = pseudo_cam(&ex.mask, 16);
        let mut pipe = Pipeline::new(ex.calibration, ValidParams::default()).unwrap();
        let out = pipe
            .process(
                FrameInput {
                    stamp_ns: 1_000_000,
                    perception: Perception::Cam(CamOutput { cam, logit: 4.0, geometry: CamGeometry::full(480, 480) }),
                    poses: Some(ContainerPoses { camera_from_source: ex.camera_from_source, camera_from_target: None }),
                    pose_status: PoseStatus::Fresh,
                },
                &NoStopwatch,
            )
            .unwrap();
        assert!(out.mask.empty_reason.is_none(), "{frame}: {:?}", out.mask.empty_reason);
        // Blurred 30x30 CAM: the lowest point moves by less than 2 cm from the reference's.
        let low = out.feedback.lowest_point_base.unwrap();
        let want = vec3(&ex.reference["lowest_point_base"]);
        let err = ((low[0] - want[0]).powi(2) + (low[1] - want[1]).powi(2) + (low[2] - want[2]).powi(2)).sqrt();
        assert!(err < 0.02, "{frame}: lowest point {low:?} is {err:.4} m from the reference {want:?}");
        // No target pose given: feedback says so, controller holds.
        assert_eq!(out.feedback.invalid_reason, Some(pourit_core::feedback::InvalidReason::NoTargetPose));
        assert_eq!(out.command.mode, pourit_core::control::CommandMode::Hold);
    }
}
