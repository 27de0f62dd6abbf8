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
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::Session;
use ort::value::TensorRef;
use pourit_core::cam::{Cam, CamGeometry, CamOutput};
use pourit_core::config::ModelConfig;
use pourit_core::pipeline::Stopwatch;
use pourit_core::frames::Calibration;
use pourit_core::preprocess::{letterbox_box, network_input, roi_box, CropBox, RgbView, RoiParams};
use serde::Serialize;
use thiserror::Error;

/// The ONNX contract version this runtime understands (`pourit.format_version`).
pub const FORMAT_VERSION: u32 = 1;

/// Errors of the model adapter; every variant names the file involved.
#[derive(Debug, Error)]
pub enum ModelError {
    /// A frame asked a run without a model to perceive it (oracle-mask runs have none).
    #[error("no model loaded (oracle-mask mode)")]
    NoModel,
    #[error("ONNX Runtime library: {0}")]
    Runtime(String),
    #[error("model {path}: {reason}")]
    Model { path: PathBuf, reason: String },
    #[error("inference on {path}: {reason}")]
    Inference { path: PathBuf, reason: String },
}

/// Execution provider choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    Cpu,
    Cuda,
}

/// An execution provider name that is neither `cpu` nor `cuda`.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown execution provider {0:?} (cpu | cuda)")]
pub struct UnknownProvider(pub String);

impl std::str::FromStr for Provider {
    type Err = UnknownProvider;
    fn from_str(s: &str) -> Result<Self, UnknownProvider> {
        match s {
            "cpu" => Ok(Provider::Cpu),
            "cuda" => Ok(Provider::Cuda),
            other => Err(UnknownProvider(other.to_string())),
        }
    }
}

/// A bad value in robot.toml's `[model]` section; `key` is the dotted path.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("config key `{key}`: {reason}")]
pub struct SectionError {
    pub key: &'static str,
    pub reason: String,
}

/// Most intra-op threads a session may ask for (ONNX Runtime allocates per thread; 100000 took
/// 1.2 GB and never finished loading).
pub const MAX_INTRA_THREADS: usize = 256;

/// Checks an intra-op thread count (`key` names the setting: config key or flag).
pub fn check_threads(key: &'static str, n: usize) -> Result<(), SectionError> {
    if (1..=MAX_INTRA_THREADS).contains(&n) {
        Ok(())
    } else {
        Err(SectionError { key, reason: format!("must be in 1..={MAX_INTRA_THREADS}, got {n}") })
    }
}

/// Validates robot.toml's `[model]` section (the adapter's own settings): the load options it
/// gives, without the library path (resolved against the config file by the caller).
pub fn options_from_section(section: &ModelConfig) -> Result<ModelOptions, SectionError> {
    check_threads("model.intra_threads", section.intra_threads)?;
    let provider = section.execution_provider.parse().map_err(|e: UnknownProvider| SectionError { key: "model.execution_provider", reason: e.to_string() })?;
    Ok(ModelOptions { onnxruntime_lib: None, intra_threads: section.intra_threads, provider, flip_tta: section.flip_tta, spin_wait: section.spin_wait })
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
        Self { onnxruntime_lib: None, intra_threads: 2, provider: Provider::Cpu, flip_tta: false, spin_wait: false }
    }
}

static RUNTIME: OnceLock<Result<(PathBuf, ort::environment::Environment), String>> = OnceLock::new();

