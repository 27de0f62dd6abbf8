//! pourit-model: the exported CAM model through ONNX Runtime. The only place that knows `ort`.
//!
//! * The runtime library is loaded dynamically from a path (robot.toml `model.onnxruntime_lib` or
//!   `ORT_DYLIB_PATH`): nothing is downloaded at build or run time.
//! * A model must match pourit's ONNX contract (`pourit_train.export`): input `image` float32
//!   `(B, 3, S, S)`, outputs `cam` `(B, 1, S/os, S/os)` (os = `pourit.output_stride`: 8 for the
//!   shipped EfficientNet-Lite0, 16 for MiT) and `logit` `(B, 1)`, and metadata
//!   properties `pourit.*` (format version, input size, mean/std, output stride, preprocessing).
//!   Any mismatch is a [`ModelError`] naming the path and what differs.
//! * Preprocessing parameters come from the model's metadata, not from configuration.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use ort::session::Session;
use ort::value::TensorRef;
use pourit_core::cam::{Cam, CamGeometry, CamOutput};
use pourit_core::pipeline::Stopwatch;
use pourit_core::frames::Calibration;
use pourit_core::preprocess::{letterbox_box, network_input, roi_box, CropBox, RgbView, RoiParams};
use serde::{Deserialize, Deserializer, Serialize};
use thiserror::Error;

/// The element type of an ONNX tensor (in [`ContractError`]), re-exported from `ort`.
pub use ort::value::TensorElementType;

/// The ONNX contract version this runtime understands (`pourit.format_version`).
pub const FORMAT_VERSION: u32 = 1;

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

/// Why the ONNX Runtime shared library cannot be used. [`init_runtime`] caches the first outcome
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

/// Most pixels along either side of the network input (`pourit.input_size`); keeps every buffer
/// size computed from it far from overflow.
pub const MAX_INPUT_SIDE: usize = 16384;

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

fn element_name(t: Option<TensorElementType>) -> String {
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
    /// The CAM values do not make a valid [`Cam`].
    #[error("CAM: {0}")]
    Cam(#[source] pourit_core::Error),
}

/// Execution provider choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    Cpu,
    Cuda,
}

impl pourit_config::Named for Provider {
    const NAMES: &'static [(&'static str, Self)] = &[("cpu", Provider::Cpu), ("cuda", Provider::Cuda)];
}

/// An execution provider name that is neither `cpu` nor `cuda`.
pub use pourit_config::UnknownName;

impl std::str::FromStr for Provider {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        <Self as pourit_config::Named>::from_name(s)
    }
}

/// A bad value in robot.toml's `[model]` section (or a flag overriding it): the key error every
/// section owner gives.
pub use pourit_config::KeyError;

/// Most intra-op threads a session may ask for (ONNX Runtime allocates per thread; 100000 took
/// 1.2 GB and never finished loading).
pub const MAX_INTRA_THREADS: usize = 256;

/// Checks an intra-op thread count (`key` names the setting: config key or flag).
pub fn check_threads(key: &'static str, n: usize) -> Result<(), KeyError> {
    if (1..=MAX_INTRA_THREADS).contains(&n) {
        Ok(())
    } else {
        Err(KeyError::value(key, n, format!("must be in 1..={MAX_INTRA_THREADS}")))
    }
}

/// The shipped model, relative to the repository root (`model.path`'s default).
pub const SHIPPED_MODEL: &str = "models/pourit-lite0.int8.onnx";

/// Default intra-op threads (`model.intra_threads`).
pub const DEFAULT_INTRA_THREADS: usize = 2;

