//! A loaded model: its ONNX Runtime session, its checked spec, and one inference per frame.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use ort::value::TensorElementType;

use crate::error::{ContractError, InferenceError, LoadStep, ModelError, RunStep};
use crate::runtime::runtime;
use crate::section::{ModelOptions, Provider};
use crate::spec::{parse_spec, ModelSpec, Preprocessing};

use ort::session::Session;
use ort::value::TensorRef;
use pourit_core::cam::{Cam, CamGeometry, CamOutput};
use pourit_core::pipeline::Stopwatch;
use pourit_core::frames::Calibration;
use pourit_core::preprocess::{letterbox_box, network_input, roi_box, CropBox, RgbView};


/// One inference's outputs and timings.
#[derive(Debug, Clone)]
pub struct Inference {
    pub output: CamOutput,
    pub preprocess_ns: u64,
    pub inference_ns: u64,
}

/// The loaded CAM model.
pub struct CamModel {
    path: PathBuf,
    session: Session,
    spec: ModelSpec,
    flip_tta: bool,
    provider: Provider,
}

impl std::fmt::Debug for CamModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CamModel").field("path", &self.path).field("spec", &self.spec).field("flip_tta", &self.flip_tta).finish()
    }
}

impl CamModel {
    /// Loads and validates a model. The runtime library is loaded first if needed.
    pub fn load(path: &Path, opts: &ModelOptions) -> Result<Self, ModelError> {
        if !path.is_file() {
            return Err(ModelError::NoSuchFile { path: path.to_path_buf() });
        }
        let (_, env) = runtime(opts.onnxruntime_lib.as_deref())?;
        let mut builder = Session::builder(env).map_err(load_error(path, LoadStep::SessionBuilder))?;
        builder = builder.with_intra_threads(opts.intra_threads.max(1)).map_err(load_error(path, LoadStep::IntraThreads))?;
        builder = builder.with_inter_threads(1).map_err(load_error(path, LoadStep::InterThreads))?;
        builder = builder.with_intra_op_spinning(opts.spin_wait).map_err(load_error(path, LoadStep::IntraOpSpinning))?;
        // All graph optimisations, as onnxruntime's Python default (constant folding of the int8
        // weight dequantisation, operator fusion).
        builder = builder
            .with_optimization_level(ort::session::builder::GraphOptimizationLevel::All)
            .map_err(load_error(path, LoadStep::OptimizationLevel))?;
        let mut provider = Provider::Cpu;
        if opts.provider == Provider::Cuda {
            use ort::ep::ExecutionProvider;
            match ort::ep::CUDA::is_available() {
                Ok(true) => match builder.with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()]) {
                    Ok(b) => {
                        builder = b;
                        provider = Provider::Cuda;
                    }
                    Err(e) => {
                        tracing::warn!("CUDA execution provider failed to register ({e}); falling back to CPU");
                        builder = e.recover();
                    }
                },
                _ => tracing::warn!("CUDA execution provider is not available in this ONNX Runtime build; falling back to CPU"),
            }
        }
        let session = builder.commit_from_file(path).map_err(load_error(path, LoadStep::Commit))?;
        let props = {
            let md = session.metadata().map_err(load_error(path, LoadStep::Metadata))?;
            let keys = md.custom_keys().map_err(load_error(path, LoadStep::MetadataKeys))?;
            keys.into_iter().filter_map(|k| md.custom(&k).map(|v| (k, v))).collect::<BTreeMap<_, _>>()
        };
        let spec = parse_spec(path, &props)?;
        check_io(&session, &spec).map_err(|source| ModelError::Contract { path: path.to_path_buf(), source })?;
        Ok(Self { path: path.to_path_buf(), session, spec, flip_tta: opts.flip_tta, provider })
    }

    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The provider actually in use (CUDA requests fall back to CPU when unavailable).
    pub fn provider(&self) -> Provider {
        self.provider
    }

    /// The crop of the image the network sees: the ROI from the source pose when the model wants
    /// it and the pose allows it, else the letterbox.
    pub fn crop_for(&self, calibration: &Calibration, camera_from_source: Option<&pourit_core::nalgebra::Isometry3<f64>>) -> CropBox {
        let (w, h) = (self.spec.input_width, self.spec.input_height);
        let k = &calibration.intrinsics;
        match (self.spec.preprocessing, camera_from_source) {
            (Preprocessing::Roi(p), Some(pose)) => roi_box(k, pose, &calibration.up_in_camera(), w, h, &p).unwrap_or_else(|| letterbox_box(k.width, k.height, w, h)),
            _ => letterbox_box(k.width, k.height, w, h),
        }
    }

    /// The normalised CHW input tensor for `crop`.
    pub fn input_tensor(&self, rgb: &RgbView<'_>, crop: &CropBox) -> Result<Vec<f32>, ModelError> {
        network_input(rgb, crop, self.spec.input_width, self.spec.input_height, &self.spec.mean, &self.spec.std)
            .map_err(|e| self.inference_error(InferenceError::Preprocess(e)))
    }

    fn inference_error(&self, source: InferenceError) -> ModelError {
        ModelError::Inference { path: self.path.clone(), source }
    }

    /// Runs the network on one CHW input: raw CAM and logit (flip TTA applied when enabled).
    pub fn run(&mut self, chw: &[f32]) -> Result<(Cam, f32), ModelError> {
        let (w, h) = (self.spec.input_width, self.spec.input_height);
        let (path, session, flip_tta) = (&self.path, &mut self.session, self.flip_tta);
        let ierr = |source: InferenceError| ModelError::Inference { path: path.clone(), source };
        let cerr = |source: ContractError| ModelError::Contract { path: path.clone(), source };
        let ort_err = |step: RunStep| move |source: ort::Error| ierr(InferenceError::Ort { step, source });
        let plane = w * h;
        if chw.len() != 3 * plane {
            return Err(ierr(InferenceError::InputLength { len: chw.len(), width: w, height: h }));
        }
        let batch = if flip_tta { 2 } else { 1 };
        let mut data = Vec::with_capacity(batch * 3 * plane);
        data.extend_from_slice(chw);
        if flip_tta {
            for row in chw.chunks_exact(w) {
                data.extend(row.iter().rev());
            }
        }
        let input = ndarray::Array4::from_shape_vec((batch, 3, h, w), data).map_err(|e| ierr(e.into()))?;
        let tensor = TensorRef::from_array_view(&input).map_err(ort_err(RunStep::InputTensor))?;
        let outputs = session.run(ort::inputs!["image" => tensor]).map_err(ort_err(RunStep::Run))?;
        let output = |name: &'static str| outputs.get(name).ok_or_else(|| cerr(ContractError::NoOutput { name, outputs: outputs.keys().map(|k| k.to_string()).collect() }));
        let cam = output("cam")?.try_extract_array::<f32>().map_err(ort_err(RunStep::ExtractCam))?;
        let logit = output("logit")?.try_extract_array::<f32>().map_err(ort_err(RunStep::ExtractLogit))?;
        let shape = cam.shape().to_vec();
        let (ch, cw) = (h / self.spec.output_stride, w / self.spec.output_stride);
        let expected = [batch, 1, ch, cw];
        if shape != expected {
            return Err(cerr(ContractError::CamShape { shape, expected }));
        }
        let cam = cam.as_standard_layout();
        let flat = cam.as_slice().ok_or_else(|| ierr(InferenceError::NonContiguousCam))?;
        let mut values = flat[..ch * cw].to_vec();
        if flip_tta {
            let flipped = &flat[ch * cw..2 * ch * cw];
            for (y, row) in values.chunks_exact_mut(cw).enumerate() {
                for (x, v) in row.iter_mut().enumerate() {
                    *v = v.max(flipped[y * cw + (cw - 1 - x)]);
                }
            }
        }
        let logit = *logit.iter().next().ok_or_else(|| cerr(ContractError::EmptyLogit))?;
        let cam = Cam::new(cw, ch, values).map_err(|e| ierr(InferenceError::Cam(e)))?;
        Ok((cam, logit))
    }

    /// Image + calibration + source pose -> the CAM output for the pipeline, with timings from
    /// the caller's monotonic clock.
    pub fn infer(
        &mut self,
        rgb: &RgbView<'_>,
        calibration: &Calibration,
        camera_from_source: Option<&pourit_core::nalgebra::Isometry3<f64>>,
        clock: &dyn Stopwatch,
    ) -> Result<Inference, ModelError> {
        let t0 = clock.now_ns();
        let crop = self.crop_for(calibration, camera_from_source);
        let chw = self.input_tensor(rgb, &crop)?;
        let t1 = clock.now_ns();
        let (cam, logit) = self.run(&chw)?;
        let t2 = clock.now_ns();
        let geometry = CamGeometry { input_width: self.spec.input_width, input_height: self.spec.input_height, crop };
        Ok(Inference { output: CamOutput { cam, logit, geometry }, preprocess_ns: t1 - t0, inference_ns: t2 - t1 })
    }
}

