//! Loading and running models through ONNX Runtime: every failure is a typed [`ModelError`].
//! Skipped (with a note) when no ONNX Runtime library is found.

mod common;

use std::path::Path;

use common::{ort_library, repo_root, scratch, Tiny};
use ort::value::TensorElementType;
use pourit_model::{CamModel, ContractError, InferenceError, LoadStep, ModelError, ModelOptions};

fn options() -> Option<ModelOptions> {
    let Some(lib) = ort_library() else {
        eprintln!("skipped: no ONNX Runtime library (set ORT_DYLIB_PATH)");
        return None;
    };
    Some(ModelOptions { onnxruntime_lib: Some(lib), intra_threads: 1, ..ModelOptions::default() })
}

fn contract(path: &Path, opts: &ModelOptions) -> ContractError {
    match CamModel::load(path, opts) {
        Err(ModelError::Contract { path: p, source }) => {
            assert_eq!(p, path);
            source
        }
        other => panic!("{}: expected a contract error, got {other:?}", path.display()),
    }
}

#[test]
fn a_tiny_valid_model_loads_and_runs() {
    let Some(opts) = options() else { return };
    let dir = scratch("valid");
    let path = Tiny::default().write(&dir, "good");
    let mut model = CamModel::load(&path, &opts).unwrap();
    assert_eq!((model.spec().input_width, model.spec().output_stride), (32, 16));
    let (cam, _) = model.run(&vec![0.5; 3 * 32 * 32]).unwrap();
    assert_eq!((cam.width, cam.height), (2, 2));
    // An input of the wrong length is an inference error with the numbers.
    match model.run(&[0.0; 7]) {
        Err(ModelError::Inference { path: p, source: InferenceError::InputLength { len: 7, width: 32, height: 32 } }) => assert_eq!(p, path),
        other => panic!("{other:?}"),
    }
    let mut flipped = CamModel::load(&path, &ModelOptions { flip_tta: true, ..opts }).unwrap();
    assert!(flipped.run(&vec![0.5; 3 * 32 * 32]).is_ok());
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn the_shipped_model_loads() {
    let Some(opts) = options() else { return };
    let shipped = repo_root().join("models/pourit-lite0.int8.onnx");
    if !shipped.is_file() {
        eprintln!("skipped: {} is missing", shipped.display());
        return;
    }
    let model = CamModel::load(&shipped, &opts).unwrap();
    assert!(model.spec().input_width > 0);
}

#[test]
fn a_file_that_is_not_onnx_cannot_load() {
    let Some(opts) = options() else { return };
    let dir = scratch("garbage");
    let path = dir.join("garbage.onnx");
    std::fs::write(&path, b"not an onnx file").unwrap();
    let e = CamModel::load(&path, &opts).unwrap_err();
    assert!(matches!(&e, ModelError::Load { path: p, step: LoadStep::Commit, .. } if *p == path), "{e:?}");
    assert!(std::error::Error::source(&e).and_then(|s| s.downcast_ref::<ort::Error>()).is_some());
    let text = e.to_string();
    eprintln!("{text}");
    assert!(text.contains(&*path.to_string_lossy()) && text.contains("cannot load"), "{text}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn contract_mismatches_are_typed() {
    let Some(opts) = options() else { return };
    let dir = scratch("contract");

    let path = Tiny { metadata: Vec::new(), ..Tiny::default() }.write(&dir, "no_metadata");
    let e = contract(&path, &opts);
    assert!(matches!(e, ContractError::MissingProperty { key: "pourit.format_version" }), "{e:?}");
    let text = CamModel::load(&path, &opts).unwrap_err().to_string();
    eprintln!("{text}");
    assert!(text.contains(&*path.to_string_lossy()) && text.contains("is missing") && text.contains("not a pourit export"), "{text}");

    let path = Tiny::default().with_meta("pourit.format_version", Some("7")).write(&dir, "wrong_version");
    assert!(matches!(contract(&path, &opts), ContractError::UnsupportedFormatVersion { found: 7, supported: 1 }));

    let path = Tiny { input: ("image", vec![-1, 3, 64, 64]), ..Tiny::default() }.write(&dir, "wrong_input_shape");
    match contract(&path, &opts) {
        ContractError::BadImageInput { width: 32, height: 32, element_type: Some(TensorElementType::Float32), shape } => assert_eq!(shape, [-1, 3, 64, 64]),
        other => panic!("{other:?}"),
    }
    let text = CamModel::load(&path, &opts).unwrap_err().to_string();
    eprintln!("{text}");
    assert!(text.contains("input `image`"), "{text}");

    let path = Tiny { input: ("pixels", vec![-1, 3, 32, 32]), ..Tiny::default() }.write(&dir, "wrong_input_name");
    assert!(matches!(contract(&path, &opts), ContractError::NoImageInput { inputs } if inputs == ["pixels"]));

    let path = Tiny { outputs: ("heatmap", "logit"), ..Tiny::default() }.write(&dir, "wrong_output_name");
    match contract(&path, &opts) {
        ContractError::NoOutput { name: "cam", outputs } => assert_eq!(outputs, ["heatmap", "logit"]),
        other => panic!("{other:?}"),
    }
    let text = CamModel::load(&path, &opts).unwrap_err().to_string();
    eprintln!("{text}");
    assert!(text.contains("no output named `cam`"), "{text}");

    let path = Tiny { cam_int64: true, ..Tiny::default() }.write(&dir, "int_cam");
    assert!(matches!(contract(&path, &opts), ContractError::OutputNotFloat32 { name: "cam", element_type: Some(TensorElementType::Int64) }));

    // Metadata that promises stride 8 on a graph of stride 16: found when it runs.
    let path = Tiny::default().with_meta("pourit.output_stride", Some("8")).write(&dir, "wrong_stride");
    let mut model = CamModel::load(&path, &opts).unwrap();
    match model.run(&vec![0.0; 3 * 32 * 32]) {
        Err(ModelError::Contract { path: p, source: ContractError::CamShape { shape, expected } }) => {
            assert_eq!(p, path);
            assert_eq!((shape, expected), (vec![1, 1, 2, 2], [1, 1, 4, 4]));
        }
        other => panic!("{other:?}"),
    }
    std::fs::remove_dir_all(dir).ok();
}
