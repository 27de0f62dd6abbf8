//! `pourit-cli make-session` and `info` as a user runs them (no model needed). The expected
//! values are the files the tests write (intrinsics, poses, timestamps), read back through the
//! session reader.

use std::path::{Path, PathBuf};
use std::process::Command;

use pourit_session::inputs::Input;
use pourit_ros2::cell::decode_record;
use pourit_session::reader::read_session;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pourit-cli"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pourit-cli-session-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const K: &str = "500 0 31.5\n0 510 23.5\n0 0 1\n";
const HAND_EYE: &str = "0 0 1 0.5\n-1 0 0 0\n0 -1 0 1.0\n0 0 0 1\n";

fn pose(x: f64) -> String {
    format!("1 0 0 {x}\n0 1 0 0.02\n0 0 1 0.6\n0 0 0 1\n")
}

/// A sequence folder in the renderer's layout: 64x48 frames with scene.json timestamps.
fn write_sequence(dir: &Path, stamps: &[f64]) {
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for (i, t) in stamps.iter().enumerate() {
        let stem = frames.join(format!("{i:06}"));
        let img = image::RgbImage::from_fn(64, 48, |u, v| image::Rgb([(u * 4) as u8, (v * 5) as u8, (i * 40) as u8]));
        img.save(format!("{}_rgb.png", stem.display())).unwrap();
        std::fs::write(format!("{}_camK.txt", stem.display()), K).unwrap();
        std::fs::write(format!("{}_Tobj2cam.txt", stem.display()), pose(0.01 * i as f64)).unwrap();
        std::fs::write(format!("{}_Tcam2base.txt", stem.display()), HAND_EYE).unwrap();
        let scene = serde_json::json!({
            "timestamp": t,
            "pouring": i > 0,
            "target": {"Ttgt2cam": [[1, 0, 0, 0.1], [0, 1, 0, 0.0], [0, 0, 1, 0.7], [0, 0, 0, 1]], "mouth_centre_base": [0.3, 0.0, 0.5], "mouth_radius": 0.03},
            "stream": {"points_base": [[0.2, 0.0, 0.7], [0.25, 0.0, 0.6], [0.3, 0.0, 0.4]]},
        });
        std::fs::write(format!("{}_scene.json", stem.display()), scene.to_string()).unwrap();
    }
}

fn inputs(path: &Path) -> Vec<Input> {
    let s = read_session(&std::fs::read(path).unwrap());
    assert!(s.read_error.is_none(), "{:?}", s.read_error);
    let mut cell = pourit_ros2::cell::Ros2Cell::default();
    let mut out: Vec<_> = s
        .messages
        .iter()
        .flat_map(|m| {
            let r = decode_record(m, &mut cell);
            assert!(r.issues.is_empty(), "{:?}", r.issues);
            r.inputs
        })
        .collect();
    out.extend(cell.finish().inputs);
    out
}

#[test]
fn make_session_from_a_sequence_is_complete_and_deterministic() {
    let d = tmp("seq");
    write_sequence(&d, &[0.0, 1.0 / 30.0, 2.0 / 30.0]);
    let run = |out: &Path| {
        let o = bin().args(["make-session", "--frames"]).arg(&d).arg("--out").arg(out).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let (a, b) = (d.join("a.mcap"), d.join("b.mcap"));
    run(&a);
    run(&b);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "make-session is not deterministic");
    let msgs = inputs(&a);
    let images: Vec<_> = msgs.iter().filter_map(|m| if let Input::Image(i) = m { Some(i.stamp_ns) } else { None }).collect();
    assert_eq!(images, vec![0, 33_333_333, 66_666_667]);
    let k = msgs.iter().find_map(|m| if let Input::Calibration(k) = m { Some(*k) } else { None }).unwrap();
    assert_eq!((k.fx, k.fy, k.cx, k.cy, k.width, k.height), (500.0, 510.0, 31.5, 23.5, 64, 48));
    let he = msgs.iter().find_map(|m| if let Input::HandEye { base_from_camera, .. } = m { Some(*base_from_camera) } else { None }).unwrap();
    let p = he * pourit_core::nalgebra::Point3::new(0.0, 0.0, 1.0);
    assert!((p - pourit_core::nalgebra::Point3::new(1.5, 0.0, 1.0)).norm() < 1e-12, "{p}");
    let sources: Vec<_> = msgs.iter().filter_map(|m| if let Input::SourcePose { camera_from_source, .. } = m { Some(camera_from_source.translation.vector.x) } else { None }).collect();
    assert_eq!(sources.len(), 3);
    assert!((sources[2] - 0.02).abs() < 1e-12);
    let gts: Vec<_> = msgs.iter().filter_map(|m| if let Input::GroundTruth(g) = m { Some(g.clone()) } else { None }).collect();
    assert_eq!(gts.len(), 3);
    assert!(gts[0].landing_point_base.is_none() && gts[1].pouring);
    // The stream crosses the mouth height 0.5 halfway between (0.25, 0.6) and (0.3, 0.4).
    let l = gts[1].landing_point_base.unwrap();
    assert!((l.x - 0.275).abs() < 1e-12 && l.z == 0.5);
    assert_eq!(msgs.iter().filter(|m| matches!(m, Input::TargetPose { .. })).count(), 3);

    let o = bin().arg("info").arg(&a).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && text.contains("nothing missing") && text.contains("/camera/image"), "{text}");
}

#[test]
fn make_session_names_the_bad_file() {
    let d = tmp("bad");
    write_sequence(&d, &[0.0, 0.1]);
    std::fs::write(d.join("frames/000001_Tobj2cam.txt"), "1 2 3\n").unwrap();
    let out = d.join("x.mcap");
    let o = bin().args(["make-session", "--frames"]).arg(&d).arg("--out").arg(&out).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("000001_Tobj2cam.txt"), "{err}");
    assert!(!out.exists(), "a failed make-session left {}", out.display());

    let d = tmp("order");
    write_sequence(&d, &[0.2, 0.1]);
    let o = bin().args(["make-session", "--frames"]).arg(&d).arg("--out").arg(d.join("y.mcap")).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("000001_rgb.png") && err.contains("not after the previous frame"), "{err}");

    let empty = tmp("empty");
    let o = bin().args(["make-session", "--frames"]).arg(&empty).arg("--out").arg(empty.join("z.mcap")).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no frames"));
}

#[test]
fn info_on_a_truncated_session_says_so() {
    let d = tmp("trunc");
    write_sequence(&d, &[0.0, 0.1, 0.2]);
    let a = d.join("a.mcap");
    assert!(bin().args(["make-session", "--png", "--frames"]).arg(&d).arg("--out").arg(&a).status().unwrap().success());
    let bytes = std::fs::read(&a).unwrap();
    let cut = d.join("cut.mcap");
    for (num, den, needle) in [(1, 3, "READ ERROR"), (99, 100, "INCOMPLETE")] {
        std::fs::write(&cut, &bytes[..bytes.len() * num / den]).unwrap();
        let o = bin().arg("info").arg(&cut).output().unwrap();
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success() && text.contains(needle), "{num}/{den}: {text}");
    }
    let o = bin().arg("info").arg(&a).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(!text.contains("INCOMPLETE") && !text.contains("READ ERROR"), "{text}");
}
