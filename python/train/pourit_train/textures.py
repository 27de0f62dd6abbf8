"""Procedural wall and table textures, in world coordinates (metres), numpy only: smooth value
noise and the split vocabularies' looks (``styles.WALLS``, ``styles.TABLES``): curtain, plain,
stripes, bricks, blotches, marble, wood, checker and granite."""

from __future__ import annotations

from colorsys import hsv_to_rgb

import numpy as np

from .seeds import keyed_rng


def value_noise(seed: int, a: np.ndarray, b: np.ndarray, scale: float, octaves: int = 3) -> np.ndarray:
    """Smooth value noise in [0, 1] at world coordinates (a, b): ``octaves`` random 64x64 grids,
    bilinearly interpolated with smoothstep weights, each twice as fine and half as strong as the
    last."""
    out = np.zeros_like(a, dtype=np.float64)
    amp, tot = 1.0, 0.0
    g = 64
    for o in range(octaves):
        grid = keyed_rng(seed, o).random((g, g))
        x = a * scale * (2**o)
        y = b * scale * (2**o)
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = x - x0, y - y0
        fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
        i0, j0 = x0.astype(np.int64) % g, y0.astype(np.int64) % g
        i1, j1 = (i0 + 1) % g, (j0 + 1) % g
        v = (grid[i0, j0] * (1 - fx) * (1 - fy) + grid[i1, j0] * fx * (1 - fy)
             + grid[i0, j1] * (1 - fx) * fy + grid[i1, j1] * fx * fy)
        out += amp * v
        tot += amp
        amp *= 0.5
    return out / tot


def texture(kind: str, a, b, rgb, seed: int) -> np.ndarray:
    """Texture ``kind`` of base colour ``rgb`` at world coordinates (a, b): RGB in [0, 1], shape (..., 3)."""
    rgb = np.asarray(rgb, dtype=np.float64)
    n = value_noise(seed, a, b, 8.0, 3)
    if kind == "plain":
        f = 0.85 + 0.3 * n
        return np.clip(rgb[None, None] * f[..., None], 0, 1)
    if kind == "curtain":
        fold = 0.55 + 0.45 * np.sin(a * 60 + 3 * value_noise(seed + 1, a, b, 3.0, 2))
        return np.clip(rgb[None, None] * 0.5 * (0.6 + 0.6 * fold)[..., None] * (0.9 + 0.2 * n)[..., None], 0, 1)
    if kind == "stripes":
        st = (np.floor(a * 12 + 0.0) % 2)[..., None]
        c2 = 1 - 0.7 * rgb
        return np.clip((rgb * st + c2 * (1 - st)) * (0.9 + 0.2 * n)[..., None], 0, 1)
    if kind == "bricks":
        row = np.floor(b * 14)
        off = (row % 2) * 0.5
        col = a * 7 + off
        mortar = ((b * 14 - row) < 0.1) | ((col - np.floor(col)) < 0.05)
        base = np.array([0.55, 0.25, 0.18]) * (0.7 + 0.6 * rgb.mean())
        c = base[None, None] * (0.8 + 0.4 * value_noise(seed + 2, np.floor(col), row, 0.9, 1))[..., None]
        c[mortar] = [0.75, 0.73, 0.7]
        return np.clip(c * (0.9 + 0.2 * n)[..., None], 0, 1)
    if kind == "blotches":
        m = value_noise(seed + 3, a, b, 4.0, 3)
        c2 = np.array(hsv_to_rgb((seed % 97) / 97.0, 0.6, 0.7))
        t = np.clip((m - 0.45) * 8, 0, 1)[..., None]
        return np.clip(rgb * (1 - t) + c2 * t, 0, 1)
    if kind == "marble":
        turb = value_noise(seed + 4, a, b, 3.0, 4)
        vein = np.abs(np.sin(a * 25 + b * 11 + 9 * turb)) ** 18
        base = rgb * 0.35
        return np.clip(base[None, None] * (0.9 + 0.2 * n)[..., None] + vein[..., None] * 0.8, 0, 1)
    if kind == "wood":
        ring = np.sin((a + 0.04 * value_noise(seed + 5, a, b * 0.2, 6.0, 3)) * 180)
        c1 = np.array([0.55, 0.35, 0.18]) * (0.6 + 0.5 * rgb.mean())
        return np.clip(c1[None, None] * (0.8 + 0.2 * ring + 0.15 * n)[..., None], 0, 1)
    if kind == "checker":
        ch = ((np.floor(a * 20) + np.floor(b * 20)) % 2)[..., None]
        c2 = np.array([0.95, 0.95, 0.95])
        return np.clip((rgb * ch + c2 * (1 - ch)) * (0.92 + 0.16 * n)[..., None], 0, 1)
    if kind == "granite":
        speck = (value_noise(seed + 6, a, b, 150.0, 1) > 0.7).astype(np.float64)
        c = rgb * 0.6 * (0.8 + 0.4 * n)[..., None] * (1 - 0.4 * speck[..., None]) + 0.25 * speck[..., None] * (value_noise(seed + 7, a, b, 90, 1) > 0.6)[..., None]
        return np.clip(c, 0, 1)
    raise ValueError(kind)
