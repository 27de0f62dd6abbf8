//! CAM -> binary liquid mask: threshold sigma, classifier gating, connected components with a
//! minimum area, and the rule that keeps the component(s) starting at the source container's neck.
//!
//! **Guided by the track** (`near_neck` only, when the pipeline's stream tracker has a track):
//! the tracker's landing and lowest points, predicted for this frame's stamp and projected into
//! the image, make a [`PredictedStream`], the polyline neck -> lowest point -> landing point in
//! pixels. A component above the minimum area is *consistent with the predicted stream* when the
//! median distance of its pixels to that polyline is at most `track_max_distance_px`. Then:
//!
//! * the near-neck components that are consistent are kept; a near-neck component that is not
//!   (a distractor beside the neck: a hand, a reflection on the container) is dropped and counted
//!   in [`MaskResult::components_rejected_by_track`];
//! * if no near-neck component is consistent but consistent components exist (the model missed
//!   the stream's upper part, so the stream does not start at the neck), every consistent
//!   component is kept: each lies along the predicted stream, and the stream's lower fragments
//!   are what the lowest and landing points are measured on;
//! * if no component is consistent, the mask is empty
//!   ([`EmptyReason::NoComponentNearTrack`]): a perception gap, which the tracker coasts through
//!   for at most `tracking.max_coast_ms` and then drops, after which the plain near-neck rule
//!   applies again (so a stream that really moved is re-acquired).
//!
//! Without a prediction (no track, tracking off, no projected neck, or the `largest` and `all`
//! rules) the component choice is exactly the plain rule.

use image::{GrayImage, Luma};
use imageproc::region_labelling::{connected_components, Connectivity};
use nalgebra::Point2;
use pourit_config::{KeyError, Section};
use serde::{Deserialize, Serialize};

use crate::cam::{pixels_at_least, CamOutput, ImageCam};
use crate::config_check::{bad, finite, in_open_unit, positive};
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

    /// The mean (u, v) of the set pixels; `None` when empty.
    pub fn centroid(&self) -> Option<[f64; 2]> {
        let px = self.pixels();
        if px.is_empty() {
            return None;
        }
        let n = px.len() as f64;
        let (su, sv) = px.iter().fold((0.0, 0.0), |(a, b), [u, v]| (a + f64::from(*u), b + f64::from(*v)));
        Some([su / n, sv / n])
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
    /// For `near_neck` with a track: largest median distance (px) of a component's pixels to the
    /// predicted stream (neck -> predicted lowest point -> predicted landing point) for the
    /// component to count as the stream (module docs). 25: a stream is a few pixels wide, the
    /// straight chord from the neck to the lowest point departs from the falling parabola by at
    /// most a quarter of the stream's height times its width over its length (11 px for a stream
    /// 100 px tall and 50 px wide, the median less), and a prediction a frame old is within
    /// millimetres, a few pixels at the sample's 0.7 m; a blob beside the neck lies farther.
    pub track_max_distance_px: f64,
}

impl Default for MaskParams {
    fn default() -> Self {
        Self {
            sigma: 0.7,
            min_probability: 0.5,
            min_component_area_px: 20,
            component_rule: ComponentRule::NearNeck,
            neck_max_distance_px: 60.0,
            track_max_distance_px: 25.0,
        }
    }
}

impl Section for MaskParams {
    const NAME: &'static str = "mask";

