"""How the liquids look (``LIQUIDS``) and how a rasterised stream is composited over an image:
clear liquids refract the picture behind them (a bilinear lookup displaced across the stream),
with highlights and a faint tint; coloured ones are shaded and blended with partial alpha."""

from __future__ import annotations

import numpy as np

LIQUIDS = {
    # name: (kind, rgb, alpha)
    "water": ("clear", (0.97, 0.99, 1.0), 0.9),
    "juice": ("colour", (1.0, 0.58, 0.08), 0.85),
    "milk": ("colour", (0.96, 0.95, 0.92), 0.93),
    "cola": ("colour", (0.28, 0.13, 0.06), 0.9),
    "sparkling": ("clear", (0.92, 0.98, 1.0), 0.9),
    "tea": ("colour", (0.78, 0.46, 0.14), 0.6),
    "wine": ("colour", (0.45, 0.04, 0.10), 0.85),
    "smoothie": ("colour", (0.46, 0.70, 0.25), 0.92),
}


def sample_bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray, at=None) -> np.ndarray:
    """``img`` at the points (x, y) (pixels, clamped to the image), bilinearly interpolated;
    ``at(y, x)`` reads the pixels (default ``img[y, x]``; the simulator reads a uint8 picture as
    the float image ``u8 / 255`` it stands for)."""
    if at is None:
        def at(yy, xx):
            return img[yy, xx]
    H, W = img.shape[:2]
    x = np.clip(x, 0, W - 1.001)
    y = np.clip(y, 0, H - 1.001)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    return (at(y0, x0) * (1 - fx) * (1 - fy) + at(y0, x0 + 1) * fx * (1 - fy)
            + at(y0 + 1, x0) * (1 - fx) * fy + at(y0 + 1, x0 + 1) * fx * fy)


def composite_liquid(img: np.ndarray, cov: np.ndarray, off: np.ndarray, rpx: np.ndarray, liquid: str, rng, light2d):
    """``img`` (float RGB in [0,1]) with the stream of coverage ``cov`` and offsets ``off`` (from
    ``raster.rasterize_stream``) drawn in ``liquid``; ``rpx`` are the stream's disc radii (px: clear
    liquids refract by their median), ``light2d`` the light's image-plane direction (unit) and
    ``rng`` draws the highlight, refraction and bubbles."""
    ys, xs = np.nonzero(cov > 0)
    if len(ys) == 0:
        return img
    out = img.copy()
    out[ys, xs] = liquid_at_pixels(img[ys, xs], ys, xs, cov, off, rpx, liquid, rng, light2d,
                                   lambda x, y: sample_bilinear(img, x, y))
    return out


def liquid_at_pixels(bg: np.ndarray, ys: np.ndarray, xs: np.ndarray, cov: np.ndarray, off: np.ndarray, rpx: np.ndarray,
                     liquid: str, rng, light2d, sample) -> np.ndarray:
    """The composited colour (n,3) at the stream's pixels (ys, xs) over the picture's colours
    ``bg`` there; ``sample(x, y)`` reads the picture behind the stream (bilinear) for the
    refraction of clear liquids. ``composite_liquid`` is this at every covered pixel."""
    kind, rgb, alpha = LIQUIDS[liquid]
    c = cov[ys, xs][:, None]
    o = off[ys, xs]
    q = np.clip(np.linalg.norm(o, axis=1), 0, 1)[:, None]
    hl_pos = rng.uniform(0.3, 0.6)
    hl = np.exp(-((o @ light2d - hl_pos) / 0.17) ** 2)[:, None]
    if kind == "clear":
        k = rng.uniform(0.8, 1.8)
        rr = float(np.median(rpx)) if len(rpx) else 1.0
        src = sample(xs - k * rr * o[:, 0], ys - k * rr * o[:, 1])
        tint = np.asarray(rgb)[None]
        col = src * tint * (1 - 0.45 * q**3) + rng.uniform(0.25, 0.6) * hl + 0.04
        if liquid == "sparkling":
            col = col + 0.25 * (rng.random(len(ys)) < 0.03)[:, None]
        a = c * alpha
    else:
        shade = 0.72 + 0.38 * np.sqrt(np.clip(1 - q**2, 0, 1))
        col = np.asarray(rgb)[None] * shade + rng.uniform(0.15, 0.4) * hl
        a = c * alpha * (0.85 + 0.15 * np.sqrt(np.clip(1 - q**2, 0, 1)))
    return np.clip(bg * (1 - a) + col * a, 0, 1)
