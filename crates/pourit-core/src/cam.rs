//! The model's output: a low-resolution Class Activation Map plus the classifier's logit, and the
//! mapping of the CAM back onto image pixels.
//!
//! Reference semantics (METHOD.md section 1): bilinear upsampling with PyTorch's
//! `align_corners=False` convention, ReLU, then per-image min-max normalisation
//! `(cam - min) / (max + 1e-5)` after subtracting the min.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Added to the max in min-max normalisation, as the reference implementation does.
pub const MINMAX_EPSILON: f32 = 1e-5;

/// The rectangle of the image (in continuous image coordinates, pixel u spanning [u-0.5, u+0.5))
/// that the CAM grid covers. For a full-frame model this is the whole image; for a letterbox or a
/// region-of-interest crop it is the crop's footprint in the image (it may extend past the image
/// borders for letterbox padding).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CamRegion {
    /// Left edge in image coordinates (pixel centres are integers, so the image's left edge is -0.5).
    pub left: f64,
    /// Top edge in image coordinates.
    pub top: f64,
    pub width: f64,
    pub height: f64,
}

impl CamRegion {
    /// The whole image of `width` x `height` pixels.
    pub fn full(width: u32, height: u32) -> Self {
        Self { left: -0.5, top: -0.5, width: width as f64, height: height as f64 }
    }

    fn validate(&self) -> Result<()> {
        let ok = [self.left, self.top, self.width, self.height].iter().all(|v| v.is_finite())
            && self.width > 0.0
            && self.height > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::Shape { what: "CAM region", reason: format!("{self:?} must be finite with positive size") })
        }
    }
}

/// A raw (not normalised) class activation map from the model, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Cam {
    pub width: usize,
    pub height: usize,
    pub values: Vec<f32>,
}

impl Cam {
    /// Builds a CAM, checking its length and values.
    pub fn new(width: usize, height: usize, values: Vec<f32>) -> Result<Self> {
        if width == 0 || height == 0 || values.len() != width * height {
            return Err(Error::Shape {
                what: "CAM",
                reason: format!("{width}x{height} needs {} values, got {}", width * height, values.len()),
            });
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::Shape { what: "CAM", reason: format!("value {i} is not finite ({})", values[i]) });
        }
        Ok(Self { width, height, values })
    }

    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.values[y * self.width + x]
    }
}

/// What the model says about one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CamOutput {
    pub cam: Cam,
    /// Classifier logit for "liquid present" (probability = sigmoid(logit)).
    pub logit: f32,
    /// Where the CAM lies in the image.
    pub region: CamRegion,
}

impl CamOutput {
    pub fn probability(&self) -> f32 {
        sigmoid(self.logit)
    }
}

/// Numerically safe logistic function.
pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// One axis of separable bilinear sampling: for each output index, the two source indices and the
/// weight of the second, following PyTorch `interpolate(mode="bilinear", align_corners=False)`:
/// `src = (dst + 0.5) * scale - 0.5`, clamped below at 0; `i0 = floor(src)`, `i1 = min(i0 + 1, n - 1)`.
#[derive(Debug, Clone)]
struct AxisTaps {
    i0: Vec<u32>,
    i1: Vec<u32>,
    w1: Vec<f32>,
}

impl AxisTaps {
    /// `positions` are source-grid coordinates (already in the half-pixel convention).
    fn from_positions(positions: impl Iterator<Item = f64>, n_src: usize) -> Self {
        let (mut i0, mut i1, mut w1) = (Vec::new(), Vec::new(), Vec::new());
        for src in positions {
            let src = src.max(0.0);
            let lo = (src.floor() as usize).min(n_src - 1);
            let hi = (lo + 1).min(n_src - 1);
            let w = (src - lo as f64) as f32;
            i0.push(lo as u32);
            i1.push(hi as u32);
            w1.push(if hi == lo { 0.0 } else { w });
        }
        Self { i0, i1, w1 }
    }
}

fn sample_separable(cam: &Cam, xs: &AxisTaps, ys: &AxisTaps, out: &mut [f32], out_w: usize) {
    // First interpolate the needed source rows horizontally, then blend rows vertically.
    let mut rows: Vec<Option<Vec<f32>>> = vec![None; cam.height];
    let horizontal = |y: usize| -> Vec<f32> {
        let row = &cam.values[y * cam.width..(y + 1) * cam.width];
        (0..xs.i0.len())
            .map(|i| {
                let a = row[xs.i0[i] as usize];
                let b = row[xs.i1[i] as usize];
                a + (b - a) * xs.w1[i]
            })
            .collect()
    };
    for (oy, chunk) in out.chunks_mut(out_w).enumerate() {
        let y0 = ys.i0[oy] as usize;
        let y1 = ys.i1[oy] as usize;
        if rows[y0].is_none() {
            rows[y0] = Some(horizontal(y0));
        }
        if rows[y1].is_none() {
            rows[y1] = Some(horizontal(y1));
        }
        let (r0, r1) = (rows[y0].as_ref().unwrap_or_else(|| unreachable!()), rows[y1].as_ref().unwrap_or_else(|| unreachable!()));
        let w = ys.w1[oy];
        for (o, (a, b)) in chunk.iter_mut().zip(r0.iter().zip(r1.iter())) {
            *o = a + (b - a) * w;
        }
    }
}

