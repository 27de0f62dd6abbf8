"""Full-stream masks of the real frames and liquid-free backgrounds (backgrounds.py)."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageDraw
from scipy import ndimage as ndi

from pourit_train import backgrounds as bgm

REPO = Path(__file__).resolve().parents[3]
REAL = REPO / "data" / "real"
FRAMES = ("scene1_000248", "scene2_000246")
# Looked up by eye on enlarged crops (independent of the mask rule): the row where the stream
# crosses the back rim of the cup mouth. A full-stream mask must reach at least this far down.
CUP_BACK_RIM_ROW = {"scene1_000248": 215, "scene2_000246": 211}


def _labels():
    return json.load(open(REAL / "full_stream_masks.json"))


def test_committed_masks_regenerate_identically(real_dir, tmp_path):
    res = bgm.main(["fullmask", "--examples", real_dir, "--out", str(tmp_path), "--labels",
                    str(REAL / "full_stream_masks.json")])
    assert res == 0
    labels = _labels()
    for f in FRAMES:
        new = np.asarray(Image.open(tmp_path / f"{f}_fullmask.png"))
        old = np.asarray(Image.open(REAL / f"{f}_fullmask.png"))
        assert old.shape == (480, 480) and set(np.unique(old)) <= {0, 255}
        assert np.array_equal(new, old)
        assert int((old > 0).sum()) == labels["frames"][f]["measured"]["pixels"]


@pytest.mark.parametrize("frame", FRAMES)
def test_full_mask_covers_reference_and_reaches_the_cup(real_dir, frame):
    poly = _labels()["frames"][frame]["polygon"]
    full = np.asarray(Image.open(REAL / f"{frame}_fullmask.png")) > 0
    ref = np.asarray(Image.open(os.path.join(real_dir, f"{frame}_mask.png")).convert("L")) > 127
    # polygon drawn independently here (PIL fills the outline too)
    im = Image.new("L", (480, 480), 0)
    ImageDraw.Draw(im).polygon([tuple(p) for p in poly], fill=1, outline=1)
    inside = np.asarray(im) > 0
    assert not (full & ~inside).any()
    n_ref = (ref & inside).sum()
    assert n_ref > 1000
    assert (full & ref & inside).sum() >= 0.90 * n_ref
    low_full, low_ref = np.nonzero(full)[0].max(), np.nonzero(ref)[0].max()
    assert low_full >= low_ref + 8
    assert low_full >= CUP_BACK_RIM_ROW[frame]
    # one connected stream from the lip (top rows) down
    lab, k = ndi.label(full)
    assert k == 1
    assert np.nonzero(full)[0].min() <= np.nonzero(ref)[0].min() + 2


@pytest.mark.parametrize("frame", FRAMES)
def test_recorded_lowest_point_is_the_lifted_lowest_pixel(real_dir, frame):
    rec = _labels()["frames"][frame]["measured"]["lowest_point"]
    K = np.loadtxt(os.path.join(real_dir, f"{frame}_camK.txt"))
    To = np.loadtxt(os.path.join(real_dir, f"{frame}_Tobj2cam.txt"))
    Tc = np.loadtxt(os.path.join(real_dir, f"{frame}_Tcam2base.txt"))
    full = np.asarray(Image.open(REAL / f"{frame}_fullmask.png")) > 0
    # the lifting written out here from the formula: g = R^T e_z, n = z - (z.g) g, kappa = t.n / d.n
    g = Tc[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    z = To[:3, 2]
    n = z - (z @ g) * g
    t = To[:3, 3]
    ys, xs = np.nonzero(full)
    d = np.linalg.inv(K) @ np.stack([xs, ys, np.ones_like(xs)]).astype(float)
    P = d * ((t @ n) / (n @ d))
    Pb = Tc[:3, :3] @ P + Tc[:3, 3:4]
    i = int(np.argmin(Pb[2]))
    assert rec["pixel_uv"] == [int(xs[i]), int(ys[i])]
    np.testing.assert_allclose(rec["point_base_m"], Pb[:, i], atol=2e-6)
    np.testing.assert_allclose(rec["point_cam_m"], P[:, i], atol=2e-6)
    # lower than the reference model's lowest point (its mask stops higher up the stream)
    ref_low = json.load(open(os.path.join(real_dir, "reference_lift.json")))[frame]["lowest_point_base"]
    assert rec["point_base_m"][2] < ref_low[2] - 0.003


# --- inpainting ---------------------------------------------------------------------------------
def _synthetic_scene(seed=3, H=120, W=140, noise=3.0):
    """Known background (gradient + a horizontal bright rim line + Gaussian noise) and a bright
    curved 'stream' drawn over it."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    clean = 40 + 0.3 * xx + 0.2 * yy
    clean[80:82] += 90  # a rim the stream crosses
    clean = np.repeat(clean[..., None], 3, axis=2) * np.array([1.0, 0.95, 1.1])
    noisy = clean + rng.normal(0, noise, clean.shape)
    stream = np.zeros((H, W), bool)
    for y in range(10, 100):
        x = 50 + 0.004 * (y - 10) ** 2
        stream[y, int(x) - 4: int(x) + 5] = True
    img = noisy.copy()
    img[stream] = 200 + rng.normal(0, noise, (stream.sum(), 3))
    return np.clip(img, 0, 255).astype(np.uint8), stream, clean, noise


