//! Post-processing of one 480x480 frame on the real example frames: CAM 30x30 -> resize ->
//! min-max -> threshold -> components -> thinning -> polyline -> lift -> feedback -> control.
//! The CAM is the pseudo-CAM of the reference mask (16x16 block means), the same input as
//! `pourit-bench-postprocess` in Python. Run: `cargo bench -p pourit-core --bench postprocess`.

#[path = "../tests/common/mod.rs"]
mod common;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use pourit_core::cam::{CamGeometry, CamOutput};
use pourit_core::config::ValidParams;
use pourit_core::frames::ContainerPoses;
use pourit_core::pipeline::{FrameInput, NoStopwatch, Perception, Pipeline, PoseStatus};

fn bench(c: &mut Criterion) {
    let Some(dir) = common::examples_dir("postprocess bench") else { return };
    let mut group = c.benchmark_group("postprocess");
    for frame in common::FRAMES {
        let ex = common::load_example(&dir, frame);
        let cam = common::pseudo_cam(&ex.mask, 16);
        // A target cup 6 cm below and 3 cm beside the reference lowest point, so feedback runs fully.
        let low = common::vec3(&ex.reference["lowest_point_base"]);
        let base_from_target = Isometry3::from_parts(
            Translation3::new(low[0] + 0.03, low[1], low[2] - 0.06 - 0.05),
            UnitQuaternion::identity(),
        );
        let camera_from_target = ex.calibration.base_from_camera.inverse() * base_from_target;
        let mut pipe = Pipeline::new(ex.calibration, ValidParams::default()).unwrap();
        let mut stamp = 0u64;
        group.bench_function(frame, |b| {
            b.iter(|| {
                stamp += 33_333_333;
                let out = pipe
                    .process(
                        FrameInput {
                            stamp_ns: stamp,
                            perception: Perception::Cam(CamOutput { cam: cam.clone(), logit: 4.0, geometry: CamGeometry::full(480, 480) }),
                            poses: Some(ContainerPoses { camera_from_source: ex.camera_from_source, camera_from_target: Some(camera_from_target) }),
                            pose_status: PoseStatus::Fresh,
                        },
                        &NoStopwatch,
                    )
                    .unwrap();
                assert!(out.feedback.valid, "{frame}: {:?}", out.feedback.invalid_reason);
                out
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
