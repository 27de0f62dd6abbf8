//! CAM -> binary liquid mask: threshold sigma, classifier gating, connected components with a
//! minimum area, and the rule that keeps the component(s) starting at the source container's neck.

use image::{GrayImage, Luma};
use imageproc::region_labelling::{connected_components, Connectivity};
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use crate::cam::ImageCam;
use crate::error::{Error, Result};

/// A binary image, row-major, `true` = liquid.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub data: Vec<bool>,
}

impl Mask {
    pub fn empty(width: u32, height: u32) -> Self {
        Self { width, height, data: vec![false; width as usize * height as usize] }
    }

    /// Builds a mask from bytes (non-zero = liquid), as read from a mask PNG.
    pub fn from_bytes(width: u32, height: u32, bytes: &[u8]) -> Result<Self> {
        if bytes.len() != width as usize * height as usize || width == 0 || height == 0 {
            return Err(Error::Shape {
                what: "mask",
                reason: format!("{width}x{height} needs {} bytes, got {}", width as usize * height as usize, bytes.len()),
            });
        }
        Ok(Self { width, height, data: bytes.iter().map(|&b| b != 0).collect() })
    }

    #[inline]
    pub fn get(&self, u: u32, v: u32) -> bool {
        self.data[v as usize * self.width as usize + u as usize]
    }

    pub fn count(&self) -> usize {
        self.data.iter().map(|&b| b as usize).sum()
    }

    /// Pixel coordinates (u = column, v = row) of the set pixels, in row-major order.
    pub fn pixels(&self) -> Vec<[u32; 2]> {
        let mut out = Vec::new();
        for (v, row) in self.data.chunks_exact(self.width as usize).enumerate() {
            if row_any(row) {
                out.extend(row.iter().enumerate().filter(|(_, &b)| b).map(|(u, _)| [u as u32, v as u32]));
            }
        }
        out
    }

    /// Inclusive bounding box `(u_min, v_min, u_max, v_max)` of the set pixels; `None` when empty.
    pub fn bounding_box(&self) -> Option<(u32, u32, u32, u32)> {
        let w = self.width as usize;
        let mut bb: Option<(u32, u32, u32, u32)> = None;
        for (v, row) in self.data.chunks_exact(w).enumerate() {
            if !row_any(row) {
                continue;
            }
            let (Some(first), Some(last)) = (row.iter().position(|&b| b), row.iter().rposition(|&b| b)) else { continue };
            let (v, first, last) = (v as u32, first as u32, last as u32);
            bb = Some(match bb {
                None => (first, v, last, v),
                Some((a, b, c, _)) => (a.min(first), b, c.max(last), v),
            });
        }
        bb
    }

    /// 0/255 bytes for writing a PNG.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.data.iter().map(|&b| if b { 255 } else { 0 }).collect()
    }
}

/// Whether any pixel of a row is set; a branch-free OR so that it vectorises (masks are sparse,
/// so most rows are scanned to the end).
#[inline]
fn row_any(row: &[bool]) -> bool {
    row.iter().fold(false, |a, &b| a | b)
}

/// Which components survive the component filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ComponentRule {
    /// Components whose nearest pixel lies within `neck_max_distance_px` of the projected neck
    /// (the stream starts at the neck; reflections and splashes elsewhere are dropped).
    NearNeck,
    /// The largest component only.
    Largest,
    /// All components above the minimum area.
    All,
}

/// Parameters of the mask stage (robot.toml `[mask]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaskParams {
    /// CAM threshold sigma: liquid where normalised CAM >= sigma. Paper/reference: 0.7.
    /// Compared in f32 with the f32 CAM, as NumPy/PyTorch compare a float32 array with a Python float.
    pub sigma: f64,
    /// Classifier gate: below this probability the frame has no liquid and the mask is empty.
    /// Reference: the class decision, logit > 0, i.e. 0.5.
    pub min_probability: f64,
    /// Components smaller than this many pixels are dropped (CAM speckle).
    pub min_component_area_px: u32,
    pub component_rule: ComponentRule,
    /// For `near_neck`: largest distance (px) from the projected neck to a component's nearest pixel.
    pub neck_max_distance_px: f64,
}

