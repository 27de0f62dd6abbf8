"""Rasterising the stream (and other thin curves) into the image: a union of antialiased discs
along a projected polyline, with per-pixel sub-disc offsets for shading and refraction, and the
ground-truth mask rule (coverage >= 0.5). numpy only."""

from __future__ import annotations

import math

import numpy as np

from .geometry import project


def resample_discs(uv: np.ndarray, rpx: np.ndarray, step_px: float = 0.35) -> tuple:
    """The polyline ``uv`` (N,2) and its radii resampled by arc length so that consecutive discs
    are at most ``step_px`` apart (unchanged when the polyline has no length)."""
    seg = np.linalg.norm(np.diff(uv, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    if s[-1] > 0:
        m = max(2, int(math.ceil(s[-1] / step_px)) + 1)
        ss = np.linspace(0, s[-1], m)
        uv = np.stack([np.interp(ss, s, uv[:, 0]), np.interp(ss, s, uv[:, 1])], 1)
        rpx = np.interp(ss, s, rpx)
    return uv, rpx


def rasterize_stream(uv: np.ndarray, rpx: np.ndarray, H: int, W: int):
    """Union of antialiased discs of radii ``rpx`` (px) along the polyline ``uv`` (N,2). Returns
    coverage (H,W) and, per pixel, the offset from the nearest disc centre normalised by its
    radius (H,W,2)."""
    cov = np.zeros((H, W))
    best = np.full((H, W), np.inf)
    off = np.zeros((H, W, 2))
    uv, rpx = resample_discs(uv, rpx)
    for (u, v), r in zip(uv, rpx):
        x0, x1 = int(math.floor(u - r - 1)), int(math.ceil(u + r + 1))
        y0, y1 = int(math.floor(v - r - 1)), int(math.ceil(v + r + 1))
        if x1 < 0 or y1 < 0 or x0 >= W or y0 >= H:
            continue
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W - 1), min(y1, H - 1)
        xs = np.arange(x0, x1 + 1) - u
        ys = np.arange(y0, y1 + 1) - v
        dx, dy = np.meshgrid(xs, ys)
        d = np.sqrt(dx * dx + dy * dy)
        c = np.clip(r - d + 0.5, 0, 1)
        sl = (slice(y0, y1 + 1), slice(x0, x1 + 1))
        np.maximum(cov[sl], c, out=cov[sl])
        q = d / r
        better = q < best[sl]
        best[sl] = np.where(better, q, best[sl])
        o = off[sl]
        o[..., 0] = np.where(better, dx / r, o[..., 0])
        o[..., 1] = np.where(better, dy / r, o[..., 1])
    return cov, off


def stream_coverage(K: np.ndarray, points_cam: np.ndarray, radius_m: np.ndarray, H: int, W: int) -> tuple:
    """A stream given by camera-frame points (N,3) and radii (m) in an H x W image: its disc
    coverage (H,W) in [0,1], sub-pixel offsets (H,W,2) and the disc radii (px, at least 0.8) of the
    points in front of the camera."""
    ok = points_cam[:, 2] > 0.05
    uv = project(K, points_cam[ok])
    rpx = np.maximum(radius_m[ok] * K[0, 0] / points_cam[ok, 2], 0.8)
    cov, off = rasterize_stream(uv, rpx, H, W)
    return cov, off, rpx


def stream_mask(cov: np.ndarray) -> np.ndarray:
    """The ground-truth liquid mask (uint8, 255 = liquid) of a stream coverage."""
    return np.where(cov >= 0.5, 255, 0).astype(np.uint8)
