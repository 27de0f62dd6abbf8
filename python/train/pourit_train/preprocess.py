"""Preprocessing the runtime must reproduce exactly (numpy only).

Coordinates: "index" pixel coordinates (u, v) put the centre of pixel (row i, column j) at
(j, i) (OpenCV / K convention). "Edge" coordinates put it at (j + 0.5, i + 0.5); the image covers
[0, W] x [0, H] in edge coordinates. A crop box is (x0, y0, w, h) in EDGE coordinates.

crop_resize(img, box, out_w, out_h)  (letterbox and ROI both use it):
    output pixel (row i, column j) samples the source at index coordinates
        xs = x0 + (j + 0.5) * w / out_w - 0.5,    ys = y0 + (i + 0.5) * h / out_h - 0.5
    by bilinear interpolation of the 4 neighbours floor(xs)..floor(xs)+1, floor(ys)..floor(ys)+1,
    weights (1 - fx, fx) x (1 - fy, fy) with fx = xs - floor(xs); a neighbour outside the image
    contributes 0 (the image is extended with zeros = black). Computed in float32 on RGB values
    0..255, no rounding, then normalised: (value - mean) / std per channel, mean = [123.675,
    116.28, 103.53], std = [58.395, 57.12, 57.375] (RGB order). Layout NCHW float32.
    (This is torchvision's roi_align(aligned=True, sampling_ratio=1) / a bilinear grid_sample with
    align_corners=False and zero padding; no antialiasing.)

letterbox_box(W, H): the square box of side L = max(W, H) centred on the image:
    (x0, y0, w, h) = ((W - L) / 2, (H - L) / 2, L, L)  -> aspect kept, zero padding, centred.

roi_box(K, camera_from_source, base_from_camera, out_w, out_h, half_extent=0.08, lam=1.4, forward=0.06, drop=0.06):
    DeepIM's crop (docs/method.md section 4) around a point where the stream is expected:
    t = camera_from_source[:3, 3] (container origin, camera frame), y = camera_from_source[:3, 1] (neck axis),
    g = base_from_camera[:3, :3]^T [0, 0, 1] (robot-base up in the camera frame),
    y_h = y - (y . g) g, a = y_h / |y_h| if |y_h| > 1e-6 else 0 (horizontal pour direction),
    c = t + forward * a - drop * g   (metres, camera frame);
    p_k = projections of the 8 points c + half_extent * (+-1, +-1, +-1) (camera axes);
    (u_c, v_c) = projection of c (index coordinates, u = fx X/Z + s Y/Z + cx, v = fy Y/Z + cy);
    x_dist = max_k |u_k - u_c|, y_dist = max_k |v_k - v_c|, r = out_w / out_h;
    w = 2 * lam * max(x_dist, y_dist * r),  h = 2 * lam * max(x_dist / r, y_dist);
    box = (u_c + 0.5 - w / 2, v_c + 0.5 - h / 2, w, h)  (edge coordinates, w / h == r exactly).
    Undefined (returns None -> use the letterbox) when c or a point has camera Z <= 1e-3 m.
    In float64.

Mapping back (box -> image): an input pixel (j, i) of the network covers the source index
coordinate above; a source pixel (u, v) maps to network input index coordinates
    xn = ((u + 0.5) - x0) * out_w / w - 0.5,  yn = ((v + 0.5) - y0) * out_h / h - 0.5.
"""

from __future__ import annotations

import numpy as np

MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)


ROI_DEFAULTS = {"half_extent": 0.08, "lam": 1.4, "forward": 0.06, "drop": 0.06}


def roi_from_args(a: dict) -> dict:
    """ROI parameters from training args / checkpoint args."""
    return {"half_extent": float(a.get("roi_half_extent", ROI_DEFAULTS["half_extent"])),
            "lam": float(a.get("roi_lambda", ROI_DEFAULTS["lam"])),
            "forward": float(a.get("roi_forward", ROI_DEFAULTS["forward"])),
            "drop": float(a.get("roi_drop", ROI_DEFAULTS["drop"]))}


def letterbox_box(W: int, H: int):
    L = float(max(W, H))
    return ((W - L) / 2.0, (H - L) / 2.0, L, L)


