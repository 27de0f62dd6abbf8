//! Camera image -> network input: the crop box (letterbox or the DeepIM-style region of interest
//! around the source container), bilinear crop-and-resize with zero padding, and RGB mean/std
//! normalisation to NCHW float32. Reproduces `pourit_train.preprocess` exactly (the training
//! package's spec; parity tested against it).
//!
//! Coordinates: a crop box is `(x0, y0, w, h)` in *edge* coordinates (the image covers
//! [0, W] x [0, H]; pixel (row i, column j) has its centre at (j + 0.5, i + 0.5)).

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::error::{Error, Result};

/// ImageNet RGB mean and std on 0..255 values (the reference's normalisation).
pub const IMAGENET_MEAN: [f32; 3] = [123.675, 116.28, 103.53];
pub const IMAGENET_STD: [f32; 3] = [58.395, 57.12, 57.375];

/// An axis-aligned crop in edge coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CropBox {
    pub x0: f64,
    pub y0: f64,
    pub w: f64,
    pub h: f64,
}

impl CropBox {
    /// The whole image.
    pub fn full(width: u32, height: u32) -> Self {
        Self { x0: 0.0, y0: 0.0, w: width as f64, h: height as f64 }
    }

    /// The box that, resampled to `out_w` x `out_h`, maps the network input back onto an image
    /// of `width` x `height` (the inverse of this crop; `paste_back` in Python).
    pub fn inverse(&self, out_w: usize, out_h: usize, width: u32, height: u32) -> Self {
        let (sx, sy) = (out_w as f64 / self.w, out_h as f64 / self.h);
        Self { x0: -self.x0 * sx, y0: -self.y0 * sy, w: width as f64 * sx, h: height as f64 * sy }
    }

    fn validate(&self) -> Result<()> {
        if [self.x0, self.y0, self.w, self.h].iter().all(|v| v.is_finite()) && self.w > 0.0 && self.h > 0.0 {
            Ok(())
        } else {
            Err(Error::Shape { what: "crop box", reason: format!("{self:?} must be finite with positive size") })
        }
    }
}

/// The centred letterbox of an image for an `out_w` x `out_h` input: aspect kept, zero padding.
pub fn letterbox_box(width: u32, height: u32, out_w: usize, out_h: usize) -> CropBox {
    let (w, h) = (width as f64, height as f64);
    if out_w == out_h {
        let l = w.max(h);
        CropBox { x0: (w - l) / 2.0, y0: (h - l) / 2.0, w: l, h: l }
    } else {
        let l = (w / out_w as f64).max(h / out_h as f64);
        CropBox { x0: (w - l * out_w as f64) / 2.0, y0: (h - l * out_h as f64) / 2.0, w: l * out_w as f64, h: l * out_h as f64 }
    }
}

/// Parameters of the region-of-interest crop (from the model's metadata).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RoiParams {
    /// Half side of the cube around the expected stream centre (metres).
    pub half_extent_m: f64,
    /// DeepIM's enlargement factor lambda.
    pub lambda: f64,
    /// Shift of the centre along the horizontal pour direction (metres).
    pub forward_m: f64,
    /// Shift of the centre downwards (metres).
    pub drop_m: f64,
}

impl Default for RoiParams {
    fn default() -> Self {
        Self { half_extent_m: 0.08, lambda: 1.4, forward_m: 0.06, drop_m: 0.06 }
    }
}

