//! A bad ONNX Runtime library path is a typed error, cached for the process (its own test binary:
//! the first call decides the outcome).

mod common;

use pourit_model::{init_runtime, CamModel, ModelError, ModelOptions, RuntimeLibraryError};

#[test]
fn a_missing_library_is_a_typed_error_on_every_call() {
    let dir = common::scratch("runtime-library");
    let model = common::Tiny::default().write(&dir, "good");
    let missing = dir.join("libonnxruntime.so.404");
    let opts = ModelOptions { onnxruntime_lib: Some(missing.clone()), ..ModelOptions::default() };
    let e = CamModel::load(&model, &opts).unwrap_err();
    match &e {
        ModelError::Runtime(RuntimeLibraryError::NoSuchFile { path }) => assert_eq!(*path, missing),
        other => panic!("{other:?}"),
    }
    let text = e.to_string();
    eprintln!("{text}");
    assert!(text.contains("ONNX Runtime") && text.contains("libonnxruntime.so.404") && text.contains("no such file"), "{text}");
    assert!(e.model_path().is_none());
    let source = std::error::Error::source(&e).and_then(|s| s.downcast_ref::<RuntimeLibraryError>());
    assert!(matches!(source, Some(RuntimeLibraryError::NoSuchFile { .. })), "{source:?}");
    // The first outcome stands, whatever later calls ask for.
    let again = init_runtime(common::ort_library().as_deref()).unwrap_err();
    assert!(matches!(&again, ModelError::Runtime(RuntimeLibraryError::NoSuchFile { path }) if *path == missing), "{again:?}");
    std::fs::remove_dir_all(dir).ok();
}
