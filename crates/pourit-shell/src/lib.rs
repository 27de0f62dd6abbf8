//! pourit-shell: what a shell (`pourit-daemon`, `pourit-cli`) builds before its frame loop runs:
//! the whole robot.toml loaded and checked, the model and its perceivers, the channel table that
//! joins Zenoh keys to session topics, and the live view's options.
//!
//! * [`config`]: the whole robot.toml: core's sections plus each adapter's and the runtime's,
//!   every section typed and checked by its owner at load; Zenoh session options with a shell's
//!   overrides.
//! * [`model_source`]: which model and ONNX Runtime library to load, from flags ([`model_source::ModelArgs`])
//!   and `[model]`.
//! * [`perceivers`]: oracle masks or one model per job, the frame processor they feed and the
//!   model's description (the daemon's and replay's one way to build them).
//! * [`channels`]: the one table joining each channel's Zenoh key to its session topic and schema.
//! * [`viewer`]: starting the live view from `[viewer]` and a `--viewer` flag.

pub mod channels;
pub mod config;
pub mod model_source;
pub mod perceivers;
pub mod viewer;
