"""The renderer's frames, faster for a fixed camera: ``FrameRenderer.render`` gives the bytes of
``pourit_train.render.render_frame(params, style, fx_rng, effects)`` (the image, the mask, and the
effects generator left in the same state; ``tests/test_world.py`` checks this on several frames of
moving episodes, before and while pouring, with and without the camera effects) in about a third
of the time of the previous version that only cached the textures (docs/sim.md, Budget).

In an episode the camera, the wall, the table and the meshes do not change; only the target's
contact shadow, the containers' poses and the stream do. Per episode: the background's layers,
the shadow-free background as uint8 and its 2x bilinear upsampling, and the meshes packed into
arrays (``faces``). Per frame, by stage:

- background: the shadow is computed only for the table points within ``SHADOW_REACH_M`` of the
  target (beyond, its factor is exactly 1.0), and only the pixels whose uint8 value changes are
  written; the upsampling is redone around them (bilinear is local: an integer-aligned crop gives
  the same interior pixels) and pasted into the cached one. A still target reuses the last frame's;
- meshes: ``faces.draw_packed_faces`` shades all faces of an object at once, in the same
  floating-point operations as ``meshes.draw_faces``, and pillow draws the same polygons;
- stream: ``stream_raster`` rasterises all discs at once (same per-pixel arithmetic; max and
  first-minimum reductions), ``frame_effects.liquid_pixels`` composites only the stream's pixels;
- camera effects: ``frame_effects.camera_effects_u8`` applies the gain by a per-channel table to
  the uint8 picture (the float picture is u8 / 255 outside the stream), then blur, noise and JPEG as
  the renderer does. The blur, the 691,200 normal draws of the noise and the JPEG round trip are
  now most of a frame.

``render_mask`` is the renderer's ground-truth mask alone (the stream's coverage >= 0.5), for the
oracle perception mode.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from pourit_train.geometry import UP, make_T, normalize
from pourit_train.raster import stream_mask
from pourit_train.render import (
    SUPERSAMPLING,
    background_from_layers,
    background_layers,
    camera_from_arm,
    scene_faces,
    target_shadow,
    to_uint8,
)
from pourit_train.scene import SceneParams, scene_geometry

from .faces import PackedFaces, draw_packed_faces
from .frame_effects import camera_effects_u8, liquid_pixels
from .stream_raster import stream_coverage

#: Table points farther than this beyond 0.9 x the target's radius get the shadow factor 1.0
#: exactly (``target_shadow``: 1 - 0.45 exp(-d^2 / (2 0.015^2)) is 1.0 in float64 once
#: 0.45 exp(...) <= 2^-54, i.e. from d = 0.1284 m on), so their pixels are the shadow-free
#: background's.
SHADOW_REACH_M = 0.14
#: Pixels (of the background) around a changed pixel whose 2x bilinear upsampling is redone, and
#: the extra input pixels the redone part reads (the filter reaches 1 input pixel).
UPSAMPLE_MARGIN, UPSAMPLE_READ = 2, 2
#: Supersampled pixels around the drawn polygons' bounding box that may be filled.
POLYGON_MARGIN = 2


def _box_union(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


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
        self._packed = {k: PackedFaces(v) for k, v in self._faces.items()}
        # the background without the target's shadow (the table's factor 1.0), uint8, and its
        # 2x upsampling, reduced back
        lay = self._layers
        img = lay["wall"].copy()
        img[lay["on_table"]] = lay["table"]
        img[lay["below"]] = lay["below_rgb"]
        self._bg_u8 = to_uint8(img)
        # the table's pixels (flat index, base x/y, texture) sorted by x, so the points near the
        # target in x are a slice
        by_x = np.argsort(lay["table_xy"][:, 0], kind="stable")
        self._table_index = np.flatnonzero(lay["on_table"])[by_x]
        self._table_xy = np.ascontiguousarray(lay["table_xy"][by_x])
        self._table_x = self._table_xy[:, 0].copy()
        self._table_rgb = np.ascontiguousarray(lay["table"][by_x])
        self._table_u8 = self._bg_u8.reshape(-1, 3)[self._table_index]
        self._last_background = (None, None)
        ss = SUPERSAMPLING
        self._up_u8 = np.asarray(Image.fromarray(self._bg_u8).resize((self.W * ss, self.H * ss), Image.BILINEAR))
        self._plain_lut = to_uint8(np.arange(256, dtype=np.float64) / 255.0)

    def _check(self, params: SceneParams):
        if (params.table_z, params.table_front_x, params.wall_x) != self._static or params.target.r_body != self._target_r_body \
                or not np.array_equal(params.base_from_camera, self._base_from_camera) or not np.array_equal(params.K, self.K):
            raise ValueError("FrameRenderer: the scene's camera, table, wall or target differs from the episode's")

    def background(self, params: SceneParams) -> np.ndarray:
        """``render_background(params, style)`` for this episode's camera and style (float RGB)."""
        self._check(params)
        return background_from_layers(self._layers, params)

    def _background_u8(self, params: SceneParams):
        """``to_uint8(render_background(params, style))`` and the bounding box (x0, y0, x1, y1,
        exclusive) of the pixels where it differs from the shadow-free background (None: nowhere)."""
        last_xy, last = self._last_background
        if last_xy is not None and np.array_equal(last_xy, params.target_xy):
            return last
        reach = 0.9 * params.target.r_body + SHADOW_REACH_M
        # the table points within ``reach`` of the target in x (a slice), then in y: a superset of
        # those whose shadow factor is not 1.0 (the others keep the shadow-free pixels)
        lo, hi = np.searchsorted(self._table_x, [params.target_xy[0] - reach, params.target_xy[0] + reach])
        xy = self._table_xy[lo:hi]
        near = np.flatnonzero(np.abs(xy[:, 1] - params.target_xy[1]) < reach)
        shaded = to_uint8(self._table_rgb[lo:hi][near] * target_shadow(xy[near], params)[..., None])
        idx = self._table_index[lo:hi][near]
        neq = shaded != self._table_u8[lo:hi][near]
        changed = neq[:, 0] | neq[:, 1] | neq[:, 2]
        if not changed.any():
            out = (self._bg_u8, None)
        else:
            idx, shaded = idx[changed], shaded[changed]
            u8 = self._bg_u8.copy()
            u8.reshape(-1, 3)[idx] = shaded
            rows, cols = idx // self.W, idx % self.W
            out = (u8, (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1))
        self._last_background = (params.target_xy.copy(), out)
        return out

    def _upsampled(self, bg_u8: np.ndarray, box):
        """The 2x bilinear upsampling of ``bg_u8`` (as ``draw_objects`` makes it), redone only
        around ``box`` (where ``bg_u8`` differs from the shadow-free background) and pasted into
        the cached one; also the redone part's box in supersampled pixels."""
        if box is None:
            return self._up_u8.copy(), None
        ss, H, W = SUPERSAMPLING, self.H, self.W
        x0, y0 = max(box[0] - UPSAMPLE_MARGIN, 0), max(box[1] - UPSAMPLE_MARGIN, 0)
        x1, y1 = min(box[2] + UPSAMPLE_MARGIN, W), min(box[3] + UPSAMPLE_MARGIN, H)
        rx0, ry0 = max(x0 - UPSAMPLE_READ, 0), max(y0 - UPSAMPLE_READ, 0)
        rx1, ry1 = min(x1 + UPSAMPLE_READ, W), min(y1 + UPSAMPLE_READ, H)
        part = Image.fromarray(bg_u8[ry0:ry1, rx0:rx1]).resize(((rx1 - rx0) * ss, (ry1 - ry0) * ss), Image.BILINEAR)
        up = self._up_u8.copy()
        up[y0 * ss:y1 * ss, x0 * ss:x1 * ss] = np.asarray(part)[(y0 - ry0) * ss:(y1 - ry0) * ss, (x0 - rx0) * ss:(x1 - rx0) * ss]
        return up, (x0 * ss, y0 * ss, x1 * ss, y1 * ss)

    def _objects_u8(self, params: SceneParams, geo: dict, light) -> np.ndarray:
        """``draw_objects`` (the target, the arm and the source over the background), as uint8:
        its float result is this / 255."""
        style, ss = self.style, SUPERSAMPLING
        bg_u8, box = self._background_u8(params)
        up, _ = self._upsampled(bg_u8, box)
        img = Image.fromarray(up)
        camera_from_base = geo["camera_from_base"]
        R_base_from_target_mesh = np.stack([np.array([1.0, 0, 0]), UP, np.array([0, -1.0, 0])], 1)
        camera_from_target_mesh = camera_from_base @ make_T(R_base_from_target_mesh, geo["base_from_target"][:3, 3])
        camera_from_arm_box = camera_from_arm(params, geo)
        draws = [(camera_from_target_mesh[2, 3], "target", camera_from_target_mesh, style["target_material"]["kind"] != "glass"),
                 (camera_from_arm_box[2, 3] + 0.05, "arm", camera_from_arm_box, True),
                 (geo["camera_from_source"][2, 3], "source", geo["camera_from_source"], style["source_material"]["kind"] != "glass")]
        for _, key, camera_from_object, cull in sorted(draws, key=lambda d: -d[0]):
            draw_packed_faces(ImageDraw.Draw(img, "RGBA"), self._packed[key], camera_from_object, params.K, light, ss=ss, cull=cull)
        return np.asarray(img.reduce(ss))

    def render(self, params: SceneParams, fx_rng: np.random.Generator, effects: bool = True):
        """``render_frame(params, style, fx_rng, effects)`` (no distractors, no twin): (rgb uint8
        (H,W,3), mask uint8 (H,W) 0/255, geometry dict)."""
        self._check(params)
        geo = scene_geometry(params)
        light = normalize(params.light_cam)
        u8 = self._objects_u8(params, geo, light)
        liquid, mask = None, np.zeros((self.H, self.W), np.uint8)
        if params.pouring:
            cov, off, rpx = stream_coverage(params.K, geo["stream_cam"], geo["stream_radius"], self.H, self.W)
            l2 = light[:2] / (np.linalg.norm(light[:2]) + 1e-9)
            liquid = liquid_pixels(u8, cov, off, rpx, self.style["liquid"], fx_rng, l2)
            mask = stream_mask(cov)
        if effects:
            return camera_effects_u8(u8, liquid, fx_rng), mask, geo
        rgb = self._plain_lut[u8]
        if liquid is not None:
            rgb[liquid[0], liquid[1]] = to_uint8(liquid[2])
        return rgb, mask, geo


def render_mask(params: SceneParams) -> tuple:
    """The renderer's ground-truth liquid mask (uint8 (H,W), 255 = liquid) and geometry, without
    drawing the picture."""
    geo = scene_geometry(params)
    if not params.pouring:
        return np.zeros((params.height, params.width), np.uint8), geo
    return stream_mask(stream_coverage(params.K, geo["stream_cam"], geo["stream_radius"], params.height, params.width)[0]), geo
