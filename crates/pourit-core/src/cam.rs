//! The model's output: a low-resolution Class Activation Map plus the classifier's logit, and the
//! mapping of the CAM back onto image pixels.
//!
//! Reference semantics (docs/method.md section 1): bilinear upsampling to the network input size with
//! PyTorch's `align_corners=False` convention, ReLU, then per-image min-max normalisation
//! `(cam - min) / (max + 1e-5)` after subtracting the min. When the network saw a crop of the
//! image (letterbox or region of interest), the normalised CAM is then resampled back onto the
//! image pixels through the inverse crop, zero outside it (`pourit_train.camproc`, step 6).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::preprocess::{crop_resize_map, CropBox};

/// Added to the max in min-max normalisation, as the reference implementation does.
pub const MINMAX_EPSILON: f32 = 1e-5;

/// Where the network input came from: its size and the crop of the image it was resampled from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CamGeometry {
    pub input_width: usize,
    pub input_height: usize,
    pub crop: CropBox,
}

impl CamGeometry {
    /// A network that saw the whole `width` x `height` image at its own size.
    pub fn full(width: u32, height: u32) -> Self {
        Self { input_width: width as usize, input_height: height as usize, crop: CropBox::full(width, height) }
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
    /// Where the network input lies in the image.
    pub geometry: CamGeometry,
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
    w0: Vec<f32>,
    w1: Vec<f32>,
}

impl AxisTaps {
    /// `positions` are source-grid coordinates (already in the half-pixel convention).
    fn from_positions(positions: impl Iterator<Item = f64>, n_src: usize) -> Self {
        let (mut i0, mut i1, mut w0, mut w1) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for src in positions {
            let src = src.max(0.0);
            let lo = (src.floor() as usize).min(n_src - 1);
            let hi = (lo + 1).min(n_src - 1);
            // PyTorch's weights: lambda1 = src - i0 (in f32 here, as NumPy's twin), lambda0 = 1 - lambda1.
            let w = (src - lo as f64) as f32;
            i0.push(lo as u32);
            i1.push(hi as u32);
            w0.push(1.0 - w);
            w1.push(w);
        }
        Self { i0, i1, w0, w1 }
    }
}

/// Every CAM row interpolated horizontally to `out_w` columns (the CAM is small).
fn horizontal_pass(cam: &Cam, xs: &AxisTaps, out_w: usize) -> Vec<f32> {
    let mut rows = vec![0.0f32; cam.height * out_w];
    for (y, dst) in rows.chunks_exact_mut(out_w).enumerate() {
        let src = &cam.values[y * cam.width..(y + 1) * cam.width];
        for (i, d) in dst.iter_mut().enumerate() {
            *d = src[xs.i0[i] as usize] * xs.w0[i] + src[xs.i1[i] as usize] * xs.w1[i];
        }
    }
    rows
}

fn sample_separable(cam: &Cam, xs: &AxisTaps, ys: &AxisTaps, out: &mut [f32], out_w: usize) {
    let rows = horizontal_pass(cam, xs, out_w);
    for (oy, chunk) in out.chunks_mut(out_w).enumerate() {
        let (y0, y1) = (ys.i0[oy] as usize, ys.i1[oy] as usize);
        let (r0, r1) = (&rows[y0 * out_w..(y0 + 1) * out_w], &rows[y1 * out_w..(y1 + 1) * out_w]);
        let (w0, w1) = (ys.w0[oy], ys.w1[oy]);
        for (o, (a, b)) in chunk.iter_mut().zip(r0.iter().zip(r1.iter())) {
            *o = a * w0 + b * w1;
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

/// A CAM on image pixels, normalised to [0, 1); pixels outside the network's crop are 0.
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

/// Upsamples a raw CAM to `out_w` x `out_h` (PyTorch bilinear, `align_corners=False`), applies
/// ReLU and the reference's min-max normalisation, in one pass plus a division pass.
pub fn upsample_normalised(cam: &Cam, out_w: usize, out_h: usize) -> Vec<f32> {
    let sx = cam.width as f64 / out_w as f64;
    let sy = cam.height as f64 / out_h as f64;
    let xs = AxisTaps::from_positions((0..out_w).map(|x| (x as f64 + 0.5) * sx - 0.5), cam.width);
    let ys = AxisTaps::from_positions((0..out_h).map(|y| (y as f64 + 0.5) * sy - 0.5), cam.height);
    let rows = horizontal_pass(cam, &xs, out_w);
    // Vertical pass with the ReLU, folding in the min and max.
    let mut out = vec![0.0f32; out_w * out_h];
    let (mut lo_bits, mut hi_bits) = (u32::MAX, 0u32);
    for (j, dst) in out.chunks_exact_mut(out_w).enumerate() {
        let (y0, y1, w0, w1) = (ys.i0[j] as usize, ys.i1[j] as usize, ys.w0[j], ys.w1[j]);
        let r0 = &rows[y0 * out_w..(y0 + 1) * out_w];
        let r1 = &rows[y1 * out_w..(y1 + 1) * out_w];
        for ((d, a), b) in dst.iter_mut().zip(r0).zip(r1) {
            let x = a * w0 + b * w1;
            *d = if x > 0.0 { x } else { 0.0 };
        }
        let (l, h) = nonneg_min_max(dst);
        lo_bits = lo_bits.min(l);
        hi_bits = hi_bits.max(h);
    }
    let (lo, hi) = (f32::from_bits(lo_bits), f32::from_bits(hi_bits));
    let denom = (hi - lo) + MINMAX_EPSILON;
    for d in &mut out {
        *d = (*d - lo) / denom;
    }
    out
}

/// Maps a model CAM onto the image's pixel grid: upsampled to the network input size and
/// normalised ([`upsample_normalised`]), then resampled through the inverse crop onto the image
/// (bilinear, zero outside the crop). For a network that saw the whole image at its own size the
/// second step is the identity and is skipped.
pub fn cam_to_image(output: &CamOutput, width: u32, height: u32) -> Result<ImageCam> {
    let g = &output.geometry;
    if g.input_width == 0 || g.input_height == 0 {
        return Err(Error::Shape { what: "CAM geometry", reason: format!("network input size {}x{} must be non-zero", g.input_width, g.input_height) });
    }
    let on_input = upsample_normalised(&output.cam, g.input_width, g.input_height);
    if *g == CamGeometry::full(width, height) {
        return Ok(ImageCam { width, height, values: on_input });
    }
    let inv = g.crop.inverse(g.input_width, g.input_height, width, height);
    let values = crop_resize_map(&on_input, g.input_width, g.input_height, &inv, width as usize, height as usize)?;
    Ok(ImageCam { width, height, values })
}

/// The CAM upsampled to the network input grid, evaluated point by point with exactly the
/// arithmetic of [`upsample_normalised`] (so every value is bit-identical to its dense one).
struct InputField<'a> {
    cam: &'a Cam,
    xs: AxisTaps,
    ys: AxisTaps,
}

/// A run of output indices that share the same two source taps.
#[derive(Debug, Clone, Copy)]
struct TapRun {
    i0: usize,
    i1: usize,
    start: usize,
    end: usize,
}

fn tap_runs(t: &AxisTaps) -> Vec<TapRun> {
    let mut runs: Vec<TapRun> = Vec::new();
    for (k, (&a, &b)) in t.i0.iter().zip(&t.i1).enumerate() {
        match runs.last_mut() {
            Some(r) if r.i0 == a as usize && r.i1 == b as usize => r.end = k + 1,
            _ => runs.push(TapRun { i0: a as usize, i1: b as usize, start: k, end: k + 1 }),
        }
    }
    runs
}

/// An upper bound of any bilinear combination of values up to `m` (rounding of the weights and
/// products included), and the matching lower bound.
fn upper(m: f32) -> f32 {
    m + m.abs() * 1e-5 + 1e-30
}

fn lower(m: f32) -> f32 {
    m - m.abs() * 1e-5 - 1e-30
}

impl<'a> InputField<'a> {
    fn new(cam: &'a Cam, out_w: usize, out_h: usize) -> Self {
        let sx = cam.width as f64 / out_w as f64;
        let sy = cam.height as f64 / out_h as f64;
        let xs = AxisTaps::from_positions((0..out_w).map(|x| (x as f64 + 0.5) * sx - 0.5), cam.width);
        let ys = AxisTaps::from_positions((0..out_h).map(|y| (y as f64 + 0.5) * sy - 0.5), cam.height);
        Self { cam, xs, ys }
    }

    /// ReLU of the upsampled CAM at input pixel (x, y).
    fn relu_at(&self, x: usize, y: usize) -> f32 {
        let (w, v) = (self.cam.width, &self.cam.values);
        let (c0, c1, wx0, wx1) = (self.xs.i0[x] as usize, self.xs.i1[x] as usize, self.xs.w0[x], self.xs.w1[x]);
        let (r0, r1) = (self.ys.i0[y] as usize * w, self.ys.i1[y] as usize * w);
        let a = v[r0 + c0] * wx0 + v[r0 + c1] * wx1;
        let b = v[r1 + c0] * wx0 + v[r1 + c1] * wx1;
        let x = a * self.ys.w0[y] + b * self.ys.w1[y];
        if x > 0.0 {
            x
        } else {
            0.0
        }
    }
}

/// A block of input pixels sharing four source taps, with the taps' extremes.
struct Cell {
    xr: TapRun,
    yr: TapRun,
    tap_max: f32,
    tap_min: f32,
}

/// The liquid mask `cam_to_image(output) >= sigma`, computed only where it can be true: pixel for
/// pixel the same as thresholding the dense normalised CAM (tested against it), without building
/// it. A bilinear value never exceeds its taps, so blocks of the upsampled CAM whose four source
/// values are all small are skipped; the min-max normalisation's extremes are found by the same
/// bound (branch and bound over the blocks), and the image pixels evaluated are those whose taps
/// touch the part of the network grid at or above sigma.
/// Row-major, `width * height` values (the liquid mask's pixels; `crate::mask::mask_at_least` wraps
/// them as a mask).
pub fn pixels_at_least(output: &CamOutput, width: u32, height: u32, sigma: f32) -> Result<Vec<bool>> {
    let g = &output.geometry;
    if g.input_width == 0 || g.input_height == 0 {
        return Err(Error::Shape { what: "CAM geometry", reason: format!("network input size {}x{} must be non-zero", g.input_width, g.input_height) });
    }
    let full = *g == CamGeometry::full(width, height);
    // Thresholds at or below 0 select pixels outside the crop too: the dense path says which.
    if sigma.is_nan() || sigma <= 1e-3 {
        let img = cam_to_image(output, width, height)?;
        return Ok(img.values.iter().map(|&v| v >= sigma).collect());
    }
    let field = InputField::new(&output.cam, g.input_width, g.input_height);
    let (xruns, yruns) = (tap_runs(&field.xs), tap_runs(&field.ys));
    let (cw, v) = (output.cam.width, &output.cam.values);
    let mut cells = Vec::with_capacity(xruns.len() * yruns.len());
    for yr in &yruns {
        for xr in &xruns {
            let taps = [v[yr.i0 * cw + xr.i0], v[yr.i0 * cw + xr.i1], v[yr.i1 * cw + xr.i0], v[yr.i1 * cw + xr.i1]];
            let tap_max = taps.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let tap_min = taps.iter().copied().fold(f32::INFINITY, f32::min);
            cells.push(Cell { xr: *xr, yr: *yr, tap_max, tap_min });
        }
    }
    fn pixels(c: &Cell) -> impl Iterator<Item = (usize, usize)> {
        let (xr, yr) = (c.xr, c.yr);
        (yr.start..yr.end).flat_map(move |y| (xr.start..xr.end).map(move |x| (x, y)))
    }
    // The maximum: blocks in decreasing order of their bound, until no block can beat it.
    let mut order: Vec<usize> = (0..cells.len()).collect();
    order.sort_by(|&a, &b| cells[b].tap_max.total_cmp(&cells[a].tap_max));
    let mut hi = 0.0f32;
    for &i in &order {
        if upper(cells[i].tap_max) < hi {
            break;
        }
        for (x, y) in pixels(&cells[i]) {
            hi = hi.max(field.relu_at(x, y));
        }
    }
    // The minimum: 0 when a block is non-positive throughout (every one of its pixels is 0 after
    // the ReLU), else the same search upwards.
    let lo = if cells.iter().any(|c| c.tap_max <= 0.0) {
        0.0f32
    } else {
        order.sort_by(|&a, &b| cells[a].tap_min.total_cmp(&cells[b].tap_min));
        let mut lo = f32::INFINITY;
        for &i in &order {
            if lower(cells[i].tap_min) > lo {
                break;
            }
            for (x, y) in pixels(&cells[i]) {
                lo = lo.min(field.relu_at(x, y));
            }
        }
        lo
    };
    let denom = (hi - lo) + MINMAX_EPSILON;
    let norm = |x: usize, y: usize| (field.relu_at(x, y) - lo) / denom;
    let mut mask = vec![false; width as usize * height as usize];
    // Candidate blocks: those whose bound reaches sigma (less a margin far above rounding).
    let reach = sigma - 1e-4;
    let hot_cells = cells.iter().filter(|c| (upper(c.tap_max) - lo) / denom >= reach);
    if full {
        for c in hot_cells {
            for (x, y) in pixels(c) {
                if norm(x, y) >= sigma {
                    mask[y * width as usize + x] = true;
                }
            }
        }
        return Ok(mask);
    }
    // Through the crop: the bounding box of the network pixels near or above sigma, then every
    // image pixel whose taps fall in it, evaluated as crop_resize_map does.
    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (usize::MAX, 0usize, usize::MAX, 0usize);
    for c in hot_cells {
        for (x, y) in pixels(c) {
            if norm(x, y) >= reach {
                (x_lo, x_hi, y_lo, y_hi) = (x_lo.min(x), x_hi.max(x), y_lo.min(y), y_hi.max(y));
            }
        }
    }
    if x_lo > x_hi {
        return Ok(mask);
    }
    // The normalised values of that box and a one-pixel margin (every tap the image pixels
    // below read), computed once.
    let (bx0, by0) = (x_lo.saturating_sub(1), y_lo.saturating_sub(1));
    let (bx1, by1) = ((x_hi + 1).min(g.input_width - 1), (y_hi + 1).min(g.input_height - 1));
    let bw = bx1 - bx0 + 1;
    let boxed: Vec<f32> = (by0..=by1).flat_map(|y| (bx0..=bx1).map(move |x| (x, y))).map(|(x, y)| norm(x, y)).collect();
    let src = |x: usize, y: usize| if (bx0..=bx1).contains(&x) && (by0..=by1).contains(&y) { boxed[(y - by0) * bw + (x - bx0)] } else { norm(x, y) };
    let inv = g.crop.inverse(g.input_width, g.input_height, width, height);
    crate::preprocess::crop_resize_region(&inv, g.input_width, g.input_height, width as usize, height as usize, (x_lo, x_hi, y_lo, y_hi), src, |u, v, value| {
        if value >= sigma {
            mask[v * width as usize + u] = true;
        }
    })?;
    Ok(mask)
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
    fn full_geometry_equals_resize_then_normalise() {
        let vals: Vec<f32> = (0..30 * 30).map(|i| ((i * 7919) % 101) as f32 / 10.0 - 2.0).collect();
        let cam = Cam::new(30, 30, vals).unwrap();
        let out = CamOutput { cam: cam.clone(), logit: 3.0, geometry: CamGeometry::full(480, 480) };
        let img = cam_to_image(&out, 480, 480).unwrap();
        let mut expected = resize_bilinear(&cam, 480, 480).values;
        normalise_minmax(&mut expected);
        let max_diff = img.values.iter().zip(&expected).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(max_diff < 1e-6, "{max_diff}");
    }

    #[test]
    fn crop_geometry_pastes_back_inside_the_box_only() {
        // A CAM seen through a 100x100 crop at (200, 150) of a 480x480 image, 64x64 input.
        let cam = Cam::new(4, 4, (0..16).map(|i| i as f32).collect()).unwrap();
        let geometry = CamGeometry { input_width: 64, input_height: 64, crop: CropBox { x0: 200.0, y0: 150.0, w: 100.0, h: 100.0 } };
        let img = cam_to_image(&CamOutput { cam: cam.clone(), logit: 1.0, geometry }, 480, 480).unwrap();
        let on_input = upsample_normalised(&cam, 64, 64);
        for v in [0usize, 148, 251, 479] {
            for u in [0usize, 198, 301, 479] {
                assert_eq!(img.values[v * 480 + u], 0.0, "({u},{v}) outside the crop");
            }
        }
        // Pixel (250, 200) has network coordinates ((250.5 - 200) * 0.64 - 0.5, ...) = (31.82, 31.82).
        let (xn, yn) = ((250.5f64 - 200.0) * 0.64 - 0.5, (200.5f64 - 150.0) * 0.64 - 0.5);
        let (x0, y0) = (xn.floor() as usize, yn.floor() as usize);
        let (fx, fy) = ((xn - xn.floor()) as f32, (yn - yn.floor()) as f32);
        let at = |x: usize, y: usize| on_input[y * 64 + x];
        let expected = (at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx) * (1.0 - fy) + (at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx) * fy;
        assert!((img.values[200 * 480 + 250] - expected).abs() < 1e-6);
    }

    /// The sparse mask against thresholding the dense normalised CAM: pixel for pixel equal, over
    /// random CAMs (streaks, noise, all positive, constant, single spikes), full-frame and crop
    /// geometries (inside, straddling the border, letterbox) and thresholds.
    #[test]
    fn sparse_mask_equals_the_dense_threshold() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let (w, h) = (120u32, 90u32);
        let geometries = [
            CamGeometry::full(w, h),
            CamGeometry { input_width: 64, input_height: 64, crop: CropBox { x0: 30.0, y0: 10.0, w: 50.0, h: 50.0 } },
            CamGeometry { input_width: 48, input_height: 48, crop: CropBox { x0: -20.0, y0: 60.0, w: 70.0, h: 70.0 } },
            CamGeometry { input_width: 40, input_height: 40, crop: CropBox { x0: 0.0, y0: -15.0, w: 120.0, h: 120.0 } },
        ];
        let mut checked = 0;
        for case in 0..240 {
            let (cw, ch) = [(2, 2), (4, 3), (8, 8), (15, 11), (1, 5)][case % 5];
            let kind = (case / 5) % 6;
            let values: Vec<f32> = (0..cw * ch)
                .map(|i| {
                    let (x, y) = ((i % cw) as f64, (i / cw) as f64);
                    (match kind {
                        0 => rnd() * 4.0 - 3.0,
                        1 => rnd() * 2.0 + 0.5,
                        2 => 1.25,
                        3 => if i == (case * 7) % (cw * ch) { 5.0 } else { -1.0 },
                        4 => 3.0 - (x - y * cw as f64 / ch as f64).abs() + rnd() * 0.1,
                        _ => if rnd() < 0.1 { rnd() * 10.0 } else { -rnd() },
                    }) as f32
                })
                .collect();
            let cam = Cam::new(cw, ch, values).unwrap();
            let geometry = geometries[case % geometries.len()];
            let out = CamOutput { cam, logit: 1.0, geometry };
            let dense = cam_to_image(&out, w, h).unwrap();
            for sigma in [0.3f32, 0.5, 0.7, 0.9, 0.999] {
                let want = crate::mask::threshold(&dense, sigma);
                let got = pixels_at_least(&out, w, h, sigma).unwrap();
                assert_eq!(got, want.data, "case {case} kind {kind} {cw}x{ch} {geometry:?} sigma {sigma}");
                checked += usize::from(want.count() > 0);
            }
        }
        assert!(checked > 300, "too few non-empty masks to mean anything: {checked}");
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
