use std::collections::BTreeMap;
use std::ffi::OsString;
use std::path::Path;

use pourit_core::preprocess::RoiParams;

use super::*;
use crate::runtime::{library_path, load_runtime};
use crate::spec::parse_spec;

#[test]
fn the_model_section_is_validated_at_load() {
    let read = |text: &str| toml::from_str::<ModelSection>(text);
    let ok = read("").unwrap().options();
    assert_eq!((ok.intra_threads, ok.provider, ok.flip_tta, ok.spin_wait), (2, Provider::Cpu, false, false));
    assert_eq!(read("execution_provider = \"cuda\"").unwrap().execution_provider, Provider::Cuda);
    let e = read("execution_provider = \"tpu\"").unwrap_err().to_string();
    assert!(e.contains("model.execution_provider") && e.contains("\"tpu\""), "{e}");
    for bad in ["intra_threads = 0", "intra_threads = 100000"] {
        let e = read(bad).unwrap_err().to_string();
        assert!(e.contains("model.intra_threads") && e.contains("1..=256"), "{bad}: {e}");
    }
    assert_eq!(read(&format!("intra_threads = {MAX_INTRA_THREADS}")).unwrap().intra_threads, MAX_INTRA_THREADS);
    assert!(read("intra_thread = 2").unwrap_err().to_string().contains("intra_thread"));
    assert_eq!(read("").unwrap(), ModelSection::default());
}

