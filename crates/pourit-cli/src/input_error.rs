//! [`InputError`]: what was wrong with the user's input (a missing or malformed file, a bad flag
//! value, a session with nothing to replay). `main` exits with code 2 for it. Each variant
//! carries the file or flag involved and the typed cause; the message names them and includes
//! the cause's text.

use std::path::PathBuf;

use pourit_runtime::processor::FrameSkip;
use pourit_session::topics::Topic;

/// What could not be done with an image file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageStep {
    /// Reading its header (size, format).
    Header,
    /// Decoding a mask picture.
    Mask,
    /// Decoding the picture.
    Picture,
}

impl std::fmt::Display for ImageStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ImageStep::Header => "cannot decode image header",
            ImageStep::Mask => "cannot decode mask image",
            ImageStep::Picture => "cannot decode image",
        })
    }
}

/// An error caused by the user's input: exit code 2.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// A file or folder cannot be read.
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A folder cannot be listed.
    #[error("{}: cannot list: {source}", path.display())]
    List {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A recording's `pourit.loop` metadata is malformed.
    #[error("{}: {source}", path.display())]
    LoopMetadata {
        path: PathBuf,
        #[source]
        source: pourit_runtime::session_feed::LoopMetadataError,
    },
    /// An image file cannot be decoded.
    #[error("{}: {step}: {source}", path.display())]
    Image {
        path: PathBuf,
        step: ImageStep,
        #[source]
        source: image::ImageError,
    },
    /// An image in a format pourit does not read.
    #[error("{}: {format:?} image; pourit reads PNG and JPEG", path.display())]
    ImageFormat { path: PathBuf, format: image::ImageFormat },
    /// An image larger than `limits.max_image_pixels`.
    #[error("{}: {width}x{height} is above limits.max_image_pixels = {max_pixels}", path.display())]
    ImageTooLarge { path: PathBuf, width: u32, height: u32, max_pixels: u64 },
    /// An image whose size is not the camera's.
    #[error("{}: image is {width}x{height} but the camera is {camera_width}x{camera_height}", path.display())]
    ImageSize { path: PathBuf, width: u32, height: u32, camera_width: u32, camera_height: u32 },
    /// A file whose content is wrong (a mask, a camera matrix, a transform).
    #[error("{}: {source}", path.display())]
    Content {
        path: PathBuf,
        #[source]
        source: pourit_core::Error,
    },
    /// robot.toml is invalid.
    #[error("{}: {source}", path.display())]
    Config {
        path: PathBuf,
        #[source]
        source: pourit_shell::config::ConfigError,
    },
    /// The robot.toml recorded in a session is invalid.
    #[error("{}: the config recorded in the session (metadata pourit.config) is invalid: {source}", session.display())]
    RecordedConfig {
        session: PathBuf,
        #[source]
        source: pourit_shell::config::ConfigError,
    },
    /// The configuration's calibration is unusable.
    #[error("config calibration: {source}")]
    ConfigCalibration {
        #[source]
        source: pourit_core::Error,
    },
    /// The Zenoh configuration robot.toml describes is refused.
    #[error("{}: [zenoh]: {source}", path.display())]
    Zenoh {
        path: PathBuf,
        #[source]
        source: pourit_transport::TransportError,
    },
    /// The model (or its runtime library) cannot be loaded.
    #[error(transparent)]
    Model(#[from] pourit_shell::model_source::LoadError),
    /// `[viewer]` or `--viewer` is refused.
    #[error(transparent)]
    ViewerConfig(#[from] pourit_viewer::KeyError),
    /// The live view cannot start.
    #[error(transparent)]
    Viewer(#[from] pourit_viewer::ViewerError),
    /// A flag's value is out of range.
    #[error("{flag} must be {expected}, got {got}")]
    FlagValue { flag: &'static str, expected: &'static str, got: f64 },
    /// A required flag is missing (`flags` names the alternatives).
    #[error("{flags} is required")]
    MissingFlag { flags: &'static str },
    /// A pose given by a flag is refused (`kind`: the input issue's name).
    #[error("{flag}: {kind}")]
    PoseFlag { flag: &'static str, kind: &'static str },
    /// A frame's pose is refused.
    #[error("{frame}: pose {kind}")]
    FramePose { frame: String, kind: &'static str },
    /// A frame could not be processed.
    #[error("{frame}: {source}")]
    Frame {
        frame: String,
        #[source]
        source: FrameSkip,
    },
    /// A folder holds no frames.
    #[error("{}: no frames (<stem>_rgb.png with _camK/_Tobj2cam/_Tcam2base.txt)", path.display())]
    NoFrames { path: PathBuf },
    /// A session file cannot be read or written as a session.
    #[error(transparent)]
    Session(#[from] pourit_session::SessionError),
    /// A file that is not a readable MCAP session.
    #[error("{}: not a readable MCAP session: {reason}", path.display())]
    NotASession { path: PathBuf, reason: String },
    /// A session with no messages to replay.
    #[error("{}: nothing to replay: {reason}", path.display())]
    NothingToReplay { path: PathBuf, reason: String },
    /// A replay that processed no frame (`reason`: the most frequent skip, or no images).
    #[error("{}: no frame could be processed ({reason})", path.display())]
    NoFrameProcessed { path: PathBuf, reason: String },
    /// A session that fails its CRC checks, with `--strict` (`problems`: one per line).
    #[error("{}: corrupt (--strict): {problems}", path.display())]
    Corrupt { path: PathBuf, problems: String },
    /// A session with no inputs to publish.
    #[error("{}: no input messages to publish", path.display())]
    NoInputs { path: PathBuf },
    /// A message whose stamp cannot be rewritten for publishing.
    #[error("{}: {topic} at {log_time} ns: {reason}", path.display())]
    Restamp { path: PathBuf, topic: Topic, log_time: u64, reason: String },
}

impl InputError {
    /// Into an [`anyhow::Error`] (for `?` in functions returning [`anyhow::Result`]).
    pub fn into_anyhow(self) -> anyhow::Error {
        anyhow::Error::new(self)
    }
}

/// The message of an error and its causes, each cause added only when the text so far does not
/// already include it (pourit's errors include their cause's text in their own message).
pub fn report(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let part = cause.to_string();
        if text.is_empty() {
            text = part;
        } else if !text.contains(&part) {
            text.push_str(": ");
            text.push_str(&part);
        }
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_file_and_include_the_cause_once() {
        let e = InputError::Read { path: "/x/robot.toml".into(), source: std::io::Error::from(std::io::ErrorKind::NotFound) };
        assert_eq!(report(&e.into_anyhow()), "/x/robot.toml: cannot read: entity not found");
        let e = anyhow::Error::new(InputError::NothingToReplay { path: "garbage.mcap".into(), reason: "it holds no messages".into() }).context("replaying");
        assert_eq!(report(&e), "replaying: garbage.mcap: nothing to replay: it holds no messages");
        let e = InputError::FlagValue { flag: "--rate", expected: "a finite number >= 0", got: -1.0 };
        assert_eq!(e.to_string(), "--rate must be a finite number >= 0, got -1");
        let e = InputError::ImageTooLarge { path: "m.png".into(), width: 5000, height: 5000, max_pixels: 16_777_216 };
        assert_eq!(e.to_string(), "m.png: 5000x5000 is above limits.max_image_pixels = 16777216");
        assert!(matches!(InputError::MissingFlag { flags: "--object-pose" }, InputError::MissingFlag { flags } if flags == "--object-pose"));
    }
}
