"""Liquid-free backgrounds from real frames, and full-stream masks labelled by hand (numpy + scipy).

Two stages, both driven from the command line:

``fullmask``: a labeller's full-stream mask of a real frame. A person draws a polygon around the
visible stream (bottle lip to where it enters the cup; the vertices live in
``data/real/full_stream_masks.json``). Inside the polygon a pixel is liquid when its luminance
differs from the local background by more than a noise-scaled threshold. The local background is
the harmonic (Laplace) interpolation of the luminance from the pixels around the polygon (grown by
a small margin so the stream's blur halo does not count as background), i.e. what
the background would be if the stream were not there and the scene varied smoothly across it; the
noise level is a robust (MAD) estimate of the high-pass luminance in a ring outside the polygon.
The raw test is cleaned morphologically (closing, hole filling, opening, small blobs removed). The
lowest point of the mask is lifted onto the source container's lifting plane (plane through the
container origin t whose normal is the object's z column with its gravity component removed; the
ray of pixel (u, v) is d = K^-1 [u, v, 1], the point kappa d with kappa = (t.n)/(d.n)) and recorded
in the robot base frame.

``clean`` / ``from-examples``: a background without the liquid. The masked liquid, dilated, is
removed by inpainting in two parts. Structure: each horizontal run of the hole is bridged by linear
interpolation between its two ends, which carries whatever the roughly vertical stream crosses (a
cup rim, a curtain fold) straight through; where the two ends differ strongly (the stream leaves
a bright bottle mouth against a dark curtain) the run is instead filled layer by layer from the
border inwards with the median of the known neighbours, which continues the object's edge rather
than smearing it, and a few Laplace (Jacobi) steps soften its seams. Grain: the high-pass of the
background next to the hole (copied from a horizontally shifted band, clipped to a few noise
sigmas so no edge comes along) is added, so the fill has the sensor noise and texture of its
surroundings instead of looking flat. Pixels outside the dilated hole are returned unchanged.

The real example images are under their own licence: these tools read them from a directory given
on the command line and never store them, nor anything derived from their pixels, in the
repository; the polygons and the masks labelled here are ours.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys

import numpy as np
from PIL import Image, ImageDraw
from scipy import ndimage as ndi
from scipy import sparse
from scipy.sparse import linalg as sparse_linalg

from .geometry import POSE_FILES, read_matrix_txt, transform
from .lifting import lift

# --- full-stream mask rule (documented defaults, recorded in the labels JSON) ---------------------
FULLMASK_THRESHOLD_SIGMAS = 3.0  # liquid: |L - harmonic background| > this many noise sigmas ...
FULLMASK_MIN_THRESHOLD = 4.0  # ... and at least this many grey levels (0..255 luminance)
BACKGROUND_MARGIN_PX = 2  # the local background is interpolated from pixels this far outside the polygon
NOISE_RING_PX = 6  # width of the ring (beyond the margin) the noise level is measured in
NOISE_HIGHPASS_SIGMA_PX = 1.5  # Gaussian whose residual is the high-pass luminance (noise estimate)
MAD_TO_SIGMA = 1.4826  # median absolute deviation -> standard deviation for Gaussian noise
CLOSING_ITERATIONS = 2  # 3x3 cross structuring element
OPENING_ITERATIONS = 1
MIN_COMPONENT_PX = 20  # connected components smaller than this are dropped

# --- inpainting ---------------------------------------------------------------------------------
DEFAULT_DILATE_PX = 4  # the liquid mask is grown by this many pixels (blur halo, refraction edge)
LOWPASS_SIGMA_PX = 1.5  # the grain copied into the hole is the image minus this Gaussian low-pass
ROW_FILL_MAX_RUN_PX = 80  # longer horizontal hole runs are filled by the median peel instead
ROW_FILL_MAX_STEP = 20.0  # grey levels; ends further apart than this go to the median peel
ROW_FILL_END_PX = 5  # known pixels per end whose median is the end value
PEEL_WINDOW_PX = 5  # neighbourhood of the median used by the layer-by-layer fill
RELAX_ITERATIONS = 3  # Jacobi steps over the median-filled pixels (their seams spread over ~ 2 px)
TEXTURE_CLIP_SIGMAS = 2.5  # copied grain is clipped to this many noise sigmas (per channel)
TEXTURE_BAND_ROWS = 8  # rows that share one texture shift (keeps the copied grain coherent)
TEXTURE_MAX_SHIFT_PX = 120  # furthest horizontal/vertical shift searched for texture
TEXTURE_GAP_PX = 2  # the texture source band keeps this distance from the hole

LIP_BAND_M = 0.003  # lip = mean of the lifted mask points within this height of the highest

FULLMASK_JSON = "full_stream_masks.json"
# The real example frames: $POURIT_EXAMPLES, else shared/data/pourit-examples beside the repository.
DEFAULT_EXAMPLES = os.environ.get("POURIT_EXAMPLES") or os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..", "..", "shared", "data", "pourit-examples")


def _require(path: str, what: str) -> str:
    if not os.path.exists(path):
        raise FileNotFoundError(f"{what} not found: {path}")
    return path


def load_rgb(path: str) -> np.ndarray:
    return np.asarray(Image.open(_require(path, "image")).convert("RGB"))


def load_mask(path: str) -> np.ndarray:
    """A 0/255 (or 0/1) mask file -> bool array."""
    return np.asarray(Image.open(_require(path, "mask")).convert("L")) > 0


def save_mask(path: str, mask: np.ndarray) -> None:
    Image.fromarray(np.where(mask, 255, 0).astype(np.uint8)).save(path, format="PNG", compress_level=6)


def luminance_from_rgb(rgb: np.ndarray) -> np.ndarray:
    """Mean of R, G, B as float64 (0..255)."""
    return np.asarray(rgb, dtype=np.float64).mean(axis=2)


def mask_from_polygon(polygon, height: int, width: int) -> np.ndarray:
    """Filled polygon (vertices (x, y) = pixel centres, column/row) including its outline."""
    im = Image.new("L", (width, height), 0)
    ImageDraw.Draw(im).polygon([(float(x), float(y)) for x, y in polygon], fill=1, outline=1)
    return np.asarray(im) > 0


def harmonic_fill(img: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """Solve Laplace's equation inside ``hole`` with the image values around it as Dirichlet
    boundary (4-neighbourhood; image borders are natural boundaries). ``img`` is (H, W) or
    (H, W, C); returns a float64 copy with the hole replaced."""
    img = np.asarray(img, dtype=np.float64)
    out = img.copy()
    ys, xs = np.nonzero(hole)
    n = len(ys)
    if n == 0:
        return out
    H, W = hole.shape
    index = np.full((H, W), -1, dtype=np.int64)
    index[ys, xs] = np.arange(n)
    flat = img.reshape(H, W, -1)
    rhs = np.zeros((n, flat.shape[2]))
    degree = np.zeros(n)
    rows, cols = [], []
    for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        y2, x2 = ys + dy, xs + dx
        ok = (y2 >= 0) & (y2 < H) & (x2 >= 0) & (x2 < W)
        degree += ok
        j = np.full(n, -1, dtype=np.int64)
        j[ok] = index[y2[ok], x2[ok]]
        inner = j >= 0
        rows.append(np.nonzero(inner)[0])
        cols.append(j[inner])
        known = ok & ~inner
        rhs[known] += flat[y2[known], x2[known]]
    r = np.concatenate(rows + [np.arange(n)])
    c = np.concatenate(cols + [np.arange(n)])
    v = np.concatenate([-np.ones(len(x)) for x in rows] + [degree])
    A = sparse.csc_matrix((v, (r, c)), shape=(n, n))
    sol = sparse_linalg.splu(A).solve(rhs)
    out.reshape(H, W, -1)[ys, xs] = sol
    return out


def ring_around(region: np.ndarray, width: int) -> np.ndarray:
    return ndi.binary_dilation(region, iterations=width) & ~region


def noise_sigma(lum: np.ndarray, where: np.ndarray) -> float:
    """Robust standard deviation of the high-pass luminance over ``where``."""
    hp = lum - ndi.gaussian_filter(lum, NOISE_HIGHPASS_SIGMA_PX)
    return float(MAD_TO_SIGMA * np.median(np.abs(hp[where])))


def fullmask_from_polygon(rgb: np.ndarray, polygon, threshold_sigmas: float = FULLMASK_THRESHOLD_SIGMAS,
                          min_threshold: float = FULLMASK_MIN_THRESHOLD):
    """The labelling rule: (mask bool (H, W), measurements dict). See the module docstring."""
    H, W = rgb.shape[:2]
    lum = luminance_from_rgb(rgb)
    inside = mask_from_polygon(polygon, H, W)
    # interpolate from a little outside the polygon, so a tight polygon's boundary pixels (the
    # stream's blur halo) do not count as background
    grown = ndi.binary_dilation(inside, iterations=BACKGROUND_MARGIN_PX) if BACKGROUND_MARGIN_PX else inside
    background = harmonic_fill(lum, grown)
    sigma = noise_sigma(lum, ring_around(grown, NOISE_RING_PX))
    thr = max(min_threshold, threshold_sigmas * sigma)
    raw = (np.abs(lum - background) > thr) & inside
    m = ndi.binary_closing(raw, iterations=CLOSING_ITERATIONS) & inside
    m = ndi.binary_fill_holes(m)
    m = ndi.binary_opening(m, iterations=OPENING_ITERATIONS)
    lab, k = ndi.label(m)
    if k:
        sizes = ndi.sum(m, lab, index=np.arange(1, k + 1))
        m = np.isin(lab, 1 + np.nonzero(sizes >= MIN_COMPONENT_PX)[0])
    info = {"noise_sigma": round(sigma, 4), "threshold": round(thr, 4), "raw_pixels": int(raw.sum()),
            "polygon_pixels": int(inside.sum())}
    return m, info


def lowest_point(mask: np.ndarray, K: np.ndarray, camera_from_source: np.ndarray, base_from_camera: np.ndarray) -> dict:
    """Lift every mask pixel onto the lifting plane; the one with the smallest base-frame z."""
    from .postprocess import lowest_lifted_point, mask_pixels_uv

    uv = mask_pixels_uv(mask)
    if len(uv) == 0:
        raise ValueError("empty mask")
    p_cam, p_base = lift(uv, K, camera_from_source, base_from_camera)
    low, low_uv = lowest_lifted_point(p_cam, p_base, uv)
    if low is None:
        raise ValueError("no mask pixel lifts onto the plane in front of the camera")
    i = int(np.flatnonzero((uv[:, 0] == low_uv[0]) & (uv[:, 1] == low_uv[1]))[0])
    return {"pixel_uv": [int(low_uv[0]), int(low_uv[1])], "point_cam_m": [round(float(x), 6) for x in p_cam[i]],
            "point_base_m": [round(float(x), 6) for x in p_base[i]]}


def lip_point(mask: np.ndarray, K: np.ndarray, camera_from_source: np.ndarray, base_from_camera: np.ndarray,
              band_m: float = LIP_BAND_M) -> dict:
    """Where the stream leaves the container: the mask pixels lifted onto the lifting plane, the
    mean of those within ``band_m`` of the highest (base z); the stream is highest at the lip."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        raise ValueError("empty mask")
    p_cam, p_base = lift(np.stack([xs, ys], 1).astype(np.float64), K, camera_from_source, base_from_camera)
    top = p_base[:, 2] >= p_base[:, 2].max() - band_m
    lip_cam = p_cam[top].mean(0)
    uv = K @ lip_cam
    return {"point_cam_m": lip_cam.tolist(), "point_base_m": transform(base_from_camera, lip_cam[None])[0].tolist(),
            "pixel_uv": (uv[:2] / uv[2]).tolist(), "pixels_averaged": int(top.sum())}