impl Default for MaskParams {
    fn default() -> Self {
        Self {
            sigma: 0.7,
            min_probability: 0.5,
            min_component_area_px: 20,
            component_rule: ComponentRule::NearNeck,
            neck_max_distance_px: 60.0,
        }
    }
}

/// Why a mask came out empty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EmptyReason {
    /// The classifier says there is no liquid.
    ClassifierNegative,
    /// No pixel reached sigma (or all components were below the minimum area).
    BelowThreshold,
    /// Components exist but none starts near the source container's neck.
    NoComponentNearNeck,
}

/// Result of the mask stage.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskResult {
    pub mask: Mask,
    /// Pixels at or above sigma before the component filter.
    pub raw_pixels: usize,
    /// Number of components above the minimum area, and how many were kept.
    pub components_found: usize,
    pub components_kept: usize,
    pub empty_reason: Option<EmptyReason>,
}

/// Thresholds a normalised image CAM: `cam >= sigma`.
pub fn threshold(cam: &ImageCam, sigma: f32) -> Mask {
    Mask { width: cam.width, height: cam.height, data: cam.values.iter().map(|&v| v >= sigma).collect() }
}

/// The full mask stage from a normalised image CAM and the classifier logit.
/// `neck_uv` is the projected source-container neck, when the pose puts it in front of the camera.
///
/// The gate keeps the frame when `sigmoid(logit) > min_probability`, evaluated as
/// `logit > ln(p / (1 - p))` so that the default 0.5 is exactly the reference's `logit > 0`.
pub fn mask_from_cam(cam: &ImageCam, logit: f32, neck_uv: Option<Point2<f64>>, p: &MaskParams) -> MaskResult {
    if !passes_gate(logit, p) {
        return MaskResult::classifier_negative(cam.width, cam.height);
    }
    filter_components(&threshold(cam, p.sigma as f32), neck_uv, p)
}

/// The classifier gate: `sigmoid(logit) > min_probability`.
pub fn passes_gate(logit: f32, p: &MaskParams) -> bool {
    let q = p.min_probability;
    (logit as f64) > (q / (1.0 - q)).ln()
}

impl MaskResult {
    /// The empty result of a frame the classifier calls liquid-free.
    pub fn classifier_negative(width: u32, height: u32) -> Self {
        MaskResult { mask: Mask::empty(width, height), raw_pixels: 0, components_found: 0, components_kept: 0, empty_reason: Some(EmptyReason::ClassifierNegative) }
    }
}

