//! Shared by the integration tests: the ONNX Runtime library and tiny hand-encoded ONNX models.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH`, else the one the project's .venv wheel ships.
pub fn ort_library() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return Some(PathBuf::from(p));
    }
    for py in std::fs::read_dir(repo_root().join(".venv/lib")).ok()?.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        for f in std::fs::read_dir(capi).into_iter().flatten().flatten() {
            if f.file_name().to_string_lossy().starts_with("libonnxruntime.so.") {
                return Some(f.path());
            }
        }
    }
    None
}

/// A fresh scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pourit-model-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

// --- A minimal protobuf writer, enough for an ONNX ModelProto. ---

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn int(field: u64, v: i64) -> Vec<u8> {
    let mut out = Vec::new();
    varint(field << 3, &mut out);
    varint(v as u64, &mut out);
    out
}

fn bytes(field: u64, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    varint((field << 3) | 2, &mut out);
    varint(data.len() as u64, &mut out);
    out.extend_from_slice(data);
    out
}

fn cat(parts: &[Vec<u8>]) -> Vec<u8> {
    parts.concat()
}

const FLOAT: i64 = 1;
const INT64: i64 = 7;

/// One dimension: a number, or a symbolic name for a negative value.
fn value_info(name: &str, elem_type: i64, shape: Option<&[i64]>) -> Vec<u8> {
    let mut tensor = int(1, elem_type);
    if let Some(dims) = shape {
        let dims: Vec<Vec<u8>> = dims.iter().map(|&d| bytes(1, &if d < 0 { bytes(2, b"B") } else { int(1, d) })).collect();
        tensor.extend(bytes(2, &cat(&dims)));
    }
    cat(&[bytes(1, name.as_bytes()), bytes(2, &bytes(1, &tensor))])
}

fn attr_int(name: &str, v: i64) -> Vec<u8> {
    cat(&[bytes(1, name.as_bytes()), int(20, 2), int(3, v)])
}

fn attr_ints(name: &str, v: &[i64]) -> Vec<u8> {
    let mut a = cat(&[bytes(1, name.as_bytes()), int(20, 7)]);
    for x in v {
        a.extend(int(8, *x));
    }
    a
}

fn node(op: &str, inputs: &[&str], outputs: &[&str], attrs: &[Vec<u8>]) -> Vec<u8> {
    let mut n = Vec::new();
    for i in inputs {
        n.extend(bytes(1, i.as_bytes()));
    }
    for o in outputs {
        n.extend(bytes(2, o.as_bytes()));
    }
    n.extend(bytes(4, op.as_bytes()));
    for a in attrs {
        n.extend(bytes(5, a));
    }
    n
}

/// What a tiny test model looks like.
pub struct Tiny {
    pub metadata: Vec<(String, String)>,
    /// The input's name and shape (`-1`: the symbolic batch dimension).
    pub input: (&'static str, Vec<i64>),
    /// Names of the CAM and logit outputs.
    pub outputs: (&'static str, &'static str),
    /// The CAM output is cast to int64.
    pub cam_int64: bool,
}

/// The metadata of a valid 32x32, stride-16, letterbox export.
pub fn good_metadata() -> Vec<(String, String)> {
    [
        ("pourit.format_version", "1"),
        ("pourit.input_size", "32x32"),
        ("pourit.mean", "[123.675, 116.28, 103.53]"),
        ("pourit.std", "[58.395, 57.12, 57.375]"),
        ("pourit.output_stride", "16"),
        ("pourit.preprocessing", "letterbox"),
    ]
    .iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

impl Default for Tiny {
    fn default() -> Self {
        Self { metadata: good_metadata(), input: ("image", vec![-1, 3, 32, 32]), outputs: ("cam", "logit"), cam_int64: false }
    }
}

impl Tiny {
    pub fn with_meta(mut self, key: &str, value: Option<&str>) -> Self {
        self.metadata.retain(|(k, _)| k != key);
        if let Some(v) = value {
            self.metadata.push((key.to_string(), v.to_string()));
        }
        self
    }

    /// The ONNX bytes: channel mean -> 16x16 average pool = CAM (B, 1, S/16, S/16); its global
    /// mean = logit (B, 1).
    pub fn encode(&self) -> Vec<u8> {
        let (image, (cam, logit)) = (self.input.0, self.outputs);
        let cam_f = if self.cam_int64 { "cam_f" } else { cam };
        let mut nodes = vec![
            node("ReduceMean", &[image], &["m"], &[attr_ints("axes", &[1]), attr_int("keepdims", 1)]),
            node("AveragePool", &["m"], &[cam_f], &[attr_ints("kernel_shape", &[16, 16]), attr_ints("strides", &[16, 16])]),
            node("GlobalAveragePool", &[cam_f], &["g"], &[]),
            node("Flatten", &["g"], &[logit], &[attr_int("axis", 1)]),
        ];
        if self.cam_int64 {
            nodes.push(node("Cast", &[cam_f], &[cam], &[attr_int("to", INT64)]));
        }
        let mut graph = Vec::new();
        for n in &nodes {
            graph.extend(bytes(1, n));
        }
        graph.extend(bytes(2, b"tiny"));
        graph.extend(bytes(11, &value_info(image, FLOAT, Some(&self.input.1))));
        graph.extend(bytes(12, &value_info(cam, if self.cam_int64 { INT64 } else { FLOAT }, None)));
        graph.extend(bytes(12, &value_info(logit, FLOAT, None)));
        let mut model = cat(&[int(1, 8), bytes(2, b"pourit-model tests"), bytes(7, &graph), bytes(8, &cat(&[bytes(1, b""), int(2, 13)]))]);
        for (k, v) in &self.metadata {
            model.extend(bytes(14, &cat(&[bytes(1, k.as_bytes()), bytes(2, v.as_bytes())])));
        }
        model
    }

    pub fn write(&self, dir: &Path, name: &str) -> PathBuf {
        let path = dir.join(format!("{name}.onnx"));
        std::fs::write(&path, self.encode()).unwrap();
        path
    }
}
