//! Shared helpers of pourit-core's integration tests: locating and loading the real example frames.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use pourit_core::camera::Intrinsics;
use pourit_core::frames::{camera_matrix_from_text, isometry_from_text, Calibration};
use pourit_core::mask::Mask;
use nalgebra::Isometry3;

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The real example frames: `POURIT_EXAMPLES`, default `../shared/data/pourit-examples` from the
/// repository root. `None` (and a SKIPPED line on stderr) when absent.
pub fn examples_dir(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("POURIT_EXAMPLES")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("../shared/data/pourit-examples"));
    if dir.join("reference_lift.json").is_file() {
        Some(dir)
    } else {
        eprintln!("SKIPPED {test}: real example frames not found at {} (set POURIT_EXAMPLES)", dir.display());
        None
    }
}

pub const FRAMES: [&str; 2] = ["scene1_000248", "scene2_000246"];

pub fn load_mask(path: &Path) -> Mask {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_luma8();
    Mask::from_bytes(img.width(), img.height(), img.as_raw()).unwrap()
}

pub struct Example {
    pub mask: Mask,
    pub calibration: Calibration,
    pub camera_from_source: Isometry3<f64>,
    pub reference: serde_json::Value,
}

pub fn load_example(dir: &Path, frame: &str) -> Example {
    let read = |suffix: &str| std::fs::read_to_string(dir.join(format!("{frame}_{suffix}"))).unwrap();
    let mask = load_mask(&dir.join(format!("{frame}_mask.png")));
    let k = camera_matrix_from_text(&read("camK.txt"), "camK").unwrap();
    let intrinsics = Intrinsics::from_matrix(&k, mask.width, mask.height).unwrap();
    let base_from_camera = isometry_from_text(&read("Tcam2base.txt"), "Tcam2base").unwrap();
    let camera_from_source = isometry_from_text(&read("Tobj2cam.txt"), "Tobj2cam").unwrap();
    let all: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("reference_lift.json")).unwrap()).unwrap();
    Example { mask, calibration: Calibration { intrinsics, base_from_camera }, camera_from_source, reference: all[frame].clone() }
}

pub fn vec3(v: &serde_json::Value) -> [f64; 3] {
    [v[0].as_f64().unwrap(), v[1].as_f64().unwrap(), v[2].as_f64().unwrap()]
}

/// Pseudo-CAM of a mask: the mean over `cell` x `cell` blocks (the stand-in model output the
/// post-processing benchmark uses; `pourit_train.postprocess.pseudo_cam_from_mask` is the same).
pub fn pseudo_cam(mask: &Mask, cell: usize) -> pourit_core::cam::Cam {
    let (w, h) = (mask.width as usize / cell, mask.height as usize / cell);
    let mut v = vec![0f32; w * h];
    for y in 0..h * cell {
        for x in 0..w * cell {
            if mask.data[y * mask.width as usize + x] {
                v[(y / cell) * w + x / cell] += 1.0;
            }
        }
    }
    let n = (cell * cell) as f32;
    v.iter_mut().for_each(|x| *x /= n);
    pourit_core::cam::Cam::new(w, h, v).unwrap()
}