/// DeepIM's aspect-preserving crop (docs/method.md section 4) around where the stream is expected:
/// `c = t + forward * a - drop * g`, with t the source container origin, `a` its neck axis (the
/// object's y column) made horizontal, g the base's up axis in the camera frame; the projections of
/// the cube `c ± half_extent` give x_dist / y_dist; `w = 2 lambda max(x_dist, y_dist r)`,
/// `h = 2 lambda max(x_dist / r, y_dist)`, r = out_w / out_h, centred on the projection of c.
/// `None` when a point is at or behind 1 mm in front of the camera (use the letterbox then).
pub fn roi_box(
    intrinsics: &Intrinsics,
    camera_from_source: &Isometry3<f64>,
    up_camera: &Vector3<f64>,
    out_w: usize,
    out_h: usize,
    p: &RoiParams,
) -> Option<CropBox> {
    let g = up_camera;
    let t = camera_from_source.translation.vector;
    let y = camera_from_source.rotation.to_rotation_matrix().matrix().column(1).into_owned();
    let yh = y - g * y.dot(g);
    let n = yh.norm();
    let a = if n > 1e-6 { yh / n } else { Vector3::zeros() };
    let c = t + a * p.forward_m - g * p.drop_m;
    let e = p.half_extent_m;
    let mut corners = Vec::with_capacity(8);
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                corners.push(c + Vector3::new(sx, sy, sz) * e);
            }
        }
    }
    if c.z <= 1e-3 || corners.iter().any(|q| q.z <= 1e-3) {
        return None;
    }
    let proj = |q: &Vector3<f64>| {
        let uv = intrinsics.project(&Point3::from(*q))?;
        Some((uv.x, uv.y))
    };
    let (uc, vc) = proj(&c)?;
    let mut x_dist: f64 = 0.0;
    let mut y_dist: f64 = 0.0;
    for q in &corners {
        let (u, v) = proj(q)?;
        x_dist = x_dist.max((u - uc).abs());
        y_dist = y_dist.max((v - vc).abs());
    }
    let r = out_w as f64 / out_h as f64;
    let w = 2.0 * p.lambda * x_dist.max(y_dist * r);
    let h = 2.0 * p.lambda * (x_dist / r).max(y_dist);
    Some(CropBox { x0: uc + 0.5 - w / 2.0, y0: vc + 0.5 - h / 2.0, w, h })
}

/// One axis of the zero-padded bilinear sampler: per output index, two source indices and their
/// weights (a weight is 0 where its neighbour lies outside the source).
struct ZeroPadTaps {
    i0: Vec<usize>,
    i1: Vec<usize>,
    w0: Vec<f32>,
    w1: Vec<f32>,
}

impl ZeroPadTaps {
    /// Source index coordinate of output j: `x0 + (j + 0.5) * w / n_out - 0.5`.
    fn new(x0: f64, w: f64, n_out: usize, n_src: usize) -> Self {
        let mut t = Self { i0: Vec::with_capacity(n_out), i1: Vec::with_capacity(n_out), w0: Vec::with_capacity(n_out), w1: Vec::with_capacity(n_out) };
        for j in 0..n_out {
            let xs = x0 + (j as f64 + 0.5) * (w / n_out as f64) - 0.5;
            let xf = xs.floor();
            let f = (xs - xf) as f32;
            let i = xf as i64;
            let valid = |k: i64| k >= 0 && k < n_src as i64;
            let clamp = |k: i64| k.clamp(0, n_src as i64 - 1) as usize;
            t.i0.push(clamp(i));
            t.i1.push(clamp(i + 1));
            t.w0.push(if valid(i) { 1.0 - f } else { 0.0 });
            t.w1.push(if valid(i + 1) { f } else { 0.0 });
        }
        t
    }
}

/// Bilinear crop-and-resize of a single-channel f32 map with zero outside (`crop_resize` in Python).
pub fn crop_resize_map(src: &[f32], width: usize, height: usize, b: &CropBox, out_w: usize, out_h: usize) -> Result<Vec<f32>> {
    b.validate()?;
    if src.len() != width * height || width == 0 || height == 0 {
        return Err(Error::Shape { what: "map", reason: format!("{width}x{height} needs {} values, got {}", width * height, src.len()) });
    }
    let xs = ZeroPadTaps::new(b.x0, b.w, out_w, width);
    let ys = ZeroPadTaps::new(b.y0, b.h, out_h, height);
    let mut out = vec![0f32; out_w * out_h];
    for (i, row) in out.chunks_exact_mut(out_w).enumerate() {
        let (ra, rb) = (&src[ys.i0[i] * width..][..width], &src[ys.i1[i] * width..][..width]);
        let (wya, wyb) = (ys.w0[i], ys.w1[i]);
        if wya == 0.0 && wyb == 0.0 {
            continue;
        }
        for (j, o) in row.iter_mut().enumerate() {
            let top = ra[xs.i0[j]] * xs.w0[j] + ra[xs.i1[j]] * xs.w1[j];
            let bot = rb[xs.i0[j]] * xs.w0[j] + rb[xs.i1[j]] * xs.w1[j];
            *o = top * wya + bot * wyb;
        }
    }
    Ok(out)
}