/// robot.toml's `[model]`: the exported ONNX CAM model and its runtime. Every value is checked
/// while the section is read (a bad value is a parse error naming its key).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSection {
    /// Path to the ONNX model (relative paths resolve against the config file's folder).
    /// Default [`SHIPPED_MODEL`].
    pub path: PathBuf,
    /// Path to the ONNX Runtime shared library; empty (the default) = the `ORT_DYLIB_PATH`
    /// environment variable.
    pub onnxruntime_lib: PathBuf,
    /// Intra-op threads for inference, 1..=[`MAX_INTRA_THREADS`]. Default 2.
    #[serde(deserialize_with = "intra_threads_at_load")]
    pub intra_threads: usize,
    /// "cpu" (default) or "cuda" (falls back to CPU with a warning).
    #[serde(deserialize_with = "provider_at_load")]
    pub execution_provider: Provider,
    /// Horizontal-flip test-time augmentation (max of the CAM and the flipped-back flipped CAM).
    /// Default off.
    pub flip_tta: bool,
    /// Whether idle inference threads spin-wait for work (ONNX Runtime's own default) instead of
    /// sleeping. Off by default: on shared cores the spinning steals CPU from Zenoh and the rest
    /// of the frame (docs/benchmarks.md).
    pub spin_wait: bool,
}

impl Default for ModelSection {
    fn default() -> Self {
        Self { path: SHIPPED_MODEL.into(), onnxruntime_lib: PathBuf::new(), intra_threads: DEFAULT_INTRA_THREADS, execution_provider: Provider::Cpu, flip_tta: false, spin_wait: false }
    }
}

fn intra_threads_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<usize, D::Error> {
    let n = usize::deserialize(d)?;
    check_threads("model.intra_threads", n).map_err(serde::de::Error::custom)?;
    Ok(n)
}

fn provider_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<Provider, D::Error> {
    let name = String::deserialize(d)?;
    name.parse().map_err(|e: UnknownName| serde::de::Error::custom(KeyError::new("model.execution_provider", e.to_string())))
}

/// Every `[model]` value is checked while it is read (`intra_threads_at_load`, `provider_at_load`).
impl pourit_config::Section for ModelSection {
    const NAME: &'static str = "model";
}

impl ModelSection {
    /// The load options this section gives, without the library path (resolved against the
    /// config file by the caller).
    pub fn options(&self) -> ModelOptions {
        ModelOptions { onnxruntime_lib: None, intra_threads: self.intra_threads, provider: self.execution_provider, flip_tta: self.flip_tta, spin_wait: self.spin_wait }
    }
}

/// How the model wants its input cropped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "mode")]
pub enum Preprocessing {
    /// Centred letterbox of the whole image.
    Letterbox,
    /// DeepIM-style crop around the expected stream from the source container pose
    /// (falls back to the letterbox when the pose is missing or degenerate).
    Roi(RoiParams),
}

/// What the model's metadata says (validated).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelSpec {
    pub backbone: String,
    pub input_width: usize,
    pub input_height: usize,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub output_stride: usize,
    pub preprocessing: Preprocessing,
    pub default_sigma: Option<f64>,
    /// Every `pourit.*` property, verbatim (recorded in session metadata).
    pub metadata: BTreeMap<String, String>,
}

/// Options for loading a model.
#[derive(Debug, Clone)]
pub struct ModelOptions {
    /// ONNX Runtime shared library; `None` = `ORT_DYLIB_PATH`.
    pub onnxruntime_lib: Option<PathBuf>,
    pub intra_threads: usize,
    pub provider: Provider,
    /// Horizontal-flip test-time augmentation: CAM = max(cam(x), flip(cam(flip(x)))).
    pub flip_tta: bool,
    /// Idle intra-op threads spin-wait (ONNX Runtime's default) rather than sleep.
    pub spin_wait: bool,
}

impl Default for ModelOptions {
    fn default() -> Self {
        Self { onnxruntime_lib: None, intra_threads: DEFAULT_INTRA_THREADS, provider: Provider::Cpu, flip_tta: false, spin_wait: false }
    }
}

static RUNTIME: OnceLock<Result<(PathBuf, ort::environment::Environment), RuntimeLibraryError>> = OnceLock::new();

