"""Distractors: thin things that look a little like a stream but are not liquid (the label is
unchanged): dark or coloured cables, thin bright specular lines and soft table reflections,
drawn in image space with the stream's rasteriser (numpy only)."""

from __future__ import annotations

import math
from colorsys import hsv_to_rgb

import numpy as np

from .raster import rasterize_stream

DISTRACTOR_KINDS = ("cable", "specular", "reflection")
DISTRACTOR_PROB = 0.35  # probability that a dataset frame has distractors


def sample_distractors(rng: np.random.Generator, width: int, height: int, prob: float = DISTRACTOR_PROB) -> list:
    """0-2 distractors in image space: dark or coloured cables (smooth curves 2-5 px wide), thin
    bright specular lines (1-2.5 px, nearly straight, e.g. a glass edge or a table edge) and soft
    table reflections (wide, faint, bright streaks)."""
    if rng.random() >= prob:
        return []
    out = []
    for _ in range(int(rng.integers(1, 3))):
        kind = str(rng.choice(DISTRACTOR_KINDS))
        p0 = np.array([rng.uniform(0.1, 0.9) * width, rng.uniform(0.05, 0.95) * height])
        ang = rng.uniform(0, np.pi) if kind != "specular" else rng.normal(np.pi / 2, 0.5)
        length = rng.uniform(0.15, 0.6) * max(width, height)
        bend = rng.normal(0, 0.25 if kind == "cable" else 0.03)
        t = np.linspace(-0.5, 0.5, 64)
        d = np.array([math.cos(ang), math.sin(ang)])
        nrm = np.array([-d[1], d[0]])
        uv = p0[None] + (t[:, None] * length) * d[None] + (bend * length * (t[:, None] ** 2 - 0.25)) * nrm[None]
        if kind == "cable":
            v = rng.uniform(0.03, 0.3)
            rgb = [v, v, v] if rng.random() < 0.7 else list(hsv_to_rgb(rng.random(), rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.7)))
            out.append({"kind": kind, "uv": uv, "radius": rng.uniform(1.0, 2.5), "rgb": rgb, "alpha": 1.0})
        elif kind == "specular":
            out.append({"kind": kind, "uv": uv, "radius": rng.uniform(0.5, 1.25), "rgb": [1.0, 1.0, 1.0],
                        "alpha": rng.uniform(0.35, 0.8)})
        else:
            out.append({"kind": kind, "uv": uv, "radius": rng.uniform(3.0, 8.0), "rgb": [1.0, 1.0, 0.97],
                        "alpha": rng.uniform(0.08, 0.22)})
    return out


def draw_distractors(base: np.ndarray, distractors: list) -> np.ndarray:
    """``base`` (float RGB in [0,1]) with the ``distractors`` (from ``sample_distractors``) drawn over it."""
    H, W = base.shape[:2]
    out = base.copy()
    for d in distractors:
        cov, off = rasterize_stream(np.asarray(d["uv"]), np.full(len(d["uv"]), float(d["radius"])), H, W)
        ys, xs = np.nonzero(cov > 0)
        if len(ys) == 0:
            continue
        q = np.clip(np.linalg.norm(off[ys, xs], axis=1), 0, 1)[:, None]
        col = np.asarray(d["rgb"])[None]
        if d["kind"] == "cable":
            col = col * (0.6 + 0.6 * np.sqrt(np.clip(1 - q**2, 0, 1)))  # round shading
        a = cov[ys, xs][:, None] * d["alpha"] * (1 - 0.5 * q**2 if d["kind"] != "cable" else 1.0)
        out[ys, xs] = np.clip(out[ys, xs] * (1 - a) + col * a, 0, 1)
    return out