/// [`crop_resize_map`] evaluated only at the output pixels whose source taps touch the source box
/// `(x_lo, x_hi, y_lo, y_hi)` (inclusive), with the source read through `src(x, y)`: the same
/// arithmetic, so each value is bit-identical to the dense map's; `each(u, v, value)` receives them.
#[allow(clippy::too_many_arguments)] // the dense map's arguments plus the region, the source and the sink
pub fn crop_resize_region(
    b: &CropBox,
    width: usize,
    height: usize,
    out_w: usize,
    out_h: usize,
    (x_lo, x_hi, y_lo, y_hi): (usize, usize, usize, usize),
    src: impl Fn(usize, usize) -> f32,
    mut each: impl FnMut(usize, usize, f32),
) -> Result<()> {
    b.validate()?;
    if width == 0 || height == 0 {
        return Err(Error::Shape { what: "map", reason: format!("{width}x{height} map") });
    }
    let xs = ZeroPadTaps::new(b.x0, b.w, out_w, width);
    let ys = ZeroPadTaps::new(b.y0, b.h, out_h, height);
    let touches = |t: &ZeroPadTaps, k: usize, lo: usize, hi: usize| (t.w0[k] != 0.0 && (lo..=hi).contains(&t.i0[k])) || (t.w1[k] != 0.0 && (lo..=hi).contains(&t.i1[k]));
    let cols: Vec<usize> = (0..out_w).filter(|&j| touches(&xs, j, x_lo, x_hi)).collect();
    for i in (0..out_h).filter(|&i| touches(&ys, i, y_lo, y_hi)) {
        let (wya, wyb) = (ys.w0[i], ys.w1[i]);
        for &j in &cols {
            let top = src(xs.i0[j], ys.i0[i]) * xs.w0[j] + src(xs.i1[j], ys.i0[i]) * xs.w1[j];
            let bot = src(xs.i0[j], ys.i1[i]) * xs.w0[j] + src(xs.i1[j], ys.i1[i]) * xs.w1[j];
            each(j, i, top * wya + bot * wyb);
        }
    }
    Ok(())
}

/// An interleaved 8-bit RGB image.
#[derive(Debug, Clone, Copy)]
pub struct RgbView<'a> {
    pub width: u32,
    pub height: u32,
    pub data: &'a [u8],
}

