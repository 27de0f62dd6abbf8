//! A transform buffer as tf2 keeps one: frames in a tree of any depth, fed by `/tf` (dynamic
//! edges, a bounded history each) and `/tf_static` (edges valid at any time); `lookup(target <-
//! source, at)` composes the chain through the frames' common ancestor, interpolating every dynamic
//! edge between the two samples around `at` (linear translation, slerp rotation).
//!
//! Pure: no clock, no I/O; time comes in as nanoseconds. Errors carry the frames and times and are
//! named the way tf2 users know them (unknown frame, frames not connected, extrapolation into the
//! past / future and by how much), each with a kind name for counting.

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// The buffer's limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TfConfig {
    /// How much history each dynamic edge keeps behind its newest sample (ns). tf2's default: 10 s.
    pub cache_ns: u64,
    /// How far a lookup may reach beyond an edge's oldest or newest sample, using that sample
    /// as it is (ns). tf2 itself allows none (0).
    pub max_extrapolation_ns: u64,
}

impl Default for TfConfig {
    fn default() -> Self {
        Self { cache_ns: 10_000_000_000, max_extrapolation_ns: 0 }
    }
}

/// Why a transform could not be stored or looked up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TfError {
    #[error("\"{frame}\" passed to lookup does not exist")]
    UnknownFrame { frame: String },
    #[error("could not find a connection between \"{target_frame}\" and \"{source_frame}\" because they are not part of the same tree")]
    NotConnected { target_frame: String, source_frame: String },
    #[error("lookup would require extrapolation into the past: requested {at_ns} ns, but the earliest data of {parent} -> {child} is at {earliest_ns} ns ({by_ns} ns before it)")]
    ExtrapolationPast { parent: String, child: String, at_ns: u64, earliest_ns: u64, by_ns: u64 },
    #[error("lookup would require extrapolation into the future: requested {at_ns} ns, but the latest data of {parent} -> {child} is at {latest_ns} ns ({by_ns} ns after it)")]
    ExtrapolationFuture { parent: String, child: String, at_ns: u64, latest_ns: u64, by_ns: u64 },
    #[error("{parent} -> {child} would close a loop in the tree")]
    Loop { parent: String, child: String },
    #[error("{parent} -> {child} at {stamp_ns} ns is older than its edge's history ({cache_ns} ns behind {latest_ns} ns): ignored")]
    OldData { parent: String, child: String, stamp_ns: u64, latest_ns: u64, cache_ns: u64 },
    #[error("invalid frame name {frame:?} (empty, or the same frame as its parent)")]
    InvalidFrame { frame: String },
}

impl TfError {
    /// A short kind name for counting.
    pub fn kind(&self) -> &'static str {
        match self {
            TfError::UnknownFrame { .. } => "tf_unknown_frame",
            TfError::NotConnected { .. } => "tf_not_connected",
            TfError::ExtrapolationPast { .. } => "tf_extrapolation_past",
            TfError::ExtrapolationFuture { .. } => "tf_extrapolation_future",
            TfError::Loop { .. } => "tf_loop",
            TfError::OldData { .. } => "tf_old_data",
            TfError::InvalidFrame { .. } => "tf_invalid_frame",
        }
    }
}

/// A frame's edge to its parent: `parent_from_child`, static or a time series.
#[derive(Debug, Clone)]
enum Edge {
    /// The transform and the stamp it was published with.
    Static(Isometry3<f64>, u64),
    Dynamic(VecDeque<(u64, Isometry3<f64>)>),
}

#[derive(Debug, Clone)]
struct Node {
    parent: String,
    edge: Edge,
}

/// The buffer (module docs).
#[derive(Debug, Clone, Default)]
pub struct TfBuffer {
    cfg: TfConfig,
    /// child frame -> its edge to its parent. A frame that is only ever a parent is a root.
    nodes: BTreeMap<String, Node>,
}

/// A frame name as tf2 compares them: without a leading '/'.
fn strip(frame: &str) -> &str {
    frame.strip_prefix('/').unwrap_or(frame)
}

