"""Skeleton parity fixtures: deterministic binary blobs and their scikit-image skeletons.

The Rust runtime has its own Zhang-Suen thinning; these fixtures pin what the reference
(``skimage.morphology.skeletonize(method="zhang")``) produces, so the Rust tests can demand
pixel-exact agreement on a varied set of shapes.

For every blob ``NNN`` two PNGs are written into the output folder (8-bit greyscale, 0/255,
no metadata):

* ``blob_NNN.png``      -- the input mask;
* ``blob_NNN_skel.png`` -- its skeleton computed by scikit-image.

plus ``manifest.json`` (name, kind, size, seed, pixel counts per blob). With ``--real DIR``
the skeletons of the real masks ``DIR/*_mask.png`` are written as
``real_<frame>_skel.png`` (the real masks themselves are not copied).

``--check`` regenerates everything into a temporary folder and fails (exit code 1), listing
the files that are missing, extra or different from the ones in ``--out``. Files are
compared by decoded pixels (and size / mode), so a different zlib build that encodes the
same image into different bytes is reported as a note but does not fail the check unless
``--strict-bytes`` is given.

Usage::

    python scripts/gen-skeleton-fixtures.py                    # write into <repo>/tests/fixtures/skeleton
    python scripts/gen-skeleton-fixtures.py --real /path/to/pourit-examples
    python scripts/gen-skeleton-fixtures.py --check [--real DIR]   # CI: committed fixtures == scikit-image

A test-fixture generator, so it lives beside the other generators in scripts/, not in the training
package (it needs the package's reference ``skeleton`` and scikit-image, the ``reference`` extra).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image

from pourit_train.postprocess import skeleton

#: Base seed; blob ``i`` uses ``default_rng(BASE_SEED + i)``.
BASE_SEED = 20240601

#: Image sizes (rows, cols) the generators draw on; 16x16 up to 128x160, non-square included.
SIZES: list[tuple[int, int]] = [
    (16, 16),
    (24, 40),
    (32, 32),
    (40, 24),
    (48, 64),
    (64, 64),
    (64, 96),
    (80, 60),
    (96, 128),
    (128, 128),
    (128, 160),
    (120, 72),
]


# --------------------------------------------------------------------------------------------
# Drawing primitives (all return bool arrays of shape (h, w))
# --------------------------------------------------------------------------------------------


def _grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinate grids ``(x = col, y = row)`` as float64."""
    y, x = np.mgrid[0:h, 0:w]
    return x.astype(np.float64), y.astype(np.float64)