/// Crop, resize and normalise an RGB image into a `3 x out_h x out_w` (CHW) float32 tensor.
pub fn network_input(img: &RgbView<'_>, b: &CropBox, out_w: usize, out_h: usize, mean: &[f32; 3], std: &[f32; 3]) -> Result<Vec<f32>> {
    b.validate()?;
    let (w, h) = (img.width as usize, img.height as usize);
    if img.data.len() != w * h * 3 || w == 0 || h == 0 {
        return Err(Error::Shape { what: "RGB image", reason: format!("{w}x{h} needs {} bytes, got {}", w * h * 3, img.data.len()) });
    }
    let xs = ZeroPadTaps::new(b.x0, b.w, out_w, w);
    let ys = ZeroPadTaps::new(b.y0, b.h, out_h, h);
    let plane = out_w * out_h;
    let mut out = vec![0f32; 3 * plane];
    for i in 0..out_h {
        let (ra, rb) = (&img.data[ys.i0[i] * w * 3..][..w * 3], &img.data[ys.i1[i] * w * 3..][..w * 3]);
        let (wya, wyb) = (ys.w0[i], ys.w1[i]);
        for j in 0..out_w {
            let (a, bb, wa, wb) = (xs.i0[j] * 3, xs.i1[j] * 3, xs.w0[j], xs.w1[j]);
            for c in 0..3 {
                let top = ra[a + c] as f32 * wa + ra[bb + c] as f32 * wb;
                let bot = rb[a + c] as f32 * wa + rb[bb + c] as f32 * wb;
                let v = top * wya + bot * wyb;
                out[c * plane + i * out_w + j] = (v - mean[c]) / std[c];
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn identity_box_reproduces_the_image() {
        let data: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let img = RgbView { width: 4, height: 3, data: &data };
        let t = network_input(&img, &CropBox::full(4, 3), 4, 3, &[0.0; 3], &[1.0; 3]).unwrap();
        for c in 0..3 {
            for i in 0..3 {
                for j in 0..4 {
                    assert_eq!(t[c * 12 + i * 4 + j], data[(i * 4 + j) * 3 + c] as f32);
                }
            }
        }
    }

    #[test]
    fn outside_the_image_is_black_and_half_pixel_blends() {
        // A 2x1 white image sampled with a box shifted half a pixel to the left: the first output
        // pixel centre lies on the image edge's outside neighbour (weight 0.5 on black).
        let data = vec![255u8; 2 * 3];
        let img = RgbView { width: 2, height: 1, data: &data };
        let b = CropBox { x0: -0.5, y0: 0.0, w: 2.0, h: 1.0 };
        let t = network_input(&img, &b, 2, 1, &[0.0; 3], &[1.0; 3]).unwrap();
        assert_eq!(t[0], 127.5);
        assert_eq!(t[1], 255.0);
        // A box entirely outside gives zeros.
        let far = CropBox { x0: 10.0, y0: 10.0, w: 2.0, h: 1.0 };
        assert!(network_input(&img, &far, 2, 1, &[0.0; 3], &[1.0; 3]).unwrap().iter().all(|&v| v == 0.0));
    }

    #[test]
    fn letterbox_is_centred_square() {
        assert_eq!(letterbox_box(640, 480, 256, 256), CropBox { x0: 0.0, y0: -80.0, w: 640.0, h: 640.0 });
        assert_eq!(letterbox_box(480, 480, 512, 512), CropBox::full(480, 480));
    }

    #[test]
    fn inverse_box_round_trips_pixel_centres() {
        let b = CropBox { x0: 100.25, y0: 50.5, w: 200.0, h: 200.0 };
        let inv = b.inverse(256, 256, 480, 480);
        // Source pixel u maps to network index xn = ((u + .5) - x0) * 256 / 200 - .5 (Python spec).
        for u in [0usize, 137, 479] {
            let via_inv = inv.x0 + (u as f64 + 0.5) * (inv.w / 480.0) - 0.5;
            let spec = ((u as f64 + 0.5) - b.x0) * 256.0 / 200.0 - 0.5;
            assert!((via_inv - spec).abs() < 1e-9);
        }
    }

    #[test]
    fn roi_box_keeps_aspect_and_centres_on_expected_stream() {
        let k = Intrinsics::new(600.0, 600.0, 240.0, 240.0, 480, 480).unwrap();
        let up = Vector3::new(0.0, -1.0, 0.0);
        // Container 0.5 m ahead, its neck axis along camera +x (horizontal).
        let pose = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.5), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_2));
        let p = RoiParams::default();
        let b = roi_box(&k, &pose, &up, 256, 128, &p).unwrap();
        assert!((b.w / b.h - 2.0).abs() < 1e-12);
        // c = t + 0.06 * a - 0.06 * up: the neck axis (object y) is camera +x here.
        let c = Vector3::new(0.06, 0.06, 0.5);
        let uc = 600.0 * c.x / c.z + 240.0;
        assert!((b.x0 + b.w / 2.0 - 0.5 - uc).abs() < 1e-9, "{b:?}");
        // Behind the camera: none.
        let behind = Isometry3::translation(0.0, 0.0, -0.5);
        assert!(roi_box(&k, &behind, &up, 256, 256, &p).is_none());
    }

    #[test]
    fn shapes_are_checked() {
        let img = RgbView { width: 2, height: 2, data: &[0u8; 5] };
        assert!(network_input(&img, &CropBox::full(2, 2), 2, 2, &IMAGENET_MEAN, &IMAGENET_STD).is_err());
        assert!(crop_resize_map(&[0.0; 3], 2, 2, &CropBox::full(2, 2), 2, 2).is_err());
        let bad = CropBox { x0: 0.0, y0: 0.0, w: 0.0, h: 1.0 };
        assert!(crop_resize_map(&[0.0; 4], 2, 2, &bad, 2, 2).is_err());
    }
}