/// Linear translation, slerp rotation (the shorter arc), `s` in [0, 1].
fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let (qa, mut qb) = (a.rotation, b.rotation);
    if qa.coords.dot(&qb.coords) < 0.0 {
        qb = UnitQuaternion::new_unchecked(-qb.into_inner());
    }
    // slerp is undefined only for opposite quaternions, excluded by the sign flip above
    let q = qa.try_slerp(&qb, s, 1e-12).unwrap_or(qa);
    Isometry3::from_parts(Translation3::from(t), q)
}

impl TfBuffer {
    pub fn new(cfg: TfConfig) -> Self {
        Self { cfg, nodes: BTreeMap::new() }
    }

    pub fn config(&self) -> &TfConfig {
        &self.cfg
    }

    /// Whether a frame is known (as a child or as a parent).
    pub fn has_frame(&self, frame: &str) -> bool {
        let f = strip(frame);
        self.nodes.contains_key(f) || self.nodes.values().any(|n| n.parent == f)
    }

    /// The root of a frame's tree (the frame itself when it has no parent).
    pub fn root_of(&self, frame: &str) -> String {
        let mut f = strip(frame);
        while let Some(n) = self.nodes.get(f) {
            f = n.parent.as_str();
        }
        f.to_string()
    }

    /// Whether the edge from `frame` to its parent is static (`None`: a root or unknown frame).
    pub fn is_static_edge(&self, frame: &str) -> Option<bool> {
        self.nodes.get(strip(frame)).map(|n| matches!(n.edge, Edge::Static(..)))
    }

    /// A frame's parent, if it has one.
    pub fn parent(&self, frame: &str) -> Option<&str> {
        self.nodes.get(strip(frame)).map(|n| n.parent.as_str())
    }

    /// Stores `parent_from_child` at `stamp_ns` (a `/tf` sample) or for all time (`is_static`,
    /// a `/tf_static` one). A child takes the parent of its newest sample: a new parent replaces
    /// the edge and its history (as when a cup is handed from one gripper to another).
    pub fn set_transform(&mut self, parent: &str, child: &str, stamp_ns: u64, parent_from_child: Isometry3<f64>, is_static: bool) -> Result<(), TfError> {
        let (parent, child) = (strip(parent), strip(child));
        if parent.is_empty() || child.is_empty() || parent == child {
            return Err(TfError::InvalidFrame { frame: if child.is_empty() || parent == child { child.to_string() } else { parent.to_string() } });
        }
        // a loop: the child is an ancestor of the parent
        let mut up = Some(parent);
        while let Some(f) = up {
            if f == child {
                return Err(TfError::Loop { parent: parent.into(), child: child.into() });
            }
            up = self.nodes.get(f).map(|n| n.parent.as_str());
        }
        let reparent = self.nodes.get(child).is_none_or(|n| n.parent != parent);
        if is_static {
            self.nodes.insert(child.into(), Node { parent: parent.into(), edge: Edge::Static(parent_from_child, stamp_ns) });
            return Ok(());
        }
        let cache_ns = self.cfg.cache_ns;
        let node = self.nodes.entry(child.into()).or_insert_with(|| Node { parent: parent.into(), edge: Edge::Dynamic(VecDeque::new()) });
        if reparent || matches!(node.edge, Edge::Static(..)) {
            *node = Node { parent: parent.into(), edge: Edge::Dynamic(VecDeque::new()) };
        }
        let Edge::Dynamic(h) = &mut node.edge else { unreachable!("made dynamic above") };
        if let Some(&(latest_ns, _)) = h.back() {
            if stamp_ns + cache_ns < latest_ns {
                return Err(TfError::OldData { parent: parent.into(), child: child.into(), stamp_ns, latest_ns, cache_ns });
            }
        }
        // keep the samples in stamp order; a second sample at one stamp replaces the first
        let i = h.partition_point(|(t, _)| *t < stamp_ns);
        if h.get(i).is_some_and(|(t, _)| *t == stamp_ns) {
            h[i].1 = parent_from_child;
        } else {
            h.insert(i, (stamp_ns, parent_from_child));
        }
        let newest = h.back().map_or(stamp_ns, |(t, _)| *t);
        while h.front().is_some_and(|(t, _)| t + cache_ns < newest) {
            h.pop_front();
        }
        Ok(())
    }