/// Loads the ONNX Runtime library once per process. Later calls report the first outcome
/// (one process can load one runtime).
pub fn init_runtime(lib: Option<&Path>) -> Result<PathBuf, ModelError> {
    Ok(runtime(lib)?.0.clone())
}

fn runtime(lib: Option<&Path>) -> Result<&'static (PathBuf, ort::environment::Environment), RuntimeLibraryError> {
    RUNTIME.get_or_init(|| load_runtime(lib, std::env::var_os("ORT_DYLIB_PATH"))).as_ref().map_err(Clone::clone)
}

/// The library to load: the explicit path, else `ORT_DYLIB_PATH` (`env`); it must be a file.
fn library_path(lib: Option<&Path>, env: Option<OsString>) -> Result<PathBuf, RuntimeLibraryError> {
    let path = match lib {
        Some(p) => p.to_path_buf(),
        None => match env {
            Some(p) if !p.is_empty() => PathBuf::from(p),
            _ => return Err(RuntimeLibraryError::NoLibraryGiven),
        },
    };
    if !path.is_file() {
        return Err(RuntimeLibraryError::NoSuchFile { path });
    }
    Ok(path)
}

/// Loads the library and creates pourit's environment (uncached: see [`init_runtime`]).
fn load_runtime(lib: Option<&Path>, env: Option<OsString>) -> Result<(PathBuf, ort::environment::Environment), RuntimeLibraryError> {
    let path = library_path(lib, env)?;
    let builder = match ort::init_from(&path) {
        Ok(b) => b,
        Err(e) => return Err(RuntimeLibraryError::CannotLoad { path, source: Arc::new(e) }),
    };
    match builder.with_name("pourit").build() {
        Ok(env) => Ok((path, env)),
        Err(e) => Err(RuntimeLibraryError::Environment { path, source: Arc::new(e) }),
    }
}

fn parse_spec(path: &Path, props: &BTreeMap<String, String>) -> Result<ModelSpec, ModelError> {
    parse_props(props).map_err(|source| ModelError::Contract { path: path.to_path_buf(), source })
}

fn parse_props(props: &BTreeMap<String, String>) -> Result<ModelSpec, ContractError> {
    use ContractError as C;
    let get = |key: &'static str| props.get(key).map(String::as_str).ok_or(C::MissingProperty { key });
    let version = get("pourit.format_version")?;
    let version: u32 = version.trim().parse().map_err(|_| C::FormatVersionNotInteger { value: version.to_string() })?;
    if version != FORMAT_VERSION {
        return Err(C::UnsupportedFormatVersion { found: version, supported: FORMAT_VERSION });
    }
    let size = get("pourit.input_size")?;
    let (w, h) = size
        .split_once(['x', 'X'])
        .and_then(|(a, b)| Some((a.trim().parse::<usize>().ok()?, b.trim().parse::<usize>().ok()?)))
        .filter(|(a, b)| *a > 0 && *b > 0)
        .ok_or_else(|| C::BadInputSize { value: size.to_string() })?;
    if w > MAX_INPUT_SIDE || h > MAX_INPUT_SIDE {
        return Err(C::InputSizeTooLarge { width: w, height: h, max: MAX_INPUT_SIDE });
    }
    let triple = |key: &'static str| -> Result<[f32; 3], ContractError> {
        let v: Vec<f64> = serde_json::from_str(get(key)?).map_err(|source| C::NotAJsonList { key, source })?;
        match v.as_slice() {
            [a, b, c] if [*a as f32, *b as f32, *c as f32].iter().all(|x| x.is_finite()) => Ok([*a as f32, *b as f32, *c as f32]),
            _ => Err(C::NotThreeFiniteNumbers { key, values: v }),
        }
    };
    let mean = triple("pourit.mean")?;
    let std = triple("pourit.std")?;
    if std.iter().any(|s| *s <= 0.0) {
        return Err(C::NonPositiveStd { std });
    }
    let stride = get("pourit.output_stride")?;
    let stride: usize = stride.trim().parse().map_err(|_| C::StrideNotInteger { value: stride.to_string() })?;
    if stride == 0 || w % stride != 0 || h % stride != 0 {
        return Err(C::StrideMismatch { width: w, height: h, stride });
    }
    let num = |key: &'static str, default: f64| -> Result<f64, ContractError> {
        match props.get(key) {
            None => Ok(default),
            Some(v) => v.trim().parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| C::NotANumber { key, value: v.clone() }),
        }
    };
    let preprocessing = match get("pourit.preprocessing")?.trim() {
        "letterbox" => Preprocessing::Letterbox,
        "roi" => {
            let d = RoiParams::default();
            let positive = |key: &'static str, default: f64| -> Result<f64, ContractError> {
                let value = num(key, default)?;
                if value > 0.0 {
                    Ok(value)
                } else {
                    Err(C::NotPositive { key, value })
                }
            };
            let half_extent_m = positive("pourit.roi_half_extent_m", d.half_extent_m)?;
            // DeepIM enlarges the box: a factor below 1 would crop into the stream.
            let lambda = num("pourit.roi_lambda", d.lambda)?;
            if lambda < 1.0 {
                return Err(C::RoiLambdaBelowOne { value: lambda });
            }
            Preprocessing::Roi(RoiParams {
                half_extent_m,
                lambda,
                forward_m: num("pourit.roi_forward_m", d.forward_m)?,
                drop_m: num("pourit.roi_drop_m", d.drop_m)?,
            })
        }
        other => return Err(C::UnknownPreprocessing { value: other.to_string() }),
    };
    let default_sigma = props.get("pourit.default_sigma").and_then(|v| v.trim().parse::<f64>().ok());
    Ok(ModelSpec {
        backbone: props.get("pourit.backbone").cloned().unwrap_or_default(),
        input_width: w,
        input_height: h,
        mean,
        std,
        output_stride: stride,
        preprocessing,
        default_sigma,
        metadata: props.clone(),
    })
}

