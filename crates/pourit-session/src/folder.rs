//! Frame folders for `make-session`: the renderer's sequences (`pourit-render --sequence`:
//! `frames/NNNNNN_rgb.png` + `NNNNNN_{camK,Tobj2cam,Tcam2base}.txt` + `NNNNNN_scene.json`) and the
//! real example frames (`sceneN_NNNNNN_rgb.png` + the same text files, no scene.json). A frame is
//! every `<stem>_rgb.png`/`.jpg` with its three matrix files; `<stem>_scene.json`, when present,
//! gives the capture time (`timestamp`, seconds), the target pose (`target.Ttgt2cam`) and the
//! ground truth.

use std::path::{Path, PathBuf};

use pourit_core::frames::{camera_matrix_from_text, isometry_from_text, isometry_from_matrix};
use pourit_core::nalgebra::{Isometry3, Matrix3, Matrix4};

use crate::proto::{GroundTruth, Vector3, BASE_FRAME};
use crate::SessionError;

/// One frame of a folder.
#[derive(Debug, Clone)]
pub struct FolderFrame {
    pub stem: String,
    pub image_path: PathBuf,
    pub stamp_ns: u64,
    pub camera_matrix: Matrix3<f64>,
    pub camera_from_source: Isometry3<f64>,
    pub base_from_camera: Isometry3<f64>,
    pub camera_from_target: Option<Isometry3<f64>>,
    pub ground_truth: Option<GroundTruth>,
}

fn file_err(path: &Path, reason: impl std::fmt::Display) -> SessionError {
    SessionError::File { path: path.to_path_buf(), reason: reason.to_string() }
}

fn io_err<'a>(path: &'a Path, what: &'static str) -> impl FnOnce(std::io::Error) -> SessionError + 'a {
    move |source| SessionError::Io { path: path.to_path_buf(), what, source }
}

fn read_text(path: &Path) -> Result<String, SessionError> {
    std::fs::read_to_string(path).map_err(io_err(path, "cannot read"))
}

/// The frames of `dir` (or of `dir/frames`), sorted by name.
pub fn list_frames(dir: &Path) -> Result<Vec<(String, PathBuf)>, SessionError> {
    let sub = dir.join("frames");
    let root = if sub.is_dir() { sub } else { dir.to_path_buf() };
    let entries = std::fs::read_dir(&root).map_err(io_err(&root, "cannot list folder"))?;
    let mut frames = Vec::new();
    for e in entries {
        let e = e.map_err(io_err(&root, "cannot list folder"))?;
        let name = e.file_name().to_string_lossy().into_owned();
        for suffix in ["_rgb.png", "_rgb.jpg", "_rgb.jpeg"] {
            if let Some(stem) = name.strip_suffix(suffix) {
                frames.push((stem.to_string(), e.path()));
            }
        }
    }
    frames.sort();
    if frames.is_empty() {
        return Err(file_err(&root, "no frames (*_rgb.png / *_rgb.jpg) found"));
    }
    Ok(frames)
}

fn matrix4(v: &serde_json::Value) -> Option<Matrix4<f64>> {
    let rows = v.as_array()?;
    if rows.len() != 4 {
        return None;
    }
    let mut m = Matrix4::zeros();
    for (i, r) in rows.iter().enumerate() {
        let r = r.as_array()?;
        if r.len() != 4 {
            return None;
        }
        for (j, x) in r.iter().enumerate() {
            m[(i, j)] = x.as_f64()?;
        }
    }
    Some(m)
}

fn vec3(v: &serde_json::Value) -> Option<[f64; 3]> {
    let a = v.as_array()?;
    (a.len() == 3).then_some(())?;
    Some([a[0].as_f64()?, a[1].as_f64()?, a[2].as_f64()?])
}

/// Where the ground-truth stream (base frame points, falling) crosses height `z`: the first
/// downward crossing, linearly interpolated.
pub fn crossing_at_height(points: &[[f64; 3]], z: f64) -> Option<[f64; 3]> {
    points.windows(2).find_map(|w| {
        let (a, b) = (w[0], w[1]);
        if a[2] >= z && b[2] < z {
            let s = (a[2] - z) / (a[2] - b[2]);
            Some([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), z])
        } else {
            None
        }
    })
}