/// Bilinear resize with PyTorch `align_corners=False` semantics (the reference's upsampling).
pub fn resize_bilinear(cam: &Cam, out_width: usize, out_height: usize) -> Cam {
    let sx = cam.width as f64 / out_width as f64;
    let sy = cam.height as f64 / out_height as f64;
    let xs = AxisTaps::from_positions((0..out_width).map(|x| (x as f64 + 0.5) * sx - 0.5), cam.width);
    let ys = AxisTaps::from_positions((0..out_height).map(|y| (y as f64 + 0.5) * sy - 0.5), cam.height);
    let mut values = vec![0.0f32; out_width * out_height];
    sample_separable(cam, &xs, &ys, &mut values, out_width);
    Cam { width: out_width, height: out_height, values }
}

/// ReLU followed by the reference's min-max normalisation, in place.
pub fn normalise_minmax(values: &mut [f32]) {
    let mut lo = f32::INFINITY;
    let mut hi = f32::NEG_INFINITY;
    for v in values.iter_mut() {
        *v = v.max(0.0);
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    if values.is_empty() {
        return;
    }
    let hi = hi - lo;
    for v in values.iter_mut() {
        *v = (*v - lo) / (hi + MINMAX_EPSILON);
    }
}

/// A CAM on image pixels, normalised to [0, 1); pixels outside the CAM's region are 0.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageCam {
    pub width: u32,
    pub height: u32,
    pub values: Vec<f32>,
}

/// Min and max of non-negative floats: for x >= 0 the IEEE-754 bit patterns order like the values,
/// so an integer reduction (which vectorises, unlike a float one) gives the exact result.
fn nonneg_min_max(values: &[f32]) -> (u32, u32) {
    values.iter().fold((u32::MAX, 0u32), |(lo, hi), v| {
        let b = v.to_bits();
        (lo.min(b), hi.max(b))
    })
}

