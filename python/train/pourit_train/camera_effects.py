"""The camera's effects on a rendered picture (numpy + pillow): colour gain, Gaussian blur, sensor
noise and a JPEG round trip, all drawn from the frame's effects generator."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageFilter


def camera_effects(base: np.ndarray, fx_rng: np.random.Generator) -> np.ndarray:
    """Colour gain, Gaussian blur, sensor noise and a JPEG round trip: float RGB in [0,1] -> uint8."""
    gain = fx_rng.uniform(0.8, 1.15) * np.array([fx_rng.uniform(0.92, 1.08), 1.0, fx_rng.uniform(0.92, 1.08)])
    base = np.clip(base * gain[None, None], 0, 1)
    im = Image.fromarray((base * 255 + 0.5).astype(np.uint8))
    br = fx_rng.uniform(0.0, 1.1)
    if br > 0.25:
        im = im.filter(ImageFilter.GaussianBlur(br))
    arr = np.asarray(im, dtype=np.float64)
    arr = arr + fx_rng.normal(0, fx_rng.uniform(1.0, 5.0), arr.shape)
    im = Image.fromarray(np.clip(arr + 0.5, 0, 255).astype(np.uint8))
    buf = io.BytesIO()
    im.save(buf, format="JPEG", quality=int(fx_rng.integers(55, 96)))
    buf.seek(0)
    return np.asarray(Image.open(buf).convert("RGB"))
