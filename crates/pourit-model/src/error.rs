//! What can go wrong, typed: loading the runtime library, loading a model, its contract, one inference.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use ort::value::TensorElementType;

use thiserror::Error;


/// Errors of the model adapter. Every error pourit-model returns names the file involved (the
/// model, or the runtime library when one was given) in its message, says what is wrong, and
/// carries the typed cause as its [`source`](std::error::Error::source) (the message includes the
/// cause's text too, for callers that print only the top level).
#[derive(Debug, Error)]
pub enum ModelError {
    /// A frame asked a run without a model to perceive it (oracle-mask runs have none).
    #[error("no model loaded (oracle-mask mode)")]
    NoModel,
    /// The ONNX Runtime shared library is missing or unusable (the same error on every call).
    #[error("ONNX Runtime library: {0}")]
    Runtime(#[from] RuntimeLibraryError),
    /// The model file does not exist (or is not a regular file).
    #[error("model {path}: no such file")]
    NoSuchFile { path: PathBuf },
    /// ONNX Runtime failed while building the session or reading the model.
    #[error("model {path}: {step}: {source}")]
    Load {
        path: PathBuf,
        step: LoadStep,
        #[source]
        source: ort::Error,
    },
    /// The model loads but does not match pourit's ONNX contract.
    #[error("model {path}: {source}")]
    Contract {
        path: PathBuf,
        #[source]
        source: ContractError,
    },
    /// Running the model on one input failed.
    #[error("inference on {path}: {source}")]
    Inference {
        path: PathBuf,
        #[source]
        source: InferenceError,
    },
}

impl ModelError {
    /// The model file involved, if the error is about one.
    pub fn model_path(&self) -> Option<&Path> {
        match self {
            ModelError::NoSuchFile { path } | ModelError::Load { path, .. } | ModelError::Contract { path, .. } | ModelError::Inference { path, .. } => Some(path),
            ModelError::NoModel | ModelError::Runtime(_) => None,
        }
    }
}

/// Why the ONNX Runtime shared library cannot be used. [`init_runtime`](crate::init_runtime) caches the first outcome
/// and hands out clones, hence `Clone` (the sources are shared behind `Arc`s).
#[derive(Debug, Clone, Error)]
pub enum RuntimeLibraryError {
    /// Neither an explicit path nor `ORT_DYLIB_PATH`.
    #[error("no library given: set model.onnxruntime_lib in robot.toml, --onnxruntime-lib, or ORT_DYLIB_PATH (the `onnxruntime` Python wheel ships onnxruntime/capi/libonnxruntime.so.*)")]
    NoLibraryGiven,
    /// The given path is not an existing regular file.
    #[error("{path}: no such file")]
    NoSuchFile { path: PathBuf },
    /// The file exists but is not a loadable ONNX Runtime library (not a shared library, no
    /// `OrtGetApiBase`, too old a version).
    #[error("{path}: cannot load ({source}); is it an ONNX Runtime >= 1.{} shared library?", ort::MINOR_VERSION)]
    CannotLoad {
        path: PathBuf,
        #[source]
        source: Arc<ort::LoadDynamicError>,
    },
    /// The library loaded but its environment could not be created.
    #[error("{path}: cannot create the environment: {source}")]
    Environment {
        path: PathBuf,
        #[source]
        source: Arc<ort::Error>,
    },
}

/// The ONNX Runtime call that failed while loading a model ([`ModelError::Load`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoadStep {
    SessionBuilder,
    IntraThreads,
    InterThreads,
    IntraOpSpinning,
    OptimizationLevel,
    /// Reading and compiling the model file (a file that is not ONNX fails here).
    Commit,
    Metadata,
    MetadataKeys,
}

impl std::fmt::Display for LoadStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LoadStep::SessionBuilder => "session builder",
            LoadStep::IntraThreads => "intra-op threads",
            LoadStep::InterThreads => "inter-op threads",
            LoadStep::IntraOpSpinning => "intra-op spinning",
            LoadStep::OptimizationLevel => "optimisation level",
            LoadStep::Commit => "cannot load",
            LoadStep::Metadata => "cannot read the metadata",
            LoadStep::MetadataKeys => "cannot read the metadata keys",
        })
    }
}

