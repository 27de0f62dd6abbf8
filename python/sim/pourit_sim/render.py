"""The renderer's frames, faster for a fixed camera: ``FrameRenderer.render`` is
``pourit_train.render.render_frame`` (same steps, same order, same pixels: the tests check byte
equality) with the per-episode constant work done once.

In an episode the camera, the wall, the table and both containers' meshes do not change; only the
target's contact shadow on the table, the containers' poses and the stream do. The background's
procedural textures (two thirds of a frame's time) are therefore computed once, and each frame
multiplies only the table pixels by the shadow at the target's current position, exactly as
``render_background`` does.

``render_mask`` is the renderer's ground-truth mask alone (the stream's coverage >= 0.5), for the
oracle perception mode.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from pourit_train.geometry import make_T, normalize
from pourit_train.render import (
    UP,
    ARM_BOX_M,
    SceneParams,
    add_stream,
    background_layers,
    box_faces,
    camera_effects,
    camera_from_arm,
    container_faces,
    draw_faces,
    scene_geometry,
    stream_mask,
    stream_pixels,
    target_shadow,
)


class FrameRenderer:
    """Renders the frames of one episode (fixed camera, table, wall, containers and style)."""

    def __init__(self, base: SceneParams, style: dict):
        self.style = style
        self.K = base.K.copy()
        self.H, self.W = base.height, base.width
        self._base_from_camera = base.base_from_camera.copy()
        self._static = (base.table_z, base.table_front_x, base.wall_x)
        self._target_r_body = base.target.r_body
        self._background_parts(base, style)
        self._target_faces = container_faces(base.target, style["target_material"], None)
        self._source_faces = container_faces(base.source, style["source_material"],
                                             style["label_rgb"] if style["label_band"] else None)
        self._arm_faces = box_faces(ARM_BOX_M, style["arm_rgb"])

    def _background_parts(self, params: SceneParams, style: dict):
        # render_background's target-independent layers, on the table pixels only
        layers = background_layers(params, style)
        on_table = layers["on_table"]
        self._wall_img = layers["wall"]
        self._on_table = on_table
        self._table_xy_on = layers["table_xy"][on_table]
        self._tab_on = layers["table"][on_table]
        self._below = layers["below"]
        self._below_rgb = layers["below_rgb"]

    def _check(self, params: SceneParams):
        if (params.table_z, params.table_front_x, params.wall_x) != self._static or params.target.r_body != self._target_r_body \
                or not np.array_equal(params.base_from_camera, self._base_from_camera) or not np.array_equal(params.K, self.K):
            raise ValueError("FrameRenderer: the scene's camera, table, wall or target differs from the episode's")

    def background(self, params: SceneParams) -> np.ndarray:
        """``render_background(params, style)`` for this episode's camera and style."""
        self._check(params)
        img = self._wall_img.copy()
        # element for element the same arithmetic as render_background, on the table pixels only
        img[self._on_table] = self._tab_on * target_shadow(self._table_xy_on, params)[..., None]
        img[self._below] = self._below_rgb
        return img

    def render(self, params: SceneParams, fx_rng: np.random.Generator, effects: bool = True):
        """``render_frame(params, style, fx_rng, effects)`` (no distractors, no twin): (rgb uint8
        (H,W,3), mask uint8 (H,W) 0/255, geometry dict)."""
        H, W = params.height, params.width
        style = self.style
        geo = scene_geometry(params)
        bg = self.background(params)
        ss = 2
        img = Image.fromarray((np.clip(bg, 0, 1) * 255 + 0.5).astype(np.uint8)).resize((W * ss, H * ss), Image.BILINEAR)
        light = normalize(params.light_cam)
        camera_from_base = geo["camera_from_base"]
        Rt = np.stack([np.array([1.0, 0, 0]), UP, np.array([0, -1.0, 0])], 1)
        Tt = camera_from_base @ make_T(Rt, geo["base_from_target"][:3, 3])
        draws = [(Tt[2, 3], self._target_faces, Tt, style["target_material"]["kind"] != "glass")]
        Tarm = camera_from_arm(params, geo)
        draws.append((Tarm[2, 3] + 0.05, self._arm_faces, Tarm, True))
        draws.append((geo["camera_from_source"][2, 3], self._source_faces, geo["camera_from_source"],
                      style["source_material"]["kind"] != "glass"))
        for _, faces, T, cull in sorted(draws, key=lambda d: -d[0]):
            draw_faces(img, faces, T, params.K, light, ss=ss, cull=cull)
        base = np.asarray(img.reduce(ss), dtype=np.float64) / 255.0
        base, mask = add_stream(base, params, geo, style, fx_rng, light)
        rgb = camera_effects(base, fx_rng) if effects else (np.clip(base, 0, 1) * 255 + 0.5).astype(np.uint8)
        return rgb, mask, geo


def render_mask(params: SceneParams) -> tuple:
    """The renderer's ground-truth liquid mask (uint8 (H,W), 255 = liquid) and geometry, without
    drawing the picture."""
    geo = scene_geometry(params)
    if not params.pouring:
        return np.zeros((params.height, params.width), np.uint8), geo
    return stream_mask(stream_pixels(params, geo)[0]), geo