    /// `parent_from_child` of one edge at `at_ns`.
    fn edge_at(&self, child: &str, node: &Node, at_ns: u64) -> Result<Isometry3<f64>, TfError> {
        let h = match &node.edge {
            Edge::Static(p, _) => return Ok(*p),
            Edge::Dynamic(h) => h,
        };
        let (Some(&(first_ns, first)), Some(&(last_ns, last))) = (h.front(), h.back()) else {
            return Err(TfError::ExtrapolationPast { parent: node.parent.clone(), child: child.into(), at_ns, earliest_ns: 0, by_ns: 0 });
        };
        let tol = self.cfg.max_extrapolation_ns;
        if at_ns < first_ns {
            let by_ns = first_ns - at_ns;
            return if by_ns <= tol { Ok(first) } else { Err(TfError::ExtrapolationPast { parent: node.parent.clone(), child: child.into(), at_ns, earliest_ns: first_ns, by_ns }) };
        }
        if at_ns > last_ns {
            let by_ns = at_ns - last_ns;
            return if by_ns <= tol { Ok(last) } else { Err(TfError::ExtrapolationFuture { parent: node.parent.clone(), child: child.into(), at_ns, latest_ns: last_ns, by_ns }) };
        }
        let i = h.partition_point(|(t, _)| *t < at_ns);
        let (t1, p1) = h[i];
        if t1 == at_ns || i == 0 {
            return Ok(p1);
        }
        let (t0, p0) = h[i - 1];
        Ok(interpolate(&p0, &p1, (at_ns - t0) as f64 / (t1 - t0) as f64))
    }

