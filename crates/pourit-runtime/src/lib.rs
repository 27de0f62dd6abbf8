//! pourit-runtime: the frame path every shell runs. `pourit-daemon`, `pourit-cli replay`,
//! `infer` and `bench` build a [`processor::FrameProcessor`] and feed it decoded inputs; what
//! comes out is typed ([`processor::Processed`] with its [`pourit_session::writer::OutMessage`]s),
//! and each shell routes it to its sink (an MCAP channel, a Zenoh publisher, a JSON line).
//!
//! Follow one frame: the shell decodes a message with `pourit_session::inputs::decode` (the
//! daemon from a Zenoh sample through `pourit_shell::channels`, replay from an MCAP record), hands poses to
//! [`processor::FrameProcessor::handle`] and the image to
//! [`processor::FrameProcessor::process_image`]: decode the picture, pair poses by capture time
//! (`pourit_core::sync`), infer the CAM (`pourit_model`), run `pourit_core::pipeline`, encode
//! the outputs (`pourit_session::outputs`). The shell then publishes or writes them.
//!
//! * [`processor`]: the frame processor and the [`processor::Perceiver`] seam (model or test double).
//! * [`watchdog`]: the live HOLD schedule over core's feedback-timeout rule, clock injected.
//! * [`clock`]: the monotonic clock the shells inject.
//! * [`stats`]: run statistics and the one percentile.
//! * [`config`]: the runtime's robot.toml sections, `[frame_loop]` and `[watchdog]`.
//!
//! The shell glue (robot.toml assembly, model resolution, the channel table, viewer start-up)
//! is pourit-shell's.

pub mod clock;
pub mod config;
pub mod frame_loop;
pub mod pixels;
pub mod processor;
pub mod session_feed;
pub mod stats;
pub mod watchdog;
pub mod workers;
