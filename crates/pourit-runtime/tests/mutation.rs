//! Seeded mutation fuzzing of the frame path's other inputs: image bytes (PNG and JPEG) through
//! the frame processor's decode path, oracle masks, and random masks (single pixels, lines,
//! noise) through the whole pipeline with the component filter. Every case ends in a value or a
//! named error, never a panic. (robot.toml text is fuzzed by pourit-shell's loader test.)
//!
//! `POURIT_FUZZ_CASES` (default 2000 per target) sets the count; the long run is
//! `POURIT_FUZZ_CASES=1000000 cargo test --release -p pourit-runtime --test mutation`.

use pourit_core::camera::Intrinsics;
use pourit_core::config::ValidParams;
use pourit_core::frames::{Calibration, ContainerPoses};
use pourit_core::mask::Mask;
use pourit_core::nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use pourit_core::pipeline::{FrameInput, NoStopwatch, Perception, Pipeline, PoseStatus};
use pourit_runtime::processor::{FrameProcessor, NoModel};
use pourit_session::inputs::{ImageMsg, Input};
use pourit_session::outputs::{self, OutputOptions};

#[path = "../../pourit-session/tests/support/rng.rs"]
mod rng;
use rng::Rng;

fn cases() -> usize {
    std::env::var("POURIT_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(2000)
}

/// A camera looking along base +x from 1 m up, 32x24.
fn calibration() -> Calibration {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0));
    Calibration { intrinsics: Intrinsics::new(100.0, 100.0, 15.5, 11.5, 32, 24).unwrap(), base_from_camera: Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::from_rotation_matrix(&r)) }
}

#[test]
fn mutated_images_and_masks_never_panic_the_processor() {
    let rgb: Vec<u8> = (0..32 * 24 * 3).map(|i| (i * 7 % 251) as u8).collect();
    let png = outputs::png(32, 24, &rgb, image::ExtendedColorType::Rgb8).unwrap();
    let jpeg = outputs::jpeg(32, 24, &rgb, 90).unwrap();
    let grey: Vec<u8> = (0..32 * 24).map(|i| if i % 32 == 16 { 255 } else { 0 }).collect();
    let mask = outputs::png(32, 24, &grey, image::ExtendedColorType::L8).unwrap();
    let mut p = FrameProcessor::new(ValidParams::default(), Some(calibration()), OutputOptions::default()).with_oracle_masks();
    p.handle(Input::SourcePose { stamp_ns: 0, camera_from_source: Isometry3::translation(0.0, 0.0, 0.6) }).unwrap();
    let (mut ok, mut skipped) = (0usize, 0usize);
    for case in 0..cases() {
        let mut rng = Rng(0x5851_f42d_4c95_7f2d ^ (case as u64 + 1));
        let stamp_ns = (case as u64 + 1) * 1_000_000;
        let (format, image) = if case % 2 == 0 { ("png", rng.mutate(&png)) } else { ("jpeg", rng.mutate(&jpeg)) };
        let m = if rng.below(2) == 0 { rng.mutate(&mask) } else { mask.clone() };
        p.handle(Input::OracleMask(ImageMsg { raw: None, stamp_ns, format: "png".into(), data: m })).unwrap();
        match p.process_image(&ImageMsg { raw: None, stamp_ns, format: format.into(), data: image }, &mut NoModel, &NoStopwatch) {
            Ok(_) => ok += 1,
            Err(_) => skipped += 1,
        }
    }
    assert!(ok > 0 && skipped > 0, "ok {ok}, skipped {skipped}");
}

#[test]
fn random_masks_never_panic_the_pipeline() {
    let cal = calibration();
    let poses = Some(ContainerPoses { camera_from_source: Isometry3::translation(0.0, 0.0, 0.6), camera_from_target: None });
    for case in 0..cases() {
        let mut rng = Rng(0x2545_f491_4f6c_dd1d ^ (case as u64 + 7));
        let (w, h) = (32u32, 24u32);
        let mut m = Mask::empty(w, h);
        match rng.below(4) {
            // One pixel anywhere (the case that once took the pipeline down).
            0 => {
                let i = rng.below(m.data.len());
                m.data[i] = true;
            }
            // A row or a column.
            1 => {
                let v = rng.below(h as usize) as u32;
                (0..w).for_each(|u| m.data[(v * w + u) as usize] = true);
            }
            2 => {
                let u = rng.below(w as usize) as u32;
                (0..h).for_each(|v| m.data[(v * w + u) as usize] = true);
            }
            // Noise of a random density.
            _ => {
                let density = rng.below(100);
                for x in m.data.iter_mut() {
                    *x = rng.below(100) < density;
                }
            }
        }
        let mut pipeline = Pipeline::new(cal, ValidParams::default()).unwrap();
        for filter in [false, true] {
            let input = FrameInput { stamp_ns: case as u64, perception: Perception::Mask { mask: m.clone(), filter }, poses, pose_status: PoseStatus::Fresh };
            let _ = pipeline.process(input, &NoStopwatch);
        }
    }
}

