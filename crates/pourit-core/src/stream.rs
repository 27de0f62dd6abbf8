//! Skeleton -> the ordered 2D polyline of the stream.
//!
//! The skeleton pixels form a graph (8-neighbourhood, edge lengths 1 and sqrt 2). The stream is
//! the longest shortest-path through that graph (found by a double Dijkstra sweep, exact on the
//! tree-shaped skeletons thinning produces), oriented so that it starts at the end nearest the
//! source container's neck, then simplified with Ramer-Douglas-Peucker.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use nalgebra::Point2;
use pourit_config::{KeyError, Section};
use serde::{Deserialize, Serialize};

use crate::config_check::{bad, non_negative};
use crate::mask::Mask;

/// Parameters of the stream stage (robot.toml `[stream]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StreamParams {
    /// Ramer-Douglas-Peucker tolerance in pixels. HAMSTER uses 0.05 in normalised units, far too
    /// coarse for a stream a few pixels wide; 1.5 px keeps the stream's curvature.
    pub rdp_epsilon_px: f64,
    /// Skeleton paths with fewer pixels than this are not a stream.
    pub min_path_pixels: usize,
}

impl Default for StreamParams {
    fn default() -> Self {
        Self { rdp_epsilon_px: 1.5, min_path_pixels: 5 }
    }
}

impl Section for StreamParams {
    const NAME: &'static str = "stream";

    fn validate(&self) -> Result<(), KeyError> {
        non_negative("stream.rdp_epsilon_px", self.rdp_epsilon_px)?;
        if self.min_path_pixels < 2 {
            return Err(bad("stream.min_path_pixels", format!("must be >= 2, got {}", self.min_path_pixels)));
        }
        Ok(())
    }
}

/// The stream's 2D polyline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Polyline2 {
    /// Every skeleton pixel on the path, in order from the neck end (u, v).
    pub path_px: Vec<[u32; 2]>,
    /// RDP-simplified vertices in pixel coordinates (a subset of `path_px`, same order).
    pub vertices_px: Vec<[f64; 2]>,
    /// The vertices in normalised image coordinates: x = (u + 0.5) / width, y = (v + 0.5) / height,
    /// both in [0, 1] (HAMSTER's 2D path format).
    pub vertices_normalised: Vec<[f64; 2]>,
    /// Path length in pixels (sum of the unsimplified path's steps).
    pub length_px: f64,
}

const ORTHO: u64 = 1000;
const DIAG: u64 = 1414; // sqrt(2) * 1000, integer for deterministic tie-breaking

/// Graph of skeleton pixels.
struct SkeletonGraph {
    pixels: Vec<[u32; 2]>,
    adjacency: Vec<Vec<(usize, u64)>>,
}

impl SkeletonGraph {
    fn new(skeleton: &Mask) -> Self {
        let pixels = skeleton.pixels();
        // Index over the skeleton's bounding box (small) rather than the whole frame.
        let (u_lo, v_lo) = pixels.iter().fold((u32::MAX, u32::MAX), |(a, b), p| (a.min(p[0]), b.min(p[1])));
        let (u_hi, v_hi) = pixels.iter().fold((0, 0), |(a, b), p| (a.max(p[0]), b.max(p[1])));
        let bw = if pixels.is_empty() { 0 } else { (u_hi - u_lo + 1) as i64 };
        let bh = if pixels.is_empty() { 0 } else { (v_hi - v_lo + 1) as i64 };
        let mut index = vec![usize::MAX; (bw * bh) as usize];
        let local = |u: u32, v: u32| ((v - v_lo) as i64 * bw + (u - u_lo) as i64) as usize;
        for (i, &[u, v]) in pixels.iter().enumerate() {
            index[local(u, v)] = i;
        }
        let adjacency = pixels
            .iter()
            .map(|&[u, v]| {
                let mut nb = Vec::with_capacity(8);
                let (x, y) = ((u - u_lo) as i64, (v - v_lo) as i64);
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        if dx == 0 && dy == 0 {
                            continue;
                        }
                        let (nx, ny) = (x + dx, y + dy);
                        if nx < 0 || ny < 0 || nx >= bw || ny >= bh {
                            continue;
                        }
                        let j = index[(ny * bw + nx) as usize];
                        if j != usize::MAX {
                            nb.push((j, if dx == 0 || dy == 0 { ORTHO } else { DIAG }));
                        }
                    }
                }
                nb
            })
            .collect();
        Self { pixels, adjacency }
    }

    /// Dijkstra from `start`: distances and predecessors (usize::MAX when unreachable).
    fn dijkstra(&self, start: usize) -> (Vec<u64>, Vec<usize>) {
        let n = self.pixels.len();
        let mut dist = vec![u64::MAX; n];
        let mut prev = vec![usize::MAX; n];
        let mut heap = BinaryHeap::new();
        dist[start] = 0;
        heap.push(Reverse((0u64, start)));
        while let Some(Reverse((d, i))) = heap.pop() {
            if d > dist[i] {
                continue;
            }
            for &(j, w) in &self.adjacency[i] {
                let nd = d + w;
                if nd < dist[j] {
                    dist[j] = nd;
                    prev[j] = i;
                    heap.push(Reverse((nd, j)));
                }
            }
        }
        (dist, prev)
    }

    /// Farthest reachable node; ties go to the lowest index (raster order).
    fn farthest(dist: &[u64]) -> (usize, u64) {
        let mut best = (0, 0);
        for (i, &d) in dist.iter().enumerate() {
            if d != u64::MAX && d > best.1 {
                best = (i, d);
            }
        }
        best
    }
}