/// Reads one frame's files; `index` and `rate_hz` give the capture time when there is no scene.json.
pub fn read_frame(stem: &str, image_path: &Path, index: usize, rate_hz: f64) -> Result<FolderFrame, SessionError> {
    let dir = image_path.parent().unwrap_or(Path::new("."));
    let p = |suffix: &str| dir.join(format!("{stem}_{suffix}"));
    let k_path = p("camK.txt");
    let camera_matrix = camera_matrix_from_text(&read_text(&k_path)?, &k_path.display().to_string()).map_err(|e| file_err(&k_path, e))?;
    let src_path = p("Tobj2cam.txt");
    let camera_from_source = isometry_from_text(&read_text(&src_path)?, &src_path.display().to_string()).map_err(|e| file_err(&src_path, e))?;
    let he_path = p("Tcam2base.txt");
    let base_from_camera = isometry_from_text(&read_text(&he_path)?, &he_path.display().to_string()).map_err(|e| file_err(&he_path, e))?;
    let scene_path = p("scene.json");
    let mut stamp_ns = (index as f64 * 1e9 / rate_hz).round() as u64;
    let mut camera_from_target = None;
    let mut ground_truth = None;
    if scene_path.is_file() {
        let bad = |what: &str| file_err(&scene_path, what);
        let scene: serde_json::Value = serde_json::from_str(&read_text(&scene_path)?).map_err(|e| file_err(&scene_path, format!("not JSON: {e}")))?;
        if let Some(t) = scene.get("timestamp") {
            let s = t.as_f64().filter(|s| s.is_finite() && *s >= 0.0).ok_or_else(|| bad("`timestamp` must be non-negative seconds"))?;
            stamp_ns = (s * 1e9).round() as u64;
        }
        let target = scene.get("target");
        if let Some(m) = target.and_then(|t| t.get("Ttgt2cam")) {
            let m = matrix4(m).ok_or_else(|| bad("`target.Ttgt2cam` must be a 4x4 matrix"))?;
            camera_from_target = Some(isometry_from_matrix(&m, "target.Ttgt2cam", 1e-4).map_err(|e| file_err(&scene_path, e))?);
        }
        if let Some(mouth) = target.and_then(|t| t.get("mouth_centre_base")).and_then(vec3) {
            let pouring = scene.get("pouring").and_then(|v| v.as_bool()).unwrap_or(false);
            let stream: Vec<[f64; 3]> = scene
                .get("stream")
                .and_then(|s| s.get("points_base"))
                .and_then(|v| v.as_array())
                .map(|a| a.iter().filter_map(vec3).collect())
                .unwrap_or_default();
            let landing = if pouring { crossing_at_height(&stream, mouth[2]) } else { None };
            let v = |p: [f64; 3]| Vector3 { x: p[0], y: p[1], z: p[2] };
            ground_truth = Some(GroundTruth {
                stamp_ns,
                frame_id: BASE_FRAME.into(),
                pouring,
                landing_point_base: landing.map(v),
                mouth_center_base: Some(v(mouth)),
                mouth_radius_m: target.and_then(|t| t.get("mouth_radius")).and_then(|r| r.as_f64()).unwrap_or(0.0),
            });
        }
    }
    Ok(FolderFrame { stem: stem.into(), image_path: image_path.to_path_buf(), stamp_ns, camera_matrix, camera_from_source, base_from_camera, camera_from_target, ground_truth })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossing_interpolates_the_first_downward_pass() {
        let pts = [[0.0, 0.0, 1.0], [0.1, 0.0, 0.8], [0.2, 0.0, 0.4], [0.3, 0.0, 0.2]];
        let c = crossing_at_height(&pts, 0.6).unwrap();
        assert!((c[0] - 0.15).abs() < 1e-12 && c[2] == 0.6);
        assert!(crossing_at_height(&pts, 2.0).is_none());
    }
}

/// Options of [`make_session`].
#[derive(Debug, Clone)]
pub struct MakeOptions {
    /// Frame rate for frames without a scene.json timestamp (Hz).
    pub rate_hz: f64,
    /// `Some(q)`: re-encode images as JPEG of quality q; `None`: store PNG.
    pub jpeg_quality: Option<u8>,
    /// Store uncompressed `foxglove.RawImage` (rgb8) frames instead (overrides `jpeg_quality`).
    pub raw: bool,
    /// robot.toml text to record in the `pourit.config` metadata.
    pub config_text: Option<String>,
}

/// What [`make_session`] wrote.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct MakeReport {
    pub frames: usize,
    pub target_poses: usize,
    pub ground_truth: usize,
    pub duration_s: f64,
    pub image_bytes: usize,
}

/// Builds a session from a frame folder into `out` (the format's input topics, plus ground truth
/// when the folder has it).
pub fn make_session<W: std::io::Write + std::io::Seek>(dir: &Path, out: W, opts: &MakeOptions) -> Result<(W, MakeReport), SessionError> {
    make_session_with_progress(dir, out, opts, &mut |_, _| {})
}

