"""NumPy / scikit-image reference of the runtime post-processing (CAM -> mask -> 3D point).

This module is the executable specification that the Rust runtime is benchmarked and
parity-tested against. It follows the public PourIt! reference implementation (see
``docs/method.md`` sections 1-2):

1. ``resize_bilinear``: upsample the low-resolution CAM to the image size with PyTorch's
   ``F.interpolate(mode="bilinear", align_corners=False)`` semantics.
2. ``minmax_normalise``: ReLU, subtract the minimum, divide by ``max + 1e-5``.
3. ``threshold``: liquid mask ``M = cam >= sigma`` (sigma 0.7 in the live loop).
4. ``components`` / ``keep_near``: 8-connected component filtering (not in the reference;
   the product adds it to drop specks and far-away false positives).
5. ``skeleton``: Zhang-Suen thinning as implemented by scikit-image
   (``skeletonize(method="zhang")``).
6. ``lift``: intersect each pixel's camera ray with the vertical plane through the source
   container (``kappa = (t . n) / (d . n)``) and express the points in the robot base frame
   (``gravity_in_camera``, ``plane_normal`` and ``lift`` are ``lifting``'s, the one implementation,
   re-exported here as steps of this pipeline).
7. The published point is the lifted liquid point with the lowest base-frame z.

Conventions
-----------
* Images are ``(rows, cols)`` arrays. A pixel is addressed as ``(u, v) = (column, row)``
  with integer coordinates (the pixel index itself, no +0.5 centre offset), exactly as the
  reference does when it builds rays from ``np.nonzero`` of the mask.
* Pixel order everywhere is the order of ``np.nonzero(mask)`` on the ``(row, col)`` array
  (row-major scan), so "first minimum" tie-breaks are reproducible.
* Transforms are 4x4 homogeneous matrices named ``a_from_b`` (b coordinates into frame a):
  ``camera_from_source`` maps object coordinates into the camera frame (``_Tobj2cam.txt``),
  ``base_from_camera`` maps camera coordinates into the robot base frame (``_Tcam2base.txt``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .lifting import gravity_in_camera, lift, plane_normal

__all__ = [
    "pseudo_cam_from_mask",
    "resize_bilinear",
    "minmax_normalise",
    "threshold",
    "label8",
    "components",
    "keep_near",
    "skeleton",
    "gravity_in_camera",
    "plane_normal",
    "lift",
    "mask_pixels_uv",
    "lift_summary",
    "postprocess_frame",
    "load_example",
]

#: 3x3 structuring element for 8-connectivity.
EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)

#: Denominator epsilon of the reference min-max normalisation.
MINMAX_EPS = 1e-5


# --------------------------------------------------------------------------------------------
# CAM stand-in
# --------------------------------------------------------------------------------------------


def pseudo_cam_from_mask(mask_bool: np.ndarray, cell: int = 16) -> np.ndarray:
    """Block mean of a binary mask: a stand-in "model CAM" for frames without a model.

    The mask (``True``/nonzero = liquid) is cut into non-overlapping ``cell x cell`` blocks
    and each block becomes the fraction of liquid pixels in it, so a 480x480 mask with
    ``cell=16`` gives a 30x30 map in [0, 1] -- the shape a stride-16 network produces. The
    Rust side implements the same function so both pipelines start from identical input.

    Args:
        mask_bool: 2D array, nonzero = liquid. Height and width must be multiples of
            ``cell``.
        cell: block size in pixels.

    Returns:
        float32 array of shape ``(H // cell, W // cell)``; each value is
        ``count / cell**2`` computed in float64 and rounded once to float32.

    Raises:
        ValueError: if the mask is not 2D or its sides are not multiples of ``cell``.
    """
    m = np.asarray(mask_bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2D, got shape {m.shape}")
    if cell <= 0:
        raise ValueError(f"cell must be positive, got {cell}")
    h, w = m.shape
    if h % cell or w % cell:
        raise ValueError(f"mask shape {m.shape} is not a multiple of cell={cell}")
    counts = (m != 0).reshape(h // cell, cell, w // cell, cell).sum(axis=(1, 3), dtype=np.int64)
    return (counts / float(cell * cell)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Resize / normalise / threshold
# --------------------------------------------------------------------------------------------


def _source_index(out_size: int, in_size: int, dtype: np.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-output-index source neighbours and weights along one axis (PyTorch semantics).

    ``scale = in / out``; ``src = max((dst + 0.5) * scale - 0.5, 0)``; ``i0 = floor(src)``;
    ``i1 = min(i0 + 1, in - 1)``; ``l1 = src - i0``; ``l0 = 1 - l1``. All arithmetic is done in
    ``dtype`` (float32 for float32 input, like PyTorch's CPU kernel).
    """
    scale = dtype.type(in_size) / dtype.type(out_size)
    dst = np.arange(out_size, dtype=dtype)
    src = (dst + dtype.type(0.5)) * scale - dtype.type(0.5)
    src = np.maximum(src, dtype.type(0.0))
    i0 = np.floor(src).astype(np.int64)
    i0 = np.minimum(i0, in_size - 1)
    i1 = np.minimum(i0 + 1, in_size - 1)
    l1 = (src - i0.astype(dtype)).astype(dtype)
    l0 = (dtype.type(1.0) - l1).astype(dtype)
    return i0, i1, l0, l1


def resize_bilinear(cam: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """Bilinear resize with ``F.interpolate(mode="bilinear", align_corners=False)`` semantics.

    For each axis, output index ``dst`` samples source coordinate
    ``src = (dst + 0.5) * (in / out) - 0.5`` (half-pixel centres), clamped to 0 from below;
    the neighbours are ``i0 = floor(src)`` and ``i1 = min(i0 + 1, in - 1)`` (clamped at the
    far edge) with weights ``l0 = 1 - (src - i0)`` and ``l1 = src - i0``. The output is

        ``out[y, x] = h0 * (w0 * a[y0, x0] + w1 * a[y0, x1]) + h1 * (w0 * a[y1, x0] + w1 * a[y1, x1])``

    which is the evaluation order of PyTorch's generic CPU kernel. Works for up- and
    down-sampling (no anti-aliasing, like PyTorch's default).

    Args:
        cam: 2D float32 or float64 array ``(in_h, in_w)``. Other dtypes are converted to
            float32.
        out_h: output height (> 0).
        out_w: output width (> 0).

    Returns:
        Array ``(out_h, out_w)`` of the input's float dtype (arithmetic in that dtype).
    """
    a = np.asarray(cam)
    if a.ndim != 2:
        raise ValueError(f"cam must be 2D, got shape {a.shape}")
    if out_h <= 0 or out_w <= 0:
        raise ValueError(f"output size must be positive, got {(out_h, out_w)}")
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float32)
    dtype = a.dtype
    in_h, in_w = a.shape
    y0, y1, h0, h1 = _source_index(out_h, in_h, dtype)
    x0, x1, w0, w1 = _source_index(out_w, in_w, dtype)
    top = w0[None, :] * a[y0][:, x0] + w1[None, :] * a[y0][:, x1]
    bot = w0[None, :] * a[y1][:, x0] + w1[None, :] * a[y1][:, x1]
    out = h0[:, None] * top + h1[:, None] * bot
    return out.astype(dtype, copy=False)


def minmax_normalise(cam: np.ndarray) -> np.ndarray:
    """Reference per-image normalisation: ``relu``, subtract the min, divide by ``max + 1e-5``.

    The max is taken *after* the min was subtracted (``cam = relu(cam); cam -= cam.min();
    cam /= cam.max() + 1e-5``), so the result lies in ``[0, 1)``; a constant map becomes all
    zeros. Computed in the input's float dtype (float32 unless float64 is given).
    """
    a = np.asarray(cam)
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float32)
    eps = a.dtype.type(MINMAX_EPS)
    a = np.maximum(a, a.dtype.type(0.0))
    if a.size == 0:
        return a.copy()
    a = a - a.min()
    return a / (a.max() + eps)