def read_pose_files(examples: str, frame: str) -> dict:
    return {k: read_matrix_txt(_require(os.path.join(examples, f"{frame}_{suffix}.txt"), f"{suffix} file"))
            for k, suffix in POSE_FILES.items()}


def load_fullmask_labels(path: str) -> dict:
    with open(_require(path, "full-stream mask labels")) as f:
        return json.load(f)


def regenerate_fullmasks(examples: str, out: str, labels_path: str | None = None, update_json: bool = False) -> dict:
    """Write out/<frame>_fullmask.png for every frame in the labels JSON; returns per-frame
    measurements (pixels, lowest point, coverage of the reference mask inside the polygon)."""
    labels_path = labels_path or os.path.join(out, FULLMASK_JSON)
    labels = load_fullmask_labels(labels_path)
    rule = labels["rule"]
    os.makedirs(out, exist_ok=True)
    results = {}
    for frame, rec in labels["frames"].items():
        rgb = load_rgb(os.path.join(examples, f"{frame}_rgb.png"))
        mask, info = fullmask_from_polygon(rgb, rec["polygon"], rule["threshold_sigmas"], rule["min_threshold"])
        save_mask(os.path.join(out, f"{frame}_fullmask.png"), mask)
        poses = read_pose_files(examples, frame)
        ys, xs = np.nonzero(mask)
        res = {"pixels": int(mask.sum()), **info, "lowest_row": int(ys.max()), "top_row": int(ys.min()),
               "lowest_point": lowest_point(mask, poses["camK"], poses["camera_from_source"], poses["base_from_camera"])}
        ref_path = os.path.join(examples, f"{frame}_mask.png")
        if os.path.exists(ref_path):
            ref = load_mask(ref_path)
            inside = mask_from_polygon(rec["polygon"], *mask.shape)
            n_in = int((ref & inside).sum())
            res["reference_mask"] = {
                "pixels": int(ref.sum()), "pixels_inside_polygon": n_in,
                "covered_inside_polygon": round(float((ref & inside & mask).sum() / max(n_in, 1)), 4),
                "lowest_row": int(np.nonzero(ref)[0].max())}
        results[frame] = res
        if update_json:
            rec["measured"] = res
    if update_json:
        with open(labels_path, "w") as f:
            json.dump(labels, f, indent=1)
            f.write("\n")
    return results


