"""Compares the Rust post-processing benchmark (criterion) with the NumPy + scikit-image path on the
same input in the same run, and prints a Markdown table with the ratio.

Input of both: the real example frames' 30x30 pseudo-CAM (16x16 block means of the reference mask).
Python does the same steps with the same parameters (sigma 0.7, minimum area 20 px, components
within 60 px of the projected neck, Zhang-Suen thinning, lifting of every mask and skeleton pixel,
lowest point); Rust additionally builds the ordered polyline, RDP, the landing point and the
control command. Both single-threaded.

Usage: python scripts/bench_postprocess_report.py [--criterion-dir target/criterion] [--repeats 200]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
from pathlib import Path

import numpy as np

from bench_postprocess import bench_frame, default_examples_dir  # scripts/bench_postprocess.py (this folder)

FRAMES = ["scene1_000248", "scene2_000246"]
NECK_POINT = np.array([0.0, 0.10, 0.0])  # config/robot.toml [source].neck_point_m


def neck_uv(directory: Path, frame: str) -> tuple[float, float]:
    K = np.loadtxt(directory / f"{frame}_camK.txt")
    T = np.loadtxt(directory / f"{frame}_Tobj2cam.txt")
    p = T[:3, :3] @ NECK_POINT + T[:3, 3]
    uv = K @ p
    return float(uv[0] / uv[2]), float(uv[1] / uv[2])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--criterion-dir", type=Path, default=Path("target/criterion"))
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    examples = default_examples_dir()
    rows = []
    for frame in FRAMES:
        est = json.loads((args.criterion_dir / "postprocess" / frame / "new" / "estimates.json").read_text())
        rust_ms = est["median"]["point_estimate"] / 1e6
        py = bench_frame(examples, frame, args.repeats, min_area=20, neck_uv=neck_uv(examples, frame), max_dist_px=60.0)
        rows.append({"frame": frame, "rust_median_ms": rust_ms, "python_median_ms": py["median_ms"], "ratio": py["median_ms"] / rust_ms, "python_mask_pixels": py["mask_pixels"]})
    print("| frame | Rust median (ms) | NumPy + scikit-image median (ms) | ratio |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['frame']} | {r['rust_median_ms']:.3f} | {r['python_median_ms']:.3f} | {r['ratio']:.1f}x |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