/// [`make_session`], calling `progress(frames done, frames in the folder)` after each frame.
pub fn make_session_with_progress<W: std::io::Write + std::io::Seek>(dir: &Path, out: W, opts: &MakeOptions, progress: &mut dyn FnMut(usize, usize)) -> Result<(W, MakeReport), SessionError> {
    use crate::outputs::{calibration, compressed_image, frame_transform, jpeg, png};
    use crate::topics::{Topic, BASE_FRAME as BASE, CAMERA_FRAME, SOURCE_FRAME, TARGET_FRAME};
    use crate::writer::{OutMessage, SessionWriter};
    use pourit_core::camera::Intrinsics;

    if !(opts.rate_hz.is_finite() && opts.rate_hz > 0.0) {
        return Err(SessionError::File { path: dir.to_path_buf(), reason: format!("--rate must be positive, got {}", opts.rate_hz) });
    }
    let frames = list_frames(dir)?;
    let mut w = SessionWriter::new(out)?;
    w.session_header("pourit-cli make-session", &[])?;
    if let Some(text) = &opts.config_text {
        w.config_text(text)?;
    }
    let mut report = MakeReport::default();
    let mut last_k: Option<Intrinsics> = None;
    let mut last_he: Option<Isometry3<f64>> = None;
    let mut last_stamp: Option<u64> = None;
    let mut first_stamp = None;
    for (index, (stem, path)) in frames.iter().enumerate() {
        progress(index, frames.len());
        let f = read_frame(stem, path, index, opts.rate_hz)?;
        if let Some(prev) = last_stamp {
            if f.stamp_ns <= prev {
                return Err(file_err(path, format!("capture time {} ns is not after the previous frame's ({prev} ns)", f.stamp_ns)));
            }
        }
        last_stamp = Some(f.stamp_ns);
        first_stamp.get_or_insert(f.stamp_ns);
        let t = f.stamp_ns;
        let bytes = std::fs::read(path).map_err(io_err(path, "cannot read"))?;
        let img = image::load_from_memory(&bytes).map_err(|e| file_err(path, format!("cannot decode image: {e}")))?.into_rgb8();
        let k = Intrinsics::from_matrix(&f.camera_matrix, img.width(), img.height()).map_err(|e| file_err(path, e))?;
        if last_k != Some(k) {
            w.write_foxglove(Topic::Calibration, t, &calibration(t, &k))?;
            last_k = Some(k);
        }
        if last_he != Some(f.base_from_camera) {
            w.write_foxglove(Topic::HandEye, t, &frame_transform(t, BASE, CAMERA_FRAME, &f.base_from_camera))?;
            last_he = Some(f.base_from_camera);
        }
        w.write_foxglove(Topic::SourcePose, t, &frame_transform(t, CAMERA_FRAME, SOURCE_FRAME, &f.camera_from_source))?;
        if let Some(tgt) = &f.camera_from_target {
            w.write_foxglove(Topic::TargetPose, t, &frame_transform(t, CAMERA_FRAME, TARGET_FRAME, tgt))?;
            report.target_poses += 1;
        }
        if let Some(gt) = &f.ground_truth {
            w.write(&OutMessage { topic: Topic::GroundTruth, log_time: t, data: prost::Message::encode_to_vec(gt) })?;
            report.ground_truth += 1;
        }
        if opts.raw {
            let m = crate::outputs::raw_image(t, img.width(), img.height(), img.as_raw().to_vec());
            let data = crate::writer::encode(&m)?;
            report.image_bytes += data.len();
            w.write_raw(Topic::Image.name(), &crate::topics::raw_image_schema(), t, &data)?;
            report.frames += 1;
            continue;
        }
        let (format, data) = match opts.jpeg_quality {
            Some(q) => ("jpeg", jpeg(img.width(), img.height(), img.as_raw(), q)?),
            None if bytes.starts_with(b"\x89PNG") => ("png", bytes),
            None => ("png", png(img.width(), img.height(), img.as_raw(), image::ExtendedColorType::Rgb8)?),
        };
        report.image_bytes += data.len();
        w.write_foxglove(Topic::Image, t, &compressed_image(t, format, data))?;
        report.frames += 1;
    }
    report.duration_s = match (first_stamp, last_stamp) {
        (Some(a), Some(b)) => (b - a) as f64 / 1e9,
        _ => 0.0,
    };
    Ok((w.finish()?, report))
}