/// Maps a model CAM onto the image's pixel grid: bilinear resampling of the CAM over its region
/// (PyTorch `align_corners=False` semantics relative to the region), ReLU and min-max
/// normalisation over the pixels the region covers; 0 elsewhere.
///
/// For the full-image region this equals `F.interpolate(cam, (H, W), mode="bilinear",
/// align_corners=False)` followed by the reference's normalisation.
pub fn cam_to_image(output: &CamOutput, width: u32, height: u32) -> Result<ImageCam> {
    output.region.validate()?;
    let cam = &output.cam;
    let r = output.region;
    // Image pixels whose centres u fall inside [left, left + width) (same for rows).
    let u0 = (r.left.ceil() as i64).max(0);
    let v0 = (r.top.ceil() as i64).max(0);
    let u1 = ((r.left + r.width).ceil() as i64).min(width as i64); // exclusive
    let v1 = ((r.top + r.height).ceil() as i64).min(height as i64);
    let mut out = vec![0.0f32; width as usize * height as usize];
    if u1 <= u0 || v1 <= v0 {
        return Ok(ImageCam { width, height, values: out });
    }
    let nu = (u1 - u0) as usize;
    let sx = cam.width as f64 / r.width;
    let sy = cam.height as f64 / r.height;
    // Pixel centre u lies at region coordinate (u - left); half-pixel convention on the CAM grid.
    let xs = AxisTaps::from_positions((u0..u1).map(|u| (u as f64 - r.left) * sx - 0.5), cam.width);
    let ys = AxisTaps::from_positions((v0..v1).map(|v| (v as f64 - r.top) * sy - 0.5), cam.height);
    // Horizontal pass over every CAM row (the CAM is small).
    let mut rows = vec![0.0f32; cam.height * nu];
    for (y, dst) in rows.chunks_exact_mut(nu).enumerate() {
        let src = &cam.values[y * cam.width..(y + 1) * cam.width];
        for (i, d) in dst.iter_mut().enumerate() {
            let a = src[xs.i0[i] as usize];
            let b = src[xs.i1[i] as usize];
            *d = a + (b - a) * xs.w1[i];
        }
    }
    // Vertical pass straight into the image, with the ReLU.
    let (mut lo_bits, mut hi_bits) = (u32::MAX, 0u32);
    let w = width as usize;
    for (j, v) in (v0..v1).enumerate() {
        let (y0, y1, wy) = (ys.i0[j] as usize, ys.i1[j] as usize, ys.w1[j]);
        let r0 = &rows[y0 * nu..(y0 + 1) * nu];
        let r1 = &rows[y1 * nu..(y1 + 1) * nu];
        let start = v as usize * w + u0 as usize;
        let dst = &mut out[start..start + nu];
        for ((d, a), b) in dst.iter_mut().zip(r0).zip(r1) {
            let x = a + (b - a) * wy;
            *d = if x > 0.0 { x } else { 0.0 };
        }
        let (l, h) = nonneg_min_max(dst);
        lo_bits = lo_bits.min(l);
        hi_bits = hi_bits.max(h);
    }
    let (lo, hi) = (f32::from_bits(lo_bits), f32::from_bits(hi_bits));
    let denom = (hi - lo) + MINMAX_EPSILON;
    for v in v0..v1 {
        let start = v as usize * w + u0 as usize;
        for d in &mut out[start..start + nu] {
            *d = (*d - lo) / denom;
        }
    }
    Ok(ImageCam { width, height, values: out })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hand-computed PyTorch align_corners=False bilinear resize of [[0, 1], [2, 3]] to 4x4:
    /// source coords per output index: -0.25 -> 0 (clamped), 0.25, 0.75, 1.25 -> i0=1, i1=1.
    #[test]
    fn resize_matches_hand_computed_half_pixel_values() {
        let cam = Cam::new(2, 2, vec![0.0, 1.0, 2.0, 3.0]).unwrap();
        let out = resize_bilinear(&cam, 4, 4);
        let axis = [0.0f32, 0.25, 0.75, 1.0];
        for y in 0..4 {
            for x in 0..4 {
                let expected = axis[x] * 1.0 + axis[y] * 2.0;
                assert!((out.at(x, y) - expected).abs() < 1e-6, "({x},{y}) {} vs {expected}", out.at(x, y));
            }
        }
    }

    #[test]
    fn resize_identity_is_exact() {
        let vals: Vec<f32> = (0..12).map(|i| i as f32 * 0.37).collect();
        let cam = Cam::new(4, 3, vals.clone()).unwrap();
        assert_eq!(resize_bilinear(&cam, 4, 3).values, vals);
    }

    #[test]
    fn full_region_equals_resize_then_normalise() {
        let vals: Vec<f32> = (0..30 * 30).map(|i| ((i * 7919) % 101) as f32 / 10.0 - 2.0).collect();
        let cam = Cam::new(30, 30, vals).unwrap();
        let out = CamOutput { cam: cam.clone(), logit: 3.0, region: CamRegion::full(480, 480) };
        let img = cam_to_image(&out, 480, 480).unwrap();
        let mut expected = resize_bilinear(&cam, 480, 480).values;
        normalise_minmax(&mut expected);
        let max_diff = img.values.iter().zip(&expected).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(max_diff < 1e-6, "{max_diff}");
    }

    #[test]
    fn region_places_cam_and_zeroes_outside() {
        // A 2x2 CAM covering pixels 10..14 x 20..24 of a 40x40 image.
        let cam = Cam::new(2, 2, vec![0.0, 1.0, 2.0, 3.0]).unwrap();
        let region = CamRegion { left: 9.5, top: 19.5, width: 4.0, height: 4.0 };
        let img = cam_to_image(&CamOutput { cam: cam.clone(), logit: 0.0, region }, 40, 40).unwrap();
        let mut patch = resize_bilinear(&cam, 4, 4).values;
        normalise_minmax(&mut patch);
        for v in 0..40usize {
            for u in 0..40usize {
                let got = img.values[v * 40 + u];
                if (10..14).contains(&u) && (20..24).contains(&v) {
                    assert!((got - patch[(v - 20) * 4 + (u - 10)]).abs() < 1e-6);
                } else {
                    assert_eq!(got, 0.0, "({u},{v})");
                }
            }
        }
    }

    #[test]
    fn region_clipped_by_image_border() {
        let cam = Cam::new(3, 3, vec![1.0; 9]).unwrap();
        let region = CamRegion { left: -20.5, top: -20.5, width: 100.0, height: 100.0 };
        let img = cam_to_image(&CamOutput { cam, logit: 0.0, region }, 32, 16).unwrap();
        assert_eq!(img.values.len(), 32 * 16);
        assert!(img.values.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn normalisation_matches_reference_formula() {
        let mut v = vec![-1.0, 0.5, 2.0, 1.0];
        normalise_minmax(&mut v);
        // relu -> [0, 0.5, 2, 1]; min 0; / (2 + 1e-5)
        let d = 2.0 + MINMAX_EPSILON;
        assert_eq!(v, vec![0.0, 0.5 / d, 2.0 / d, 1.0 / d]);
    }

    #[test]
    fn cam_rejects_bad_shapes_and_values() {
        assert!(Cam::new(2, 2, vec![0.0; 3]).is_err());
        assert!(Cam::new(0, 2, vec![]).is_err());
        assert!(Cam::new(1, 1, vec![f32::NAN]).is_err());
    }

    #[test]
    fn sigmoid_is_stable() {
        assert_eq!(sigmoid(0.0), 0.5);
        assert!(sigmoid(100.0) <= 1.0 && sigmoid(-100.0) >= 0.0);
        assert!(sigmoid(-1000.0).is_finite());
    }
}