# --- inpainting ---------------------------------------------------------------------------------
def lowpass_outside(img: np.ndarray, hole: np.ndarray, sigma: float = LOWPASS_SIGMA_PX) -> np.ndarray:
    """Gaussian normalised convolution over the known pixels only (the hole does not leak in)."""
    known = (~hole).astype(np.float64)
    den = ndi.gaussian_filter(known, sigma)
    out = np.empty(img.shape, dtype=np.float64)
    for c in range(img.shape[2]):
        out[..., c] = ndi.gaussian_filter(img[..., c] * known, sigma) / np.maximum(den, 1e-6)
    return out


def _texture_shifts(max_shift: int):
    for s in range(1, max_shift + 1):
        yield (0, s)
        yield (0, -s)
    for s in range(1, max_shift + 1):
        yield (s, 0)
        yield (-s, 0)


def texture_source_index(hole: np.ndarray, band_rows: int = TEXTURE_BAND_ROWS,
                         max_shift: int = TEXTURE_MAX_SHIFT_PX, gap: int = TEXTURE_GAP_PX):
    """For each hole pixel the (row, col) to copy texture from: per band of rows one shift (the
    smallest, horizontal first) that moves every hole pixel of the band onto known pixels at least
    ``gap`` away from the hole. Returns (ys, xs, src_ys, src_xs)."""
    H, W = hole.shape
    forbidden = ndi.binary_dilation(hole, iterations=gap) if gap > 0 else hole
    ys, xs = np.nonzero(hole)
    sy, sx = ys.copy(), xs.copy()
    done = np.zeros(len(ys), bool)
    for y0 in range(0, H, band_rows):
        sel = np.nonzero((ys >= y0) & (ys < y0 + band_rows))[0]
        if len(sel) == 0:
            continue
        for dy, dx in _texture_shifts(max_shift):
            ty, tx = ys[sel] + dy, xs[sel] + dx
            if ty.min() < 0 or ty.max() >= H or tx.min() < 0 or tx.max() >= W:
                continue
            if not forbidden[ty, tx].any():
                sy[sel], sx[sel] = ty, tx
                done[sel] = True
                break
    if not done.all():  # no coherent shift: nearest known pixel (still real texture)
        _, (ny, nx) = ndi.distance_transform_edt(forbidden, return_indices=True)
        rest = ~done
        sy[rest], sx[rest] = ny[ys[rest], xs[rest]], nx[ys[rest], xs[rest]]
    return ys, xs, sy, sx


