//! The model's `pourit.*` metadata, checked against the ONNX contract this runtime understands.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{ContractError, ModelError};

use pourit_core::preprocess::RoiParams;
use serde::Serialize;


/// The ONNX contract version this runtime understands (`pourit.format_version`).
pub const FORMAT_VERSION: u32 = 1;

/// Most pixels along either side of the network input (`pourit.input_size`); keeps every buffer
/// size computed from it far from overflow.
pub const MAX_INPUT_SIDE: usize = 16384;

/// How the model wants its input cropped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "mode")]
pub enum Preprocessing {
    /// Centred letterbox of the whole image.
    Letterbox,
    /// DeepIM-style crop around the expected stream from the source container pose
    /// (falls back to the letterbox when the pose is missing or degenerate).
    Roi(RoiParams),
}

/// What the model's metadata says (validated).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelSpec {
    pub backbone: String,
    pub input_width: usize,
    pub input_height: usize,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub output_stride: usize,
    pub preprocessing: Preprocessing,
    pub default_sigma: Option<f64>,
    /// Every `pourit.*` property, verbatim (recorded in session metadata).
    pub metadata: BTreeMap<String, String>,
}

pub(crate) fn parse_spec(path: &Path, props: &BTreeMap<String, String>) -> Result<ModelSpec, ModelError> {
    parse_props(props).map_err(|source| ModelError::Contract { path: path.to_path_buf(), source })
}

pub(crate) fn parse_props(props: &BTreeMap<String, String>) -> Result<ModelSpec, ContractError> {
    use ContractError as C;
    let get = |key: &'static str| props.get(key).map(String::as_str).ok_or(C::MissingProperty { key });
    let version = get("pourit.format_version")?;
    let version: u32 = version.trim().parse().map_err(|_| C::FormatVersionNotInteger { value: version.to_string() })?;
    if version != FORMAT_VERSION {
        return Err(C::UnsupportedFormatVersion { found: version, supported: FORMAT_VERSION });
    }
    let size = get("pourit.input_size")?;
    let (w, h) = size
        .split_once(['x', 'X'])
        .and_then(|(a, b)| Some((a.trim().parse::<usize>().ok()?, b.trim().parse::<usize>().ok()?)))
        .filter(|(a, b)| *a > 0 && *b > 0)
        .ok_or_else(|| C::BadInputSize { value: size.to_string() })?;
    if w > MAX_INPUT_SIDE || h > MAX_INPUT_SIDE {
        return Err(C::InputSizeTooLarge { width: w, height: h, max: MAX_INPUT_SIDE });
    }
    let triple = |key: &'static str| -> Result<[f32; 3], ContractError> {
        let v: Vec<f64> = serde_json::from_str(get(key)?).map_err(|source| C::NotAJsonList { key, source })?;
        match v.as_slice() {
            [a, b, c] if [*a as f32, *b as f32, *c as f32].iter().all(|x| x.is_finite()) => Ok([*a as f32, *b as f32, *c as f32]),
            _ => Err(C::NotThreeFiniteNumbers { key, values: v }),
        }
    };
    let mean = triple("pourit.mean")?;
    let std = triple("pourit.std")?;
    if std.iter().any(|s| *s <= 0.0) {
        return Err(C::NonPositiveStd { std });
    }
    let stride = get("pourit.output_stride")?;
    let stride: usize = stride.trim().parse().map_err(|_| C::StrideNotInteger { value: stride.to_string() })?;
    if stride == 0 || w % stride != 0 || h % stride != 0 {
        return Err(C::StrideMismatch { width: w, height: h, stride });
    }
    let num = |key: &'static str, default: f64| -> Result<f64, ContractError> {
        match props.get(key) {
            None => Ok(default),
            Some(v) => v.trim().parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| C::NotANumber { key, value: v.clone() }),
        }
    };
    let preprocessing = match get("pourit.preprocessing")?.trim() {
        "letterbox" => Preprocessing::Letterbox,
        "roi" => {
            let d = RoiParams::default();
            let positive = |key: &'static str, default: f64| -> Result<f64, ContractError> {
                let value = num(key, default)?;
                if value > 0.0 {
                    Ok(value)
                } else {
                    Err(C::NotPositive { key, value })
                }
            };
            let half_extent_m = positive("pourit.roi_half_extent_m", d.half_extent_m)?;
            // DeepIM enlarges the box: a factor below 1 would crop into the stream.
            let lambda = num("pourit.roi_lambda", d.lambda)?;
            if lambda < 1.0 {
                return Err(C::RoiLambdaBelowOne { value: lambda });
            }
            Preprocessing::Roi(RoiParams {
                half_extent_m,
                lambda,
                forward_m: num("pourit.roi_forward_m", d.forward_m)?,
                drop_m: num("pourit.roi_drop_m", d.drop_m)?,
            })
        }
        other => return Err(C::UnknownPreprocessing { value: other.to_string() }),
    };
    let default_sigma = props.get("pourit.default_sigma").and_then(|v| v.trim().parse::<f64>().ok());
    Ok(ModelSpec {
        backbone: props.get("pourit.backbone").cloned().unwrap_or_default(),
        input_width: w,
        input_height: h,
        mean,
        std,
        output_stride: stride,
        preprocessing,
        default_sigma,
        metadata: props.clone(),
    })
}