/// Connected components (8-connectivity) of a binary mask, the minimum area, and the component rule.
pub fn filter_components(raw: &Mask, neck_uv: Option<Point2<f64>>, p: &MaskParams) -> MaskResult {
    let raw_pixels = raw.count();
    let (w, h) = (raw.width, raw.height);
    let empty = |reason, found| MaskResult {
        mask: Mask::empty(w, h),
        raw_pixels,
        components_found: found,
        components_kept: 0,
        empty_reason: Some(reason),
    };
    if raw_pixels == 0 {
        return empty(EmptyReason::BelowThreshold, 0);
    }
    // Label only the bounding box of the set pixels: the stream covers a small part of the frame.
    let Some((u_lo, v_lo, u_hi, v_hi)) = raw.bounding_box() else {
        return empty(EmptyReason::BelowThreshold, 0);
    };
    // A one-pixel background border around the box: imageproc's labelling asserts on images of
    // a single pixel or a single row/column of set pixels (a one-pixel mask took the pipeline
    // down), and the border changes no component.
    let (bw, bh) = (u_hi - u_lo + 3, v_hi - v_lo + 3);
    let img = GrayImage::from_fn(bw, bh, |x, y| {
        let inside = (1..bw - 1).contains(&x) && (1..bh - 1).contains(&y);
        Luma([if inside && raw.get(u_lo + x - 1, v_lo + y - 1) { 255 } else { 0 }])
    });
    let labels = connected_components(&img, Connectivity::Eight, Luma([0u8]));
    // Per-label area and nearest distance to the neck.
    let n_labels = labels.pixels().map(|l| l.0[0]).max().unwrap_or(0) as usize;
    let mut area = vec![0u32; n_labels + 1];
    let mut nearest = vec![f64::INFINITY; n_labels + 1];
    for (x, y, l) in labels.enumerate_pixels() {
        let l = l.0[0] as usize;
        if l == 0 {
            continue;
        }
        area[l] += 1;
        if let Some(neck) = neck_uv {
            let (u, v) = ((u_lo + x) as f64 - 1.0, (v_lo + y) as f64 - 1.0);
            let d = ((u - neck.x).powi(2) + (v - neck.y).powi(2)).sqrt();
            if d < nearest[l] {
                nearest[l] = d;
            }
        }
    }
    let big: Vec<usize> = (1..=n_labels).filter(|&l| area[l] >= p.min_component_area_px).collect();
    if big.is_empty() {
        return empty(EmptyReason::BelowThreshold, 0);
    }
    let keep: Vec<usize> = match (p.component_rule, neck_uv) {
        (ComponentRule::All, _) => big.clone(),
        // Without a projected neck the near-neck rule cannot apply: fall back to the largest.
        (ComponentRule::Largest, _) | (ComponentRule::NearNeck, None) => {
            // Largest area; ties go to the lower label (first in raster order) for determinism.
            let best = big.iter().copied().max_by(|&a, &b| area[a].cmp(&area[b]).then(b.cmp(&a)));
            best.into_iter().collect()
        }
        (ComponentRule::NearNeck, Some(_)) => big.iter().copied().filter(|&l| nearest[l] <= p.neck_max_distance_px).collect(),
    };
    if keep.is_empty() {
        return empty(EmptyReason::NoComponentNearNeck, big.len());
    }
    let mut keep_label = vec![false; n_labels + 1];
    for &l in &keep {
        keep_label[l] = true;
    }
    let mut data = vec![false; w as usize * h as usize];
    for (x, y, l) in labels.enumerate_pixels() {
        // Border pixels are background (label 0, never kept), so x, y >= 1 here.
        if keep_label[l.0[0] as usize] {
            data[(v_lo + y - 1) as usize * w as usize + (u_lo + x - 1) as usize] = true;
        }
    }
    MaskResult {
        mask: Mask { width: w, height: h, data },
        raw_pixels,
        components_found: big.len(),
        components_kept: keep.len(),
        empty_reason: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask_from_rects(w: u32, h: u32, rects: &[(u32, u32, u32, u32)]) -> Mask {
        let mut m = Mask::empty(w, h);
        for &(u0, v0, u1, v1) in rects {
            for v in v0..v1 {
                for u in u0..u1 {
                    m.data[(v * w + u) as usize] = true;
                }
            }
        }
        m
    }

    /// One pixel, one row, one column, at the corners and edges of small and large masks: every
    /// such mask is filtered without a panic and keeps exactly its pixels under the `All` rule.
    #[test]
    fn tiny_and_thin_masks_do_not_panic() {
        let all = MaskParams { component_rule: ComponentRule::All, min_component_area_px: 1, ..MaskParams::default() };
        let near = MaskParams { min_component_area_px: 1, ..MaskParams::default() };
        for (w, h) in [(1, 1), (1, 2), (2, 1), (3, 3), (64, 48)] {
            let mut cases: Vec<Vec<(u32, u32)>> = Vec::new();
            for &(u, v) in &[(0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1), (w / 2, h / 2)] {
                cases.push(vec![(u, v)]);
            }
            cases.push((0..w).map(|u| (u, h - 1)).collect());
            cases.push((0..h).map(|v| (w - 1, v)).collect());
            for pts in cases {
                let mut m = Mask::empty(w, h);
                for &(u, v) in &pts {
                    m.data[(v * w + u) as usize] = true;
                }
                let r = filter_components(&m, None, &all);
                assert_eq!(r.mask, m, "{w}x{h} {pts:?}");
                let r = filter_components(&m, Some(Point2::new(0.0, 0.0)), &near);
                assert!(r.mask.count() <= m.count());
            }
        }
    }

    #[test]
    fn threshold_is_inclusive_at_sigma() {
        let cam = ImageCam { width: 3, height: 1, values: vec![0.69, 0.7, 0.71] };
        assert_eq!(threshold(&cam, 0.7).data, vec![false, true, true]);
    }

    #[test]
    fn classifier_gate_empties_mask() {
        let cam = ImageCam { width: 2, height: 1, values: vec![1.0, 1.0] };
        let p = MaskParams { min_component_area_px: 1, ..Default::default() };
        for (logit, kept) in [(-1.0, false), (0.0, false), (1e-30, true), (2.0, true)] {
            let r = mask_from_cam(&cam, logit, None, &p);
            assert_eq!(r.mask.count(), if kept { 2 } else { 0 }, "logit {logit}");
            assert_eq!(r.empty_reason.is_some(), !kept);
        }
        // min_probability 0.9 <=> logit > ln 9 = 2.197
        let p9 = MaskParams { min_probability: 0.9, ..p };
        assert_eq!(mask_from_cam(&cam, 2.1, None, &p9).empty_reason, Some(EmptyReason::ClassifierNegative));
        assert!(mask_from_cam(&cam, 2.3, None, &p9).empty_reason.is_none());
    }

    #[test]
    fn min_area_drops_speckle() {
        let m = mask_from_rects(50, 50, &[(0, 0, 2, 2), (10, 10, 20, 20)]);
        let p = MaskParams { min_component_area_px: 5, component_rule: ComponentRule::All, ..Default::default() };
        let r = filter_components(&m, None, &p);
        assert_eq!(r.mask.count(), 100);
        assert_eq!((r.components_found, r.components_kept), (1, 1));
    }

    #[test]
    fn near_neck_keeps_only_the_stream_component() {
        // Stream starting near the neck at (12, 5); a reflection far away.
        let m = mask_from_rects(100, 100, &[(10, 8, 14, 60), (70, 70, 90, 95)]);
        let p = MaskParams { min_component_area_px: 5, neck_max_distance_px: 10.0, ..Default::default() };
        let r = filter_components(&m, Some(Point2::new(12.0, 5.0)), &p);
        assert_eq!(r.mask.count(), 4 * 52);
        assert!(r.mask.get(12, 30) && !r.mask.get(80, 80));
        // Too strict: nothing near the neck.
        let p = MaskParams { neck_max_distance_px: 1.0, ..p };
        let r = filter_components(&m, Some(Point2::new(12.0, 5.0)), &p);
        assert_eq!(r.empty_reason, Some(EmptyReason::NoComponentNearNeck));
        assert_eq!(r.components_found, 2);
    }

    #[test]
    fn diagonal_pixels_are_one_component() {
        let mut m = Mask::empty(10, 10);
        for i in 0..10 {
            m.data[i * 10 + i] = true;
        }
        let p = MaskParams { min_component_area_px: 10, component_rule: ComponentRule::All, ..Default::default() };
        assert_eq!(filter_components(&m, None, &p).components_found, 1);
    }

    #[test]
    fn largest_rule_and_no_neck_fallback() {
        let m = mask_from_rects(60, 60, &[(0, 0, 5, 5), (20, 20, 40, 40)]);
        let p = MaskParams { min_component_area_px: 1, component_rule: ComponentRule::NearNeck, ..Default::default() };
        let r = filter_components(&m, None, &p);
        assert_eq!(r.mask.count(), 400);
        let p = MaskParams { component_rule: ComponentRule::Largest, ..p };
        assert_eq!(filter_components(&m, Some(Point2::new(0.0, 0.0)), &p).mask.count(), 400);
    }

    #[test]
    fn from_bytes_checks_length() {
        assert!(Mask::from_bytes(2, 2, &[0, 1, 2]).is_err());
        let m = Mask::from_bytes(2, 2, &[0, 1, 255, 0]).unwrap();
        assert_eq!(m.pixels(), vec![[1, 0], [0, 1]]);
    }
}
