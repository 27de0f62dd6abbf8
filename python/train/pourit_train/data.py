"""Dataset reading (public PourIt! layout and the synthetic one) and training augmentation.

Layout (docs/method.md section 1), rooted at a domain directory such as ``PourIt/seen``:
    JPEGImages/{split}/NAME.png (or .jpg), Annotations/{split}/NAME.png (val/test, 0/255 or 0/1),
    {split}.txt (one name a line, with or without the extension), cls_labels_onehot.npy (a pickled
    dict name -> float32 array [0.] or [1.]; keys are tried as NAME, NAME without ``_rgb``, and
    NAME + ``_rgb``). The synthetic renderer adds Meta/{split}/NAME_{camK,Tobj2cam,Tcam2base}.txt,
    used for the ROI crop; without them the ROI mode falls back to the letterbox.
numpy + pillow only (the torch Dataset wrapper lives in train.py).
"""

from __future__ import annotations

import os
import pickle

import numpy as np
from PIL import Image

from .preprocess import crop_resize, letterbox_box, normalize_image, roi_box


def load_cls_labels(path: str) -> dict:
    try:
        obj = np.load(path, allow_pickle=True)
        if isinstance(obj, np.ndarray) and obj.dtype == object and obj.shape == ():
            obj = obj.item()
    except Exception:
        with open(path, "rb") as f:
            obj = pickle.load(f)
    return {str(k): np.asarray(v, dtype=np.float32).reshape(-1) for k, v in dict(obj).items()}


def _lookup(labels: dict, name: str):
    for k in (name, name[:-4] if name.endswith("_rgb") else None, name + "_rgb"):
        if k is not None and k in labels:
            return labels[k]
    raise KeyError(name)


class PourItSplit:
    """One split of one domain: items with image path, label, optional mask and pose files."""

    def __init__(self, root: str, split: str):
        self.root, self.split = root, split
        with open(os.path.join(root, f"{split}.txt")) as f:
            names = [ln.strip() for ln in f if ln.strip()]
        self.names = [os.path.splitext(n)[0] if n.endswith((".png", ".jpg")) else n for n in names]
        lab_path = os.path.join(root, "cls_labels_onehot.npy")
        self.labels = load_cls_labels(lab_path) if os.path.exists(lab_path) else {}
        self.items = []
        for n in self.names:
            img = None
            for ext in (".png", ".jpg", ".jpeg"):
                p = os.path.join(root, "JPEGImages", split, n + ext)
                if os.path.exists(p):
                    img = p
                    break
            if img is None:
                raise FileNotFoundError(os.path.join(root, "JPEGImages", split, n + ".png"))
            mask = os.path.join(root, "Annotations", split, n + ".png")
            meta = os.path.join(root, "Meta", split, n)
            try:
                lab = float(_lookup(self.labels, n)[0]) if self.labels else None
            except KeyError:
                lab = None  # evaluation falls back to "mask not empty"; training refuses
            item = {"name": n, "image": img, "label": lab, "mask": mask if os.path.exists(mask) else None}
            if os.path.exists(meta + "_Tobj2cam.txt"):
                item["camK"] = meta + "_camK.txt"
                item["camera_from_source"] = meta + "_Tobj2cam.txt"
                item["base_from_camera"] = meta + "_Tcam2base.txt"
                item["scene"] = meta + "_scene.json" if os.path.exists(meta + "_scene.json") else None
            self.items.append(item)

    def __len__(self):
        return len(self.items)

    def load(self, i: int):
        it = self.items[i]
        rgb = np.asarray(Image.open(it["image"]).convert("RGB"))
        out = {"name": it["name"], "rgb": rgb, "label": it["label"]}
        if it["mask"] is not None:
            m = np.asarray(Image.open(it["mask"]).convert("L"))
            out["mask"] = (m > 0).astype(np.uint8)
        if "camera_from_source" in it:
            out["K"] = np.loadtxt(it["camK"])
            out["camera_from_source"] = np.loadtxt(it["camera_from_source"])
            out["base_from_camera"] = np.loadtxt(it["base_from_camera"])
        return out


def _euler(rng, sigma_deg):
    ax = rng.normal(0, sigma_deg, 3)
    ax = np.clip(ax, -3 * sigma_deg, 3 * sigma_deg)
    a, b, c = np.radians(ax)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def sample_box(sample: dict, mode: str, size: int, rng=None, augment: bool = False, roi: dict | None = None,
               rescale=(1.0, 1.1), pose_noise=(5.0, 0.01, 0.03)):
    """The crop box for one sample. Augmentation (training): the pose is perturbed (rotation
    N(0, pose_noise[0] deg) per Euler angle, translation x,y N(0, pose_noise[1]), z N(0, pose_noise[2]))
    in ROI mode; then the reference's random rescale in [1.0, 1.1] followed by a random crop of
    the rescaled view: the box shrinks by the scale factor and moves within the original box."""
    H, W = sample["rgb"].shape[:2]
    box = None
    if mode == "roi" and "camera_from_source" in sample and "base_from_camera" in sample:
        T = np.array(sample["camera_from_source"], dtype=np.float64)
        if augment and rng is not None and pose_noise is not None:
            T = T.copy()
            T[:3, :3] = T[:3, :3] @ _euler(rng, pose_noise[0])
            T[:3, 3] += rng.normal(0, 1, 3) * np.array([pose_noise[1], pose_noise[1], pose_noise[2]])
        box = roi_box(sample["K"], T, sample["base_from_camera"], size, size, **(roi or {}))
    if box is None:
        box = letterbox_box(W, H)
    if augment and rng is not None:
        s = rng.uniform(*rescale)
        x0, y0, w, h = box
        nw, nh = w / s, h / s
        x0 = x0 + rng.uniform(0, w - nw)
        y0 = y0 + rng.uniform(0, h - nh)
        box = (x0, y0, nw, nh)
    return box


def make_input(sample: dict, mode: str, size: int, rng=None, augment=False, roi: dict | None = None):
    """-> (x (3,S,S) float32, mask_in (S,S) uint8 or None, box, flipped)."""
    box = sample_box(sample, mode, size, rng, augment, roi)
    x = crop_resize(sample["rgb"], box, size, size)
    m = None
    if "mask" in sample:
        m = (crop_resize(sample["mask"].astype(np.float32), box, size, size) >= 0.5).astype(np.uint8)
    flipped = False
    if augment and rng is not None and rng.random() < 0.5:
        x = x[:, ::-1]
        m = m[:, ::-1] if m is not None else None
        flipped = True
    return normalize_image(x), (None if m is None else np.ascontiguousarray(m)), box, flipped


def skip_augmentation(sample: dict, mode: str, size: int, rng, roi: dict | None = None) -> None:
    """Draw from ``rng`` exactly what ``make_input(sample, mode, size, rng, augment=True, roi=roi)``
    draws (the crop box, then the flip), without making the image. A training process of a
    distributed run calls it for the samples of the global batch that precede its own shard, so
    its shard is augmented exactly as a single process augments the same samples of the same
    batch (tested against the unsharded batch in tests/test_distributed.py)."""
    sample_box(sample, mode, size, rng, True, roi)
    rng.random()
