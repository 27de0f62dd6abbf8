import numpy as np
import pytest

from pourit_train.data import PourItSplit, make_input
from pourit_train.preprocess import crop_resize, letterbox_box, paste_back, preprocess, roi_box


def test_roi_box_hand_computed():
    K = np.array([[500.0, 0, 240], [0, 500.0, 240], [0, 0, 1]])
    # camera looks along +z; base up = camera -y  (base_from_camera maps camera -y to base +z)
    base_from_camera = np.eye(4)
    base_from_camera[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.0]
    # neck axis (object y) = camera +x, horizontal
    T[:3, :3] = np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    box = roi_box(K, T, base_from_camera, 256, 256, half_extent=0.1, lam=1.0, forward=0.2, drop=0.1)
    # centre c = (0,0,1) + 0.2 * (1,0,0) - 0.1 * (0,-1,0) = (0.2, 0.1, 1.0) -> (340, 290)
    # corners at z = 0.9: x = 0.3 -> u = 240 + 500*0.3/0.9 = 406.67: x_dist = 66.67; likewise
    # y_dist: y=0.2 at z=0.9 -> v = 351.1 -> 61.1, and y=0.0 at z = 0.9 -> 240 -> 50; x: 0.1/0.9 -> 295.6 -> 44.4
    xd = 240 + 500 * 0.3 / 0.9 - 340
    yd = 240 + 500 * 0.2 / 0.9 - 290
    w = 2 * max(xd, yd)
    assert box == pytest.approx((340.5 - w / 2, 290.5 - w / 2, w, w))
    # non-square input keeps w/h = r
    b2 = roi_box(K, T, base_from_camera, 320, 160, half_extent=0.1, lam=1.4)
    assert b2[2] / b2[3] == pytest.approx(2.0)
    # behind the camera -> None
    T2 = T.copy()
    T2[2, 3] = -1
    assert roi_box(K, T2, base_from_camera, 256, 256) is None


def test_crop_resize_matches_grid_sample():
    torch = pytest.importorskip("torch")
    import torch.nn.functional as F

    rng = np.random.default_rng(0)
    img = (rng.random((40, 50, 3)) * 255).astype(np.float32)
    box = (-5.3, 3.7, 61.2, 30.1)
    ow, oh = 32, 16
    a = crop_resize(img, box, ow, oh)
    x0, y0, w, h = box
    xs = x0 + (np.arange(ow) + 0.5) * w / ow - 0.5
    ys = y0 + (np.arange(oh) + 0.5) * h / oh - 0.5
    gx, gy = (xs + 0.5) / 50 * 2 - 1, (ys + 0.5) / 40 * 2 - 1
    grid = torch.tensor(np.stack(np.meshgrid(gx, gy), -1)[None], dtype=torch.float64)
    b = F.grid_sample(torch.tensor(img, dtype=torch.float64).permute(2, 0, 1)[None], grid, mode="bilinear",
                      padding_mode="zeros", align_corners=False)[0].permute(1, 2, 0).numpy()
    assert np.abs(a - b).max() < 2e-3  # float32 vs float64 on 0..255 values


def test_letterbox_and_identity():
    img = np.arange(12 * 8, dtype=np.float32).reshape(8, 12)
    assert letterbox_box(12, 8) == (0.0, -2.0, 12.0, 12.0)
    out = crop_resize(img, letterbox_box(12, 8), 12, 12)
    assert np.all(out[:2] == 0) and np.all(out[-2:] == 0)
    assert np.array_equal(out[2:10], img)
    m = np.zeros((40, 50))
    m[10:20, 5:30] = 1
    bb = (3.1, 4.2, 40.0, 30.0)
    back = paste_back(crop_resize(m, bb, 64, 48), bb, 50, 40)
    assert np.abs(back - m)[12:18, 8:28].max() < 1e-6


