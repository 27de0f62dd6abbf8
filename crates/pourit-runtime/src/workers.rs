//! The frame loop's workers: threads that perceive admitted frames (each worker with a perceiver
//! of its own: a model copy, or none with oracle masks) and render the pictures of finished ones
//! (mask and CAM pictures, the overlay). Work goes to whichever worker is free; each result comes
//! back on the loop's channel tagged with its number, so the loop can put it back in order.

use std::sync::mpsc::{sync_channel, Receiver, Sender, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use pourit_core::pipeline::Stopwatch;
use pourit_session::outputs::{self, OutputOptions};
use pourit_session::writer::OutMessage;
use pourit_session::SessionError;

use crate::processor::{perceive, Admitted, FrameSkip, Perceived, Perceiver, Processed};

/// Which pictures a sink wants rendered for each processed frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PictureRequest {
    /// The mask (PNG) and CAM heat map (JPEG) messages.
    pub pictures: bool,
    /// The overlay drawn on the camera image, as a PNG file's bytes.
    pub overlay: bool,
}

/// A finished frame's rendered pictures.
#[derive(Debug, Clone, Default)]
pub struct Rendered {
    /// Mask and CAM picture messages (empty unless asked for).
    pub pictures: Vec<OutMessage>,
    /// The overlay PNG (`None` unless asked for).
    pub overlay_png: Option<Vec<u8>>,
}

/// Work for a worker.
pub(crate) enum Work {
    Perceive { frame: u64, admitted: Box<Admitted> },
    Render { out: u64, processed: Box<Processed>, request: PictureRequest },
}

/// A worker's result.
pub enum Done {
    Perceived { frame: u64, result: Box<Result<Perceived, FrameSkip>> },
    Rendered { out: u64, processed: Box<Processed>, rendered: Box<Result<Rendered, SessionError>> },
}

/// Renders what `request` asks for (pure in the frame).
pub fn render(p: &Processed, request: PictureRequest) -> Result<Rendered, SessionError> {
    let pictures = if request.pictures { outputs::image_messages(&p.output, &OutputOptions::default())? } else { Vec::new() };
    let overlay_png = if request.overlay {
        let picture = pourit_core::overlay::draw(&p.rgb, &p.output, &p.calibration);
        Some(outputs::png_file(&picture)?)
    } else {
        None
    };
    Ok(Rendered { pictures, overlay_png })
}

/// The worker threads.
pub(crate) struct Workers {
    work: Option<SyncSender<Work>>,
    threads: Vec<JoinHandle<()>>,
}

impl Workers {
    /// One thread per perceiver (`None`: a worker without a model, for oracle masks); results go
    /// to `done` as whatever message the loop's channel carries (`M: From<Done>`).
    pub(crate) fn start<M: From<Done> + Send + 'static>(perceivers: Vec<Option<Box<dyn Perceiver>>>, stopwatch: Arc<dyn Stopwatch + Send + Sync>, done: Sender<M>) -> std::io::Result<Self> {
        let (work_tx, work_rx) = sync_channel::<Work>(perceivers.len().max(1) * 2);
        let work_rx = Arc::new(Mutex::new(work_rx));
        let mut threads = Vec::new();
        for (i, perceiver) in perceivers.into_iter().enumerate() {
            let (work_rx, done, stopwatch) = (work_rx.clone(), done.clone(), stopwatch.clone());
            let t = std::thread::Builder::new().name(format!("pourit-worker-{i}")).spawn(move || work_loop(perceiver, &work_rx, &*stopwatch, &done))?;
            threads.push(t);
        }
        Ok(Self { work: Some(work_tx), threads })
    }

    /// Hands work to the next free worker (waits while all are busy and the queue is full);
    /// `false` when every worker is gone.
    pub(crate) fn send(&self, w: Work) -> bool {
        self.work.as_ref().is_some_and(|tx| tx.send(w).is_ok())
    }

    pub(crate) fn len(&self) -> usize {
        self.threads.len()
    }

    /// Stops and joins the workers; `false` if one panicked.
    pub(crate) fn stop(&mut self) -> bool {
        self.work = None;
        let mut ok = true;
        for t in self.threads.drain(..) {
            ok &= t.join().is_ok();
        }
        ok
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        self.stop();
    }
}

fn work_loop<M: From<Done>>(mut perceiver: Option<Box<dyn Perceiver>>, work: &Mutex<Receiver<Work>>, stopwatch: &dyn Stopwatch, done: &Sender<M>) {
    loop {
        let next = match work.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return,
        };
        let Ok(job) = next else { return };
        let result = match job {
            Work::Perceive { frame, admitted } => {
                let p = perceiver.as_mut().map(|p| &mut **p as &mut dyn Perceiver);
                Done::Perceived { frame, result: Box::new(perceive(*admitted, p, stopwatch)) }
            }
            Work::Render { out, processed, request } => {
                let rendered = Box::new(render(&processed, request));
                Done::Rendered { out, processed, rendered }
            }
        };
        if done.send(M::from(result)).is_err() {
            return;
        }
    }
}
