//! `[model]`: which model file, which runtime, how many threads, which execution provider.

use std::path::PathBuf;

use serde::{Deserialize, Deserializer, Serialize};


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
