"""The scene renderer: one frame of a synthetic pouring scene (``scene.SceneParams``) with its exact
ground truth, numpy + pillow only.

``render_frame`` draws, in this order: the background (textured wall and table, ray cast per
pixel, ``textures``; the target's soft contact shadow on the table), the target container, the
robot arm and the source container (shaded meshes, painter's algorithm, 2x supersampled, opaque
or glass: ``meshes``), optional distractors (``distractors``), the liquid (the ground-truth stream
of ``scene.scene_geometry`` rasterised by ``raster`` and composited by ``liquid``: refracted
background, highlights, faint tint, or coloured with partial alpha) and the camera's effects
(``camera_effects``: gain, blur, sensor noise, JPEG round trip). The mask is the stream's
coverage >= 0.5. Same inputs -> byte-identical pixels.

The parts that do not change while only the poses move (the background layers and the meshes)
can be made once and passed in (``background``, ``faces``), as the simulator's ``FrameRenderer``
does. The dataset and sequence writers are ``dataset`` and ``sequence``, the ``pourit-render``
command ``render_cli``.
"""

from __future__ import annotations

import copy

import numpy as np
from PIL import Image

from .camera_effects import camera_effects
from .distractors import draw_distractors
from .geometry import UP, make_T, normalize
from .liquid import composite_liquid
from .meshes import box_faces, container_faces, draw_faces
from .raster import stream_coverage, stream_mask
from .scene import SceneParams, scene_geometry
from .textures import texture

ARM_BOX_M = [0.07, 0.07, 0.45]  # the robot arm drawn as a box: width, depth, length (m)
SUPERSAMPLING = 2  # the meshes are drawn at this many times the image's resolution


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Float RGB in [0, 1] (clipped) -> uint8, rounded."""
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


# ----------------------------------------------------------------------------------------------
# Background
def background_layers(params: SceneParams, style: dict) -> dict:
    """The background's parts that do not depend on the target: the lit wall image (H,W,3), the
    table's pixels (``on_table`` mask), their base x/y (``table_xy``, N,2) and texture (``table``,
    N,3), and the table's dark front face (``below`` mask, ``below_rgb``)."""
    H, W = params.height, params.width
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(params.K).T
    R_base_from_camera = params.base_from_camera[:3, :3]
    o = params.base_from_camera[:3, 3]
    db = rays @ R_base_from_camera.T
    img = np.zeros((H, W, 3))
    seed = style["tex_seed"]
    # wall x = wall_x
    with np.errstate(divide="ignore", invalid="ignore"):
        sw = (params.wall_x - o[0]) / db[..., 0]
        st = (params.table_z - o[2]) / db[..., 2]
    pw = o[None, None] + sw[..., None] * db
    wall = texture(style["wall"], pw[..., 1], pw[..., 2], style["wall_rgb"], seed)
    img[:] = wall
    # vertical gradient on the wall (lighting fall-off)
    img *= (0.75 + 0.35 * np.clip((pw[..., 2] - params.table_z) / 0.8, 0, 1))[..., None]
    pt = o[None, None] + st[..., None] * db
    on_table = (st > 0) & (pt[..., 0] <= params.table_front_x) & (pt[..., 0] >= params.wall_x)
    tab = texture(style["table"], pt[..., 0], pt[..., 1], style["table_rgb"], seed + 11)
    # front face of the table below its edge (dark), then the floor
    below = (~on_table) & (st > 0) & (pt[..., 0] > params.table_front_x)
    return {"wall": img, "on_table": on_table, "table_xy": pt[..., :2][on_table], "table": tab[on_table],
            "below": below, "below_rgb": np.array(style["table_rgb"]) * 0.25}


def target_shadow(table_xy: np.ndarray, params: SceneParams) -> np.ndarray:
    """The target's soft contact shadow: the brightness factor at table points ``table_xy`` (...,2)."""
    d = np.linalg.norm(table_xy - params.target_xy, axis=-1)
    return 1 - 0.45 * np.exp(-np.maximum(d - params.target.r_body * 0.9, 0) ** 2 / (2 * 0.015**2))


def background_from_layers(layers: dict, params: SceneParams) -> np.ndarray:
    """The background image (float RGB, H,W,3) from ``background_layers`` and the target's
    position in ``params`` (its shadow on the table)."""
    img = layers["wall"].copy()
    img[layers["on_table"]] = layers["table"] * target_shadow(layers["table_xy"], params)[..., None]
    img[layers["below"]] = layers["below_rgb"]
    return img


def render_background(params: SceneParams, style: dict) -> np.ndarray:
    """The background image (float RGB, H,W,3): wall, table with the target's shadow, table front."""
    return background_from_layers(background_layers(params, style), params)


# ----------------------------------------------------------------------------------------------
# Solid objects
def scene_faces(params: SceneParams, style: dict) -> dict:
    """The meshes of the target, the arm and the source (``meshes`` faces, object frames): they
    depend on the containers and the style only, not on the poses."""
    return {"target": container_faces(params.target, style["target_material"], None),
            "arm": box_faces(ARM_BOX_M, style["arm_rgb"]),
            "source": container_faces(params.source, style["source_material"],
                                      style["label_rgb"] if style["label_band"] else None)}