/// Loads the ONNX Runtime library once per process. Later calls report the first outcome
/// (one process can load one runtime).
pub fn init_runtime(lib: Option<&Path>) -> Result<PathBuf, ModelError> {
    let outcome = RUNTIME.get_or_init(|| {
        let path = match lib {
            Some(p) => p.to_path_buf(),
            None => match std::env::var_os("ORT_DYLIB_PATH") {
                Some(p) if !p.is_empty() => PathBuf::from(p),
                _ => return Err("no library given: set model.onnxruntime_lib in robot.toml, --onnxruntime-lib, or ORT_DYLIB_PATH (the `onnxruntime` Python wheel ships onnxruntime/capi/libonnxruntime.so.*)".into()),
            },
        };
        if !path.is_file() {
            return Err(format!("{}: no such file", path.display()));
        }
        let builder = ort::init_from(&path).map_err(|e| format!("{}: cannot load ({e}); is it an ONNX Runtime >= 1.31 shared library?", path.display()))?;
        let env = builder.with_name("pourit").build().map_err(|e| format!("{}: cannot create the environment: {e}", path.display()))?;
        Ok((path, env))
    });
    match outcome {
        Ok((p, _)) => Ok(p.clone()),
        Err(e) => Err(ModelError::Runtime(e.clone())),
    }
}

fn environment() -> Option<&'static ort::environment::Environment> {
    RUNTIME.get().and_then(|r| r.as_ref().ok()).map(|(_, env)| env)
}

fn meta_err(path: &Path, reason: impl Into<String>) -> ModelError {
    ModelError::Model { path: path.to_path_buf(), reason: reason.into() }
}