def threshold(cam: np.ndarray, sigma: float = 0.7) -> np.ndarray:
    """Liquid mask ``cam >= sigma`` (bool). ``sigma`` is cast to the cam's dtype first."""
    a = np.asarray(cam)
    s = a.dtype.type(sigma) if np.issubdtype(a.dtype, np.floating) else sigma
    return a >= s


# --------------------------------------------------------------------------------------------
# Connected components
# --------------------------------------------------------------------------------------------


def label8(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected labelling (``scipy.ndimage.label`` with a 3x3 ones structure).

    Labels are ``1..n`` in the order of each component's first pixel in a row-major scan;
    background is 0.

    Returns:
        ``(labels int32 array, n)``.
    """
    from scipy import ndimage

    labels, n = ndimage.label(np.asarray(mask, dtype=bool), structure=EIGHT_CONNECTED)
    return labels.astype(np.int32, copy=False), int(n)


def components(mask: np.ndarray, min_area: int = 1) -> np.ndarray:
    """Drop 8-connected components with fewer than ``min_area`` pixels.

    Args:
        mask: 2D bool-like mask.
        min_area: minimum number of pixels a component needs to be kept (``area >= min_area``
            survives). ``min_area <= 1`` keeps everything.

    Returns:
        Filtered bool mask of the same shape.
    """
    m = np.asarray(mask, dtype=bool)
    if min_area <= 1 or not m.any():
        return m.copy()
    labels, n = label8(m)
    areas = np.bincount(labels.ravel(), minlength=n + 1)
    keep = areas >= min_area
    keep[0] = False
    return keep[labels]


def keep_near(mask: np.ndarray, neck_uv: tuple[float, float], max_dist_px: float) -> np.ndarray:
    """Keep only the 8-connected component(s) close to the container's neck pixel.

    A component's distance is the Euclidean distance from ``neck_uv`` to its nearest pixel
    (pixel ``(u, v) = (col, row)``, integer coordinates). Every component with distance
    ``<= max_dist_px`` is kept. If none is that close, only the single nearest component is
    kept (ties: the one with the smaller label, i.e. whose first pixel comes first in a
    row-major scan). An empty mask stays empty.

    Args:
        mask: 2D bool-like mask.
        neck_uv: ``(u, v)`` = (column, row) of the neck / spout in the image; may lie outside
            the image.
        max_dist_px: distance threshold in pixels.

    Returns:
        Filtered bool mask of the same shape.
    """
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return m.copy()
    labels, n = label8(m)
    rows, cols = np.nonzero(labels)
    lab = labels[rows, cols]
    u0, v0 = float(neck_uv[0]), float(neck_uv[1])
    d2 = (cols.astype(np.float64) - u0) ** 2 + (rows.astype(np.float64) - v0) ** 2
    best = np.full(n + 1, np.inf)
    np.minimum.at(best, lab, d2)
    best[0] = np.inf
    keep = best <= float(max_dist_px) ** 2
    if not keep.any():
        keep = np.zeros(n + 1, dtype=bool)
        keep[int(np.argmin(best))] = True  # argmin returns the first (smallest label) minimum
    keep[0] = False
    return keep[labels]


# --------------------------------------------------------------------------------------------
# Skeleton
# --------------------------------------------------------------------------------------------


def skeleton(mask: np.ndarray) -> np.ndarray:
    """Zhang-Suen thinning as implemented by scikit-image: ``skeletonize(mask, method="zhang")``.

    Note: scikit-image encodes the deletion rules in a 256-entry lookup table over the 8
    neighbours and treats the outside of the image as background (it pads by one zero
    pixel). Its table is not identical to the textbook Zhang-Suen conditions (see
    ``tests/fixtures/skeleton/README.md``); the committed fixtures pin its behaviour.

    Returns:
        bool array of the same shape.
    """
    from skimage.morphology import skeletonize

    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2D, got shape {m.shape}")
    return np.asarray(skeletonize(m, method="zhang"), dtype=bool)


# --------------------------------------------------------------------------------------------
# Lifting (the functions themselves: ``lifting``)
# --------------------------------------------------------------------------------------------


def mask_pixels_uv(mask: np.ndarray) -> np.ndarray:
    """``(N, 2)`` int64 array of ``(u, v) = (col, row)`` in ``np.nonzero`` (row-major) order."""
    rows, cols = np.nonzero(np.asarray(mask, dtype=bool))
    return np.column_stack([cols, rows]).astype(np.int64)


def lift_summary(
    mask: np.ndarray,
    K: np.ndarray,
    camera_from_source: np.ndarray,
    base_from_camera: np.ndarray,
    normal_axis: int = 2,
) -> dict[str, Any]:
    """Summary of lifting all mask pixels, in the layout of ``reference_lift.json``.

    Keys (vectors are lists of floats):

    * ``mask_pixels``: number of mask pixels;
    * ``g_cam``: gravity (base +z) in the camera frame;
    * ``plane_normal_cam``: ``z - (z . g) g`` **not normalised** -- this is what the
      reference JSON stores (checked on both example frames); ``plane_normal_cam_unit`` is
      the unit normal actually used for the intersection (same kappa either way);
    * ``lowest_point_base`` / ``lowest_point_cam`` / ``lowest_pixel_uv``: the lifted point with
      the smallest base z (first such pixel in ``np.nonzero`` order), in both frames, and its
      pixel ``(u, v)``;
    * ``mean_point_cam`` / ``mean_point_base``: mean of all lifted points.

    An empty mask gives ``mask_pixels = 0`` and ``None`` for the point entries.
    """
    uv = mask_pixels_uv(mask)
    g = gravity_in_camera(base_from_camera)
    out: dict[str, Any] = {
        "mask_pixels": int(len(uv)),
        "g_cam": g.tolist(),
        "plane_normal_cam": plane_normal(camera_from_source, g, normal_axis, normalise=False).tolist(),
        "plane_normal_cam_unit": plane_normal(camera_from_source, g, normal_axis, normalise=True).tolist(),
    }
    if len(uv) == 0:
        out.update(
            lowest_point_base=None,
            lowest_point_cam=None,
            lowest_pixel_uv=None,
            mean_point_cam=None,
            mean_point_base=None,
        )
        return out
    P_cam, P_base = lift(uv, K, camera_from_source, base_from_camera, normal_axis=normal_axis)
    i = int(np.argmin(P_base[:, 2]))
    out.update(
        lowest_point_base=P_base[i].tolist(),
        lowest_point_cam=P_cam[i].tolist(),
        lowest_pixel_uv=[int(uv[i, 0]), int(uv[i, 1])],
        mean_point_cam=P_cam.mean(axis=0).tolist(),
        mean_point_base=P_base.mean(axis=0).tolist(),
    )
    return out


# --------------------------------------------------------------------------------------------
# Whole frame
# --------------------------------------------------------------------------------------------


def lowest_lifted_point(P_cam: np.ndarray, P_base: np.ndarray, uv: np.ndarray) -> tuple[list[float] | None, list[int] | None]:
    """Lowest base-z point among valid lifts (finite and in front of the camera)."""
    if len(uv) == 0:
        return None, None
    valid = np.isfinite(P_base).all(axis=1) & (P_cam[:, 2] > 0)
    if not valid.any():
        return None, None
    z = np.where(valid, P_base[:, 2], np.inf)
    i = int(np.argmin(z))
    return P_base[i].tolist(), [int(uv[i, 0]), int(uv[i, 1])]


def postprocess_frame(
    cam_lowres: np.ndarray,
    image_hw: tuple[int, int],
    K: np.ndarray,
    camera_from_source: np.ndarray,
    base_from_camera: np.ndarray,
    sigma: float = 0.7,
    min_area: int = 64,
    neck_uv: tuple[float, float] | None = None,
    max_dist_px: float = 40.0,
    normal_axis: int = 2,
) -> dict[str, Any]:
    """Full runtime post-processing of one frame, the Python twin of the Rust pipeline.

    Steps: ``resize_bilinear`` to ``image_hw`` -> ``minmax_normalise`` -> ``threshold(sigma)``
    -> ``components(min_area)`` -> optional ``keep_near(neck_uv, max_dist_px)`` ->
    ``skeleton`` -> ``lift`` of all mask pixels and of all skeleton pixels -> lowest point.

    The lowest point is taken over *valid* lifts only (finite, ``P_cam.z > 0``); the
    reference publishes ``[0, 0, 0]`` for an empty mask, here the entry is ``None``.

    Args:
        cam_lowres: low-resolution CAM (e.g. 30x30 float32).
        image_hw: ``(H, W)`` of the image the intrinsics ``K`` refer to.
        K, camera_from_source, base_from_camera: camera intrinsics and poses (see ``lift``).
        sigma: mask threshold on the normalised CAM.
        min_area: drop 8-connected components smaller than this (pixels at full size).
        neck_uv: if given, keep only components near this pixel (see ``keep_near``).
        max_dist_px: distance threshold for ``keep_near``.
        normal_axis: object axis used as the plane normal.

    Returns:
        dict with ``mask`` (bool HxW), ``skeleton`` (bool HxW), ``mask_pixels``,
        ``skeleton_pixels``, ``mask_points_base`` / ``skeleton_points_base`` ((N,3) arrays),
        ``lowest_point_base`` and ``lowest_pixel_uv`` (from the full mask, as the reference
        live loop), ``skeleton_lowest_point_base`` and ``skeleton_lowest_pixel_uv``.
    """
    h, w = int(image_hw[0]), int(image_hw[1])
    cam = resize_bilinear(cam_lowres, h, w)
    cam = minmax_normalise(cam)
    mask = threshold(cam, sigma)
    mask = components(mask, min_area)
    if neck_uv is not None:
        mask = keep_near(mask, neck_uv, max_dist_px)
    skel = skeleton(mask)

    uv_mask = mask_pixels_uv(mask)
    uv_skel = mask_pixels_uv(skel)
    Pc_m, Pb_m = lift(uv_mask, K, camera_from_source, base_from_camera, normal_axis)
    Pc_s, Pb_s = lift(uv_skel, K, camera_from_source, base_from_camera, normal_axis)
    low_m, low_m_uv = lowest_lifted_point(Pc_m, Pb_m, uv_mask)
    low_s, low_s_uv = lowest_lifted_point(Pc_s, Pb_s, uv_skel)
    return {
        "mask": mask,
        "skeleton": skel,
        "mask_pixels": int(len(uv_mask)),
        "skeleton_pixels": int(len(uv_skel)),
        "mask_points_base": Pb_m,
        "skeleton_points_base": Pb_s,
        "lowest_point_base": low_m,
        "lowest_pixel_uv": low_m_uv,
        "skeleton_lowest_point_base": low_s,
        "skeleton_lowest_pixel_uv": low_s_uv,
    }


# --------------------------------------------------------------------------------------------
# Example loading
# --------------------------------------------------------------------------------------------


def load_example(directory: str, frame: str) -> dict[str, np.ndarray]:
    """Load one real example frame (``<frame>_mask.png``, ``_camK.txt``, ``_Tobj2cam.txt``,
    ``_Tcam2base.txt``) from ``directory``. The mask is returned as bool (pixel > 127)."""
    import os

    from PIL import Image

    base = os.path.join(directory, frame)
    with Image.open(base + "_mask.png") as im:
        m = np.asarray(im.convert("L")) > 127
    return {
        "mask": m,
        "K": np.loadtxt(base + "_camK.txt", dtype=np.float64).reshape(3, 3),
        "camera_from_source": np.loadtxt(base + "_Tobj2cam.txt", dtype=np.float64).reshape(4, 4),
        "base_from_camera": np.loadtxt(base + "_Tcam2base.txt", dtype=np.float64).reshape(4, 4),
    }