/// How a model differs from pourit's ONNX contract ([`ModelError::Contract`]). Metadata keys are
/// the `pourit.*` property names; values are quoted as found.
#[derive(Debug, Error)]
pub enum ContractError {
    #[error("metadata property `{key}` is missing (not a pourit export?)")]
    MissingProperty { key: &'static str },
    #[error("metadata `pourit.format_version` is not an integer: {value:?}")]
    FormatVersionNotInteger { value: String },
    #[error("metadata `pourit.format_version` is {found}, this runtime reads {supported}")]
    UnsupportedFormatVersion { found: u32, supported: u32 },
    #[error("metadata `pourit.input_size` must be \"WxH\" with positive integers, got {value:?}")]
    BadInputSize { value: String },
    #[error("metadata `pourit.input_size` is {width}x{height}, more than {max} pixels on a side")]
    InputSizeTooLarge { width: usize, height: usize, max: usize },
    #[error("metadata `{key}` is not a JSON list of numbers: {source}")]
    NotAJsonList {
        key: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("metadata `{key}` must hold 3 finite numbers, got {values:?}")]
    NotThreeFiniteNumbers { key: &'static str, values: Vec<f64> },
    #[error("metadata `pourit.std` must be positive, got {std:?}")]
    NonPositiveStd { std: [f32; 3] },
    #[error("metadata `pourit.output_stride` is not an integer: {value:?}")]
    StrideNotInteger { value: String },
    #[error("input {width}x{height} (metadata `pourit.input_size`) is not a multiple of the output stride {stride} (metadata `pourit.output_stride`)")]
    StrideMismatch { width: usize, height: usize, stride: usize },
    #[error("metadata `{key}` is not a number: {value:?}")]
    NotANumber { key: &'static str, value: String },
    #[error("metadata `{key}` must be > 0, got {value}")]
    NotPositive { key: &'static str, value: f64 },
    #[error("metadata `pourit.roi_lambda` must be >= 1, got {value}")]
    RoiLambdaBelowOne { value: f64 },
    #[error("metadata `pourit.preprocessing` must be \"letterbox\" or \"roi\", got {value:?}")]
    UnknownPreprocessing { value: String },
    #[error("has no input named `image` (inputs: {inputs:?})")]
    NoImageInput { inputs: Vec<String> },
    #[error("expected exactly one input `image`, got {count}")]
    InputCount { count: usize },
    /// `element_type` is `None` when the input is not a tensor; `shape` is empty then.
    #[error("input `image` must be float32 [B, 3, {height}, {width}] (from metadata pourit.input_size), got {} {shape:?}", element_name(*element_type))]
    BadImageInput { width: usize, height: usize, element_type: Option<TensorElementType>, shape: Vec<i64> },
    #[error("has no output named `{name}` (outputs: {outputs:?})")]
    NoOutput { name: &'static str, outputs: Vec<String> },
    #[error("output `{name}` must be float32, got {}", element_name(*element_type))]
    OutputNotFloat32 { name: &'static str, element_type: Option<TensorElementType> },
    #[error("output `cam` has shape {shape:?}, expected {expected:?}")]
    CamShape { shape: Vec<usize>, expected: [usize; 4] },
    #[error("output `logit` is empty")]
    EmptyLogit,
}

pub(crate) fn element_name(t: Option<TensorElementType>) -> String {
    match t {
        Some(t) => format!("{t:?}").to_lowercase(),
        None => "a non-tensor".to_string(),
    }
}

/// The ONNX Runtime call that failed while running a model ([`InferenceError::Ort`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunStep {
    InputTensor,
    Run,
    ExtractCam,
    ExtractLogit,
}

impl std::fmt::Display for RunStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RunStep::InputTensor => "building the input tensor",
            RunStep::Run => "running the session",
            RunStep::ExtractCam => "reading output `cam`",
            RunStep::ExtractLogit => "reading output `logit`",
        })
    }
}

/// Why one inference failed ([`ModelError::Inference`]); output shapes that break the contract are
/// [`ModelError::Contract`] instead.
#[derive(Debug, Error)]
pub enum InferenceError {
    /// The crop or image cannot make the network input.
    #[error("preprocessing: {0}")]
    Preprocess(#[source] pourit_core::Error),
    #[error("input has {len} values, the model needs 3x{height}x{width}")]
    InputLength { len: usize, width: usize, height: usize },
    #[error("input array: {0}")]
    InputArray(#[from] ndarray::ShapeError),
    #[error("{step}: {source}")]
    Ort {
        step: RunStep,
        #[source]
        source: ort::Error,
    },
    #[error("output `cam` is not contiguous")]
    NonContiguousCam,
    /// The CAM values do not make a valid [`Cam`](pourit_core::cam::Cam).
    #[error("CAM: {0}")]
    Cam(#[source] pourit_core::Error),
}
