//! pourit-core: the pure PourIt! pipeline, from a model's Class Activation Map to a pour-correction
//! command. One module per stage, named for what flows:
//!
//! `camera`/`frames` (geometry) -> `cam` (model output on image pixels) -> `mask` -> `skeleton`
//! -> `stream` (2D polyline) -> `lift` (3D) -> `feedback` -> `track` (across frames) -> `control`;
//! `config` is robot.toml and `pipeline` ties the stages together. Nothing here touches files, the network, a clock or threads.

pub mod cam;
pub mod camera;
pub mod config;
mod config_check;
pub mod control;
pub mod error;
pub mod feedback;
pub mod frames;
pub mod lift;
pub mod mask;
pub mod onset;
pub mod overlay;
pub mod pipeline;
pub mod preprocess;
pub mod skeleton;
pub mod stream;
pub mod sync;
pub mod track;

pub use error::{Error, Result};
/// Re-exported so adapters use the same linear-algebra types as the core.
pub use nalgebra;
