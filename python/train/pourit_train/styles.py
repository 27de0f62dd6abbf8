"""The appearance vocabulary of the synthetic scenes and its sampling: container shapes,
liquids, wall and table textures and container colours, disjoint between the "seen" and the
"unseen" split, and ``sample_style``, which draws one scene's appearance from a split.

Container colours: hue bins of 30 degrees, even bins seen, odd bins unseen; greys/whites seen,
black unseen; clear glass seen, amber glass unseen. The liquids' looks are ``liquid.LIQUIDS``, the
textures ``textures``, the shapes ``containers``.
"""

from __future__ import annotations

from colorsys import hsv_to_rgb

SHAPES = {
    "seen": ["cup", "bottle", "bowl", "jar"],
    "unseen": ["tumbler", "flask", "basin", "jug"],
}
LIQUID_SPLIT = {"seen": ["water", "juice", "milk", "cola"], "unseen": ["sparkling", "tea", "wine", "smoothie"]}
WALLS = {"seen": ["curtain", "plain", "stripes"], "unseen": ["bricks", "blotches"]}
TABLES = {"seen": ["marble", "wood", "plain"], "unseen": ["checker", "granite"]}


def sample_material(rng, split: str):
    r = rng.random()
    if r < 0.15:
        if split == "seen":
            return {"kind": "glass", "rgb": (0.85, 0.92, 0.95), "alpha": 0.3}
        return {"kind": "glass", "rgb": (0.75, 0.5, 0.2), "alpha": 0.4}
    if r < 0.35:
        if split == "seen":
            v = rng.uniform(0.6, 0.95)
            return {"kind": "opaque", "rgb": (v, v, v * rng.uniform(0.95, 1.05))}
        v = rng.uniform(0.08, 0.2)
        return {"kind": "opaque", "rgb": (v, v, v)}
    b = int(rng.integers(0, 6)) * 2 + (0 if split == "seen" else 1)
    h = (b + rng.random()) / 12.0
    return {"kind": "opaque", "rgb": hsv_to_rgb(h, rng.uniform(0.35, 0.9), rng.uniform(0.45, 0.95))}


def sample_style(rng, split: str) -> dict:
    return {
        "split": split,
        "source_shape": str(rng.choice(SHAPES[split])),
        "target_shape": str(rng.choice(SHAPES[split])),
        "source_material": sample_material(rng, split),
        "target_material": sample_material(rng, split),
        "label_band": bool(rng.random() < 0.5),
        "label_rgb": hsv_to_rgb(rng.random(), rng.uniform(0, 0.8), rng.uniform(0.5, 1.0)),
        "liquid": str(rng.choice(LIQUID_SPLIT[split])),
        "wall": str(rng.choice(WALLS[split])),
        "table": str(rng.choice(TABLES[split])),
        "wall_rgb": hsv_to_rgb(rng.random(), rng.uniform(0, 0.5), rng.uniform(0.05, 0.75)),
        "table_rgb": hsv_to_rgb(rng.random(), rng.uniform(0, 0.5), rng.uniform(0.1, 0.8)),
        "arm_rgb": [(0.92, 0.92, 0.9), (0.7, 0.72, 0.75), (0.2, 0.2, 0.22)][int(rng.integers(0, 3))],
        "tex_seed": int(rng.integers(0, 2**31)),
    }
