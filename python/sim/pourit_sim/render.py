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

from pourit_train.geometry import make_T, normalize, project
from pourit_train.render import (
    UP,
    SceneParams,
    box_faces,
    camera_effects,
    composite_liquid,
    container_faces,
    draw_faces,
    rasterize_stream,
    scene_geometry,
    texture,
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
        self._arm_faces = box_faces([0.07, 0.07, 0.45], style["arm_rgb"])

    def _background_parts(self, params: SceneParams, style: dict):
        # render_background up to (not including) the target's shadow
        H, W = params.height, params.width
        vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
        rays = np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(params.K).T
        R_base_from_camera = params.base_from_camera[:3, :3]
        o = params.base_from_camera[:3, 3]
        db = rays @ R_base_from_camera.T
        img = np.zeros((H, W, 3))
        seed = style["tex_seed"]
        with np.errstate(divide="ignore", invalid="ignore"):
            sw = (params.wall_x - o[0]) / db[..., 0]
            st = (params.table_z - o[2]) / db[..., 2]
        pw = o[None, None] + sw[..., None] * db
        wall = texture(style["wall"], pw[..., 1], pw[..., 2], style["wall_rgb"], seed)
        img[:] = wall
        img *= (0.75 + 0.35 * np.clip((pw[..., 2] - params.table_z) / 0.8, 0, 1))[..., None]
        pt = o[None, None] + st[..., None] * db
        on_table = (st > 0) & (pt[..., 0] <= params.table_front_x) & (pt[..., 0] >= params.wall_x)
        tab = texture(style["table"], pt[..., 0], pt[..., 1], style["table_rgb"], seed + 11)
        below = (~on_table) & (st > 0) & (pt[..., 0] > params.table_front_x)
        self._wall_img = img
        self._on_table = on_table
        self._table_xy_on = pt[..., :2][on_table]
        self._tab_on = tab[on_table]
        self._below = below
        self._below_rgb = np.array(style["table_rgb"]) * 0.25

    def _check(self, params: SceneParams):
        if (params.table_z, params.table_front_x, params.wall_x) != self._static or params.target.r_body != self._target_r_body \
                or not np.array_equal(params.base_from_camera, self._base_from_camera) or not np.array_equal(params.K, self.K):
            raise ValueError("FrameRenderer: the scene's camera, table, wall or target differs from the episode's")

    def background(self, params: SceneParams) -> np.ndarray:
        """``render_background(params, style)`` for this episode's camera and style."""
        self._check(params)
        img = self._wall_img.copy()
        # element for element the same arithmetic as render_background, on the table pixels only
        d = np.linalg.norm(self._table_xy_on - params.target_xy[None], axis=-1)
        sh = 1 - 0.45 * np.exp(-np.maximum(d - params.target.r_body * 0.9, 0) ** 2 / (2 * 0.015**2))
        img[self._on_table] = self._tab_on * sh[..., None]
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
        base_from_source = geo["base_from_source"]
        arm_len = 0.45
        a_dir = normalize(params.arm_dir)
        ax = normalize(np.cross(a_dir, UP)) if abs(a_dir[2]) < 0.99 else np.array([1.0, 0, 0])
        ay = np.cross(a_dir, ax)
        Rarm = np.stack([ax, ay, a_dir], 1)
        arm_centre = base_from_source[:3, 3] + a_dir * (arm_len / 2 + params.source.r_body * 0.8)
        Tarm = camera_from_base @ make_T(Rarm, arm_centre)
        draws.append((Tarm[2, 3] + 0.05, self._arm_faces, Tarm, True))
        draws.append((geo["camera_from_source"][2, 3], self._source_faces, geo["camera_from_source"],
                      style["source_material"]["kind"] != "glass"))
        for _, faces, T, cull in sorted(draws, key=lambda d: -d[0]):
            draw_faces(img, faces, T, params.K, light, ss=ss, cull=cull)
        base = np.asarray(img.reduce(ss), dtype=np.float64) / 255.0
        mask = np.zeros((H, W), np.uint8)
        if params.pouring:
            pts = geo["stream_cam"]
            ok = pts[:, 2] > 0.05
            uv = project(params.K, pts[ok])
            rpx = np.maximum(geo["stream_radius"][ok] * params.K[0, 0] / pts[ok, 2], 0.8)
            cov, off = rasterize_stream(uv, rpx, H, W)
            rmap = np.full((H, W), float(np.median(rpx)) if len(rpx) else 1.0)
            l2 = light[:2] / (np.linalg.norm(light[:2]) + 1e-9)
            base = composite_liquid(base, cov, off, rmap, style["liquid"], fx_rng, l2)
            mask = np.where(cov >= 0.5, 255, 0).astype(np.uint8)
        rgb = camera_effects(base, fx_rng) if effects else (np.clip(base, 0, 1) * 255 + 0.5).astype(np.uint8)
        return rgb, mask, geo


def render_mask(params: SceneParams) -> tuple:
    """The renderer's ground-truth liquid mask (uint8 (H,W), 255 = liquid) and geometry, without
    drawing the picture."""
    geo = scene_geometry(params)
    mask = np.zeros((params.height, params.width), np.uint8)
    if params.pouring:
        pts = geo["stream_cam"]
        ok = pts[:, 2] > 0.05
        uv = project(params.K, pts[ok])
        rpx = np.maximum(geo["stream_radius"][ok] * params.K[0, 0] / pts[ok, 2], 0.8)
        cov, _ = rasterize_stream(uv, rpx, params.height, params.width)
        mask = np.where(cov >= 0.5, 255, 0).astype(np.uint8)
    return mask, geo