/// The longest path through the skeleton, oriented from the end nearest `neck_uv` (or, without a
/// neck, from the upper end: liquid falls down the image in the reference setups).
///
/// When the skeleton has several components, the one with the longest path wins.
pub fn longest_path(skeleton: &Mask, neck_uv: Option<Point2<f64>>) -> Vec<[u32; 2]> {
    let g = SkeletonGraph::new(skeleton);
    let n = g.pixels.len();
    let mut seen = vec![false; n];
    let mut best: (u64, Vec<usize>) = (0, Vec::new());
    for seed in 0..n {
        if seen[seed] {
            continue;
        }
        let (d0, _) = g.dijkstra(seed);
        for (i, d) in d0.iter().enumerate() {
            if *d != u64::MAX {
                seen[i] = true;
            }
        }
        let (a, _) = SkeletonGraph::farthest(&d0);
        let (da, prev) = g.dijkstra(a);
        let (b, len) = SkeletonGraph::farthest(&da);
        if best.1.is_empty() || len > best.0 {
            let mut path = vec![b];
            let mut cur = b;
            while cur != a {
                cur = prev[cur];
                path.push(cur);
            }
            best = (len, path);
        }
    }
    let mut path: Vec<[u32; 2]> = best.1.into_iter().map(|i| g.pixels[i]).collect();
    if let (Some(first), Some(last)) = (path.first().copied(), path.last().copied()) {
        let flip = match neck_uv {
            Some(neck) => {
                let d = |p: [u32; 2]| (p[0] as f64 - neck.x).powi(2) + (p[1] as f64 - neck.y).powi(2);
                d(last) < d(first)
            }
            None => last[1] < first[1],
        };
        if flip {
            path.reverse();
        }
    }
    path
}