def draw_disks(h: int, w: int, pts: np.ndarray, radii: np.ndarray | float) -> np.ndarray:
    """Union of disks centred at ``pts`` ((P, 2) as x, y) with the given radii."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(pts),))
    x, y = _grid(h, w)
    out = np.zeros((h, w), dtype=bool)
    # chunk to bound memory for long curves on the larger canvases
    for s in range(0, len(pts), 64):
        p = pts[s : s + 64]
        rr = r[s : s + 64]
        d2 = (x[..., None] - p[:, 0]) ** 2 + (y[..., None] - p[:, 1]) ** 2
        out |= (d2 <= rr**2).any(axis=-1)
    return out


def draw_segment(h: int, w: int, p0, p1, radius: float) -> np.ndarray:
    """Thick segment: pixels within ``radius`` of the segment p0-p1 (points as x, y)."""
    x, y = _grid(h, w)
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    d = p1 - p0
    L2 = float(d @ d)
    if L2 == 0.0:
        t = np.zeros_like(x)
    else:
        t = np.clip(((x - p0[0]) * d[0] + (y - p0[1]) * d[1]) / L2, 0.0, 1.0)
    dx = x - (p0[0] + t * d[0])
    dy = y - (p0[1] + t * d[1])
    return dx * dx + dy * dy <= radius * radius


def draw_line_1px(h: int, w: int, p0, p1) -> np.ndarray:
    """1-pixel line by dense sampling and rounding (8-connected, DDA style)."""
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    n = int(np.ceil(np.abs(p1 - p0).max())) + 1
    t = np.linspace(0.0, 1.0, n)
    xs = np.rint(p0[0] + t * (p1[0] - p0[0])).astype(int)
    ys = np.rint(p0[1] + t * (p1[1] - p0[1])).astype(int)
    out = np.zeros((h, w), dtype=bool)
    ok = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    out[ys[ok], xs[ok]] = True
    return out


def draw_ellipse(h: int, w: int, c, a: float, b: float, theta: float) -> np.ndarray:
    """Filled rotated ellipse, centre ``c`` (x, y), semi-axes a, b, angle theta (rad)."""
    x, y = _grid(h, w)
    ct, st = np.cos(theta), np.sin(theta)
    dx, dy = x - c[0], y - c[1]
    xr = ct * dx + st * dy
    yr = -st * dx + ct * dy
    return (xr / a) ** 2 + (yr / b) ** 2 <= 1.0


def draw_rect(h: int, w: int, c, half_w: float, half_h: float, theta: float = 0.0) -> np.ndarray:
    """Filled rotated rectangle, centre ``c`` (x, y), half sizes, angle theta (rad)."""
    x, y = _grid(h, w)
    ct, st = np.cos(theta), np.sin(theta)
    dx, dy = x - c[0], y - c[1]
    xr = ct * dx + st * dy
    yr = -st * dx + ct * dy
    return (np.abs(xr) <= half_w) & (np.abs(yr) <= half_h)


def draw_star_blob(h: int, w: int, c, r0: float, rng: np.random.Generator, harmonics: int = 4, rough: float = 0.25) -> np.ndarray:
    """Star-shaped blob ``r(phi) = r0 (1 + sum_k a_k cos(k phi + p_k))`` with random harmonics."""
    x, y = _grid(h, w)
    dx, dy = x - c[0], y - c[1]
    phi = np.arctan2(dy, dx)
    r = np.ones_like(phi)
    for k in range(2, 2 + harmonics):
        amp = rng.uniform(0.0, rough) / (k - 1)
        r += amp * np.cos(k * phi + rng.uniform(0.0, 2.0 * np.pi))
    return np.hypot(dx, dy) <= r0 * r


def _boundary(m: np.ndarray) -> np.ndarray:
    """Pixels of ``m`` or its complement that touch the other side (4-neighbourhood)."""
    p = np.pad(m, 1, mode="edge")
    inner = p[1:-1, 1:-1]
    diff = (p[:-2, 1:-1] != inner) | (p[2:, 1:-1] != inner) | (p[1:-1, :-2] != inner) | (p[1:-1, 2:] != inner)
    return diff


def add_boundary_noise(m: np.ndarray, rng: np.random.Generator, p: float = 0.35) -> np.ndarray:
    """Flip a random fraction ``p`` of boundary pixels (both sides of the edge)."""
    b = _boundary(m)
    flip = b & (rng.random(m.shape) < p)
    return m ^ flip


def add_speckle(m: np.ndarray, rng: np.random.Generator, p: float = 0.01) -> np.ndarray:
    """Set isolated random pixels (salt) and clear a few inside (pepper)."""
    salt = rng.random(m.shape) < p
    pepper = rng.random(m.shape) < p
    return (m | salt) & ~(pepper & m)


# --------------------------------------------------------------------------------------------
# Shape kinds
# --------------------------------------------------------------------------------------------


def _size(rng: np.random.Generator, min_side: int = 16) -> tuple[int, int]:
    choices = [s for s in SIZES if min(s) >= min_side]
    return choices[int(rng.integers(len(choices)))]


def kind_stream(rng: np.random.Generator) -> np.ndarray:
    """Thick ballistic arc (a pouring stream): spout at the top, widening or thinning."""
    h, w = _size(rng, 32)
    x0 = rng.uniform(0.1, 0.45) * w
    y0 = rng.uniform(0.02, 0.2) * h
    vx = rng.uniform(0.3, 1.2) * w * rng.choice([1.0, 0.7])
    vy = rng.uniform(-0.3, 0.2) * h
    g = rng.uniform(0.8, 1.6) * h
    t = np.linspace(0.0, 1.0, 160)
    xs = x0 + vx * t
    ys = y0 + vy * t + 0.5 * g * t * t
    r0 = rng.uniform(1.5, 0.09 * min(h, w) + 2.0)
    r1 = rng.uniform(0.8, 0.12 * min(h, w) + 2.0)
    radii = r0 + (r1 - r0) * t
    keep = (ys < h + r1 + 2) & (xs < w + r1 + 2)
    return draw_disks(h, w, np.column_stack([xs, ys])[keep], radii[keep])


def kind_stream_wavy(rng: np.random.Generator) -> np.ndarray:
    """Falling stream with a sideways wobble and a splash blob at the bottom."""
    h, w = _size(rng, 40)
    t = np.linspace(0.0, 1.0, 140)
    xc = rng.uniform(0.3, 0.7) * w
    amp = rng.uniform(0.03, 0.12) * w
    freq = rng.uniform(0.8, 2.5)
    xs = xc + amp * np.sin(2 * np.pi * freq * t + rng.uniform(0, np.pi))
    ys = rng.uniform(0.0, 0.1) * h + t * rng.uniform(0.6, 0.8) * h
    r = rng.uniform(1.5, 4.5) * (1.0 + 0.5 * t)
    m = draw_disks(h, w, np.column_stack([xs, ys]), r)
    m |= draw_ellipse(h, w, (xs[-1], ys[-1]), rng.uniform(4, 0.2 * w), rng.uniform(2, 0.08 * h + 2), 0.0)
    return m


def kind_ellipse(rng: np.random.Generator) -> np.ndarray:
    """Rotated filled ellipse."""
    h, w = _size(rng)
    c = (rng.uniform(0.35, 0.65) * w, rng.uniform(0.35, 0.65) * h)
    a = rng.uniform(0.15, 0.45) * min(h, w)
    b = rng.uniform(0.08, 1.0) * a
    return draw_ellipse(h, w, c, a, b, rng.uniform(0, np.pi))


def kind_rect(rng: np.random.Generator) -> np.ndarray:
    """Rectangle, axis-aligned or rotated."""
    h, w = _size(rng)
    c = (rng.uniform(0.35, 0.65) * w, rng.uniform(0.35, 0.65) * h)
    hw = rng.uniform(0.1, 0.4) * w
    hh = rng.uniform(0.1, 0.4) * h
    theta = 0.0 if rng.random() < 0.4 else rng.uniform(0, np.pi)
    return draw_rect(h, w, c, hw, hh, theta)


def kind_holes(rng: np.random.Generator) -> np.ndarray:
    """Blob with one to three holes (skeleton must keep the loops)."""
    h, w = _size(rng, 32)
    c = (0.5 * w, 0.5 * h)
    m = draw_ellipse(h, w, c, 0.42 * w, 0.42 * h, rng.uniform(0, np.pi))
    for _ in range(int(rng.integers(1, 4))):
        hc = (c[0] + rng.uniform(-0.2, 0.2) * w, c[1] + rng.uniform(-0.2, 0.2) * h)
        m &= ~draw_ellipse(h, w, hc, rng.uniform(0.04, 0.12) * w, rng.uniform(0.04, 0.12) * h, rng.uniform(0, np.pi))
    return m


def kind_ring(rng: np.random.Generator) -> np.ndarray:
    """Annulus (thick or thin ring)."""
    h, w = _size(rng, 24)
    c = (rng.uniform(0.4, 0.6) * w, rng.uniform(0.4, 0.6) * h)
    r_out = rng.uniform(0.25, 0.45) * min(h, w)
    r_in = r_out - rng.uniform(1.5, 0.5 * r_out)
    x, y = _grid(h, w)
    d = np.hypot(x - c[0], y - c[1])
    return (d <= r_out) & (d >= r_in)


def kind_letter(rng: np.random.Generator) -> np.ndarray:
    """L, T or plus shape from thick bars."""
    h, w = _size(rng, 24)
    th = rng.uniform(1.5, 0.12 * min(h, w) + 1.5)
    cx, cy = 0.5 * w, 0.5 * h
    L = 0.38 * min(h, w)
    which = int(rng.integers(3))
    if which == 0:  # L
        m = draw_segment(h, w, (cx - L, cy - L), (cx - L, cy + L), th)
        m |= draw_segment(h, w, (cx - L, cy + L), (cx + L, cy + L), th)
    elif which == 1:  # T
        m = draw_segment(h, w, (cx - L, cy - L), (cx + L, cy - L), th)
        m |= draw_segment(h, w, (cx, cy - L), (cx, cy + L), th)
    else:  # plus
        m = draw_segment(h, w, (cx - L, cy), (cx + L, cy), th)
        m |= draw_segment(h, w, (cx, cy - L), (cx, cy + L), th)
    if rng.random() < 0.5:  # square bars instead of round caps
        m = m | draw_rect(h, w, (cx, cy), th, th)
    return m


def kind_noisy(rng: np.random.Generator) -> np.ndarray:
    """Star-shaped blob with ragged boundary and speckle noise."""
    h, w = _size(rng, 24)
    c = (rng.uniform(0.4, 0.6) * w, rng.uniform(0.4, 0.6) * h)
    m = draw_star_blob(h, w, c, rng.uniform(0.2, 0.38) * min(h, w), rng, harmonics=5, rough=0.4)
    m = add_boundary_noise(m, rng, rng.uniform(0.2, 0.5))
    if rng.random() < 0.6:
        m = add_speckle(m, rng, rng.uniform(0.002, 0.02))
    return m


def kind_diagonal(rng: np.random.Generator) -> np.ndarray:
    """Thick straight line at an oblique angle."""
    h, w = _size(rng)
    ang = rng.uniform(0.1, np.pi - 0.1)
    L = 0.45 * np.hypot(h, w)
    c = np.array([0.5 * w, 0.5 * h])
    d = np.array([np.cos(ang), np.sin(ang)]) * L
    return draw_segment(h, w, c - d, c + d, rng.uniform(1.0, 5.0))


def kind_thin(rng: np.random.Generator) -> np.ndarray:
    """1- or 2-pixel wide lines and polylines (already thin: skeleton ~ identity)."""
    h, w = _size(rng)
    m = np.zeros((h, w), dtype=bool)
    pts = np.column_stack([rng.uniform(0, w - 1, 4), rng.uniform(0, h - 1, 4)])
    two = rng.random() < 0.5
    for a, b in zip(pts[:-1], pts[1:]):
        seg = draw_line_1px(h, w, a, b)
        if two:  # widen to 2 px by a one-pixel shift right or down (no wrap-around)
            shifted = np.zeros_like(seg)
            if rng.random() < 0.5:
                shifted[:, 1:] = seg[:, :-1]
            else:
                shifted[1:, :] = seg[:-1, :]
            seg = seg | shifted
        m |= seg
    return m


def kind_border(rng: np.random.Generator) -> np.ndarray:
    """Shapes that run into (and are cut by) the image border."""
    h, w = _size(rng, 24)
    side = int(rng.integers(4))
    cx = [-0.1 * w, 1.1 * w, 0.5 * w, 0.5 * w][side] + rng.uniform(-0.1, 0.1) * w
    cy = [0.5 * h, 0.5 * h, -0.1 * h, 1.1 * h][side] + rng.uniform(-0.1, 0.1) * h
    m = draw_ellipse(h, w, (cx, cy), rng.uniform(0.3, 0.6) * w, rng.uniform(0.3, 0.6) * h, rng.uniform(0, np.pi))
    if rng.random() < 0.5:  # plus a bar that spans the full width or height
        if rng.random() < 0.5:
            m |= draw_rect(h, w, (0.5 * w, rng.uniform(0.3, 0.7) * h), w, rng.uniform(1.0, 4.0))
        else:
            m |= draw_rect(h, w, (rng.uniform(0.3, 0.7) * w, 0.5 * h), rng.uniform(1.0, 4.0), h)
    return m


def kind_multi(rng: np.random.Generator) -> np.ndarray:
    """Several separate shapes of different kinds in one image."""
    h, w = _size(rng, 48)
    m = np.zeros((h, w), dtype=bool)
    for _ in range(int(rng.integers(2, 6))):
        c = (rng.uniform(0.1, 0.9) * w, rng.uniform(0.1, 0.9) * h)
        s = rng.uniform(0.05, 0.15) * min(h, w) + 1.0
        k = int(rng.integers(4))
        if k == 0:
            m |= draw_ellipse(h, w, c, s, rng.uniform(0.4, 1.0) * s, rng.uniform(0, np.pi))
        elif k == 1:
            m |= draw_rect(h, w, c, s, rng.uniform(0.3, 1.0) * s, rng.uniform(0, np.pi))
        elif k == 2:
            ang = rng.uniform(0, np.pi)
            d = np.array([np.cos(ang), np.sin(ang)]) * 2 * s
            m |= draw_segment(h, w, np.array(c) - d, np.array(c) + d, rng.uniform(0.8, 2.5))
        else:
            m |= draw_star_blob(h, w, c, s, rng)
    return m


def kind_stream_with_drops(rng: np.random.Generator) -> np.ndarray:
    """Arc-shaped stream plus small detached droplets (several components)."""
    m = kind_stream(rng)
    h, w = m.shape
    for _ in range(int(rng.integers(2, 7))):
        c = (rng.uniform(0, w), rng.uniform(0, h))
        m |= draw_disks(h, w, np.array([c]), rng.uniform(0.5, 2.5))
    return m


def kind_special(rng: np.random.Generator, index: int) -> np.ndarray:
    """Hand-picked edge cases, chosen by ``index`` (the rng only picks sizes)."""
    cases = [
        lambda: np.zeros((16, 16), dtype=bool),  # empty
        lambda: np.ones((24, 40), dtype=bool),  # full image (outside counts as background)
        lambda: _single_pixels(),
        lambda: _small_squares(),
        lambda: (np.add.outer(np.arange(16), np.arange(16)) % 2 == 0),  # checkerboard
        lambda: _staircases(),
    ]
    return cases[index % len(cases)]()


def _single_pixels() -> np.ndarray:
    m = np.zeros((16, 24), dtype=bool)
    m[0, 0] = m[5, 7] = m[15, 23] = m[8, 0] = True
    m[10, 10:12] = True  # 1x2
    m[2:4, 18] = True  # 2x1
    return m


def _small_squares() -> np.ndarray:
    m = np.zeros((32, 32), dtype=bool)
    m[2:4, 2:4] = True  # 2x2
    m[8:11, 2:5] = True  # 3x3
    m[16:20, 2:6] = True  # 4x4
    m[2:7, 12:17] = True  # 5x5
    m[12:18, 12:18] = True  # 6x6
    m[22:29, 20:27] = True  # 7x7
    m[0:3, 26:32] = True  # 3x6 on the border
    return m


def _staircases() -> np.ndarray:
    m = np.zeros((32, 48), dtype=bool)
    for i in range(12):  # 8-connected diagonal staircase, 1 px
        m[2 + i, 2 + i] = True
    for i in range(12):  # 4-connected staircase
        m[2 + i, 20 + i] = True
        m[2 + i, 21 + i] = True
    for i in range(10):  # thick 3-px diagonal band
        m[16 + i, 30 + i : 33 + i] = True
    m[18:30, 4:6] = True
    m[28:30, 4:18] = True
    return m


KINDS: list[tuple[str, Callable[[np.random.Generator], np.ndarray], int]] = [
    ("stream", kind_stream, 10),
    ("stream_wavy", kind_stream_wavy, 4),
    ("stream_drops", kind_stream_with_drops, 4),
    ("ellipse", kind_ellipse, 5),
    ("rect", kind_rect, 5),
    ("holes", kind_holes, 5),
    ("ring", kind_ring, 3),
    ("letter", kind_letter, 6),
    ("noisy", kind_noisy, 6),
    ("diagonal", kind_diagonal, 4),
    ("thin", kind_thin, 5),
    ("border", kind_border, 5),
    ("multi", kind_multi, 4),
]
N_SPECIAL = 6


@dataclass
class Blob:
    """One generated fixture."""

    name: str
    kind: str
    seed: int
    mask: np.ndarray
    skel: np.ndarray


def generate_blobs() -> list[Blob]:
    """All blobs, in a fixed order; blob ``i`` is drawn with ``default_rng(BASE_SEED + i)``."""
    plan: list[tuple[str, Callable[[np.random.Generator], np.ndarray] | None]] = []
    for kind, fn, count in KINDS:
        plan.extend([(kind, fn)] * count)
    plan.extend([("special", None)] * N_SPECIAL)
    blobs = []
    special_i = 0
    for i, (kind, fn) in enumerate(plan):
        seed = BASE_SEED + i
        rng = np.random.default_rng(seed)
        if fn is None:
            mask = kind_special(rng, special_i)
            special_i += 1
        else:
            mask = fn(rng)
        mask = np.ascontiguousarray(mask, dtype=bool)
        blobs.append(Blob(f"blob_{i:03d}", kind, seed, mask, skeleton(mask)))
    return blobs


# --------------------------------------------------------------------------------------------
# PNG I/O
# --------------------------------------------------------------------------------------------


def png_bytes(mask: np.ndarray) -> bytes:
    """Encode a bool mask as an 8-bit greyscale 0/255 PNG, without metadata."""
    img = Image.fromarray(np.where(np.asarray(mask, dtype=bool), 255, 0).astype(np.uint8))
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def read_png(path: Path) -> tuple[str, tuple[int, int], np.ndarray]:
    """(mode, size, pixels) of a PNG file."""
    with Image.open(path) as im:
        im.load()
        return im.mode, im.size, np.asarray(im).copy()


def real_mask(path: Path) -> np.ndarray:
    """Real mask PNG (255 = liquid) as bool (pixel > 127)."""
    with Image.open(path) as im:
        return np.asarray(im.convert("L")) > 127


def build_files(real_dir: Path | None) -> dict[str, bytes]:
    """Every fixture file name -> its bytes."""
    files: dict[str, bytes] = {}
    manifest = []
    for b in generate_blobs():
        files[f"{b.name}.png"] = png_bytes(b.mask)
        files[f"{b.name}_skel.png"] = png_bytes(b.skel)
        manifest.append(
            {
                "name": b.name,
                "kind": b.kind,
                "seed": b.seed,
                "height": int(b.mask.shape[0]),
                "width": int(b.mask.shape[1]),
                "mask_pixels": int(b.mask.sum()),
                "skeleton_pixels": int(b.skel.sum()),
            }
        )
    files["manifest.json"] = (json.dumps({"generator": "scripts/gen-skeleton-fixtures.py", "base_seed": BASE_SEED, "blobs": manifest}, indent=1) + "\n").encode()
    if real_dir is not None:
        masks = sorted(Path(real_dir).glob("*_mask.png"))
        if not masks:
            raise FileNotFoundError(f"no *_mask.png in {real_dir}")
        for p in masks:
            frame = p.name[: -len("_mask.png")]
            files[f"real_{frame}_skel.png"] = png_bytes(skeleton(real_mask(p)))
    return files


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def repo_root() -> Path:
    """The repository root: this script's folder's parent."""
    return Path(__file__).resolve().parents[1]


def check(out: Path, real_dir: Path | None, strict_bytes: bool) -> list[str]:
    """Regenerate into a temp folder and compare with ``out``; returns problem lines."""
    problems: list[str] = []
    notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="pourit-skel-") as tmp:
        tmp_dir = Path(tmp)
        files = build_files(real_dir)
        for name, data in files.items():
            (tmp_dir / name).write_bytes(data)
        for name, data in sorted(files.items()):
            committed = out / name
            if not committed.is_file():
                problems.append(f"missing: {committed}")
                continue
            old = committed.read_bytes()
            if old == data:
                continue
            if name.endswith(".png"):
                if read_png(committed)[0:2] != read_png(tmp_dir / name)[0:2] or not np.array_equal(read_png(committed)[2], read_png(tmp_dir / name)[2]):
                    problems.append(f"differs (pixels): {committed}")
                elif strict_bytes:
                    problems.append(f"differs (bytes only): {committed}")
                else:
                    notes.append(f"note: same pixels, different PNG bytes: {committed}")
            else:
                problems.append(f"differs: {committed}")
        generated = set(files)
        patterns = ["blob_*.png"] + (["real_*_skel.png"] if real_dir is not None else [])
        for pat in patterns:
            for p in sorted(out.glob(pat)):
                if p.name not in generated:
                    problems.append(f"extra (not generated): {p}")
    for n in notes:
        print(n, file=sys.stderr)
    return problems


def main(argv: list[str] | None = None) -> int:
    """Entry point (``python scripts/gen-skeleton-fixtures.py``)."""
    ap = argparse.ArgumentParser(prog="gen-skeleton-fixtures.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="fixture folder (default: <repo>/tests/fixtures/skeleton)")
    ap.add_argument("--real", type=Path, default=None, metavar="DIR", help="also write real_<frame>_skel.png for DIR/*_mask.png")
    ap.add_argument("--check", action="store_true", help="regenerate into a temp folder and fail if --out differs")
    ap.add_argument("--strict-bytes", action="store_true", help="with --check: also fail on byte-only PNG differences")
    args = ap.parse_args(argv)
    out: Path = args.out if args.out is not None else repo_root() / "tests" / "fixtures" / "skeleton"

    if args.check:
        problems = check(out, args.real, args.strict_bytes)
        if problems:
            print(f"skeleton fixtures in {out} do not match scikit-image output:", file=sys.stderr)
            for p in problems:
                print("  " + p, file=sys.stderr)
            return 1
        print(f"skeleton fixtures in {out} match scikit-image output")
        return 0

    out.mkdir(parents=True, exist_ok=True)
    files = build_files(args.real)
    for name, data in files.items():
        (out / name).write_bytes(data)
    n_blobs = sum(1 for n in files if n.startswith("blob_") and not n.endswith("_skel.png"))
    size = sum(len(d) for d in files.values())
    print(f"wrote {len(files)} files ({n_blobs} blobs, {size} bytes) to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
