"""The renderer's liquid compositing and camera effects (``pourit_train.liquid.composite_liquid``,
``pourit_train.camera_effects.camera_effects``) for a picture that is uint8 everywhere except at
the stream's pixels, which is what ``draw_objects`` gives (its float image is ``u8 / 255``):

- ``liquid_pixels`` computes the composited stream only at its pixels (reading the picture
  behind it as ``u8 / 255``, as the float image holds it), in the same operations and with the
  same draws from the effects generator;
- ``camera_effects_u8`` applies the colour gain to the uint8 pixels by a 256-entry table per
  channel (``clip(k / 255 * gain) * 255 + 0.5`` for each k, the same numbers as the float
  image's) and to the stream's pixels directly, then the blur, the sensor noise (drawn as
  ``standard_normal * sigma``, which is what ``normal(0, sigma)`` computes, element by element,
  from the same stream of the generator) and the JPEG round trip as the renderer does.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageFilter

from pourit_train.liquid import liquid_at_pixels, sample_bilinear


def _float_at(u8: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The float image ``u8 / 255`` at the pixels (y, x)."""
    return u8[y, x] / 255.0


def liquid_pixels(u8: np.ndarray, cov: np.ndarray, off: np.ndarray, rpx: np.ndarray, liquid: str, rng, light2d):
    """``composite_liquid(u8 / 255, cov, off, rpx, liquid, rng, light2d)`` at the stream's pixels
    only: (ys, xs, rgb float (n,3)), or None when the stream covers no pixel."""
    ys, xs = np.nonzero(cov > 0)
    if len(ys) == 0:
        return None
    return ys, xs, liquid_at_pixels(_float_at(u8, ys, xs), ys, xs, cov, off, rpx, liquid, rng, light2d,
                                    lambda x, y: sample_bilinear(u8, x, y, at=lambda yy, xx: _float_at(u8, yy, xx)))


def camera_effects_u8(u8: np.ndarray, liquid, fx_rng: np.random.Generator) -> np.ndarray:
    """``camera_effects(base, fx_rng)`` of the float picture ``base`` that is ``u8 / 255`` except at
    the pixels of ``liquid`` ((ys, xs, rgb) from ``liquid_pixels``, or None)."""
    gain = fx_rng.uniform(0.8, 1.15) * np.array([fx_rng.uniform(0.92, 1.08), 1.0, fx_rng.uniform(0.92, 1.08)])
    levels = np.arange(256, dtype=np.float64)[:, None] / 255.0
    lut = (np.clip(levels * gain[None], 0, 1) * 255 + 0.5).astype(np.uint8)  # (256,3)
    im = Image.fromarray(u8).point(lut.T.ravel().tolist())  # per band: band c's level k -> lut[k, c]
    if liquid is not None:
        ys, xs, rgb = liquid
        out = np.array(im)
        out[ys, xs] = (np.clip(rgb * gain[None], 0, 1) * 255 + 0.5).astype(np.uint8)
        im = Image.fromarray(out)
    br = fx_rng.uniform(0.0, 1.1)
    if br > 0.25:
        im = im.filter(ImageFilter.GaussianBlur(br))
    arr = np.asarray(im, dtype=np.float64)
    sigma = fx_rng.uniform(1.0, 5.0)
    noisy = fx_rng.standard_normal(arr.shape)
    noisy *= sigma
    noisy += arr
    noisy += 0.5
    np.clip(noisy, 0, 255, out=noisy)
    im = Image.fromarray(noisy.astype(np.uint8))
    buf = io.BytesIO()
    im.save(buf, format="JPEG", quality=int(fx_rng.integers(55, 96)))
    buf.seek(0)
    return np.asarray(Image.open(buf).convert("RGB"))
