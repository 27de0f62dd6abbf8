"""The transform buffer's reference (tests/fixtures/tf_reference.json): a small tf tree with
dynamic edges sampled at irregular, unaligned times and static edges, and lookups whose answers
come from SciPy (scipy.spatial.transform: Slerp for the rotations, numpy.interp for the
translations), composed through the frames' common ancestor by hand. The Rust buffer
(crates/pourit-ros2, tests/tf_reference.rs) must give the same transforms.

    python scripts/make-tf-reference.py            # writes the fixture
    python scripts/make-tf-reference.py --check    # exit 1 if the committed one differs (tests/test_tf_reference.py)
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

OUT = Path(__file__).resolve().parents[1] / "tests/fixtures/tf_reference.json"
T0 = 1_767_225_600_000_000_000  # 2026-01-01, ns


def make() -> dict:
    rng = np.random.default_rng(29)
    # map -> odom (dynamic, 10 Hz), odom -> base (dynamic, 100 Hz, jittered), base -> camera (static),
    # odom -> tag (dynamic, 30 Hz, offset), tag -> target (static)
    edges = []

    def dynamic(parent, child, period_ns, n, jitter_ns, offset_ns):
        times = T0 + offset_ns + np.arange(n) * period_ns + rng.integers(0, jitter_ns + 1, n)
        rots = Rotation.from_rotvec(rng.normal(0, 1.2, (n, 3)))
        trans = rng.normal(0, 0.5, (n, 3))
        edges.append({"parent": parent, "child": child, "static": False,
                      "samples": [{"stamp_ns": int(t), "t": tr.tolist(), "q": r.as_quat().tolist()} for t, tr, r in zip(times, trans, rots)]})
        return times, trans, rots

    def static(parent, child):
        r, tr = Rotation.from_rotvec(rng.normal(0, 1.0, 3)), rng.normal(0, 0.3, 3)
        edges.append({"parent": parent, "child": child, "static": True, "samples": [{"stamp_ns": 0, "t": tr.tolist(), "q": r.as_quat().tolist()}]})
        return tr, r

    dyn = {("map", "odom"): dynamic("map", "odom", 100_000_000, 12, 0, 0),
           ("odom", "base"): dynamic("odom", "base", 10_000_000, 110, 3_000_000, 1_000_000),
           ("odom", "tag"): dynamic("odom", "tag", 33_333_333, 34, 0, 7_000_000)}
    sta = {("base", "camera"): static("base", "camera"), ("tag", "target"): static("tag", "target")}

    def at(edge, t):
        if edge in sta:
            tr, r = sta[edge]
            return tr, r
        times, trans, rots = dyn[edge]
        rel = (times - T0).astype(np.float64)  # integer ns first: float64 cannot hold an epoch stamp to the ns
        r = Slerp(rel, rots)([float(t - T0)])[0]
        tr = np.array([np.interp(float(t - T0), rel, trans[:, k]) for k in range(3)])
        return tr, r

    def compose(a, b):  # a * b, (translation, rotation)
        return a[0] + a[1].apply(b[0]), a[1] * b[1]

    def inv(a):
        r = a[1].inv()
        return -r.apply(a[0]), r

    lo = max(dyn[e][0][0] for e in dyn)
    hi = min(dyn[e][0][-1] for e in dyn)
    queries = []
    for t in rng.integers(lo, hi, 40):
        odom_from_camera = compose(at(("odom", "base"), t), at(("base", "camera"), t))
        odom_from_target = compose(at(("odom", "tag"), t), at(("tag", "target"), t))
        camera_from_target = compose(inv(odom_from_camera), odom_from_target)
        map_from_target = compose(at(("map", "odom"), t), odom_from_target)
        for target, source, x in [("camera", "target", camera_from_target), ("target", "camera", inv(camera_from_target)),
                                  ("map", "target", map_from_target), ("base", "camera", sta[("base", "camera")])]:
            queries.append({"target": target, "source": source, "at_ns": int(t), "t": x[0].tolist(), "q": x[1].as_quat().tolist()})
    return {"about": "tf buffer reference: scripts/make-tf-reference.py (SciPy Slerp and numpy.interp, composed by hand); "
                     "quaternions [x, y, z, w], each edge parent_from_child, each query target_from_source",
            "edges": edges, "queries": queries}


def _close(a, b) -> bool:
    """Equal structure, numbers within 1e-12 (another NumPy / SciPy build may differ in the last bit)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return abs(float(a) - float(b)) <= 1e-12
    return a == b


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--check", action="store_true")
    a = p.parse_args()
    text = json.dumps(make(), indent=0) + "\n"
    if a.check:
        same = OUT.exists() and _close(json.loads(OUT.read_text()), json.loads(text))
        print("tf reference " + ("matches SciPy" if same else "differs from SciPy: run scripts/make-tf-reference.py"))
        return 0 if same else 1
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