fn props(pairs: &[(&str, &str)]) -> BTreeMap<String, String> {
    pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

fn good() -> Vec<(&'static str, &'static str)> {
    vec![
        ("pourit.format_version", "1"),
        ("pourit.input_size", "256x256"),
        ("pourit.mean", "[123.675, 116.28, 103.53]"),
        ("pourit.std", "[58.395, 57.12, 57.375]"),
        ("pourit.output_stride", "16"),
        ("pourit.preprocessing", "roi"),
        ("pourit.roi_lambda", "1.4"),
        ("pourit.backbone", "mit_b0"),
    ]
}

#[test]
fn parses_good_metadata() {
    let s = parse_spec(Path::new("m.onnx"), &props(&good())).unwrap();
    assert_eq!((s.input_width, s.input_height, s.output_stride), (256, 256, 16));
    assert_eq!(s.preprocessing, Preprocessing::Roi(RoiParams::default()));
    assert_eq!(s.mean, pourit_core::preprocess::IMAGENET_MEAN);
}

#[test]
fn metadata_errors_name_path_and_key() {
    let cases: Vec<(&str, Option<&str>, &str)> = vec![
        ("pourit.format_version", Some("2"), "format_version"),
        ("pourit.format_version", None, "pourit.format_version"),
        ("pourit.input_size", Some("256"), "pourit.input_size"),
        ("pourit.input_size", Some("250x250"), "output stride"),
        ("pourit.mean", Some("[1, 2]"), "pourit.mean"),
        ("pourit.std", Some("[1, 0, 1]"), "pourit.std"),
        ("pourit.preprocessing", Some("center"), "pourit.preprocessing"),
        ("pourit.roi_lambda", Some("wide"), "pourit.roi_lambda"),
        ("pourit.roi_lambda", Some("-5"), "pourit.roi_lambda"),
        ("pourit.roi_lambda", Some("0.5"), "must be >= 1"),
        ("pourit.roi_half_extent_m", Some("0"), "pourit.roi_half_extent_m"),
    ];
    for (key, value, needle) in cases {
        let mut p: Vec<(&str, &str)> = good().into_iter().filter(|(k, _)| *k != key).collect();
        if let Some(v) = value {
            p.push((key, v));
        }
        let e = parse_spec(Path::new("/models/x.onnx"), &props(&p)).unwrap_err().to_string();
        assert!(e.contains("/models/x.onnx") && e.contains(needle), "{key}={value:?}: {e}");
    }
}

/// `good()` with `key` replaced by `value` (removed when `None`).
fn with(key: &str, value: Option<&str>) -> BTreeMap<String, String> {
    let mut p = props(&good());
    p.remove(key);
    if let Some(v) = value {
        p.insert(key.to_string(), v.to_string());
    }
    p
}

fn contract(key: &str, value: Option<&str>) -> ContractError {
    match parse_spec(Path::new("/models/x.onnx"), &with(key, value)) {
        Err(ModelError::Contract { path, source }) => {
            assert_eq!(path, Path::new("/models/x.onnx"));
            source
        }
        other => panic!("{key}={value:?}: expected a contract error, got {other:?}"),
    }
}

#[test]
fn metadata_errors_are_typed() {
    use ContractError as C;
    assert!(matches!(contract("pourit.format_version", None), C::MissingProperty { key: "pourit.format_version" }));
    assert!(matches!(contract("pourit.preprocessing", None), C::MissingProperty { key: "pourit.preprocessing" }));
    assert!(matches!(contract("pourit.format_version", Some("one")), C::FormatVersionNotInteger { value } if value == "one"));
    assert!(matches!(contract("pourit.format_version", Some("2")), C::UnsupportedFormatVersion { found: 2, supported: FORMAT_VERSION }));
    for bad in ["256", "0x256", "ax256", "256x", "-1x2"] {
        assert!(matches!(contract("pourit.input_size", Some(bad)), C::BadInputSize { value } if value == bad), "{bad}");
    }
    assert!(matches!(
        contract("pourit.input_size", Some("1000000x16")),
        C::InputSizeTooLarge { width: 1_000_000, height: 16, max: MAX_INPUT_SIDE }
    ));
    assert!(matches!(contract("pourit.input_size", Some("250x256")), C::StrideMismatch { width: 250, height: 256, stride: 16 }));
    assert!(matches!(contract("pourit.output_stride", Some("0")), C::StrideMismatch { stride: 0, .. }));
    assert!(matches!(contract("pourit.output_stride", Some("8.5")), C::StrideNotInteger { value } if value == "8.5"));
    match contract("pourit.mean", Some("[1, 2")) {
        C::NotAJsonList { key: "pourit.mean", source } => assert!(source.is_eof(), "{source}"),
        other => panic!("{other:?}"),
    }
    assert!(matches!(contract("pourit.mean", Some("[1, 2]")), C::NotThreeFiniteNumbers { key: "pourit.mean", values } if values == [1.0, 2.0]));
    assert!(matches!(contract("pourit.mean", Some("[1, 2, 1e300]")), C::NotThreeFiniteNumbers { key: "pourit.mean", .. }));
    assert!(matches!(contract("pourit.std", Some("[1, 0, 1]")), C::NonPositiveStd { std: [1.0, 0.0, 1.0] }));
    assert!(matches!(contract("pourit.preprocessing", Some("center")), C::UnknownPreprocessing { value } if value == "center"));
    assert!(matches!(contract("pourit.roi_lambda", Some("wide")), C::NotANumber { key: "pourit.roi_lambda", value } if value == "wide"));
    assert!(matches!(contract("pourit.roi_lambda", Some("NaN")), C::NotANumber { key: "pourit.roi_lambda", .. }));
    assert!(matches!(contract("pourit.roi_lambda", Some("0.5")), C::RoiLambdaBelowOne { value } if value == 0.5));
    assert!(matches!(contract("pourit.roi_half_extent_m", Some("0")), C::NotPositive { key: "pourit.roi_half_extent_m", value } if value == 0.0));
    // The letterbox mode ignores the ROI keys.
    let mut p = with("pourit.preprocessing", Some("letterbox"));
    p.insert("pourit.roi_lambda".into(), "0.5".into());
    assert_eq!(parse_spec(Path::new("m.onnx"), &p).map(|s| s.preprocessing).ok(), Some(Preprocessing::Letterbox));
}

#[test]
fn contract_errors_keep_their_source() {
    let e = parse_spec(Path::new("/models/x.onnx"), &with("pourit.std", Some("not json"))).unwrap_err();
    let source = std::error::Error::source(&e).expect("a contract error has a source");
    let inner = source.downcast_ref::<ContractError>().expect("the source is the ContractError");
    let json = std::error::Error::source(inner).and_then(|s| s.downcast_ref::<serde_json::Error>());
    assert!(json.is_some(), "{inner:?}");
    assert!(e.to_string().contains("/models/x.onnx") && e.to_string().contains("pourit.std"), "{e}");
    assert_eq!(e.model_path(), Some(Path::new("/models/x.onnx")));
}

#[test]
fn a_missing_model_file_is_the_no_such_file_variant() {
    let path = std::env::temp_dir().join(format!("pourit-model-missing-{}.onnx", std::process::id()));
    // Checked before the runtime library is looked at: no library is needed for this.
    let opts = ModelOptions { onnxruntime_lib: Some(path.with_extension("so")), ..ModelOptions::default() };
    match CamModel::load(&path, &opts) {
        Err(ModelError::NoSuchFile { path: p }) => assert_eq!(p, path),
        other => panic!("{other:?}"),
    }
    // A directory is not a model file either.
    let dir = std::env::temp_dir();
    let e = CamModel::load(&dir, &opts).unwrap_err();
    assert!(matches!(&e, ModelError::NoSuchFile { path } if *path == dir), "{e:?}");
    assert!(e.to_string().contains("no such file") && e.to_string().contains(&*dir.to_string_lossy()), "{e}");
    assert_eq!(e.model_path(), Some(dir.as_path()));
}

#[test]
fn the_library_path_is_resolved_to_a_typed_error() {
    let missing = std::env::temp_dir().join(format!("pourit-model-{}/libonnxruntime.so.404", std::process::id()));
    let e = library_path(None, None).unwrap_err();
    assert!(matches!(e, RuntimeLibraryError::NoLibraryGiven));
    assert!(e.to_string().contains("ORT_DYLIB_PATH"), "{e}");
    assert!(matches!(library_path(None, Some(OsString::new())), Err(RuntimeLibraryError::NoLibraryGiven)));
    assert!(matches!(library_path(None, Some(missing.clone().into_os_string())), Err(RuntimeLibraryError::NoSuchFile { path }) if path == missing));
    // The explicit path wins over the environment's.
    let e = library_path(Some(&missing), Some(OsString::from("/usr/lib/libonnxruntime.so.1"))).unwrap_err();
    assert!(matches!(&e, RuntimeLibraryError::NoSuchFile { path } if *path == missing), "{e:?}");
    let e = ModelError::from(e);
    assert!(matches!(&e, ModelError::Runtime(RuntimeLibraryError::NoSuchFile { .. })));
    let text = e.to_string();
    assert!(text.contains("ONNX Runtime") && text.contains("libonnxruntime.so.404") && text.contains("no such file"), "{text}");
}

#[test]
fn a_file_that_is_not_a_library_cannot_load() {
    let fake = std::env::temp_dir().join(format!("pourit-model-fake-{}.so.1", std::process::id()));
    std::fs::write(&fake, b"\x7fELF nope").unwrap();
    // Uncached: this process's runtime (if any test loads one) is unaffected.
    let e = load_runtime(Some(&fake), None).map(|_| ()).unwrap_err();
    std::fs::remove_file(&fake).ok();
    match &e {
        RuntimeLibraryError::CannotLoad { path, source } => {
            assert_eq!(*path, fake);
            assert!(!source.to_string().is_empty());
        }
        other => panic!("{other:?}"),
    }
    // Cached errors are handed out as clones that share the source.
    let copy = e.clone();
    assert!(std::error::Error::source(&copy).is_some());
    let text = ModelError::from(copy).to_string();
    assert!(text.contains("ONNX Runtime") && text.contains(&*fake.to_string_lossy()) && text.contains("cannot load"), "{text}");
}

#[test]
fn errors_are_send_sync_static() {
    fn check<E: std::error::Error + Send + Sync + 'static>() {}
    check::<ModelError>();
    check::<RuntimeLibraryError>();
    check::<ContractError>();
    check::<InferenceError>();
}
