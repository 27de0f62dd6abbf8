//! `pourit-cli make-session`: a session (format v1) from a folder of frames: the renderer's
//! sequences or the real example frames.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use pourit_session::folder::{make_session_with_progress, MakeOptions};
use pourit_session::SessionError;

use crate::files;
use crate::input_error::InputError;

#[derive(Debug, Args)]
pub struct MakeSessionArgs {
    /// Frame folder (`pourit-render --sequence` output, its `frames/`, or the example frames).
    #[arg(long)]
    pub frames: PathBuf,
    /// Session to write (MCAP).
    #[arg(long)]
    pub out: PathBuf,
    /// Frame rate for frames without a scene.json timestamp (Hz).
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    /// JPEG quality of the stored images.
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    /// Store PNG images instead of JPEG.
    #[arg(long, conflicts_with = "raw")]
    pub png: bool,
    /// Store uncompressed frames (`foxglove.RawImage`, rgb8), as a camera publishing raw frames
    /// would: no decoding per frame, about 0.7 MB per 480x480 frame.
    #[arg(long)]
    pub raw: bool,
    /// robot.toml to record in the session (replay uses it when given no --config).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(args: &MakeSessionArgs) -> Result<()> {
    let config_text = match &args.config {
        Some(p) => {
            files::read_config(p)?;
            Some(files::read_text(p)?)
        }
        None => None,
    };
    let opts = MakeOptions { rate_hz: args.rate, jpeg_quality: (!args.png).then_some(args.jpeg_quality), raw: args.raw, config_text };
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create folder", dir.display()))?;
    }
    let file = std::fs::File::create(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    // A progress bar on a terminal (frames, time left), nothing otherwise.
    let bar = std::io::IsTerminal::is_terminal(&std::io::stderr()).then(|| {
        let b = indicatif::ProgressBar::new(0);
        if let Ok(style) = indicatif::ProgressStyle::with_template("make-session {pos}/{len} frames {wide_bar} {eta} left") {
            b.set_style(style);
        }
        b
    });
    let made = make_session_with_progress(&args.frames, std::io::BufWriter::new(file), &opts, &mut |done, total| {
        if let Some(b) = &bar {
            b.set_length(total as u64);
            b.set_position(done as u64);
        }
    });
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let (_, report) = match made {
        Ok(r) => r,
        Err(e) => {
            // Leave no half-written session behind.
            let _ = std::fs::remove_file(&args.out);
            return Err(match e {
                SessionError::File { .. } | SessionError::Io { .. } => InputError::Session(e).into(),
                other => anyhow::Error::new(other).context(format!("writing {}", args.out.display())),
            });
        }
    };
    let size = std::fs::metadata(&args.out).map(|m| m.len()).unwrap_or(0);
    println!(
        "{}: {} frames over {:.2} s, {} target poses, {} ground-truth records, {:.2} MB",
        args.out.display(),
        report.frames,
        report.duration_s,
        report.target_poses,
        report.ground_truth,
        size as f64 / 1e6
    );
    Ok(())
}
