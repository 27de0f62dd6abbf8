//! pourit-shell: the glue the shells (`pourit-daemon`, `pourit-cli`) share, kept out of the
//! runtime so that the frame path knows neither Zenoh nor the viewer.
//!
//! * [`config`]: the whole robot.toml: core's sections plus each adapter's and the runtime's,
//!   every section typed and checked by its owner at load; Zenoh session options with a shell's
//!   overrides.
//! * [`model_source`]: which model and ONNX Runtime library to load, from flags ([`model_source::ModelArgs`])
//!   and `[model]`.
//! * [`channels`]: the one table joining each channel's Zenoh key to its session topic and schema.
//! * [`viewer`]: starting the live view from `[viewer]` and a `--viewer` flag.

pub mod channels;
pub mod config;
pub mod model_source;
pub mod viewer;
