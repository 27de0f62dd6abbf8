"""The renderer's stream rasteriser (``pourit_train.raster.rasterize_stream``) without its Python
loop over discs: every disc's pixel window is laid out at once and the per-pixel results (the
coverage is the maximum over discs; the offset is that of the first disc with the smallest
normalised distance, as the loop's strict ``<`` keeps) are reduced with ``ufunc.at``. The per-element
arithmetic is the loop's, so coverage, offsets and mask are the same numbers.
"""

from __future__ import annotations


import numpy as np

from pourit_train.geometry import project
from pourit_train.raster import resample_discs


def rasterize_stream(uv: np.ndarray, rpx: np.ndarray, H: int, W: int):
    """``raster.rasterize_stream(uv, rpx, H, W)``: coverage (H,W) and offsets (H,W,2)."""
    cov = np.zeros((H, W))
    off = np.zeros((H, W, 2))
    uv, rpx = resample_discs(uv, rpx)
    u, v, r = uv[:, 0], uv[:, 1], np.asarray(rpx, dtype=np.float64)
    x0, x1 = np.floor(u - r - 1).astype(np.int64), np.ceil(u + r + 1).astype(np.int64)
    y0, y1 = np.floor(v - r - 1).astype(np.int64), np.ceil(v + r + 1).astype(np.int64)
    vis = ~((x1 < 0) | (y1 < 0) | (x0 >= W) | (y0 >= H))
    if not vis.any():
        return cov, off
    u, v, r, x0, x1, y0, y1 = u[vis], v[vis], r[vis], x0[vis], x1[vis], y0[vis], y1[vis]
    x0, y0, x1, y1 = np.maximum(x0, 0), np.maximum(y0, 0), np.minimum(x1, W - 1), np.minimum(y1, H - 1)
    nw, nh = int((x1 - x0).max()) + 1, int((y1 - y0).max()) + 1
    xs = x0[:, None, None] + np.arange(nw)[None, None, :]  # (n,1,nw)
    ys = y0[:, None, None] + np.arange(nh)[None, :, None]  # (n,nh,1)
    inside = (xs <= x1[:, None, None]) & (ys <= y1[:, None, None])  # (n,nh,nw)
    dx = np.broadcast_to(xs - u[:, None, None], inside.shape)[inside]
    dy = np.broadcast_to(ys - v[:, None, None], inside.shape)[inside]
    rr = np.broadcast_to(r[:, None, None], inside.shape)[inside]
    pix = np.broadcast_to(ys * W + xs, inside.shape)[inside]
    disc = np.broadcast_to(np.arange(len(u))[:, None, None], inside.shape)[inside]
    d = np.sqrt(dx * dx + dy * dy)
    c = np.clip(rr - d + 0.5, 0, 1)
    np.maximum.at(cov.reshape(-1), pix, c)
    q = d / rr
    best = np.full(H * W, np.inf)
    np.minimum.at(best, pix, q)
    cand = np.flatnonzero(q == best[pix])  # the entries at their pixel's smallest distance
    first = np.full(H * W, len(u))
    np.minimum.at(first, pix[cand], disc[cand])
    win = cand[disc[cand] == first[pix[cand]]]  # of those, the first disc's (one per pixel)
    o = off.reshape(-1, 2)
    o[pix[win], 0] = dx[win] / rr[win]
    o[pix[win], 1] = dy[win] / rr[win]
    return cov, off


def stream_coverage(K: np.ndarray, points_cam: np.ndarray, radius_m: np.ndarray, H: int, W: int) -> tuple:
    """``raster.stream_coverage``: coverage (H,W), offsets (H,W,2) and disc radii (px)."""
    ok = points_cam[:, 2] > 0.05
    uv = project(K, points_cam[ok])
    rpx = np.maximum(radius_m[ok] * K[0, 0] / points_cam[ok, 2], 0.8)
    cov, off = rasterize_stream(uv, rpx, H, W)
    return cov, off, rpx
