"""``pourit-contact-sheet``: a PNG of rendered frames next to the real example frames.

Renders frames on the fly (seen and unseen, positives and negatives) with the same code as
``pourit-render`` and puts the real frames (and their reference masks) in the first row. The
output is palette-quantised to stay small (README image).
"""

from __future__ import annotations

import argparse
import glob
import os

import numpy as np
from PIL import Image, ImageDraw

from .render import render_frame
from .scene import sample_frame


def _tile(arr, size, caption):
    im = Image.fromarray(arr).resize((size, size), Image.BILINEAR)
    d = ImageDraw.Draw(im)
    d.rectangle([0, 0, size, 12], fill=(0, 0, 0))
    d.text((3, 0), caption, fill=(255, 255, 255))
    return im


def make_sheet(real_dir: str | None, seed: int = 1, n_synth: int = 12, tile: int = 160, cols: int = 6, overlay_masks=True):
    tiles = []
    if real_dir:
        for p in sorted(glob.glob(os.path.join(real_dir, "*_rgb.png"))):
            rgb = np.asarray(Image.open(p).convert("RGB"))
            name = os.path.basename(p)[: -len("_rgb.png")]
            tiles.append(_tile(rgb, tile, f"REAL {name}"))
            mp = p.replace("_rgb.png", "_mask.png")
            if overlay_masks and os.path.exists(mp):
                m = np.asarray(Image.open(mp).convert("L")) > 127
                ov = rgb.copy()
                ov[m] = (0.4 * ov[m] + 0.6 * np.array([255, 0, 0])).astype(np.uint8)
                tiles.append(_tile(ov, tile, "REAL ref. mask"))
    kinds = ["pour", "pour", "no_pour", "pour", "out_of_view", "upright"]
    i = 0
    while i < n_synth:
        dom = "seen" if i % 2 == 0 else "unseen"
        kind = kinds[(i // 2) % len(kinds)]
        p, style, fx, kind = sample_frame(seed, dom, 100000 + i, kind=kind)
        rgb, mask, geo = render_frame(p, style, fx)
        cap = f"{dom} {kind} {style['source_shape']}/{style['liquid'] if p.pouring else '-'}"
        tiles.append(_tile(rgb, tile, cap))
        i += 1
    rows = (len(tiles) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * tile, rows * tile), (30, 30, 30))
    for k, t in enumerate(tiles):
        sheet.paste(t, ((k % cols) * tile, (k // cols) * tile))
    return sheet


def main(argv=None):
    ap = argparse.ArgumentParser(prog="pourit-contact-sheet", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs/img/contact_sheet.png")
    ap.add_argument("--real", default=None, help="directory of real *_rgb.png frames (not copied, only shown)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--n", type=int, default=14, help="rendered frames")
    ap.add_argument("--tile", type=int, default=160)
    ap.add_argument("--cols", type=int, default=6)
    ap.add_argument("--colors", type=int, default=192, help="palette size of the PNG")
    a = ap.parse_args(argv)
    sheet = make_sheet(a.real, a.seed, a.n, a.tile, a.cols)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    sheet.quantize(colors=a.colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(a.out, optimize=True)
    print(f"{a.out}: {os.path.getsize(a.out)} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