/// One inference's outputs and timings.
#[derive(Debug, Clone)]
pub struct Inference {
    pub output: CamOutput,
    pub preprocess_ns: u64,
    pub inference_ns: u64,
}

/// The loaded CAM model.
pub struct CamModel {
    path: PathBuf,
    session: Session,
    spec: ModelSpec,
    flip_tta: bool,
    provider: Provider,
}

impl std::fmt::Debug for CamModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CamModel").field("path", &self.path).field("spec", &self.spec).field("flip_tta", &self.flip_tta).finish()
    }
}

impl CamModel {
    /// Loads and validates a model. The runtime library is loaded first if needed.
    pub fn load(path: &Path, opts: &ModelOptions) -> Result<Self, ModelError> {
        if !path.is_file() {
            return Err(ModelError::NoSuchFile { path: path.to_path_buf() });
        }
        let (_, env) = runtime(opts.onnxruntime_lib.as_deref())?;
        let mut builder = Session::builder(env).map_err(load_error(path, LoadStep::SessionBuilder))?;
        builder = builder.with_intra_threads(opts.intra_threads.max(1)).map_err(load_error(path, LoadStep::IntraThreads))?;
        builder = builder.with_inter_threads(1).map_err(load_error(path, LoadStep::InterThreads))?;
        builder = builder.with_intra_op_spinning(opts.spin_wait).map_err(load_error(path, LoadStep::IntraOpSpinning))?;
        // All graph optimisations, as onnxruntime's Python default (constant folding of the int8
        // weight dequantisation, operator fusion).
        builder = builder
            .with_optimization_level(ort::session::builder::GraphOptimizationLevel::All)
            .map_err(load_error(path, LoadStep::OptimizationLevel))?;
        let mut provider = Provider::Cpu;
        if opts.provider == Provider::Cuda {
            use ort::ep::ExecutionProvider;
            match ort::ep::CUDA::is_available() {
                Ok(true) => match builder.with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()]) {
                    Ok(b) => {
                        builder = b;
                        provider = Provider::Cuda;
                    }
                    Err(e) => {
                        tracing::warn!("CUDA execution provider failed to register ({e}); falling back to CPU");
                        builder = e.recover();
                    }
                },
                _ => tracing::warn!("CUDA execution provider is not available in this ONNX Runtime build; falling back to CPU"),
            }
        }
        let session = builder.commit_from_file(path).map_err(load_error(path, LoadStep::Commit))?;
        let props = {
            let md = session.metadata().map_err(load_error(path, LoadStep::Metadata))?;
            let keys = md.custom_keys().map_err(load_error(path, LoadStep::MetadataKeys))?;
            keys.into_iter().filter_map(|k| md.custom(&k).map(|v| (k, v))).collect::<BTreeMap<_, _>>()
        };
        let spec = parse_spec(path, &props)?;
        check_io(&session, &spec).map_err(|source| ModelError::Contract { path: path.to_path_buf(), source })?;
        Ok(Self { path: path.to_path_buf(), session, spec, flip_tta: opts.flip_tta, provider })
    }

    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The provider actually in use (CUDA requests fall back to CPU when unavailable).
    pub fn provider(&self) -> Provider {
        self.provider
    }

    /// The crop of the image the network sees: the ROI from the source pose when the model wants
    /// it and the pose allows it, else the letterbox.
    pub fn crop_for(&self, calibration: &Calibration, camera_from_source: Option<&pourit_core::nalgebra::Isometry3<f64>>) -> CropBox {
        let (w, h) = (self.spec.input_width, self.spec.input_height);
        let k = &calibration.intrinsics;
        match (self.spec.preprocessing, camera_from_source) {
            (Preprocessing::Roi(p), Some(pose)) => roi_box(k, pose, &calibration.up_in_camera(), w, h, &p).unwrap_or_else(|| letterbox_box(k.width, k.height, w, h)),
            _ => letterbox_box(k.width, k.height, w, h),
        }
    }

    /// The normalised CHW input tensor for `crop`.
    pub fn input_tensor(&self, rgb: &RgbView<'_>, crop: &CropBox) -> Result<Vec<f32>, ModelError> {
        network_input(rgb, crop, self.spec.input_width, self.spec.input_height, &self.spec.mean, &self.spec.std)
            .map_err(|e| self.inference_error(InferenceError::Preprocess(e)))
    }

    fn inference_error(&self, source: InferenceError) -> ModelError {
        ModelError::Inference { path: self.path.clone(), source }
    }

    /// Runs the network on one CHW input: raw CAM and logit (flip TTA applied when enabled).
    pub fn run(&mut self, chw: &[f32]) -> Result<(Cam, f32), ModelError> {
        let (w, h) = (self.spec.input_width, self.spec.input_height);
        let (path, session, flip_tta) = (&self.path, &mut self.session, self.flip_tta);
        let ierr = |source: InferenceError| ModelError::Inference { path: path.clone(), source };
        let cerr = |source: ContractError| ModelError::Contract { path: path.clone(), source };
        let ort_err = |step: RunStep| move |source: ort::Error| ierr(InferenceError::Ort { step, source });
        let plane = w * h;
        if chw.len() != 3 * plane {
            return Err(ierr(InferenceError::InputLength { len: chw.len(), width: w, height: h }));
        }
        let batch = if flip_tta { 2 } else { 1 };
        let mut data = Vec::with_capacity(batch * 3 * plane);
        data.extend_from_slice(chw);
        if flip_tta {
            for row in chw.chunks_exact(w) {
                data.extend(row.iter().rev());
            }
        }
        let input = ndarray::Array4::from_shape_vec((batch, 3, h, w), data).map_err(|e| ierr(e.into()))?;
        let tensor = TensorRef::from_array_view(&input).map_err(ort_err(RunStep::InputTensor))?;
        let outputs = session.run(ort::inputs!["image" => tensor]).map_err(ort_err(RunStep::Run))?;
        let output = |name: &'static str| outputs.get(name).ok_or_else(|| cerr(ContractError::NoOutput { name, outputs: outputs.keys().map(|k| k.to_string()).collect() }));
        let cam = output("cam")?.try_extract_array::<f32>().map_err(ort_err(RunStep::ExtractCam))?;
        let logit = output("logit")?.try_extract_array::<f32>().map_err(ort_err(RunStep::ExtractLogit))?;
        let shape = cam.shape().to_vec();
        let (ch, cw) = (h / self.spec.output_stride, w / self.spec.output_stride);
        let expected = [batch, 1, ch, cw];
        if shape != expected {
            return Err(cerr(ContractError::CamShape { shape, expected }));
        }
        let cam = cam.as_standard_layout();
        let flat = cam.as_slice().ok_or_else(|| ierr(InferenceError::NonContiguousCam))?;
        let mut values = flat[..ch * cw].to_vec();
        if flip_tta {
            let flipped = &flat[ch * cw..2 * ch * cw];
            for (y, row) in values.chunks_exact_mut(cw).enumerate() {
                for (x, v) in row.iter_mut().enumerate() {
                    *v = v.max(flipped[y * cw + (cw - 1 - x)]);
                }
            }
        }
        let logit = *logit.iter().next().ok_or_else(|| cerr(ContractError::EmptyLogit))?;
        let cam = Cam::new(cw, ch, values).map_err(|e| ierr(InferenceError::Cam(e)))?;
        Ok((cam, logit))
    }

    /// Image + calibration + source pose -> the CAM output for the pipeline, with timings from
    /// the caller's monotonic clock.
    pub fn infer(
        &mut self,
        rgb: &RgbView<'_>,
        calibration: &Calibration,
        camera_from_source: Option<&pourit_core::nalgebra::Isometry3<f64>>,
        clock: &dyn Stopwatch,
    ) -> Result<Inference, ModelError> {
        let t0 = clock.now_ns();
        let crop = self.crop_for(calibration, camera_from_source);
        let chw = self.input_tensor(rgb, &crop)?;
        let t1 = clock.now_ns();
        let (cam, logit) = self.run(&chw)?;
        let t2 = clock.now_ns();
        let geometry = CamGeometry { input_width: self.spec.input_width, input_height: self.spec.input_height, crop };
        Ok(Inference { output: CamOutput { cam, logit, geometry }, preprocess_ns: t1 - t0, inference_ns: t2 - t1 })
    }
}