def median_peel_fill(img: np.ndarray, hole: np.ndarray, window: int = PEEL_WINDOW_PX) -> np.ndarray:
    """Fill the hole layer by layer from its border inwards, each pixel taking the per-channel median
    of the already known pixels in a ``window`` x ``window`` neighbourhood. Unlike diffusion this
    continues edges that meet the hole (a bright object next to a dark wall stays two regions
    instead of blending into a grey smear)."""
    out = np.asarray(img, dtype=np.float64).copy()
    known = ~hole
    H, W = hole.shape
    r = window // 2
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    dy, dx = dy.ravel(), dx.ravel()
    while not known.all():
        front = ~known & ndi.binary_dilation(known, structure=np.ones((3, 3), bool))
        if not front.any():  # a hole that covers the whole image
            out[~known] = 0.0
            break
        ys, xs = np.nonzero(front)
        yy = np.clip(ys[:, None] + dy[None], 0, H - 1)
        xx = np.clip(xs[:, None] + dx[None], 0, W - 1)
        vals = np.where(known[yy, xx][..., None], out[yy, xx], np.nan)
        out[ys, xs] = np.nanmedian(vals, axis=1)
        known = known | front
    return out


def row_interpolation_fill(img: np.ndarray, hole: np.ndarray, max_run: int = ROW_FILL_MAX_RUN_PX,
                           max_step: float = ROW_FILL_MAX_STEP, end_px: int = ROW_FILL_END_PX):
    """Fill horizontal runs of hole pixels by linear interpolation between the two ends (each end
    value: the per-channel median of ``end_px`` known pixels beyond it in the same row). For a
    stream that falls roughly vertically this carries what crosses it (a container rim, a curtain
    fold) straight through. Runs at the image border, longer than ``max_run``, or whose ends differ
    by more than ``max_step`` grey levels (an object edge meets the hole: interpolating would smear
    it) are left out. Returns (filled image, bool mask of the pixels filled)."""
    out = np.asarray(img, dtype=np.float64).copy()
    done = np.zeros(hole.shape, bool)
    H, W = hole.shape
    for y in np.nonzero(hole.any(axis=1))[0]:
        edges = np.diff(np.concatenate([[0], hole[y].astype(np.int8), [0]]))
        for a, b in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):  # columns a..b-1
            if a == 0 or b == W or b - a > max_run:
                continue
            lx = [x for x in range(a - 1, max(a - 1 - end_px, -1), -1) if not hole[y, x]]
            rx = [x for x in range(b, min(b + end_px, W)) if not hole[y, x]]
            left, right = np.median(out[y, lx], axis=0), np.median(out[y, rx], axis=0)
            if abs(left.mean() - right.mean()) > max_step:
                continue
            t = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
            out[y, a:b] = (1 - t)[:, None] * left + t[:, None] * right
            done[y, a:b] = True
    return out, done


