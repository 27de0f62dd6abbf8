//! Typed errors of the pure pipeline. Every variant names what was wrong so that the
//! binaries can report it without guessing.

use thiserror::Error;

/// Errors of pourit-core.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// Camera intrinsics are unusable (zero/negative focal length, non-finite values, empty image).
    #[error("invalid intrinsics: {0}")]
    Intrinsics(IntrinsicsError),

    /// A rigid transform is not a proper rotation + translation.
    #[error("invalid transform {name}: {reason}")]
    Transform { name: String, reason: String },

    /// A CAM, mask or image buffer does not match its stated geometry.
    #[error("invalid {what}: {reason}")]
    Shape { what: &'static str, reason: String },

    /// The lifting plane cannot be built (for example the container axis is parallel to gravity).
    #[error("degenerate geometry: {0}")]
    Degenerate(String),

    /// A configuration value is out of range: the key error every section owner gives.
    #[error(transparent)]
    Key(#[from] pourit_config::KeyError),

    /// The configuration text could not be parsed (syntax, a type, an unknown key): toml's error,
    /// with its line, column and key.
    #[error("config: {0}")]
    ConfigParse(Box<toml::de::Error>),
}

/// What is wrong with camera intrinsics.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum IntrinsicsError {
    #[error("camera matrix has non-finite entries")]
    NonFiniteMatrix,
    #[error("camera matrix must have the form [[fx,0,cx],[0,fy,cy],[0,0,1]], got last rows {last_rows:?}")]
    NotPinhole { last_rows: [f64; 4] },
    #[error("skew {0} is not supported")]
    Skew(f64),
    #[error("{name} is not finite ({value})")]
    NonFinite { name: &'static str, value: f64 },
    #[error("focal lengths must be positive, got fx={fx} fy={fy}")]
    NonPositiveFocal { fx: f64, fy: f64 },
    #[error("image size must be non-zero, got {width}x{height}")]
    EmptyImage { width: u32, height: u32 },
    #[error("distortion model {0:?} is not one of plumb_bob, rational_polynomial, equidistant")]
    UnknownDistortionModel(String),
    #[error("distortion model {model} takes {expected} coefficients, got {got}")]
    DistortionCoefficients { model: String, expected: &'static str, got: usize },
}

/// Result alias of pourit-core.
pub type Result<T, E = Error> = std::result::Result<T, E>;
