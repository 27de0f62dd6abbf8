"""The camera model's reference (tests/fixtures/camera_reference.json): for each lens model ROS's
CameraInfo names (plumb_bob, rational_polynomial, equidistant), a camera matrix, coefficients of
a real-looking lens, camera-frame points spread over the image (to its corners), and the pixels
OpenCV projects them to (cv2.projectPoints; cv2.fisheye.projectPoints for equidistant). The Rust
camera model (pourit-core camera.rs, tests/camera_reference.rs) must project to the same pixels
within 1e-6 px and lift each pixel back to the ray of its point.

    python scripts/make-camera-reference.py            # writes the fixture
    python scripts/make-camera-reference.py --check    # exit 1 if the committed one differs (tests/test_camera_reference.py)
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

OUT = Path(__file__).resolve().parents[1] / "tests/fixtures/camera_reference.json"

LENSES = [
    # name, width, height, K (fx, fy, cx, cy), model, D, half field of the points (normalised)
    ("kinect_plumb_bob", 640, 480, (606.0, 605.9, 321.3, 241.7), "plumb_bob", [0.0921, -0.2195, 0.00041, -0.00037, 0.1127], 0.62),
    ("wide_plumb_bob", 640, 480, (420.5, 421.2, 318.9, 236.4), "plumb_bob", [-0.281, 0.0712, 0.00023, -0.00011, -0.0074], 0.85),
    ("realsense_rational", 1280, 720, (912.4, 911.8, 645.1, 362.9), "rational_polynomial", [2.47, -2.51, 0.00031, -0.00022, 1.03, 2.36, -2.44, 0.99], 0.78),
    ("fisheye_equidistant", 800, 800, (286.2, 286.0, 401.7, 398.3), "equidistant", [-0.0139, 0.0512, -0.0468, 0.0101], 1.6),
]


def make() -> dict:
    rng = np.random.default_rng(29)
    cases = []
    for name, w, h, (fx, fy, cx, cy), model, d, half in LENSES:
        k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
        # a grid over the normalised field plus random points, at random depths
        g = np.linspace(-half, half, 7)
        xy = np.array([(x, y) for x in g for y in g] + list(rng.uniform(-half, half, size=(20, 2))))
        z = rng.uniform(0.3, 1.5, size=len(xy))
        pts = np.column_stack([xy[:, 0] * z, xy[:, 1] * z, z])
        rvec = np.zeros(3)
        tvec = np.zeros(3)
        if model == "equidistant":
            uv, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, k, np.array(d, dtype=np.float64))
        else:
            uv, _ = cv2.projectPoints(pts, rvec, tvec, k, np.array(d, dtype=np.float64))
        uv = uv.reshape(-1, 2)
        keep = (uv[:, 0] > -0.5) & (uv[:, 1] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] < h - 0.5)
        cases.append({
            "name": name, "width": w, "height": h, "fx": fx, "fy": fy, "cx": cx, "cy": cy,
            "distortion_model": model, "d": d,
            "points": [[float(v) for v in p] for p in pts[keep]],
            "pixels": [[float(v) for v in p] for p in uv[keep]],
        })
    return {"opencv": cv2.__version__.split(".")[0], "cases": cases}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the committed fixture instead of writing it")
    a = ap.parse_args()
    ref = make()
    if a.check:
        old = json.loads(OUT.read_text())
        worst = 0.0
        for c_old, c_new in zip(old["cases"], ref["cases"]):
            if c_old["name"] != c_new["name"] or len(c_old["pixels"]) != len(c_new["pixels"]):
                print(f"case {c_old['name']} differs in shape", file=sys.stderr)
                return 1
            worst = max(worst, float(np.abs(np.array(c_old["pixels"]) - np.array(c_new["pixels"])).max()))
        print(f"largest pixel difference against OpenCV {cv2.__version__}: {worst:.3g} px")
        return 0 if worst < 1e-9 and len(old["cases"]) == len(ref["cases"]) else 1
    OUT.write_text(json.dumps(ref, indent=1) + "\n")
    print(f"wrote {OUT} ({sum(len(c['pixels']) for c in ref['cases'])} points)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