def relax_inside(img: np.ndarray, hole: np.ndarray, iterations: int = RELAX_ITERATIONS) -> np.ndarray:
    """A few Jacobi steps of Laplace's equation inside the hole (boundary fixed): smooths the seams
    of the median fill over a few pixels without diffusing far."""
    out = np.asarray(img, dtype=np.float64).copy()
    for _ in range(iterations):
        p = np.pad(out, ((1, 1), (1, 1), (0, 0)), mode="edge")
        avg = 0.25 * (p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:])
        out[hole] = avg[hole]
    return out


def clean_background(rgb: np.ndarray, liquid: np.ndarray, dilate_px: int = DEFAULT_DILATE_PX):
    """Remove the liquid: returns (background uint8 (H, W, 3), removed region bool (H, W))."""
    rgb = np.asarray(rgb)
    if rgb.shape[:2] != liquid.shape:
        raise ValueError(f"image {rgb.shape[:2]} and mask {liquid.shape} differ in size")
    hole = ndi.binary_dilation(liquid, iterations=dilate_px) if dilate_px > 0 else liquid.copy()
    img = rgb.astype(np.float64)
    filled, by_rows = row_interpolation_fill(img, hole)
    rest = hole & ~by_rows
    if rest.any():
        filled[rest] = median_peel_fill(filled, rest)[rest]
        filled = relax_inside(filled, rest)
    # grain: the high-pass of the nearby background, clipped to a few noise sigmas so that only
    # the sensor/texture grain is copied and no edge of the source band comes along. Row-bridged
    # pixels already carry the vertical detail of their end pixels, so they get the horizontal
    # high-pass only; median-filled pixels get the full 2-D high-pass.
    ring = ring_around(hole, NOISE_RING_PX)
    high_2d = img - lowpass_outside(img, hole)
    high_rows = img - ndi.gaussian_filter1d(img, LOWPASS_SIGMA_PX, axis=1)
    ys, xs, sy, sx = texture_source_index(hole)
    grain = np.zeros((len(ys), 3))
    for high, which in ((high_rows, by_rows[ys, xs]), (high_2d, ~by_rows[ys, xs])):
        clip = TEXTURE_CLIP_SIGMAS * MAD_TO_SIGMA * np.median(np.abs(high[ring]), axis=0)
        grain[which] = np.clip(high[sy[which], sx[which]], -clip, clip)
    out = rgb.copy()
    out[ys, xs] = np.clip(filled[ys, xs] + grain + 0.5, 0, 255).astype(np.uint8)
    return out, hole


def local_contrast(img: np.ndarray, where: np.ndarray, sigma: float = NOISE_HIGHPASS_SIGMA_PX) -> float:
    """Mean absolute deviation of the luminance from its Gaussian blur over ``where``."""
    lum = luminance_from_rgb(img) if img.ndim == 3 else np.asarray(img, dtype=np.float64)
    return float(np.abs(lum - ndi.gaussian_filter(lum, sigma))[where].mean())


