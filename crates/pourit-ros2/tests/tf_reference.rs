//! The transform buffer against SciPy (tests/fixtures/tf_reference.json, made by
//! scripts/make-tf-reference.py): a tree with dynamic edges at unaligned irregular times and
//! static edges; every lookup composed through the common ancestor, interpolated by slerp and
//! linear translation, equals SciPy's to 1e-9.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use pourit_ros2::tf_buffer::{TfBuffer, TfConfig};
use serde_json::Value;

fn iso(v: &Value) -> Isometry3<f64> {
    let f = |x: &Value, i: usize| x[i].as_f64().expect("a number");
    let (t, q) = (&v["t"], &v["q"]);
    Isometry3::from_parts(Translation3::new(f(t, 0), f(t, 1), f(t, 2)), UnitQuaternion::from_quaternion(Quaternion::new(f(q, 3), f(q, 0), f(q, 1), f(q, 2))))
}

#[test]
fn every_lookup_equals_scipys() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/tf_reference.json");
    let r: Value = serde_json::from_str(&std::fs::read_to_string(path).expect("the reference file")).expect("JSON");
    let mut b = TfBuffer::new(TfConfig::default());
    // fed as /tf would deliver them: the edges' samples interleaved by stamp
    let mut samples = Vec::new();
    for e in r["edges"].as_array().expect("edges") {
        for s in e["samples"].as_array().expect("samples") {
            samples.push((s["stamp_ns"].as_u64().expect("stamp"), e["parent"].as_str().unwrap(), e["child"].as_str().unwrap(), e["static"].as_bool().unwrap(), iso(s)));
        }
    }
    samples.sort_by_key(|s| s.0);
    for (t, parent, child, is_static, p) in samples {
        b.set_transform(parent, child, t, p, is_static).expect("stored");
    }
    let queries = r["queries"].as_array().expect("queries");
    assert!(queries.len() >= 100);
    let (mut worst_t, mut worst_r) = (0.0f64, 0.0f64);
    for q in queries {
        let got = b.lookup(q["target"].as_str().unwrap(), q["source"].as_str().unwrap(), Some(q["at_ns"].as_u64().unwrap())).expect("a transform");
        let want = iso(q);
        worst_t = worst_t.max((got.translation.vector - want.translation.vector).norm());
        worst_r = worst_r.max(got.rotation.angle_to(&want.rotation));
    }
    assert!(worst_t < 1e-9 && worst_r < 1e-9, "worst translation {worst_t} m, rotation {worst_r} rad");
}
