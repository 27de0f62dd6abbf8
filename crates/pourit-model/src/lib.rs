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
//!
//! Modules: `section` (`[model]` and the load options), `runtime` (the shared library, once per
//! process), `spec` (the metadata and its contract), `cam_model` (a loaded model and one
//! inference), `error` (every failure, typed).

mod cam_model;
mod error;
mod runtime;
mod section;
mod spec;
#[cfg(test)]
mod tests;

pub use cam_model::*;
pub use error::*;
pub use runtime::init_runtime;
pub use section::*;
pub use spec::{ModelSpec, Preprocessing, FORMAT_VERSION, MAX_INPUT_SIDE};

/// The element type of an ONNX tensor (in [`ContractError`]), re-exported from `ort`.
pub use ort::value::TensorElementType;