def backgrounds_from_examples(examples: str, masks: str, out: str, dilate_px: int = DEFAULT_DILATE_PX) -> dict:
    """Per frame with a full-stream mask in ``masks``: out/<frame>_bg.png, copies of its pose and
    calibration files, and out/<frame>_stream.json (the real stream's lip and lowest point, lifted;
    the compositor starts its streams there). Returns per-frame residual-contrast measurements."""
    os.makedirs(out, exist_ok=True)
    frames = sorted(f[: -len("_fullmask.png")] for f in os.listdir(_require(masks, "mask directory"))
                    if f.endswith("_fullmask.png"))
    if not frames:
        raise FileNotFoundError(f"no *_fullmask.png in {masks}")
    report = {}
    for frame in frames:
        rgb = load_rgb(os.path.join(examples, f"{frame}_rgb.png"))
        liquid = load_mask(os.path.join(masks, f"{frame}_fullmask.png"))
        bg, hole = clean_background(rgb, liquid, dilate_px)
        Image.fromarray(bg).save(os.path.join(out, f"{frame}_bg.png"), format="PNG", compress_level=6)
        for suffix in POSE_FILES.values():
            src = _require(os.path.join(examples, f"{frame}_{suffix}.txt"), f"{suffix} file")
            shutil.copyfile(src, os.path.join(out, f"{frame}_{suffix}.txt"))
        poses = read_pose_files(examples, frame)
        stream = {"frame": frame, "source": "full-stream mask lifted onto the lifting plane",
                  "lip": lip_point(liquid, poses["camK"], poses["camera_from_source"], poses["base_from_camera"]),
                  "lowest": lowest_point(liquid, poses["camK"], poses["camera_from_source"], poses["base_from_camera"])}
        with open(os.path.join(out, f"{frame}_stream.json"), "w") as f:
            json.dump(stream, f, indent=1)
        ring = ring_around(hole, NOISE_RING_PX)
        report[frame] = {"removed_pixels": int(hole.sum()), "contrast_removed": round(local_contrast(bg, hole), 3),
                         "contrast_ring": round(local_contrast(bg, ring), 3),
                         "contrast_removed_before": round(local_contrast(rgb, hole), 3)}
    return report


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m pourit_train.backgrounds", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("fullmask", help="regenerate <frame>_fullmask.png from the polygons JSON and the real images")
    a.add_argument("--examples", default=DEFAULT_EXAMPLES, help="directory with <frame>_rgb.png and pose files")
    a.add_argument("--out", required=True, help="output directory (e.g. data/real)")
    a.add_argument("--labels", default=None, help=f"polygons JSON (default OUT/{FULLMASK_JSON})")
    a.add_argument("--update-json", action="store_true", help="write the measurements back into the JSON")
    c = sub.add_parser("clean", help="remove the masked liquid from one image")
    c.add_argument("--image", required=True)
    c.add_argument("--mask", required=True, help="liquid mask, 0/255")
    c.add_argument("--out", required=True, help="output PNG")
    c.add_argument("--dilate", type=int, default=DEFAULT_DILATE_PX, help=f"grow the mask by PX (default {DEFAULT_DILATE_PX})")
    b = sub.add_parser("from-examples", help="backgrounds + pose files for every frame with a full-stream mask")
    b.add_argument("--examples", default=DEFAULT_EXAMPLES)
    b.add_argument("--masks", required=True, help="directory with <frame>_fullmask.png (e.g. data/real)")
    b.add_argument("--out", required=True)
    b.add_argument("--dilate", type=int, default=DEFAULT_DILATE_PX)
    args = ap.parse_args(argv)
    if args.cmd == "fullmask":
        res = regenerate_fullmasks(args.examples, args.out, args.labels, args.update_json)
    elif args.cmd == "clean":
        bg, hole = clean_background(load_rgb(args.image), load_mask(args.mask), args.dilate)
        Image.fromarray(bg).save(args.out, format="PNG", compress_level=6)
        res = {"removed_pixels": int(hole.sum()), "contrast_removed": round(local_contrast(bg, hole), 3),
               "contrast_ring": round(local_contrast(bg, ring_around(hole, NOISE_RING_PX)), 3)}
    else:
        res = backgrounds_from_examples(args.examples, args.masks, args.out, args.dilate)
    json.dump(res, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