/// Wraps an ONNX Runtime error of one loading step (`ort::Error` or the session builder's).
pub(crate) fn load_error<E: Into<ort::Error>>(path: &Path, step: LoadStep) -> impl FnOnce(E) -> ModelError + '_ {
    move |e| ModelError::Load { path: path.to_path_buf(), step, source: e.into() }
}

pub(crate) fn check_io(session: &Session, spec: &ModelSpec) -> Result<(), ContractError> {
    let inputs = session.inputs();
    let image = inputs
        .iter()
        .find(|o| o.name() == "image")
        .ok_or_else(|| ContractError::NoImageInput { inputs: inputs.iter().map(|o| o.name().to_string()).collect() })?;
    if inputs.len() != 1 {
        return Err(ContractError::InputCount { count: inputs.len() });
    }
    let shape: Vec<i64> = image.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
    let element_type = image.dtype().tensor_type();
    let want = [3, spec.input_height as i64, spec.input_width as i64];
    if element_type != Some(TensorElementType::Float32) || shape.len() != 4 || shape[1..] != want {
        return Err(ContractError::BadImageInput { width: spec.input_width, height: spec.input_height, element_type, shape });
    }
    for name in ["cam", "logit"] {
        let o = session.outputs().iter().find(|o| o.name() == name).ok_or_else(|| ContractError::NoOutput {
            name,
            outputs: session.outputs().iter().map(|o| o.name().to_string()).collect(),
        })?;
        let element_type = o.dtype().tensor_type();
        if element_type != Some(TensorElementType::Float32) {
            return Err(ContractError::OutputNotFloat32 { name, element_type });
        }
    }
    Ok(())
}
