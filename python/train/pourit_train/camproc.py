"""CAM post-processing and segmentation metrics (numpy only; shared by the torch and ONNX paths).

CAM post-processing (the reference's, single scale, as the runtime does it):
  1. raw CAM (h, w) = conv2d(F4, w) from the network (the ONNX output 'cam');
  2. bilinear upsample to the network input size (torch ``F.interpolate(mode="bilinear",
     align_corners=False)`` semantics: source index = (dst + 0.5) * in / out - 0.5, clamped below
     at 0, neighbours clamped to the last row/column);
  3. ReLU; 4. per-image min-max: (c - min) / (max + 1e-5) after subtracting the min;
  5. multiplied by the class decision (logit > 0 keeps it, otherwise zeros);
  6. (ROI / letterbox) pasted back into the source image with :func:`preprocess.paste_back`;
  7. mask = CAM > sigma.
Optional test-time augmentation used in evaluation only: horizontal flip (max of the CAM and the
flipped CAM of the flipped input).
"""

from __future__ import annotations

import numpy as np


def upsample_bilinear(a: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """torch F.interpolate(bilinear, align_corners=False) for a 2-D array."""
    a = np.asarray(a, dtype=np.float32)
    H, W = a.shape

    def coords(n_out, n_in):
        s = (np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5
        s = np.maximum(s, 0.0)
        i0 = np.minimum(np.floor(s).astype(np.int64), n_in - 1)
        i1 = np.minimum(i0 + 1, n_in - 1)
        f = (s - i0).astype(np.float32)
        return i0, i1, f

    y0, y1, fy = coords(out_h, H)
    x0, x1, fx = coords(out_w, W)
    top = a[y0][:, x0] * (1 - fx)[None] + a[y0][:, x1] * fx[None]
    bot = a[y1][:, x0] * (1 - fx)[None] + a[y1][:, x1] * fx[None]
    return top * (1 - fy)[:, None] + bot * fy[:, None]


def normalize_cam(raw: np.ndarray, out_h: int, out_w: int, logit: float | None = None) -> np.ndarray:
    c = np.maximum(upsample_bilinear(raw, out_h, out_w), 0.0)
    c = c - c.min()
    c = c / (c.max() + 1e-5)
    if logit is not None and not (logit > 0):
        c = np.zeros_like(c)
    return c.astype(np.float32)


class Confusion:
    """Two-class confusion matrix accumulated over images (rows = ground truth, cols = prediction)."""

    def __init__(self):
        self.m = np.zeros((2, 2), dtype=np.int64)

    def add(self, gt: np.ndarray, pred: np.ndarray):
        g = (np.asarray(gt) > 0).astype(np.int64).ravel()
        p = (np.asarray(pred) > 0).astype(np.int64).ravel()
        self.m += np.bincount(g * 2 + p, minlength=4).reshape(2, 2)

    def metrics(self) -> dict:
        m = self.m.astype(np.float64)
        tp = np.diag(m)
        with np.errstate(divide="ignore", invalid="ignore"):
            iou = tp / (m.sum(0) + m.sum(1) - tp)
            acc_c = tp / m.sum(1)
        iou = np.nan_to_num(iou, nan=0.0)
        acc_c = np.nan_to_num(acc_c, nan=0.0)
        tot = m.sum()
        return {"miou": float(iou.mean()), "iou_bg": float(iou[0]), "iou_fg": float(iou[1]),
                "pixel_acc": float(tp.sum() / tot) if tot else 0.0, "mean_acc": float(acc_c.mean()),
                "confusion": self.m.tolist()}


def cls_metrics(labels, preds) -> dict:
    y = np.asarray(labels, dtype=bool)
    p = np.asarray(preds, dtype=bool)
    tp = int((y & p).sum())
    fp = int((~y & p).sum())
    fn = int((y & ~p).sum())
    tn = int((~y & ~p).sum())
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
    acc = (tp + tn) / max(1, len(y))
    return {"precision": prec, "recall": rec, "f1": f1, "accuracy": acc, "tp": tp, "fp": fp, "fn": fn, "tn": tn}


def iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a) > 0, np.asarray(b) > 0
    u = (a | b).sum()
    return float((a & b).sum() / u) if u else 1.0


def box_blur(img: np.ndarray, r: int) -> np.ndarray:
    """Separable box blur (edge replicate) with an integral image."""
    a = np.asarray(img, dtype=np.float64)
    pad = np.pad(a, ((r + 1, r), (r + 1, r)) + ((0, 0),) * (a.ndim - 2), mode="edge")
    c = pad.cumsum(0)
    a1 = (c[2 * r + 1:] - c[:-2 * r - 1]) / (2 * r + 1)
    c = a1.cumsum(1)
    return (c[:, 2 * r + 1:] - c[:, :-2 * r - 1]) / (2 * r + 1)


def threshold_baseline_score(rgb: np.ndarray, r: int = 7) -> np.ndarray:
    """The simple 'colour / difference' baseline: per-pixel colour difference to the local mean
    (|I - boxblur(I, r)| summed over RGB, /255), i.e. thin structures that differ from their
    surroundings. The mask is score > threshold (threshold tuned on a validation split)."""
    a = np.asarray(rgb, dtype=np.float64)
    return np.abs(a - box_blur(a, r)).sum(-1) / 255.0


# Pixel-adaptive refinement (PAR, from AFA: "Learning Affinity from Attention", CVPR 2022): the CAM
# is repeatedly replaced by a weighted mean of its neighbours at several dilations, the weights
# being a softmax over the neighbours of the (negative, squared, standardised) colour difference,
# plus a small weight on the neighbours' distance. Evaluated as an option; see the README for the
# measurement that decides whether the runtime uses it.
PAR_DILATIONS = (1, 2, 4, 8, 12, 24)
PAR_ITERS = 10
PAR_W_COLOUR = 0.3
PAR_W_POS = 0.01
_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def _shifted(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """a[y + dy, x + dx] with edge replication (the last two axes)."""
    H, W = a.shape[-2:]
    ys = np.clip(np.arange(H) + dy, 0, H - 1)
    xs = np.clip(np.arange(W) + dx, 0, W - 1)
    return a[..., ys[:, None], xs[None, :]]


def par_refine(cam: np.ndarray, image: np.ndarray, dilations=PAR_DILATIONS, iters: int = PAR_ITERS,
               w_colour: float = PAR_W_COLOUR, w_pos: float = PAR_W_POS) -> np.ndarray:
    """cam (H,W) float in [0,1]; image (3,H,W) normalised network input of the same crop."""
    img = np.asarray(image, dtype=np.float32)
    offs = [(dy * d, dx * d, d) for d in dilations for dy, dx in _NEIGHBOURS]
    nb = np.stack([_shifted(img, dy, dx) for dy, dx, _ in offs], 1)  # (3, K, H, W)
    diff = np.abs(nb - img[:, None])
    std = nb.std(1, keepdims=True)
    aff = (-(diff / (std + 1e-8) / w_colour) ** 2).mean(0)  # (K, H, W)
    aff = np.exp(aff - aff.max(0, keepdims=True))
    aff /= aff.sum(0, keepdims=True)
    pos = np.array([d for _, _, d in offs], dtype=np.float32)
    pa = -(pos / (pos.std() + 1e-8) / w_colour) ** 2
    pa = np.exp(pa - pa.max())
    pa /= pa.sum()
    aff = aff + w_pos * pa[:, None, None]
    c = np.asarray(cam, dtype=np.float32)
    for _ in range(iters):
        c = sum(aff[k] * _shifted(c, dy, dx) for k, (dy, dx, _) in enumerate(offs))
    return c.astype(np.float32)