fn parse_spec(path: &Path, props: &BTreeMap<String, String>) -> Result<ModelSpec, ModelError> {
    let get = |k: &str| props.get(k).ok_or_else(|| meta_err(path, format!("metadata property `{k}` is missing (not a pourit export?)")));
    let version: u32 = get("pourit.format_version")?.trim().parse().map_err(|_| meta_err(path, "metadata `pourit.format_version` is not an integer"))?;
    if version != FORMAT_VERSION {
        return Err(meta_err(path, format!("metadata `pourit.format_version` is {version}, this runtime reads {FORMAT_VERSION}")));
    }
    let size = get("pourit.input_size")?;
    let (w, h) = size
        .split_once(['x', 'X'])
        .and_then(|(a, b)| Some((a.trim().parse::<usize>().ok()?, b.trim().parse::<usize>().ok()?)))
        .filter(|(a, b)| *a > 0 && *b > 0)
        .ok_or_else(|| meta_err(path, format!("metadata `pourit.input_size` must be \"WxH\", got {size:?}")))?;
    let triple = |k: &str| -> Result<[f32; 3], ModelError> {
        let v: Vec<f64> = serde_json::from_str(get(k)?).map_err(|e| meta_err(path, format!("metadata `{k}` is not a JSON list: {e}")))?;
        match v.as_slice() {
            [a, b, c] if v.iter().all(|x| x.is_finite()) => Ok([*a as f32, *b as f32, *c as f32]),
            _ => Err(meta_err(path, format!("metadata `{k}` must hold 3 finite numbers, got {v:?}"))),
        }
    };
    let mean = triple("pourit.mean")?;
    let std = triple("pourit.std")?;
    if std.iter().any(|s| *s <= 0.0) {
        return Err(meta_err(path, format!("metadata `pourit.std` must be positive, got {std:?}")));
    }
    let stride: usize = get("pourit.output_stride")?.trim().parse().map_err(|_| meta_err(path, "metadata `pourit.output_stride` is not an integer"))?;
    if stride == 0 || w % stride != 0 || h % stride != 0 {
        return Err(meta_err(path, format!("input {w}x{h} is not a multiple of the output stride {stride}")));
    }
    let num = |k: &str, default: f64| -> Result<f64, ModelError> {
        match props.get(k) {
            None => Ok(default),
            Some(v) => v.trim().parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| meta_err(path, format!("metadata `{k}` is not a number: {v:?}"))),
        }
    };
    let preprocessing = match get("pourit.preprocessing")?.trim() {
        "letterbox" => Preprocessing::Letterbox,
        "roi" => {
            let d = RoiParams::default();
            let positive = |k: &str, default: f64| -> Result<f64, ModelError> {
                let v = num(k, default)?;
                if v > 0.0 {
                    Ok(v)
                } else {
                    Err(meta_err(path, format!("metadata `{k}` must be > 0, got {v}")))
                }
            };
            Preprocessing::Roi(RoiParams {
                half_extent_m: positive("pourit.roi_half_extent_m", d.half_extent_m)?,
                // DeepIM enlarges the box: a factor below 1 would crop into the stream.
                lambda: num("pourit.roi_lambda", d.lambda).and_then(|v| if v >= 1.0 { Ok(v) } else { Err(meta_err(path, format!("metadata `pourit.roi_lambda` must be >= 1, got {v}"))) })?,
                forward_m: num("pourit.roi_forward_m", d.forward_m)?,
                drop_m: num("pourit.roi_drop_m", d.drop_m)?,
            })
        }
        other => return Err(meta_err(path, format!("metadata `pourit.preprocessing` must be \"letterbox\" or \"roi\", got {other:?}"))),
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
            return Err(meta_err(path, "no such file"));
        }
        init_runtime(opts.onnxruntime_lib.as_deref())?;
        let err = |what: &str, e: &dyn std::fmt::Display| meta_err(path, format!("{what}: {e}"));
        let env = environment().ok_or_else(|| ModelError::Runtime("not initialised".into()))?;
        let mut builder = Session::builder(env).map_err(|e| err("session builder", &e))?;
        builder = builder.with_intra_threads(opts.intra_threads.max(1)).map_err(|e| err("intra-op threads", &e))?;
        builder = builder.with_inter_threads(1).map_err(|e| err("inter-op threads", &e))?;
        builder = builder.with_intra_op_spinning(opts.spin_wait).map_err(|e| err("intra-op spinning", &e))?;
        // All graph optimisations, as onnxruntime's Python default (constant folding of the int8
        // weight dequantisation, operator fusion).
        builder = builder
            .with_optimization_level(ort::session::builder::GraphOptimizationLevel::All)
            .map_err(|e| err("optimisation level", &e))?;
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
        let session = builder.commit_from_file(path).map_err(|e| err("cannot load", &e))?;
        let props = {
            let md = session.metadata().map_err(|e| err("metadata", &e))?;
            let keys = md.custom_keys().map_err(|e| err("metadata keys", &e))?;
            keys.into_iter().filter_map(|k| md.custom(&k).map(|v| (k, v))).collect::<BTreeMap<_, _>>()
        };
        let spec = parse_spec(path, &props)?;
        check_io(path, &session, &spec)?;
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
            .map_err(|e| ModelError::Inference { path: self.path.clone(), reason: e.to_string() })
    }

    /// Runs the network on one CHW input: raw CAM and logit (flip TTA applied when enabled).
    pub fn run(&mut self, chw: &[f32]) -> Result<(Cam, f32), ModelError> {
        let (w, h) = (self.spec.input_width, self.spec.input_height);
        let path = self.path.clone();
        let ierr = |e: &dyn std::fmt::Display| ModelError::Inference { path: path.clone(), reason: e.to_string() };
        let plane = w * h;
        if chw.len() != 3 * plane {
            return Err(ierr(&format!("input has {} values, the model needs 3x{h}x{w}", chw.len())));
        }
        let batch = if self.flip_tta { 2 } else { 1 };
        let mut data = Vec::with_capacity(batch * 3 * plane);
        data.extend_from_slice(chw);
        if self.flip_tta {
            for row in chw.chunks_exact(w) {
                data.extend(row.iter().rev());
            }
        }
        let input = ndarray::Array4::from_shape_vec((batch, 3, h, w), data).map_err(|e| ierr(&e))?;
        let outputs = self.session.run(ort::inputs!["image" => TensorRef::from_array_view(&input).map_err(|e| ierr(&e))?]).map_err(|e| ierr(&e))?;
        let cam = outputs["cam"].try_extract_array::<f32>().map_err(|e| ierr(&e))?;
        let logit = outputs["logit"].try_extract_array::<f32>().map_err(|e| ierr(&e))?;
        let shape = cam.shape().to_vec();
        let (ch, cw) = (h / self.spec.output_stride, w / self.spec.output_stride);
        if shape != [batch, 1, ch, cw] {
            return Err(ierr(&format!("output `cam` has shape {shape:?}, expected [{batch}, 1, {ch}, {cw}]")));
        }
        let cam = cam.as_standard_layout();
        let flat = cam.as_slice().ok_or_else(|| ierr(&"non-contiguous CAM"))?;
        let mut values = flat[..ch * cw].to_vec();
        if self.flip_tta {
            let flipped = &flat[ch * cw..2 * ch * cw];
            for (y, row) in values.chunks_exact_mut(cw).enumerate() {
                for (x, v) in row.iter_mut().enumerate() {
                    *v = v.max(flipped[y * cw + (cw - 1 - x)]);
                }
            }
        }
        let logit = *logit.iter().next().ok_or_else(|| ierr(&"output `logit` is empty"))?;
        let cam = Cam::new(cw, ch, values).map_err(|e| ierr(&e))?;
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

fn check_io(path: &Path, session: &Session, spec: &ModelSpec) -> Result<(), ModelError> {
    let inputs = session.inputs();
    let image = inputs.iter().find(|o| o.name() == "image").ok_or_else(|| {
        meta_err(path, format!("has no input named `image` (inputs: {:?})", inputs.iter().map(|o| o.name().to_string()).collect::<Vec<_>>()))
    })?;
    if inputs.len() != 1 {
        return Err(meta_err(path, format!("expected exactly one input `image`, got {}", inputs.len())));
    }
    let shape: Vec<i64> = image.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
    let want = [3, spec.input_height as i64, spec.input_width as i64];
    if image.dtype().tensor_type() != Some(ort::value::TensorElementType::Float32) || shape.len() != 4 || shape[1..] != want {
        return Err(meta_err(path, format!("input `image` must be float32 [B, 3, {}, {}] (from metadata pourit.input_size), got {:?} {shape:?}", spec.input_height, spec.input_width, image.dtype().tensor_type())));
    }
    for name in ["cam", "logit"] {
        let o = session.outputs().iter().find(|o| o.name() == name).ok_or_else(|| {
            meta_err(path, format!("has no output named `{name}` (outputs: {:?})", session.outputs().iter().map(|o| o.name().to_string()).collect::<Vec<_>>()))
        })?;
        if o.dtype().tensor_type() != Some(ort::value::TensorElementType::Float32) {
            return Err(meta_err(path, format!("output `{name}` must be float32")));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_model_section_is_validated_here() {
        let ok = options_from_section(&ModelConfig::default()).unwrap();
        assert_eq!((ok.intra_threads, ok.provider, ok.flip_tta), (2, Provider::Cpu, false));
        let cuda = options_from_section(&ModelConfig { execution_provider: "cuda".into(), ..ModelConfig::default() }).unwrap();
        assert_eq!(cuda.provider, Provider::Cuda);
        let e = options_from_section(&ModelConfig { execution_provider: "tpu".into(), ..ModelConfig::default() }).unwrap_err();
        assert_eq!(e.key, "model.execution_provider");
        assert!(e.to_string().contains("\"tpu\""), "{e}");
        assert_eq!(options_from_section(&ModelConfig { intra_threads: 0, ..ModelConfig::default() }).unwrap_err().key, "model.intra_threads");
        assert_eq!(options_from_section(&ModelConfig { intra_threads: 100_000, ..ModelConfig::default() }).unwrap_err().key, "model.intra_threads");
        assert!(options_from_section(&ModelConfig { intra_threads: MAX_INTRA_THREADS, ..ModelConfig::default() }).is_ok());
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
}