def test_clean_restores_known_background():
    img, stream, truth, noise = _synthetic_scene()
    bg, hole = bgm.clean_background(img, stream, dilate_px=2)
    assert hole.sum() > stream.sum()
    assert np.array_equal(bg[~hole], img[~hole])  # outside the dilated region: untouched
    err = bg.astype(float) - truth
    assert abs(err[hole].mean()) < 1.5  # no brightness left from the stream
    assert np.abs(ndi.uniform_filter(err.mean(2), 5)[hole]).max() < 12  # locally as well (rim rows too)
    # grain: the fill has noise like the surroundings, not flat
    r = (bg.astype(float) - truth)[hole].std()
    assert noise / 1.5 < r < noise * 1.5
    # the rim line is carried across the stream
    assert bg[80:82, 52:60].mean() > bg[76:78, 52:60].mean() + 60


@pytest.mark.parametrize("frame", FRAMES)
def test_real_background_has_no_liquid_left(real_dir, tmp_path, frame):
    rgb = bgm.load_rgb(os.path.join(real_dir, f"{frame}_rgb.png"))
    full = bgm.load_mask(REAL / f"{frame}_fullmask.png")
    out = tmp_path / "bg.png"
    assert bgm.main(["clean", "--image", os.path.join(real_dir, f"{frame}_rgb.png"), "--mask",
                     str(REAL / f"{frame}_fullmask.png"), "--out", str(out)]) == 0
    bg = np.asarray(Image.open(out))
    hole = ndi.binary_dilation(full, iterations=bgm.DEFAULT_DILATE_PX)
    assert np.array_equal(bg[~hole], rgb[~hole])
    ring = ndi.binary_dilation(hole, iterations=6) & ~hole
    lum = bg.astype(float).mean(2)
    dev = np.abs(lum - ndi.gaussian_filter(lum, 1.5))
    # local contrast inside the removed region is like the ring around it (and was far higher)
    assert np.median(dev[hole]) < 1.5 * np.median(dev[ring])
    assert np.median(dev[hole]) > np.median(dev[ring]) / 1.5
    curtain = np.zeros_like(hole)
    curtain[140:206] = True  # rows where the stream is in front of the plain dark curtain
    c_in, c_ring = dev[hole & curtain].mean(), dev[ring & curtain].mean()
    assert c_ring / 1.5 < c_in < 1.5 * c_ring
    lum0 = rgb.astype(float).mean(2)
    dev0 = np.abs(lum0 - ndi.gaussian_filter(lum0, 1.5))
    assert dev0[hole & curtain].mean() > 4 * c_ring
    # no bright streak: hardly any removed pixel brighter than the ring's 99.5th percentile
    hi = np.percentile(lum[ring & curtain], 99.5)
    assert (lum[hole & curtain] > hi).mean() < 0.01
    assert (lum0[hole & curtain] > hi).mean() > 0.2


def test_from_examples_writes_backgrounds_and_pose_files(real_dir, tmp_path):
    assert bgm.main(["from-examples", "--examples", real_dir, "--masks", str(REAL), "--out", str(tmp_path)]) == 0
    for f in FRAMES:
        assert np.asarray(Image.open(tmp_path / f"{f}_bg.png")).shape == (480, 480, 3)
        for k in ("camK", "Tobj2cam", "Tcam2base"):
            assert (tmp_path / f"{f}_{k}.txt").read_bytes() == Path(real_dir, f"{f}_{k}.txt").read_bytes()


def test_missing_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope_rgb.png"):
        bgm.load_rgb(str(tmp_path / "nope_rgb.png"))
    with pytest.raises(FileNotFoundError, match="fullmask"):
        bgm.backgrounds_from_examples(str(tmp_path), str(tmp_path), str(tmp_path / "o"))
