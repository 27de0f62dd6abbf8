//! `pourit-cli lift` and `check-config` as a user runs them.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pourit-cli"))
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn examples() -> Option<PathBuf> {
    let dir = std::env::var_os("POURIT_EXAMPLES").map(PathBuf::from).unwrap_or_else(|| repo_root().join("../shared/data/pourit-examples"));
    if dir.join("reference_lift.json").is_file() {
        Some(dir)
    } else {
        eprintln!("SKIPPED: real example frames not found at {} (set POURIT_EXAMPLES)", dir.display());
        None
    }
}

fn lift_args(dir: &Path, frame: &str) -> Vec<String> {
    let f = |s: &str| dir.join(format!("{frame}_{s}")).display().to_string();
    vec![
        "lift".into(),
        "--mask".into(),
        f("mask.png"),
        "--intrinsics".into(),
        f("camK.txt"),
        "--object-pose".into(),
        f("Tobj2cam.txt"),
        "--hand-eye".into(),
        f("Tcam2base.txt"),
    ]
}

#[test]
fn lift_json_matches_reference_on_real_frames() {
    let Some(dir) = examples() else { return };
    let reference: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("reference_lift.json")).unwrap()).unwrap();
    let tmp = std::env::temp_dir().join(format!("pourit-cli-lift-{}", std::process::id()));
    for frame in ["scene1_000248", "scene2_000246"] {
        let json_path = tmp.join(format!("{frame}.json"));
        let out = bin().args(lift_args(&dir, frame)).arg("--json").arg(&json_path).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let file: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
        assert_eq!(got, file, "--json file differs from stdout");
        let want = &reference[frame];
        assert_eq!(got["mask_pixels"], want["mask_pixels"]);
        assert_eq!(got["lowest_pixel_uv"], want["lowest_pixel_uv"]);
        for key in ["g_cam", "plane_normal_cam", "lowest_point_base", "lowest_point_cam", "mean_point_cam", "mean_point_base"] {
            for i in 0..3 {
                let (a, b) = (got[key][i].as_f64().unwrap(), want[key][i].as_f64().unwrap());
                assert!((a - b).abs() <= 1e-4, "{frame} {key}[{i}]: {a} vs {b}");
            }
        }
        let verts = got["polyline"]["vertices_px"].as_array().unwrap();
        let pts = got["polyline"]["points_base"].as_array().unwrap();
        assert!(verts.len() >= 2 && verts.len() == pts.len(), "{frame}: polyline {verts:?}");
        for v in got["polyline"]["vertices_normalised"].as_array().unwrap() {
            let (x, y) = (v[0].as_f64().unwrap(), v[1].as_f64().unwrap());
            assert!((0.0..=1.0).contains(&x) && (0.0..=1.0).contains(&y));
        }
    }
    let _ = std::fs::remove_dir_all(tmp);
}

