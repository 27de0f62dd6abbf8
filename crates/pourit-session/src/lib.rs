//! pourit-session: the message format and session files. The only crate that knows MCAP and the
//! Foxglove schemas; it knows neither the model nor the network.
//!
//! * [`topics`]: the session format v1 (docs/session-format.md): the one table of topics, their
//!   schemas and frame ids.
//! * [`inputs`]: decoding and validating input messages from (topic, schema, bytes, stamp), for
//!   session records and live samples alike.
//! * [`outputs`]: encoding a processed frame's outputs (pictures, annotations, scene, feedback,
//!   command) as typed [`writer::OutMessage`]s.
//! * [`writer`] / [`reader`]: MCAP files with protobuf messages, time from the session only, and
//!   the `pourit` metadata records.
//! * [`integrity`]: the CRCs of a session file, verified while reading: corrupt chunks are
//!   reported and skipped.
//! * [`folder`]: frame folders (the renderer's sequences, the example frames) for `make-session`.
//! * [`proto`]: pourit's own `pourit.v1` messages.
//! * [`rosbag2`]: rosbag2 recordings in MCAP storage, as `ros2 bag record` writes them (the ROS 2
//!   messages themselves, `[ros2]` and their translation are pourit-ros2's).

pub mod folder;
pub mod inputs;
pub mod integrity;
pub mod outputs;
pub mod proto;
pub mod reader;
pub mod rosbag2;
pub mod topics;
pub mod writer;

/// The session format version written to the `pourit` metadata record (`session_format`).
pub const SESSION_FORMAT: u32 = 1;

/// pourit's version (the workspace version).
pub const POURIT_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Errors of the session adapter (files and MCAP records).
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// A file or folder could not be read, listed, created or written.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        path: std::path::PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// A file's content is not what the format needs (a folder session's matrix, a capture time).
    #[error("{}: {reason}", path.display())]
    File { path: std::path::PathBuf, reason: String },
    /// The MCAP library's error (a corrupt record, a failed write).
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("encoding {what}: {reason}")]
    Encode { what: &'static str, reason: String },
}