/// Wraps an ONNX Runtime error of one loading step (`ort::Error` or the session builder's).
fn load_error<E: Into<ort::Error>>(path: &Path, step: LoadStep) -> impl FnOnce(E) -> ModelError + '_ {
    move |e| ModelError::Load { path: path.to_path_buf(), step, source: e.into() }
}

fn check_io(session: &Session, spec: &ModelSpec) -> Result<(), ContractError> {
    let inputs = session.inputs();
    let image = inputs
        .iter()
        .find(|o| o.name() == "image")
        .ok_or_else(|| ContractError::NoImageInput { inputs: inputs.iter().map(|o| o.name().to_string()).collect() })?;
    if inputs.len() != 1 {
        return Err(ContractError::InputCount { count: inputs.len() });
    }
    let shape: Vec<i64> = image.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
    let element_type = image.dtype().tensor_type();
    let want = [3, spec.input_height as i64, spec.input_width as i64];
    if element_type != Some(TensorElementType::Float32) || shape.len() != 4 || shape[1..] != want {
        return Err(ContractError::BadImageInput { width: spec.input_width, height: spec.input_height, element_type, shape });
    }
    for name in ["cam", "logit"] {
        let o = session.outputs().iter().find(|o| o.name() == name).ok_or_else(|| ContractError::NoOutput {
            name,
            outputs: session.outputs().iter().map(|o| o.name().to_string()).collect(),
        })?;
        let element_type = o.dtype().tensor_type();
        if element_type != Some(TensorElementType::Float32) {
            return Err(ContractError::OutputNotFloat32 { name, element_type });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
