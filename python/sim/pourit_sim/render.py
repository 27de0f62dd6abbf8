"""The renderer's frames, faster for a fixed camera: ``FrameRenderer.render`` calls
``pourit_train.render.render_frame`` with the per-episode constant parts made once (the tests
check byte equality with a plain ``render_frame``).

In an episode the camera, the wall, the table and both containers' meshes do not change; only the
target's contact shadow on the table, the containers' poses and the stream do. The background's
layers (``background_layers``: the procedural textures, two thirds of a frame's time) and the
meshes (``scene_faces``) are therefore made once, and each frame only puts the target's shadow on
the table pixels (``background_from_layers``, as ``render_background`` does).

``render_mask`` is the renderer's ground-truth mask alone (the stream's coverage >= 0.5), for the
oracle perception mode.
"""

from __future__ import annotations

import numpy as np

from pourit_train.raster import stream_mask
from pourit_train.render import background_from_layers, background_layers, render_frame, scene_faces, stream_pixels
from pourit_train.scene import SceneParams, scene_geometry


class FrameRenderer:
    """Renders the frames of one episode (fixed camera, table, wall, containers and style)."""

    def __init__(self, base: SceneParams, style: dict):
        self.style = style
        self.K = base.K.copy()
        self.H, self.W = base.height, base.width
        self._base_from_camera = base.base_from_camera.copy()
        self._static = (base.table_z, base.table_front_x, base.wall_x)
        self._target_r_body = base.target.r_body
        self._layers = background_layers(base, style)
        self._faces = scene_faces(base, style)

    def _check(self, params: SceneParams):
        if (params.table_z, params.table_front_x, params.wall_x) != self._static or params.target.r_body != self._target_r_body \
                or not np.array_equal(params.base_from_camera, self._base_from_camera) or not np.array_equal(params.K, self.K):
            raise ValueError("FrameRenderer: the scene's camera, table, wall or target differs from the episode's")

    def background(self, params: SceneParams) -> np.ndarray:
        """``render_background(params, style)`` for this episode's camera and style."""
        self._check(params)
        return background_from_layers(self._layers, params)

    def render(self, params: SceneParams, fx_rng: np.random.Generator, effects: bool = True):
        """``render_frame(params, style, fx_rng, effects)`` (no distractors, no twin): (rgb uint8
        (H,W,3), mask uint8 (H,W) 0/255, geometry dict)."""
        return render_frame(params, self.style, fx_rng, effects, background=self.background(params), faces=self._faces)


def render_mask(params: SceneParams) -> tuple:
    """The renderer's ground-truth liquid mask (uint8 (H,W), 255 = liquid) and geometry, without
    drawing the picture."""
    geo = scene_geometry(params)
    if not params.pouring:
        return np.zeros((params.height, params.width), np.uint8), geo
    return stream_mask(stream_pixels(params, geo)[0]), geo