def roi_box(K, camera_from_source, base_from_camera, out_w: int, out_h: int, half_extent: float = 0.08, lam: float = 1.4,
            forward: float = 0.06, drop: float = 0.06):
    """See the module docstring (the spec the runtime reproduces)."""
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(camera_from_source, dtype=np.float64)
    g = np.asarray(base_from_camera, dtype=np.float64)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    t = T[:3, 3]
    y = T[:3, 1]
    yh = y - np.dot(y, g) * g
    nh = float(np.linalg.norm(yh))
    a = yh / nh if nh > 1e-6 else np.zeros(3)
    c = t + forward * a - drop * g
    e = float(half_extent)
    pts = np.array([c + e * np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    if c[2] <= 1e-3 or np.any(pts[:, 2] <= 1e-3):
        return None

    def proj(p):
        return (K[0, 0] * p[..., 0] / p[..., 2] + K[0, 1] * p[..., 1] / p[..., 2] + K[0, 2],
                K[1, 1] * p[..., 1] / p[..., 2] + K[1, 2])

    uc, vc = proj(c)
    u, v = proj(pts)
    x_dist = float(np.max(np.abs(u - uc)))
    y_dist = float(np.max(np.abs(v - vc)))
    r = out_w / out_h
    w = 2.0 * lam * max(x_dist, y_dist * r)
    h = 2.0 * lam * max(x_dist / r, y_dist)
    return (float(uc) + 0.5 - w / 2.0, float(vc) + 0.5 - h / 2.0, w, h)


def crop_resize(img: np.ndarray, box, out_w: int, out_h: int) -> np.ndarray:
    """Bilinear crop-and-resize with zero outside (see module docstring). img (H,W[,C]) ->
    (out_h, out_w[,C]) float32."""
    a = np.asarray(img, dtype=np.float32)
    squeeze = a.ndim == 2
    if squeeze:
        a = a[..., None]
    H, W = a.shape[:2]
    x0, y0, w, h = [float(b) for b in box]
    xs = (x0 + (np.arange(out_w, dtype=np.float64) + 0.5) * (w / out_w) - 0.5)
    ys = (y0 + (np.arange(out_h, dtype=np.float64) + 0.5) * (h / out_h) - 0.5)
    xf, yf = np.floor(xs), np.floor(ys)
    fx, fy = (xs - xf).astype(np.float32), (ys - yf).astype(np.float32)
    xi, yi = xf.astype(np.int64), yf.astype(np.int64)
    pad = np.zeros((H + 2, W + 2, a.shape[2]), np.float32)
    pad[1:-1, 1:-1] = a
    # indices into the padded image; everything outside maps onto the zero border
    x_a = np.clip(xi + 1, 0, W + 1)
    x_b = np.clip(xi + 2, 0, W + 1)
    y_a = np.clip(yi + 1, 0, H + 1)
    y_b = np.clip(yi + 2, 0, H + 1)
    # neighbours further outside than the one-pixel border must be zero too
    vx_a, vx_b = ((xi >= 0) & (xi < W)), ((xi + 1 >= 0) & (xi + 1 < W))
    vy_a, vy_b = ((yi >= 0) & (yi < H)), ((yi + 1 >= 0) & (yi + 1 < H))
    wx_a = np.where(vx_a, 1 - fx, 0).astype(np.float32)
    wx_b = np.where(vx_b, fx, 0).astype(np.float32)
    wy_a = np.where(vy_a, 1 - fy, 0).astype(np.float32)
    wy_b = np.where(vy_b, fy, 0).astype(np.float32)
    rows_a = pad[y_a]  # (out_h, W+2, C)
    rows_b = pad[y_b]
    top = rows_a[:, x_a] * wx_a[None, :, None] + rows_a[:, x_b] * wx_b[None, :, None]
    bot = rows_b[:, x_a] * wx_a[None, :, None] + rows_b[:, x_b] * wx_b[None, :, None]
    out = top * wy_a[:, None, None] + bot * wy_b[:, None, None]
    return out[..., 0] if squeeze else out


def normalize_image(rgb_f32: np.ndarray) -> np.ndarray:
    """(H,W,3) float RGB 0..255 -> (3,H,W) float32 normalised."""
    return ((np.asarray(rgb_f32, np.float32) - MEAN) / STD).transpose(2, 0, 1).copy()


def preprocess(rgb: np.ndarray, mode: str, size, K=None, camera_from_source=None, base_from_camera=None, roi: dict | None = None):
    """Full runtime preprocessing. Returns (x (3,h,w) float32, box). ``size`` = (w, h) or int.
    ``roi``: keyword arguments of :func:`roi_box` (half_extent, lam, forward, drop)."""
    ow, oh = (size, size) if isinstance(size, int) else size
    H, W = rgb.shape[:2]
    box = None
    if mode == "roi":
        if K is None or camera_from_source is None or base_from_camera is None:
            raise ValueError("roi mode needs K, camera_from_source and base_from_camera")
        box = roi_box(K, camera_from_source, base_from_camera, ow, oh, **(roi or {}))
    if box is None:
        if ow != oh:
            L = max(W / ow, H / oh)
            box = ((W - L * ow) / 2.0, (H - L * oh) / 2.0, L * ow, L * oh)
        else:
            box = letterbox_box(W, H)
    return normalize_image(crop_resize(rgb, box, ow, oh)), box


def input_to_image_coords(box, out_w: int, out_h: int, W: int, H: int):
    """For every source pixel (index coords), its network-input index coordinates (xn, yn)."""
    x0, y0, w, h = box
    xn = ((np.arange(W) + 0.5) - x0) * out_w / w - 0.5
    yn = ((np.arange(H) + 0.5) - y0) * out_h / h - 0.5
    return xn, yn


def paste_back(arr: np.ndarray, box, W: int, H: int) -> np.ndarray:
    """Resample a map defined on the network input (out_h, out_w) back onto the source image
    (H, W): bilinear at the mapped coordinates, zero outside the box."""
    oh, ow = arr.shape[:2]
    x0, y0, w, h = box
    # the inverse map is again an axis-aligned crop: source image = box (edge coords in input space)
    inv = ((0 - x0) * ow / w, (0 - y0) * oh / h, W * ow / w, H * oh / h)
    return crop_resize(arr, inv, W, H)