#[test]
fn lift_with_config_instead_of_calibration_files() {
    let Some(dir) = examples() else { return };
    let frame = "scene1_000248";
    let out = bin()
        .args(["lift", "--mask"])
        .arg(dir.join(format!("{frame}_mask.png")))
        .arg("--object-pose")
        .arg(dir.join(format!("{frame}_Tobj2cam.txt")))
        .arg("--config")
        .arg(repo_root().join("config/robot.toml"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(got["mask_pixels"], 1946);
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn missing_and_malformed_files_exit_2_naming_the_file() {
    let tmp = std::env::temp_dir().join(format!("pourit-cli-bad-{}", std::process::id()));
    let k = write(&tmp, "K.txt", "600 0 240\n0 600 240\n0 0 1\n");
    let t = write(&tmp, "T.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0.5\n0 0 0 1\n");
    let bad_t = write(&tmp, "bad_T.txt", "1 0 0 0\n0 1 0 0\n0 0 1\n");
    let nan_t = write(&tmp, "nan_T.txt", "1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n");
    let not_png = write(&tmp, "mask.png", "this is not a png");
    let mask = tmp.join("ok_mask.png");
    image::GrayImage::from_fn(480, 480, |u, v| image::Luma([if (200..210).contains(&u) && v > 100 { 255 } else { 0 }])).save(&mask).unwrap();
    let run = |mask: &Path, k: &Path, obj: &Path, he: &Path| {
        bin().args(["lift", "--mask"]).arg(mask).arg("--intrinsics").arg(k).arg("--object-pose").arg(obj).arg("--hand-eye").arg(he).output().unwrap()
    };
    let cases: Vec<(std::process::Output, PathBuf)> = vec![
        (run(&tmp.join("missing.png"), &k, &t, &t), tmp.join("missing.png")),
        (run(&not_png, &k, &t, &t), not_png.clone()),
        (run(&mask, &tmp.join("noK.txt"), &t, &t), tmp.join("noK.txt")),
        (run(&mask, &k, &bad_t, &t), bad_t.clone()),
        (run(&mask, &k, &t, &nan_t), nan_t.clone()),
    ];
    for (out, path) in cases {
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{}: {err}", path.display());
        assert!(err.contains(&path.display().to_string()), "error does not name {}: {err}", path.display());
    }
    // The good inputs work.
    let out = run(&mask, &k, &t, &t);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let _ = std::fs::remove_dir_all(tmp);
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH`, else the one the project's .venv wheel ships.
fn ort_library() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return Some(PathBuf::from(p));
    }
    let lib = repo_root().join(".venv/lib");
    for py in std::fs::read_dir(lib).ok()?.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        for f in std::fs::read_dir(capi).into_iter().flatten().flatten() {
            let name = f.file_name().to_string_lossy().into_owned();
            if name.starts_with("libonnxruntime.so.") {
                return Some(f.path());
            }
        }
    }
    None
}

#[test]
fn check_config_loads_what_the_daemon_would_and_names_bad_key() {
    let Some(ort) = ort_library() else {
        // Without a runtime library the model cannot load: a named error, exit 2.
        let out = bin().arg("check-config").arg(repo_root().join("config/robot.toml")).env_remove("ORT_DYLIB_PATH").output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
        return;
    };
    let out = bin().arg("check-config").arg(repo_root().join("config/robot.toml")).env("ORT_DYLIB_PATH", &ort).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("sigma = 0.7"));
    assert!(String::from_utf8_lossy(&out.stdout).contains("pourit-lite0.int8.onnx loads"));
    // A missing model file or Zenoh file is an error naming it, not "valid".
    let tmp = std::env::temp_dir().join(format!("pourit-cli-cfg-model-{}", std::process::id()));
    let base = std::fs::read_to_string(repo_root().join("config/robot.toml")).unwrap();
    let models = repo_root().join("models");
    let fixed = base.replace("path = \"../models/", &format!("path = \"{}/", models.display()));
    for (name, text, needle) in [
        ("nomodel.toml", fixed.replace("pourit-lite0.int8.onnx", "missing.onnx"), "missing.onnx"),
        ("nozenoh.toml", fixed.replace("config_file = \"\"", "config_file = \"absent.json5\""), "absent.json5"),
    ] {
        let p = write(&tmp, name, &text);
        let out = bin().arg("check-config").arg(&p).env("ORT_DYLIB_PATH", &ort).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(needle), "{name}: {err}");
    }
    let _ = std::fs::remove_dir_all(tmp);
}

#[test]
fn check_config_names_bad_key() {
    let tmp = std::env::temp_dir().join(format!("pourit-cli-cfg-{}", std::process::id()));
    let text = std::fs::read_to_string(repo_root().join("config/robot.toml")).unwrap().replace("sigma = 0.7", "sigma = 7.0");
    let p = write(&tmp, "robot.toml", &text);
    let out = bin().arg("check-config").arg(&p).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("mask.sigma") && err.contains("robot.toml"), "{err}");
    let _ = std::fs::remove_dir_all(tmp);
}