def camera_from_arm(params: SceneParams, geo: dict) -> np.ndarray:
    """The arm box's pose in the camera: from the source container towards ``params.arm_dir``."""
    arm_len = ARM_BOX_M[2]
    a_dir = normalize(params.arm_dir)
    ax = normalize(np.cross(a_dir, UP)) if abs(a_dir[2]) < 0.99 else np.array([1.0, 0, 0])
    ay = np.cross(a_dir, ax)
    R_base_from_arm = np.stack([ax, ay, a_dir], 1)
    arm_centre = geo["base_from_source"][:3, 3] + a_dir * (arm_len / 2 + params.source.r_body * 0.8)
    return geo["camera_from_base"] @ make_T(R_base_from_arm, arm_centre)


def draw_objects(bg: np.ndarray, params: SceneParams, style: dict, geo: dict, faces: dict, light) -> np.ndarray:
    """The target, the arm and the source drawn far to near over the background ``bg``: float RGB."""
    H, W, ss = params.height, params.width, SUPERSAMPLING
    img = Image.fromarray(to_uint8(bg)).resize((W * ss, H * ss), Image.BILINEAR)
    camera_from_base = geo["camera_from_base"]
    # target container (axis = base z); its object frame for drawing: y = up
    R_base_from_target_mesh = np.stack([np.array([1.0, 0, 0]), UP, np.array([0, -1.0, 0])], 1)  # columns x, y=up, z
    camera_from_target_mesh = camera_from_base @ make_T(R_base_from_target_mesh, geo["base_from_target"][:3, 3])
    # arm: a box from the source container towards arm_dir
    camera_from_arm_box = camera_from_arm(params, geo)
    draws = [(camera_from_target_mesh[2, 3], faces["target"], camera_from_target_mesh,
              style["target_material"]["kind"] != "glass"),
             (camera_from_arm_box[2, 3] + 0.05, faces["arm"], camera_from_arm_box, True),
             (geo["camera_from_source"][2, 3], faces["source"], geo["camera_from_source"],
              style["source_material"]["kind"] != "glass")]
    for _, object_faces, camera_from_object, cull in sorted(draws, key=lambda d: -d[0]):
        draw_faces(img, object_faces, camera_from_object, params.K, light, ss=ss, cull=cull)
    return np.asarray(img.reduce(ss), dtype=np.float64) / 255.0


# ----------------------------------------------------------------------------------------------
# The liquid
def stream_pixels(params: SceneParams, geo: dict) -> tuple:
    """The stream's disc coverage (H,W) in [0,1], sub-pixel offsets, and disc radii (px)."""
    return stream_coverage(params.K, geo["stream_cam"], geo["stream_radius"], params.height, params.width)


def add_stream(base: np.ndarray, params: SceneParams, geo: dict, style: dict, fx_rng: np.random.Generator, light):
    """The liquid composited over ``base`` (float RGB) and its mask, when the scene pours."""
    H, W = params.height, params.width
    if not params.pouring:
        return base, np.zeros((H, W), np.uint8)
    cov, off, rpx = stream_pixels(params, geo)
    l2 = light[:2] / (np.linalg.norm(light[:2]) + 1e-9)
    return composite_liquid(base, cov, off, rpx, style["liquid"], fx_rng, l2), stream_mask(cov)


# ----------------------------------------------------------------------------------------------
def render_frame(params: SceneParams, style: dict, fx_rng: np.random.Generator, effects: bool = True,
                 distractors: list | None = None, twin: bool = False, background: np.ndarray | None = None,
                 faces: dict | None = None):
    """Render one frame. Returns (rgb uint8 (H,W,3), mask uint8 (H,W) 0/255, geometry dict).

    ``distractors`` (from :func:`distractors.sample_distractors`) are drawn into the scene before
    the liquid. With ``twin`` the geometry dict also holds ``twin_rgb``: the same frame (scene,
    poses, lighting, distractors, blur, noise and JPEG quality) with the stream left out, so that
    the only difference between the two images is the liquid. ``background`` (what
    :func:`render_background` gives for ``params``) and ``faces`` (:func:`scene_faces`) may be given
    when they are already known; the pixels are the same."""
    geo = scene_geometry(params)
    bg = render_background(params, style) if background is None else background
    light = normalize(params.light_cam)
    base = draw_objects(bg, params, style, geo, scene_faces(params, style) if faces is None else faces, light)
    if distractors:
        base = draw_distractors(base, distractors)
    dry = base
    base, mask = add_stream(base, params, geo, style, fx_rng, light)
    twin_rng = copy.deepcopy(fx_rng)
    rgb = camera_effects(base, fx_rng) if effects else to_uint8(base)
    if twin:
        geo["twin_rgb"] = camera_effects(dry, twin_rng) if effects else to_uint8(dry)
    return rgb, mask, geo