/// Ramer-Douglas-Peucker simplification: indices of the kept points (first and last always kept).
pub fn rdp_indices(points: &[[f64; 2]], epsilon: f64) -> Vec<usize> {
    let n = points.len();
    if n <= 2 {
        return (0..n).collect();
    }
    let mut keep = vec![false; n];
    keep[0] = true;
    keep[n - 1] = true;
    let mut stack = vec![(0usize, n - 1)];
    while let Some((s, e)) = stack.pop() {
        if e <= s + 1 {
            continue;
        }
        let (a, b) = (points[s], points[e]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = (dx * dx + dy * dy).sqrt();
        let mut far = (s, -1.0f64);
        for (i, p) in points.iter().enumerate().take(e).skip(s + 1) {
            let d = if len == 0.0 {
                ((p[0] - a[0]).powi(2) + (p[1] - a[1]).powi(2)).sqrt()
            } else {
                ((p[0] - a[0]) * dy - (p[1] - a[1]) * dx).abs() / len
            };
            if d > far.1 {
                far = (i, d);
            }
        }
        if far.1 > epsilon {
            keep[far.0] = true;
            stack.push((s, far.0));
            stack.push((far.0, e));
        }
    }
    (0..n).filter(|&i| keep[i]).collect()
}

/// The stream polyline from a skeleton; `None` when the longest path is shorter than
/// `min_path_pixels`.
pub fn polyline(skeleton: &Mask, neck_uv: Option<Point2<f64>>, p: &StreamParams) -> Option<Polyline2> {
    let path = longest_path(skeleton, neck_uv);
    if path.len() < p.min_path_pixels.max(1) {
        return None;
    }
    let pts: Vec<[f64; 2]> = path.iter().map(|&[u, v]| [u as f64, v as f64]).collect();
    let length_px = pts.windows(2).map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt()).sum();
    let vertices_px: Vec<[f64; 2]> = rdp_indices(&pts, p.rdp_epsilon_px).into_iter().map(|i| pts[i]).collect();
    let (w, h) = (skeleton.width as f64, skeleton.height as f64);
    let vertices_normalised = vertices_px.iter().map(|&[u, v]| [(u + 0.5) / w, (v + 0.5) / h]).collect();
    Some(Polyline2 { path_px: path, vertices_px, vertices_normalised, length_px })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask_with(w: u32, h: u32, px: &[[u32; 2]]) -> Mask {
        let mut m = Mask::empty(w, h);
        for &[u, v] in px {
            m.data[(v * w + u) as usize] = true;
        }
        m
    }

    #[test]
    fn straight_line_ordered_from_neck() {
        let px: Vec<[u32; 2]> = (5..25).map(|v| [10, v]).collect();
        let m = mask_with(30, 30, &px);
        let path = longest_path(&m, Some(Point2::new(10.0, 30.0)));
        assert_eq!(path.first(), Some(&[10, 24]));
        assert_eq!(path.last(), Some(&[10, 5]));
        assert_eq!(path.len(), 20);
        let path = longest_path(&m, Some(Point2::new(10.0, 0.0)));
        assert_eq!(path.first(), Some(&[10, 5]));
    }

    #[test]
    fn branch_is_ignored_longest_path_kept() {
        // An L: vertical 0..30 at u=5, plus a short spur of 4 px to the right at v=10.
        let mut px: Vec<[u32; 2]> = (0..30).map(|v| [5, v]).collect();
        px.extend((6..10).map(|u| [u, 10]));
        let m = mask_with(40, 40, &px);
        let path = longest_path(&m, Some(Point2::new(5.0, -3.0)));
        assert_eq!(path.len(), 30);
        assert_eq!(path[0], [5, 0]);
        assert_eq!(path[29], [5, 29]);
    }

    #[test]
    fn longest_component_wins() {
        let mut px: Vec<[u32; 2]> = (0..8).map(|u| [u, 2]).collect();
        px.extend((0..20).map(|u| [u, 20]));
        let m = mask_with(30, 30, &px);
        let path = longest_path(&m, None);
        assert_eq!(path.len(), 20);
        assert!(path.iter().all(|p| p[1] == 20));
    }

    #[test]
    fn diagonal_steps_measure_sqrt2() {
        let px: Vec<[u32; 2]> = (0..11).map(|i| [i, i]).collect();
        let pl = polyline(&mask_with(20, 20, &px), Some(Point2::new(0.0, 0.0)), &StreamParams::default()).unwrap();
        assert!((pl.length_px - 10.0 * 2f64.sqrt()).abs() < 1e-12);
        // A straight line simplifies to its two ends.
        assert_eq!(pl.vertices_px, vec![[0.0, 0.0], [10.0, 10.0]]);
        assert_eq!(pl.vertices_normalised[1], [10.5 / 20.0, 10.5 / 20.0]);
    }

    #[test]
    fn rdp_on_hand_made_shapes() {
        // A "V": corner must survive, collinear points go.
        let pts: Vec<[f64; 2]> = (0..=10).map(|i| [i as f64, if i <= 5 { i as f64 } else { 10.0 - i as f64 }]).collect();
        assert_eq!(rdp_indices(&pts, 0.5), vec![0, 5, 10]);
        // Small wiggle below epsilon is removed, above is kept.
        let wiggle = vec![[0.0, 0.0], [5.0, 0.4], [10.0, 0.0]];
        assert_eq!(rdp_indices(&wiggle, 0.5), vec![0, 2]);
        assert_eq!(rdp_indices(&wiggle, 0.3), vec![0, 1, 2]);
        assert_eq!(rdp_indices(&[[1.0, 1.0]], 1.0), vec![0]);
        // Closed loop (first == last): distance to the point, not to a zero-length line.
        let loop_pts = vec![[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 0.0]];
        assert_eq!(rdp_indices(&loop_pts, 1.0), vec![0, 1, 2, 3]);
        assert_eq!(rdp_indices(&loop_pts, 2.5), vec![0, 2, 3]);
    }

    #[test]
    fn too_short_is_none() {
        let m = mask_with(10, 10, &[[1, 1], [2, 2]]);
        assert!(polyline(&m, None, &StreamParams::default()).is_none());
        assert!(polyline(&Mask::empty(4, 4), None, &StreamParams::default()).is_none());
    }

    #[test]
    fn without_neck_starts_at_top() {
        let px: Vec<[u32; 2]> = (3..15).map(|v| [4, v]).collect();
        let path = longest_path(&mask_with(10, 20, &px), None);
        assert_eq!(path[0], [4, 3]);
    }
}
