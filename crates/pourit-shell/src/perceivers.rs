//! What perceives a frame loop's frames: oracle masks, or one model per job. The one place a shell
//! (the daemon, `pourit-cli replay`) turns its flags into perceivers, a frame processor and the
//! model's description for the status document and the recording.

use std::collections::BTreeMap;

use pourit_core::frames::Calibration;
use pourit_core::config::ValidParams;
use pourit_model::CamModel;
use pourit_runtime::processor::{FrameProcessor, Perceiver};
use pourit_session::outputs::OutputOptions;

/// The perceivers of a frame loop's jobs, with what describes them.
pub struct Perceivers {
    /// One per job: `None` each with oracle masks (the frame's `camera/mask` is its mask).
    pub perceivers: Vec<Option<Box<dyn Perceiver>>>,
    /// The model's metadata plus `file` (its file name), or `perception = oracle_mask`: what a
    /// recording's `pourit.model` metadata holds.
    pub model_meta: BTreeMap<String, String>,
    /// The status document's `model` entry: path, backbone, input size and the metadata above.
    pub model_json: serde_json::Value,
    oracle: bool,
}

impl Perceivers {
    /// Oracle masks for `jobs` jobs: no model.
    pub fn oracle_masks(jobs: usize) -> Self {
        Self {
            perceivers: (0..jobs.max(1)).map(|_| None).collect(),
            model_meta: [("perception".to_string(), "oracle_mask".to_string())].into(),
            model_json: serde_json::json!({ "perception": "oracle_mask" }),
            oracle: true,
        }
    }

    /// One model per job, each from `load` (a model's session is not shared between workers).
    pub fn models<E>(jobs: usize, mut load: impl FnMut() -> Result<CamModel, E>) -> Result<Self, E> {
        let first = load()?;
        let mut model_meta: BTreeMap<String, String> = first.spec().metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        model_meta.insert("file".into(), first.path().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        let model_json = serde_json::json!({
            "path": first.path().display().to_string(),
            "backbone": first.spec().backbone,
            "input": [first.spec().input_width, first.spec().input_height],
            "metadata": model_meta,
        });
        let mut perceivers: Vec<Option<Box<dyn Perceiver>>> = vec![Some(Box::new(first))];
        for _ in 1..jobs {
            perceivers.push(Some(Box::new(load()?)));
        }
        Ok(Self { perceivers, model_meta, model_json, oracle: false })
    }

    /// The frame processor these perceivers feed (live outputs; oracle masks taken from the
    /// frame when there is no model).
    pub fn processor(&self, params: ValidParams, fallback: Option<Calibration>) -> FrameProcessor {
        let p = FrameProcessor::new(params, fallback, OutputOptions::live());
        if self.oracle {
            p.with_oracle_masks()
        } else {
            p
        }
    }
}