    fn validate(&self) -> Result<(), KeyError> {
        in_open_unit("mask.sigma", self.sigma)?;
        let mp = self.min_probability;
        if !(finite("mask.min_probability", mp)? >= 0.0 && mp <= 1.0) {
            return Err(bad("mask.min_probability", format!("must be in [0, 1], got {mp}")));
        }
        if self.min_component_area_px == 0 {
            return Err(bad("mask.min_component_area_px", "must be >= 1"));
        }
        positive("mask.neck_max_distance_px", self.neck_max_distance_px)?;
        positive("mask.track_max_distance_px", self.track_max_distance_px)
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
    /// Components exist but none lies along the stream the tracker predicts.
    NoComponentNearTrack,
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
    /// Near-neck components dropped because they are far from the predicted stream (0 without a
    /// prediction).
    pub components_rejected_by_track: usize,
    pub empty_reason: Option<EmptyReason>,
}

/// The stream the tracker predicts for this frame, in image pixels: the projected neck, then the
/// projected predicted lowest and landing points (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedStream {
    vertices_px: Vec<Point2<f64>>,
}

impl PredictedStream {
    /// A polyline through `vertices_px`; `None` unless at least two vertices are given and every
    /// coordinate is finite.
    pub fn new(vertices_px: Vec<Point2<f64>>) -> Option<Self> {
        (vertices_px.len() >= 2 && vertices_px.iter().all(|p| p.x.is_finite() && p.y.is_finite())).then_some(Self { vertices_px })
    }

    pub fn vertices_px(&self) -> &[Point2<f64>] {
        &self.vertices_px
    }

    /// Distance (px) from image point (u, v) to the nearest point of the polyline.
    pub fn distance_px(&self, u: f64, v: f64) -> f64 {
        self.vertices_px.windows(2).map(|s| segment_distance(u, v, &s[0], &s[1])).fold(f64::INFINITY, f64::min)
    }
}

/// Distance from (u, v) to the segment a-b (to a itself when a == b).
fn segment_distance(u: f64, v: f64, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((u - a.x) * dx + (v - a.y) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    ((u - a.x - t * dx).powi(2) + (v - a.y - t * dy).powi(2)).sqrt()
}

/// Thresholds a normalised image CAM: `cam >= sigma`.
pub fn threshold(cam: &ImageCam, sigma: f32) -> Mask {
    Mask { width: cam.width, height: cam.height, data: cam.values.iter().map(|&v| v >= sigma).collect() }
}

/// The liquid mask `cam_to_image(output) >= sigma` at image size, without building the dense CAM
/// (`crate::cam::pixels_at_least`: pixel for pixel the same as [`threshold`] of it).
pub fn mask_at_least(output: &CamOutput, width: u32, height: u32, sigma: f32) -> Result<Mask> {
    Ok(Mask { width, height, data: pixels_at_least(output, width, height, sigma)? })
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
        MaskResult {
            mask: Mask::empty(width, height),
            raw_pixels: 0,
            components_found: 0,
            components_kept: 0,
            components_rejected_by_track: 0,
            empty_reason: Some(EmptyReason::ClassifierNegative),
        }
    }
}

/// Connected components (8-connectivity) of a binary mask, the minimum area, and the component
/// rule, without a track: [`filter_components_guided`] with no prediction.
pub fn filter_components(raw: &Mask, neck_uv: Option<Point2<f64>>, p: &MaskParams) -> MaskResult {
    filter_components_guided(raw, neck_uv, None, p)
}

