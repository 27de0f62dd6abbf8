"""Keyed random generators: every random draw of the renderer comes from a generator seeded by a
tuple of integers (the dataset seed, the split, the frame index and what the draws are for), so
that each frame, texture and effect is reproducible on its own, in any order and in any process."""

from __future__ import annotations

import numpy as np


def keyed_rng(*keys) -> np.random.Generator:
    """``np.random.default_rng`` seeded by the integers ``keys``."""
    return np.random.default_rng([int(k) for k in keys])
