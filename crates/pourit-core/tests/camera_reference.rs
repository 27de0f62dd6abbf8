//! The camera model against OpenCV (tests/fixtures/camera_reference.json, made by
//! scripts/make-camera-reference.py with cv2.projectPoints / cv2.fisheye.projectPoints): for
//! plumb_bob, rational_polynomial and equidistant lenses, every point projects to OpenCV's pixel
//! within 1e-6 px, and the ray lifted from that pixel passes through the point (re-projected
//! without distortion: within 1e-6 px of the point's ideal pixel).

use nalgebra::Point3;
use pourit_core::camera::{Distortion, Intrinsics};
use serde_json::Value;

fn f(v: &Value) -> f64 {
    v.as_f64().expect("a number")
}

#[test]
fn projection_equals_opencvs_and_rays_invert_it() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/camera_reference.json");
    let r: Value = serde_json::from_str(&std::fs::read_to_string(path).expect("the reference file")).expect("JSON");
    let cases = r["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 4);
    for c in cases {
        let d: Vec<f64> = c["d"].as_array().expect("d").iter().map(f).collect();
        let model = c["distortion_model"].as_str().expect("model");
        let k = Intrinsics::new(f(&c["fx"]), f(&c["fy"]), f(&c["cx"]), f(&c["cy"]), c["width"].as_u64().unwrap() as u32, c["height"].as_u64().unwrap() as u32)
            .unwrap()
            .with_distortion(Distortion::from_ros(model, &d).expect("a known model"));
        assert!(!k.distortion.is_none(), "{model}");
        let ideal = k.with_distortion(Distortion::None);
        let (mut worst_project, mut worst_ray) = (0.0f64, 0.0f64);
        let pts = c["points"].as_array().unwrap();
        assert!(pts.len() >= 20, "{}: {} points", c["name"], pts.len());
        for (p, uv) in pts.iter().zip(c["pixels"].as_array().unwrap()) {
            let p = Point3::new(f(&p[0]), f(&p[1]), f(&p[2]));
            let (u, v) = (f(&uv[0]), f(&uv[1]));
            let got = k.project(&p).expect("in front of the camera");
            worst_project = worst_project.max((got.x - u).abs().max((got.y - v).abs()));
            // the ray of OpenCV's pixel, scaled to the point's depth, is the point
            let ray = k.ray(u, v);
            let back = ideal.project(&Point3::from(ray * p.z)).unwrap();
            let truth = ideal.project(&p).unwrap();
            worst_ray = worst_ray.max((back - truth).norm());
        }
        assert!(worst_project < 1e-6, "{}: projection {worst_project:e} px off OpenCV", c["name"]);
        assert!(worst_ray < 1e-6, "{}: ray {worst_ray:e} px off the point", c["name"]);
        // the distortion is real: the ideal projection differs by pixels near the corners
        let far = pts.iter().map(|p| Point3::new(f(&p[0]), f(&p[1]), f(&p[2]))).map(|p| (k.project(&p).unwrap() - ideal.project(&p).unwrap()).norm()).fold(0.0, f64::max);
        assert!(far > 2.0, "{}: the lens moves pixels by at most {far} px", c["name"]);
    }
}

#[test]
fn distortion_models_are_named_and_sized_as_ros_defines_them() {
    assert_eq!(Distortion::from_ros("plumb_bob", &[0.0; 5]), Ok(Distortion::None));
    assert_eq!(Distortion::from_ros("plumb_bob", &[]), Ok(Distortion::None));
    assert_eq!(Distortion::from_ros("plumb_bob", &[0.1, 0.0, 0.0, 0.0]), Ok(Distortion::PlumbBob([0.1, 0.0, 0.0, 0.0, 0.0])));
    assert!(Distortion::from_ros("plumb_bob", &[0.1, 0.0, 0.0]).unwrap_err().to_string().contains("4 or 5"));
    assert!(Distortion::from_ros("rational_polynomial", &[0.1; 5]).is_err());
    let mut fourteen = vec![0.1; 8];
    fourteen.extend([0.0; 6]);
    assert!(matches!(Distortion::from_ros("rational_polynomial", &fourteen), Ok(Distortion::RationalPolynomial(_))));
    fourteen[12] = 0.01;
    assert!(Distortion::from_ros("rational_polynomial", &fourteen).is_err());
    assert!(Distortion::from_ros("equidistant", &[0.1; 5]).is_err());
    assert!(Distortion::from_ros("kannala_brandt", &[0.1; 4]).unwrap_err().to_string().contains("kannala_brandt"));
    assert!(Distortion::from_ros("plumb_bob", &[f64::NAN, 0.0, 0.0, 0.0, 0.0]).is_err());
}

#[test]
fn camera_section_carries_a_lens() {
    let k: Intrinsics = toml::from_str("fx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480\ndistortion_model = \"plumb_bob\"\nd = [-0.28, 0.07, 0.0, 0.0, 0.0]").unwrap();
    assert_eq!(k.distortion, Distortion::PlumbBob([-0.28, 0.07, 0.0, 0.0, 0.0]));
    let plain: Intrinsics = toml::from_str("fx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480").unwrap();
    assert!(plain.distortion.is_none());
    let e = toml::from_str::<Intrinsics>("fx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480\nd = [0.1]").unwrap_err().to_string();
    assert!(e.contains("distortion_model"), "{e}");
    let e = toml::from_str::<Intrinsics>("fx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480\ndistortion_model = \"equidistant\"\nd = [0.1]").unwrap_err().to_string();
    assert!(e.contains("equidistant takes 4"), "{e}");
    assert!(toml::from_str::<Intrinsics>("fx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480\nfocal = 1").is_err());
    // written back as it was read
    assert_eq!(serde_json::from_str::<Intrinsics>(&serde_json::to_string(&k).unwrap()).unwrap(), k);
}
