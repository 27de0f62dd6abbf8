//! pourit-session: the session adapter. The only crate that knows MCAP and the Foxglove schemas.
//!
//! * [`topics`]: the session format v1 (docs/session-format.md): topic names, schemas, frame ids.
//! * [`writer`] / [`reader`]: MCAP files with protobuf messages, time from the session only.
//! * [`inputs`]: decoding and validating input messages (images, calibration, transforms).
//! * [`processor`]: the per-frame processing shared by `pourit-cli replay` and the live daemon:
//!   decode -> pair poses -> infer -> pipeline -> output messages.
//! * [`folder`]: frame folders (the renderer's sequences, the example frames) for `make-session`.
//! * [`proto`]: pourit's own `pourit.v1` messages.

pub mod folder;
pub mod inputs;
pub mod outputs;
pub mod processor;
pub mod proto;
pub mod reader;
pub mod stats;
pub mod topics;
pub mod writer;

/// The session format version written to the `pourit` metadata record (`session_format`).
pub const SESSION_FORMAT: u32 = 1;

/// pourit's version (the workspace version).
pub const POURIT_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Errors of the session adapter (files and MCAP records).
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("{path}: {reason}")]
    File { path: String, reason: String },
    #[error("MCAP: {0}")]
    Mcap(String),
    #[error("encoding {what}: {reason}")]
    Encode { what: &'static str, reason: String },
}

impl From<mcap::McapError> for SessionError {
    fn from(e: mcap::McapError) -> Self {
        SessionError::Mcap(e.to_string())
    }
}