    /// The chain from `frame` up to its root: (frame, its node) per edge.
    fn chain<'a>(&'a self, frame: &'a str) -> Vec<(&'a str, &'a Node)> {
        let mut out = Vec::new();
        let mut f = frame;
        while let Some(n) = self.nodes.get(f) {
            out.push((f, n));
            f = n.parent.as_str();
        }
        out
    }

    /// The newest time at which every dynamic edge between the two frames has data (tf2's
    /// "latest common time", asked for with time 0); `None` when the chain is all static.
    pub fn latest_common_time(&self, target: &str, source: &str) -> Result<Option<u64>, TfError> {
        let (up_t, up_s, (nt, ns)) = self.paths(strip(target), strip(source))?;
        Ok(Self::latest_of(&up_t[..nt], &up_s[..ns]))
    }

    /// The oldest of the newest samples of the dynamic edges on these chain parts.
    fn latest_of(a: &[(&str, &Node)], b: &[(&str, &Node)]) -> Option<u64> {
        a.iter().chain(b).filter_map(|(_, n)| match &n.edge {
            Edge::Dynamic(h) => Some(h.back().map_or(0, |(t, _)| *t)),
            Edge::Static(..) => None,
        }).min()
    }

    /// Both frames' chains to the root and how many edges of each lie below their common ancestor.
    #[allow(clippy::type_complexity)]
    fn paths<'a>(&'a self, target: &'a str, source: &'a str) -> Result<(Vec<(&'a str, &'a Node)>, Vec<(&'a str, &'a Node)>, (usize, usize)), TfError> {
        for f in [target, source] {
            if !self.has_frame(f) {
                return Err(TfError::UnknownFrame { frame: f.to_string() });
            }
        }
        let up_t = self.chain(target);
        let up_s = self.chain(source);
        // the frames on each path, from the frame itself to its root
        let frames = |start: &'a str, up: &[(&'a str, &'a Node)]| -> Vec<&'a str> {
            let mut v = vec![start];
            v.extend(up.iter().map(|(_, n)| n.parent.as_str()));
            v
        };
        let (ft, fs) = (frames(target, &up_t), frames(source, &up_s));
        for (i, f) in ft.iter().enumerate() {
            if let Some(j) = fs.iter().position(|g| g == f) {
                return Ok((up_t, up_s, (i, j)));
            }
        }
        Err(TfError::NotConnected { target_frame: target.to_string(), source_frame: source.to_string() })
    }

    /// When every edge between the two frames is static: the newest of their stamps (the time
    /// of the calibration the chain holds). `None` when an edge is dynamic.
    pub fn static_stamp(&self, target: &str, source: &str) -> Result<Option<u64>, TfError> {
        let (up_t, up_s, (nt, ns)) = self.paths(strip(target), strip(source))?;
        let mut newest = 0;
        for (_, n) in up_t[..nt].iter().chain(&up_s[..ns]) {
            match n.edge {
                Edge::Static(_, t) => newest = newest.max(t),
                Edge::Dynamic(_) => return Ok(None),
            }
        }
        Ok(Some(newest))
    }

    /// `target_from_source` at `at_ns` (None: the latest common time, tf2's time 0).
    pub fn lookup(&self, target: &str, source: &str, at_ns: Option<u64>) -> Result<Isometry3<f64>, TfError> {
        let (up_t, up_s, (nt, ns)) = self.paths(strip(target), strip(source))?;
        let at = match at_ns {
            Some(t) => t,
            None => Self::latest_of(&up_t[..nt], &up_s[..ns]).unwrap_or(0),
        };
        // ancestor_from_source and ancestor_from_target, composed edge by edge
        let mut a_from_s = Isometry3::identity();
        for (child, node) in up_s.iter().take(ns) {
            a_from_s = self.edge_at(child, node, at)? * a_from_s;
        }
        let mut a_from_t = Isometry3::identity();
        for (child, node) in up_t.iter().take(nt) {
            a_from_t = self.edge_at(child, node, at)? * a_from_t;
        }
        Ok(a_from_t.inverse() * a_from_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    const S: u64 = 1_000_000_000;

    fn iso(x: f64, y: f64, z: f64, axis: Vector3<f64>, angle: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_scaled_axis(axis.normalize() * angle))
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-12 && a.rotation.angle_to(&b.rotation) < 1e-12
    }

    /// base -> arm_base (static) -> tool0 (dynamic) -> cup (static); base -> camera (static).
    fn cell() -> TfBuffer {
        let mut b = TfBuffer::new(TfConfig::default());
        b.set_transform("base", "arm_base", 0, iso(0.1, 0.0, 0.0, Vector3::z(), 0.5), true).unwrap();
        b.set_transform("/arm_base", "tool0", 10 * S, iso(0.0, 0.0, 0.5, Vector3::x(), 0.0), false).unwrap();
        b.set_transform("arm_base", "tool0", 11 * S, iso(0.2, 0.0, 0.5, Vector3::x(), 1.0), false).unwrap();
        b.set_transform("tool0", "cup", 0, iso(0.0, 0.0, 0.1, Vector3::y(), 0.3), true).unwrap();
        b.set_transform("base", "camera", 0, iso(0.5, 0.5, 1.0, Vector3::new(1.0, 1.0, 0.0), 2.5), true).unwrap();
        b
    }

    #[test]
    fn a_chain_through_the_common_ancestor_composes_and_interpolates() {
        let b = cell();
        let at = 10 * S + S / 4;
        // analytic: the dynamic edge a quarter of the way (translation 0.05, rotation 0.25 rad about x)
        let tool = iso(0.05, 0.0, 0.5, Vector3::x(), 0.25);
        let base_from_cup = iso(0.1, 0.0, 0.0, Vector3::z(), 0.5) * tool * iso(0.0, 0.0, 0.1, Vector3::y(), 0.3);
        let camera_from_cup = iso(0.5, 0.5, 1.0, Vector3::new(1.0, 1.0, 0.0), 2.5).inverse() * base_from_cup;
        assert!(close(&b.lookup("camera", "cup", Some(at)).unwrap(), &camera_from_cup));
        assert!(close(&b.lookup("cup", "camera", Some(at)).unwrap(), &camera_from_cup.inverse()));
        assert!(close(&b.lookup("cup", "cup", Some(at)).unwrap(), &Isometry3::identity()));
        // static only: any time
        assert!(close(&b.lookup("base", "camera", Some(3)).unwrap(), &iso(0.5, 0.5, 1.0, Vector3::new(1.0, 1.0, 0.0), 2.5)));
        // time 0: the latest common time, the dynamic edge's newest sample
        assert_eq!(b.latest_common_time("camera", "cup").unwrap(), Some(11 * S));
        assert!(close(&b.lookup("arm_base", "tool0", None).unwrap(), &iso(0.2, 0.0, 0.5, Vector3::x(), 1.0)));
    }

    #[test]
    fn every_error_names_its_frames_and_times() {
        let mut b = cell();
        assert_eq!(b.lookup("camera", "nowhere", Some(10 * S)).unwrap_err(), TfError::UnknownFrame { frame: "nowhere".into() });
        b.set_transform("world", "tag", 0, Isometry3::identity(), true).unwrap();
        let e = b.lookup("camera", "tag", Some(10 * S)).unwrap_err();
        assert_eq!(e, TfError::NotConnected { target_frame: "camera".into(), source_frame: "tag".into() });
        assert_eq!(e.kind(), "tf_not_connected");
        let e = b.lookup("camera", "cup", Some(9 * S)).unwrap_err();
        assert_eq!(e, TfError::ExtrapolationPast { parent: "arm_base".into(), child: "tool0".into(), at_ns: 9 * S, earliest_ns: 10 * S, by_ns: S });
        let e = b.lookup("cup", "base", Some(11 * S + 5)).unwrap_err();
        assert_eq!(e, TfError::ExtrapolationFuture { parent: "arm_base".into(), child: "tool0".into(), at_ns: 11 * S + 5, latest_ns: 11 * S, by_ns: 5 });
        assert!(e.to_string().contains("extrapolation into the future"), "{e}");
        assert_eq!(b.set_transform("cup", "base", 0, Isometry3::identity(), true).unwrap_err(), TfError::Loop { parent: "cup".into(), child: "base".into() });
        assert_eq!(b.set_transform("a", "a", 0, Isometry3::identity(), true).unwrap_err().kind(), "tf_invalid_frame");
    }

    #[test]
    fn the_extrapolation_tolerance_uses_the_nearest_sample() {
        let mut b = cell();
        b.cfg.max_extrapolation_ns = 5;
        assert!(close(&b.lookup("arm_base", "tool0", Some(11 * S + 5)).unwrap(), &iso(0.2, 0.0, 0.5, Vector3::x(), 1.0)));
        assert!(b.lookup("arm_base", "tool0", Some(11 * S + 6)).is_err());
    }

    #[test]
    fn the_history_is_bounded_and_old_data_refused() {
        let mut b = TfBuffer::new(TfConfig { cache_ns: 2 * S, max_extrapolation_ns: 0 });
        for k in 0..=10 {
            b.set_transform("a", "b", k * S, iso(k as f64, 0.0, 0.0, Vector3::z(), 0.0), false).unwrap();
        }
        // samples 8, 9, 10 kept
        assert!(b.lookup("a", "b", Some(8 * S)).is_ok());
        assert!(matches!(b.lookup("a", "b", Some(7 * S)), Err(TfError::ExtrapolationPast { earliest_ns, .. }) if earliest_ns == 8 * S));
        assert!(matches!(b.set_transform("a", "b", 7 * S, Isometry3::identity(), false), Err(TfError::OldData { .. })));
        // out of order within the history: inserted in place
        b.set_transform("a", "b", 9 * S + S / 2, iso(100.0, 0.0, 0.0, Vector3::z(), 0.0), false).unwrap();
        assert!((b.lookup("a", "b", Some(9 * S + S / 2)).unwrap().translation.x - 100.0).abs() < 1e-12);
    }

    #[test]
    fn slerp_takes_the_shorter_arc() {
        let a = iso(0.0, 0.0, 0.0, Vector3::z(), 3.0);
        let mut b = a;
        b.rotation = UnitQuaternion::new_unchecked(-iso(0.0, 0.0, 0.0, Vector3::z(), -3.0).rotation.into_inner());
        // 3 rad and -3 rad about z are 2 pi - 6 = 0.283 rad apart the short way, through pi
        let mid = interpolate(&a, &b, 0.5);
        assert!((mid.rotation.angle() - std::f64::consts::PI).abs() < 1e-9, "{}", mid.rotation.angle());
    }
}
