"""The containers of the synthetic scenes: surfaces of revolution given by a radius profile r(s),
s in [0, 1] from the bottom to the mouth, relative to the body radius (``styles.SHAPES``).

Object frame (as the example files' ``_Tobj2cam.txt``): origin at the container's centre, the
axis (bottom -> mouth) is +y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import UP


def profile(shape: str, s: np.ndarray, neck: float) -> np.ndarray:
    """Radius at heights ``s`` (0 bottom, 1 mouth) relative to the body radius; ``neck`` is the
    relative neck radius of bottles, flasks and jugs."""
    s = np.asarray(s, dtype=np.float64)
    if shape == "cup":
        return 0.78 + 0.22 * s
    if shape == "tumbler":
        return 0.92 + 0.08 * np.sin(np.pi * s)
    if shape == "bowl":
        return 0.5 + 0.5 * np.sqrt(s)
    if shape == "basin":
        return 0.45 + 0.55 * s
    if shape == "jar":
        sh = np.clip((s - 0.82) / 0.12, 0, 1)
        return 1.0 - 0.18 * (1 - np.cos(np.pi * sh)) / 2
    if shape == "bottle":
        sh = np.clip((s - 0.55) / 0.25, 0, 1)
        return 1.0 - (1.0 - neck) * (1 - np.cos(np.pi * sh)) / 2
    if shape == "flask":
        body = 1.0 - 0.75 * np.clip(s / 0.75, 0, 1) * (1.0 - neck / 1.0)
        return np.where(s < 0.75, body, np.minimum(body, neck) * 0 + neck)
    if shape == "jug":
        bulb = 0.75 + 0.3 * np.sin(np.pi * np.clip(s / 0.8, 0, 1))
        return np.where(s < 0.8, bulb, 0.75 + (neck + 0.1 - 0.75) * (s - 0.8) / 0.2)
    raise ValueError(shape)


@dataclass
class Container:
    shape: str
    height: float
    r_body: float
    neck: float  # relative neck radius (bottles, flasks, jugs)

    def radius(self, s):
        return self.r_body * profile(self.shape, s, self.neck)

    @property
    def mouth_radius(self) -> float:
        return float(self.radius(1.0))

    def as_dict(self):
        return {"shape": self.shape, "height": self.height, "r_body": self.r_body, "neck": self.neck,
                "mouth_radius": self.mouth_radius}


def sample_container(rng, shape: str, role: str) -> Container:
    if shape in ("bowl", "basin"):
        h, r = rng.uniform(0.05, 0.08), rng.uniform(0.05, 0.075)
    elif shape in ("bottle", "flask", "jug"):
        h, r = rng.uniform(0.14, 0.24), rng.uniform(0.03, 0.045)
    else:
        h, r = rng.uniform(0.08, 0.14), rng.uniform(0.03, 0.045)
    if role == "target" and shape in ("bottle", "flask", "jug"):
        neck = rng.uniform(0.6, 0.85)
    else:
        neck = rng.uniform(0.35, 0.55)
    return Container(shape, float(h), float(r), float(neck))


def lip_point_obj(src: Container, R_base_from_source: np.ndarray) -> np.ndarray:
    """Lowest point of the mouth rim (object frame) when the container is rotated by
    ``R_base_from_source`` (lowest along the base frame's ``UP``)."""
    y_top = src.height / 2
    rm = src.mouth_radius
    ang = np.linspace(0, 2 * np.pi, 361)[:-1]
    rim = np.stack([rm * np.cos(ang), np.full_like(ang, y_top), rm * np.sin(ang)], 1)
    heights = rim @ R_base_from_source.T @ UP
    return rim[int(np.argmin(heights))]