/// The component stage with the stream the tracker predicts for this frame, when there is one
/// (the rule is in the module docs; `None` is exactly [`filter_components`]).
pub fn filter_components_guided(raw: &Mask, neck_uv: Option<Point2<f64>>, predicted: Option<&PredictedStream>, p: &MaskParams) -> MaskResult {
    let raw_pixels = raw.count();
    let (w, h) = (raw.width, raw.height);
    let empty = |reason, found, rejected| MaskResult {
        mask: Mask::empty(w, h),
        raw_pixels,
        components_found: found,
        components_kept: 0,
        components_rejected_by_track: rejected,
        empty_reason: Some(reason),
    };
    if raw_pixels == 0 {
        return empty(EmptyReason::BelowThreshold, 0, 0);
    }
    // Label only the bounding box of the set pixels: the stream covers a small part of the frame.
    let Some((u_lo, v_lo, u_hi, v_hi)) = raw.bounding_box() else {
        return empty(EmptyReason::BelowThreshold, 0, 0);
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
    // The prediction only guides the near-neck rule, and needs the projected neck.
    let predicted = match (p.component_rule, neck_uv) {
        (ComponentRule::NearNeck, Some(_)) => predicted,
        _ => None,
    };
    // Per-label area, nearest distance to the neck and (with a prediction) every pixel's
    // distance to the predicted stream.
    let n_labels = labels.pixels().map(|l| l.0[0]).max().unwrap_or(0) as usize;
    let mut area = vec![0u32; n_labels + 1];
    let mut nearest = vec![f64::INFINITY; n_labels + 1];
    let mut to_track: Vec<Vec<f64>> = if predicted.is_some() { vec![Vec::new(); n_labels + 1] } else { Vec::new() };
    for (x, y, l) in labels.enumerate_pixels() {
        let l = l.0[0] as usize;
        if l == 0 {
            continue;
        }
        area[l] += 1;
        let (u, v) = ((u_lo + x) as f64 - 1.0, (v_lo + y) as f64 - 1.0);
        if let Some(neck) = neck_uv {
            let d = ((u - neck.x).powi(2) + (v - neck.y).powi(2)).sqrt();
            if d < nearest[l] {
                nearest[l] = d;
            }
        }
        if let Some(stream) = predicted {
            to_track[l].push(stream.distance_px(u, v));
        }
    }
    let big: Vec<usize> = (1..=n_labels).filter(|&l| area[l] >= p.min_component_area_px).collect();
    if big.is_empty() {
        return empty(EmptyReason::BelowThreshold, 0, 0);
    }
    let near_neck = |l: &usize| nearest[*l] <= p.neck_max_distance_px;
    let mut rejected_by_track = 0;
    let keep: Vec<usize> = match (p.component_rule, neck_uv, predicted) {
        (ComponentRule::All, _, _) => big.clone(),
        // Without a projected neck the near-neck rule cannot apply: fall back to the largest.
        (ComponentRule::Largest, _, _) | (ComponentRule::NearNeck, None, _) => {
            // Largest area; ties go to the lower label (first in raster order) for determinism.
            let best = big.iter().copied().max_by(|&a, &b| area[a].cmp(&area[b]).then(b.cmp(&a)));
            best.into_iter().collect()
        }
        (ComponentRule::NearNeck, Some(_), None) => big.iter().copied().filter(near_neck).collect(),
        (ComponentRule::NearNeck, Some(_), Some(_)) => {
            let consistent: Vec<usize> = big.iter().copied().filter(|&l| median(&mut to_track[l]) <= p.track_max_distance_px).collect();
            let near: Vec<usize> = consistent.iter().copied().filter(near_neck).collect();
            rejected_by_track = big.iter().filter(|l| near_neck(l) && !consistent.contains(l)).count();
            if near.is_empty() { consistent } else { near }
        }
    };
    if keep.is_empty() {
        let reason = if predicted.is_some() { EmptyReason::NoComponentNearTrack } else { EmptyReason::NoComponentNearNeck };
        return empty(reason, big.len(), rejected_by_track);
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
        components_rejected_by_track: rejected_by_track,
        empty_reason: None,
    }
}

/// The median of a non-empty list (the mean of the middle two for an even length); infinity
/// for an empty one. Reorders the list.
fn median(values: &mut [f64]) -> f64 {
    let n = values.len();
    if n == 0 {
        return f64::INFINITY;
    }
    let (_, &mut hi, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        return hi;
    }
    let lo = values[..n / 2].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    0.5 * (lo + hi)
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

    /// The scene of the track-guided tests, 120 x 130 px: the neck at (50, 10); the stream a
    /// vertical band 4 px wide (u 48..=51) from `v_top` down to v = 109; a
    /// distractor blob at u 80..=94, v 5..=19, whose nearest pixel (80, 10) is 30 px from the
    /// neck (inside the 60 px near-neck radius) and whose pixels lie 30..44 px from the line
    /// u = 50 (median 37 px, beyond the 25 px default).
    const NECK: (f64, f64) = (50.0, 10.0);
    fn stream_scene(v_top: u32, distractor: bool) -> Mask {
        let mut rects = vec![(48, v_top, 52, 110)];
        if distractor {
            rects.push((80, 5, 95, 20));
        }
        mask_from_rects(120, 130, &rects)
    }

    /// The prediction along the stream: neck -> lowest point (50, 100) -> landing (50, 125).
    fn along_the_stream() -> PredictedStream {
        PredictedStream::new(vec![Point2::new(NECK.0, NECK.1), Point2::new(50.0, 100.0), Point2::new(50.0, 125.0)]).unwrap()
    }

    fn stream_pixels(v_top: u32) -> usize {
        4 * (110 - v_top as usize)
    }

    #[test]
    fn predicted_stream_distance_is_the_distance_to_the_polyline() {
        let s = along_the_stream();
        // Beside the first segment, beyond the last vertex, before the first, on a vertex.
        assert_eq!(s.distance_px(53.0, 40.0), 3.0);
        assert_eq!(s.distance_px(50.0, 129.0), 4.0);
        assert_eq!(s.distance_px(53.0, 6.0), 5.0);
        assert_eq!(s.distance_px(50.0, 100.0), 0.0);
        // A bent polyline: the nearer segment counts.
        let bent = PredictedStream::new(vec![Point2::new(0.0, 0.0), Point2::new(10.0, 0.0), Point2::new(10.0, 10.0)]).unwrap();
        assert_eq!(bent.distance_px(7.0, 2.0), 2.0);
        assert_eq!(bent.distance_px(13.0, 5.0), 3.0);
        // Fewer than two vertices, or non-finite ones, are no polyline.
        assert!(PredictedStream::new(vec![Point2::new(0.0, 0.0)]).is_none());
        assert!(PredictedStream::new(vec![Point2::new(0.0, 0.0), Point2::new(f64::NAN, 1.0)]).is_none());
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut []), f64::INFINITY);
    }

    /// A distractor beside the neck is kept by the plain near-neck rule and dropped when the
    /// prediction points along the stream.
    #[test]
    fn track_drops_a_distractor_beside_the_neck() {
        let m = stream_scene(12, true);
        let p = MaskParams::default();
        let neck = Some(Point2::new(NECK.0, NECK.1));
        let plain = filter_components(&m, neck, &p);
        assert_eq!((plain.components_found, plain.components_kept, plain.components_rejected_by_track), (2, 2, 0));
        assert_eq!(plain.mask.count(), stream_pixels(12) + 15 * 15);
        let guided = filter_components_guided(&m, neck, Some(&along_the_stream()), &p);
        assert_eq!((guided.components_found, guided.components_kept, guided.components_rejected_by_track), (2, 1, 1));
        assert_eq!(guided.mask, stream_scene(12, false), "exactly the stream is kept");
        assert_eq!(guided.empty_reason, None);
    }

    /// A stream whose upper part the model missed (it starts 80 px below the neck, beyond the
    /// 60 px radius): the plain rule drops it, the guided rule keeps it, and a distractor beside
    /// the neck does not take its place.
    #[test]
    fn track_keeps_a_stream_whose_top_is_missing() {
        let p = MaskParams::default();
        let neck = Some(Point2::new(NECK.0, NECK.1));
        let m = stream_scene(90, false);
        assert_eq!(filter_components(&m, neck, &p).empty_reason, Some(EmptyReason::NoComponentNearNeck));
        let guided = filter_components_guided(&m, neck, Some(&along_the_stream()), &p);
        assert_eq!(guided.mask, m);
        assert_eq!((guided.components_kept, guided.components_rejected_by_track), (1, 0));
        // With the distractor: the plain rule keeps the distractor only; the guided rule the stream.
        let m = stream_scene(90, true);
        let plain = filter_components(&m, neck, &p);
        assert_eq!(plain.mask, mask_from_rects(120, 130, &[(80, 5, 95, 20)]));
        let guided = filter_components_guided(&m, neck, Some(&along_the_stream()), &p);
        assert_eq!(guided.mask, stream_scene(90, false));
        assert_eq!((guided.components_kept, guided.components_rejected_by_track), (1, 1));
    }

    /// Nothing along the prediction: empty, with its own reason; a tighter threshold than the
    /// stream's own spread drops the stream too (in every row its pixels are 2, 1, 0 and 1 px
    /// from the predicted line u = 50: median 1.0 px).
    #[test]
    fn track_with_nothing_along_it_empties_the_mask() {
        let neck = Some(Point2::new(NECK.0, NECK.1));
        let m = stream_scene(12, true);
        // A prediction from the neck to the lower left, away from both: the stream's pixels lie
        // 0.91 (v - 10) px from it (median about 45 px), the distractor's 30..46 px from the neck.
        let elsewhere = PredictedStream::new(vec![Point2::new(NECK.0, NECK.1), Point2::new(-60.0, 60.0)]).unwrap();
        let r = filter_components_guided(&m, neck, Some(&elsewhere), &MaskParams::default());
        assert_eq!(r.empty_reason, Some(EmptyReason::NoComponentNearTrack));
        assert_eq!((r.components_found, r.components_kept, r.components_rejected_by_track, r.mask.count()), (2, 0, 2, 0));
        let p = MaskParams { track_max_distance_px: 0.9, ..MaskParams::default() };
        assert_eq!(filter_components_guided(&m, neck, Some(&along_the_stream()), &p).empty_reason, Some(EmptyReason::NoComponentNearTrack));
        let p = MaskParams { track_max_distance_px: 1.0, ..MaskParams::default() };
        assert_eq!(filter_components_guided(&m, neck, Some(&along_the_stream()), &p).mask, stream_scene(12, false));
    }

    /// Without a prediction, and for the rules the prediction does not guide, the result is the
    /// plain rule's: the expected masks are written out from the scene, not from the old code.
    #[test]
    fn without_a_prediction_the_rule_is_unchanged() {
        let m = stream_scene(12, true);
        let neck = Some(Point2::new(NECK.0, NECK.1));
        let both = m.clone();
        let p = MaskParams::default();
        assert_eq!(filter_components_guided(&m, neck, None, &p).mask, both);
        assert_eq!(filter_components_guided(&m, neck, None, &p), filter_components(&m, neck, &p));
        // Largest: the stream (392 px) beats the distractor (225 px), prediction or not.
        let largest = MaskParams { component_rule: ComponentRule::Largest, ..p };
        let elsewhere = PredictedStream::new(vec![Point2::new(NECK.0, NECK.1), Point2::new(87.0, 12.0)]).unwrap();
        assert_eq!(filter_components_guided(&m, neck, Some(&elsewhere), &largest).mask, stream_scene(12, false));
        let all = MaskParams { component_rule: ComponentRule::All, ..p };
        assert_eq!(filter_components_guided(&m, neck, Some(&along_the_stream()), &all).mask, both);
        // No projected neck: the near-neck rule falls back to the largest, prediction or not.
        assert_eq!(filter_components_guided(&m, None, Some(&elsewhere), &p).mask, stream_scene(12, false));
    }

    #[test]
    fn from_bytes_checks_length() {
        assert!(Mask::from_bytes(2, 2, &[0, 1, 2]).is_err());
        let m = Mask::from_bytes(2, 2, &[0, 1, 255, 0]).unwrap();
        assert_eq!(m.pixels(), vec![[1, 0], [0, 1]]);
    }
}
