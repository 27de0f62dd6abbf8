"""Synthetic frames written in the real example frames' file layout
(``<stem>_rgb.png``, ``<stem>_camK.txt``, ``<stem>_Tobj2cam.txt``, ``<stem>_Tcam2base.txt``), so
that tools which read the examples (``pourit-cli infer``/``bench``, parity tests, benchmarks) can
use rendered frames the same way. numpy + pillow only.
"""

from __future__ import annotations

import os

from PIL import Image

from .geometry import write_pose_files


def write_example_layout(out: str, n: int, seed: int = 11, kind: str = "pour", prefix: str = "synth") -> list[str]:
    """Renders ``n`` frames (frame i from the seen split, every third from the unseen one) and
    writes them in the example layout; returns the stems."""
    from .render import render_frame
    from .scene import sample_frame

    os.makedirs(out, exist_ok=True)
    stems = []
    for i in range(n):
        split = "unseen" if i % 3 == 2 else "seen"
        p, style, fx_rng, _ = sample_frame(seed, split, i, kind=kind)
        rgb, _, geo = render_frame(p, style, fx_rng)
        stem = os.path.join(out, f"{prefix}{i:03d}")
        Image.fromarray(rgb).save(f"{stem}_rgb.png")
        write_pose_files(stem, p.K, geo["camera_from_source"], p.base_from_camera)
        stems.append(stem)
    return stems