def test_preprocess_real_frame(real_dir):
    from PIL import Image

    s = "scene1_000248"
    rgb = np.asarray(Image.open(f"{real_dir}/{s}_rgb.png").convert("RGB"))
    K = np.loadtxt(f"{real_dir}/{s}_camK.txt")
    T = np.loadtxt(f"{real_dir}/{s}_Tobj2cam.txt")
    Tc = np.loadtxt(f"{real_dir}/{s}_Tcam2base.txt")
    x, box = preprocess(rgb, "roi", 256, K, T, Tc)
    assert x.shape == (3, 256, 256) and x.dtype == np.float32
    # the reference mask (the stream) falls inside the crop
    m = np.asarray(Image.open(f"{real_dir}/{s}_mask.png")) > 127
    vs, us = np.nonzero(m)
    x0, y0, w, h = box
    inside = (us + 0.5 >= x0) & (us + 0.5 <= x0 + w) & (vs + 0.5 >= y0) & (vs + 0.5 <= y0 + h)
    assert inside.mean() > 0.95
    x2, box2 = preprocess(rgb, "letterbox", 224)
    assert box2 == (0.0, 0.0, 480.0, 480.0) and x2.shape == (3, 224, 224)


def _write_real_layout(root):
    """A tiny tree in the public PourIt! layout (no Meta), as the authors distribute it."""
    import os
    import pickle

    from PIL import Image

    rng = np.random.default_rng(1)
    labels = {}
    for split, n in (("train", 3), ("val", 2)):
        os.makedirs(root / "JPEGImages" / split, exist_ok=True)
        names = []
        for i in range(n):
            name = f"{split}{i:04d}_rgb"
            Image.fromarray((rng.random((60, 80, 3)) * 255).astype(np.uint8)).save(root / "JPEGImages" / split / f"{name}.png")
            if split != "train":
                os.makedirs(root / "Annotations" / split, exist_ok=True)
                m = np.zeros((60, 80), np.uint8)
                m[10:30, 20:25] = 1 if i == 0 else 0  # 0/1 masks are accepted too
                Image.fromarray(m).save(root / "Annotations" / split / f"{name}.png")
            labels[name.replace("_rgb", "")] = np.array([float(i % 2)], np.float32)
            names.append(name + ".png" if i == 0 else name)
        (root / f"{split}.txt").write_text("\n".join(names) + "\n")
    with open(root / "cls_labels_onehot.npy", "wb") as f:
        pickle.dump(labels, f)


def test_loader_real_layout(tmp_path):
    _write_real_layout(tmp_path)
    sp = PourItSplit(str(tmp_path), "val")
    assert [it["name"] for it in sp.items] == ["val0000_rgb", "val0001_rgb"]
    s = sp.load(0)
    assert s["rgb"].shape == (60, 80, 3) and s["label"] == 0.0 and s["mask"].sum() == 100
    assert "camera_from_source" not in s
    x, m, box, _ = make_input(s, "roi", 64)  # no pose -> letterbox
    assert box == letterbox_box(80, 60) and x.shape == (3, 64, 64) and m.shape == (64, 64)
    tr = PourItSplit(str(tmp_path), "train")
    assert len(tr) == 3 and tr.load(1)["label"] == 1.0 and "mask" not in tr.load(1)


def test_loader_synthetic_layout(tiny_synth):
    import os

    sp = PourItSplit(os.path.join(tiny_synth, "seen"), "val")
    s = sp.load(0)
    assert "camera_from_source" in s and "base_from_camera" in s and s["K"].shape == (3, 3)
    rng = np.random.default_rng(0)
    x, m, box, flipped = make_input(s, "roi", 96, rng=rng, augment=True)
    assert x.shape == (3, 96, 96) and m.shape == (96, 96)
    x2, m2, box2, _ = make_input(s, "roi", 96)
    assert box2 == roi_box(s["K"], s["camera_from_source"], s["base_from_camera"], 96, 96)
