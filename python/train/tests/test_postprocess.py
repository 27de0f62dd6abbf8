"""Tests of the NumPy reference post-processing (pourit_train.postprocess) and its fixtures."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import examples_dir

from pourit_train import postprocess as pp

REPO_ROOT = Path(__file__).resolve().parents[3]


def _load_generator():
    """scripts/gen-skeleton-fixtures.py, the fixture generator (a script, not a package module)."""
    spec = importlib.util.spec_from_file_location("gen_skeleton_fixtures", REPO_ROOT / "scripts" / "gen-skeleton-fixtures.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


skeleton_fixtures = _load_generator()
EXAMPLES = Path(examples_dir()).resolve()
FIXTURES = REPO_ROOT / "tests" / "fixtures" / "skeleton"

needs_examples = pytest.mark.skipif(
    not (EXAMPLES / "reference_lift.json").is_file(),
    reason=f"real example frames not found at {EXAMPLES} (set POURIT_EXAMPLES to the pourit-examples folder)",
)


# --------------------------------------------------------------------------------------------
# resize_bilinear
# --------------------------------------------------------------------------------------------


def test_resize_bilinear_2x2_to_4x4_hand_computed():
    a = np.array([[1.0, 2.0], [3.0, 4.0]])
    # scale = 2/4 = 0.5; src = (dst + 0.5) * 0.5 - 0.5 -> [-0.25, 0.25, 0.75, 1.25]
    # clamped below at 0 -> [0, 0.25, 0.75, 1.25]; i0 = [0, 0, 0, 1], i1 = min(i0+1, 1) = [1, 1, 1, 1]
    # lambda = src - i0 = [0, 0.25, 0.75, 0.25]  (last: i0 = i1 = 1, so the value is a[1])
    # Sample positions along one axis therefore read [x0, x0 + 0.25 (x1-x0), x0 + 0.75 (x1-x0), x1].
    col = np.array([0.0, 0.25, 0.75, 1.0])  # effective fractional position between index 0 and 1
    expected = np.empty((4, 4))
    for y in range(4):
        for x in range(4):
            fy, fx = col[y], col[x]
            top = (1 - fx) * a[0, 0] + fx * a[0, 1]
            bot = (1 - fx) * a[1, 0] + fx * a[1, 1]
            expected[y, x] = (1 - fy) * top + fy * bot
    # written out: rows step by 2 per unit, columns by 1
    assert np.allclose(
        expected,
        [[1.0, 1.25, 1.75, 2.0], [1.5, 1.75, 2.25, 2.5], [2.5, 2.75, 3.25, 3.5], [3.0, 3.25, 3.75, 4.0]],
    )
    out64 = pp.resize_bilinear(a, 4, 4)
    assert out64.dtype == np.float64
    np.testing.assert_allclose(out64, expected, rtol=0, atol=1e-12)
    out32 = pp.resize_bilinear(a.astype(np.float32), 4, 4)
    assert out32.dtype == np.float32
    np.testing.assert_allclose(out32, expected, rtol=0, atol=1e-6)


def test_resize_bilinear_identity_and_constant():
    rng = np.random.default_rng(0)
    a = rng.random((7, 5)).astype(np.float32)
    np.testing.assert_array_equal(pp.resize_bilinear(a, 7, 5), a)
    c = np.full((3, 4), 0.5, dtype=np.float32)
    np.testing.assert_allclose(pp.resize_bilinear(c, 30, 17), 0.5, atol=1e-7)


def test_resize_bilinear_non_integer_scale_and_downsample():
    a = np.arange(3, dtype=np.float64)[None, :].repeat(2, axis=0)  # rows [0, 1, 2]
    out = pp.resize_bilinear(a, 2, 5)
    # scale 3/5: src = (x + 0.5) * 0.6 - 0.5 = [-0.2, 0.4, 1.0, 1.6, 2.2] -> clamp [0, .4, 1, 1.6, 2.2]
    # value = src for src <= 2 (a linear ramp), and the edge value 2 beyond the last index
    np.testing.assert_allclose(out[0], [0.0, 0.4, 1.0, 1.6, 2.0], atol=1e-12)
    down = pp.resize_bilinear(np.arange(8, dtype=np.float64)[None, :], 1, 4)
    # scale 2: src = 2x + 0.5 -> averages of neighbours
    np.testing.assert_allclose(down[0], [0.5, 2.5, 4.5, 6.5], atol=1e-12)


# --------------------------------------------------------------------------------------------
# pseudo CAM, normalisation, threshold
# --------------------------------------------------------------------------------------------


def test_pseudo_cam_block_mean():
    m = np.zeros((32, 48), dtype=bool)
    m[:16, :16] = True  # full block
    m[16:24, 16:32] = True  # half block
    m[0, 47] = True  # one pixel
    cam = pp.pseudo_cam_from_mask(m, cell=16)
    assert cam.shape == (2, 3) and cam.dtype == np.float32
    np.testing.assert_allclose(cam, [[1.0, 0.0, 1 / 256], [0.0, 0.5, 0.0]])
    with pytest.raises(ValueError):
        pp.pseudo_cam_from_mask(np.zeros((30, 32), dtype=bool), cell=16)


def test_minmax_normalise_and_threshold():
    cam = np.array([[-1.0, 0.5], [1.5, 2.5]], dtype=np.float32)
    n = pp.minmax_normalise(cam)
    # relu -> [0, .5, 1.5, 2.5]; min 0; / (2.5 + 1e-5)
    np.testing.assert_allclose(n, np.array([[0.0, 0.5], [1.5, 2.5]]) / (2.5 + 1e-5), rtol=1e-6)
    assert n.dtype == np.float32
    shifted = pp.minmax_normalise(np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(shifted, [0.0, 1 / (2 + 1e-5), 2 / (2 + 1e-5)])
    assert not pp.minmax_normalise(np.full((2, 2), 3.0)).any()
    np.testing.assert_array_equal(pp.threshold(np.array([0.69, 0.7, 0.71], dtype=np.float32), 0.7), [False, True, True])


# --------------------------------------------------------------------------------------------
# components / keep_near
# --------------------------------------------------------------------------------------------


def _blobs_mask() -> np.ndarray:
    m = np.zeros((20, 30), dtype=bool)
    m[2:6, 2:6] = True  # A: 16 px, near (0, 0)
    m[6, 6] = True  # diagonal touch: 8-connected to A -> A has 17 px
    m[10:12, 20:23] = True  # B: 6 px, centre right
    m[18, 28] = True  # C: 1 px, bottom right corner
    return m


def test_components_min_area_uses_8_connectivity():
    m = _blobs_mask()
    labels, n = pp.label8(m)
    assert n == 3
    assert labels[6, 6] == labels[2, 2]
    kept = pp.components(m, min_area=6)
    assert kept[2:6, 2:6].all() and kept[6, 6] and kept[10:12, 20:23].all() and not kept[18, 28]
    kept = pp.components(m, min_area=7)
    assert kept.sum() == 17 and not kept[10:12, 20:23].any()
    np.testing.assert_array_equal(pp.components(m, min_area=1), m)
    assert not pp.components(np.zeros((4, 4), bool), 3).any()


def test_keep_near():
    m = _blobs_mask()
    # neck at (u=24, v=11): B's nearest pixel (u=22, v=11) is 2 px away, A is far
    near_b = pp.keep_near(m, (24, 11), max_dist_px=3.0)
    np.testing.assert_array_equal(near_b, pp.components(m, 1) & (pp.label8(m)[0] == pp.label8(m)[0][10, 20]))
    # a large radius keeps every component within it (B and C, not A)
    both = pp.keep_near(m, (24, 11), max_dist_px=9.0)
    assert both[10, 20] and both[18, 28] and not both[2, 2]
    # nothing within range -> only the single nearest component
    only_c = pp.keep_near(m, (40, 25), max_dist_px=1.0)
    assert only_c.sum() == 1 and only_c[18, 28]
    # distance is measured to the nearest pixel, inclusive threshold, u = column
    assert pp.keep_near(m, (6, 9), max_dist_px=3.0)[2, 2]  # (u=6,v=6) is exactly 3 away
    assert not pp.keep_near(np.zeros((5, 5), bool), (1, 1), 2.0).any()


# --------------------------------------------------------------------------------------------
# lifting
# --------------------------------------------------------------------------------------------


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _T(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


@pytest.mark.parametrize("normal_axis", [0, 1, 2])
def test_lift_analytic_round_trip(normal_axis):
    K = np.array([[600.0, 0.0, 240.5], [0.0, 598.0, 251.25], [0.0, 0.0, 1.0]])
    # camera looking down at ~110 deg from the base z axis, somewhere above the table
    base_from_camera = _T(_rot("z", 25.0) @ _rot("x", -110.0), [0.4, -0.2, 0.9])
    camera_from_source = _T(_rot("y", 30.0) @ _rot("x", 15.0) @ _rot("z", 10.0), [0.05, -0.03, 0.55])

    g = pp.gravity_in_camera(base_from_camera)
    n = pp.plane_normal(camera_from_source, g, normal_axis=normal_axis)
    assert abs(np.linalg.norm(n) - 1) < 1e-12 and abs(n @ g) < 1e-12
    t = camera_from_source[:3, 3]
    # two in-plane directions: gravity and n x g
    e2 = np.cross(n, g)
    rng = np.random.default_rng(1)
    uv, truth = [], []
    while len(uv) < 20:
        P = t + rng.uniform(-0.1, 0.1) * g + rng.uniform(-0.1, 0.1) * e2
        if P[2] <= 0.05:
            continue
        p = K @ P
        u, v = p[0] / p[2], p[1] / p[2]
        uv.append((u, v))
        truth.append(P)
    uv = np.array(uv)
    truth = np.array(truth)
    P_cam, P_base = pp.lift(uv, K, camera_from_source, base_from_camera, normal_axis=normal_axis)
    np.testing.assert_allclose(P_cam, truth, rtol=0, atol=1e-9)
    expected_base = truth @ base_from_camera[:3, :3].T + base_from_camera[:3, 3]
    np.testing.assert_allclose(P_base, expected_base, rtol=0, atol=1e-9)
    # the lifted points lie on the plane
    assert np.abs((P_cam - t) @ n).max() < 1e-12


def test_lift_summary_empty_mask():
    s = pp.lift_summary(np.zeros((4, 4), bool), np.eye(3), np.eye(4), np.eye(4))
    assert s["mask_pixels"] == 0 and s["lowest_point_base"] is None


@needs_examples
@pytest.mark.parametrize("frame", ["scene1_000248", "scene2_000246"])
def test_lift_summary_matches_reference_json(frame):
    ref = json.loads((EXAMPLES / "reference_lift.json").read_text())[frame]
    ex = pp.load_example(str(EXAMPLES), frame)
    s = pp.lift_summary(ex["mask"], ex["K"], ex["camera_from_source"], ex["base_from_camera"])
    assert s["mask_pixels"] == ref["mask_pixels"]
    assert s["lowest_pixel_uv"] == ref["lowest_pixel_uv"]
    for key in ("g_cam", "plane_normal_cam", "lowest_point_base", "lowest_point_cam", "mean_point_cam", "mean_point_base"):
        np.testing.assert_allclose(s[key], ref[key], rtol=0, atol=1e-4, err_msg=key)


@needs_examples
def test_postprocess_frame_on_real_frame():
    ex = pp.load_example(str(EXAMPLES), "scene1_000248")
    cam = pp.pseudo_cam_from_mask(ex["mask"], cell=16)
    assert cam.shape == (30, 30)
    r = pp.postprocess_frame(cam, ex["mask"].shape, ex["K"], ex["camera_from_source"], ex["base_from_camera"], sigma=0.7, min_area=64)
    assert r["mask"].shape == (480, 480)
    assert 0 < r["skeleton_pixels"] < r["mask_pixels"]
    assert not (r["skeleton"] & ~r["mask"]).any()
    # the lowest point comes from the mask's lifted points
    i = np.argmin(r["mask_points_base"][:, 2])
    np.testing.assert_allclose(r["lowest_point_base"], r["mask_points_base"][i])
    # the blurred pseudo-CAM mask lands close to the reference's lowest point (within 2 cm)
    ref = json.loads((EXAMPLES / "reference_lift.json").read_text())["scene1_000248"]
    assert np.linalg.norm(np.subtract(r["lowest_point_base"], ref["lowest_point_base"])) < 0.02


# --------------------------------------------------------------------------------------------
# skeleton fixtures
# --------------------------------------------------------------------------------------------


def test_skeleton_fixtures_check_passes():
    assert (FIXTURES / "manifest.json").is_file(), f"fixtures missing in {FIXTURES}"
    real = EXAMPLES if (EXAMPLES / "reference_lift.json").is_file() else None
    argv = ["--check", "--out", str(FIXTURES)] + (["--real", str(real)] if real else [])
    assert skeleton_fixtures.main(argv) == 0


def test_skeleton_fixture_set_is_varied_and_small():
    manifest = json.loads((FIXTURES / "manifest.json").read_text())["blobs"]
    assert len(manifest) >= 60
    kinds = {b["kind"] for b in manifest}
    assert {"stream", "ellipse", "rect", "holes", "letter", "noisy", "thin", "border", "multi"} <= kinds
    shapes = {(b["height"], b["width"]) for b in manifest}
    assert (16, 16) in shapes and (128, 160) in shapes and any(h != w for h, w in shapes)
    assert sum(p.stat().st_size for p in FIXTURES.iterdir()) < 300_000


def test_skeleton_is_subset_and_idempotent():
    rng = np.random.default_rng(5)
    m = skeleton_fixtures.kind_noisy(rng)
    s = pp.skeleton(m)
    assert not (s & ~m).any()
    np.testing.assert_array_equal(pp.skeleton(s), s)
