"""Deterministic synthetic pouring scenes with exact ground truth (numpy + pillow only).

Geometry (all in metres, from first principles):
- camera intrinsics K (default: the real frames' K, 480x480) and a hand-eye transform
  base_from_camera (default: the real frames', jittered per frame); robot base +z is up, gravity
  is -z;
- a table plane z = table_z in the base frame, a wall plane behind it;
- a target container standing on the table (surface of revolution, axis = base z);
- a source container held by the robot, tilted. Its object frame (camera_from_source, object ->
  camera, as in the example files' _Tobj2cam.txt) has the origin at the container's centre, the
  neck axis (bottom -> mouth) as the object's +y column and the tilt axis as the object's z column
  (the paper's Fig. 4 and the reference lifting code: the plane normal is z with its gravity
  component removed). z is kept horizontal up to a small random roll about the neck axis and its
  sign is random (so both handednesses of the pose estimator's frame appear), x = y cross z;
- the stream leaves the lowest point of the mouth rim (projected onto the lifting plane) with an
  initial velocity along the neck axis (projected onto the plane) and falls ballistically under
  gravity. Every ground-truth stream point lies exactly in the runtime's lifting plane (through t,
  normal n = z - (z.g) g). Its width follows mass continuity (diameter ~ v^-1/2, so it thins as it
  accelerates), with a small in-plane wobble. It ends where it enters the target's mouth, hits
  the target's wall, or reaches the table: that is the landing point.

Appearance is procedural: textured wall and table (world-space textures, ray cast per pixel),
shaded containers (painter's algorithm over a revolved mesh, 2x supersampled, opaque or glass),
a robot arm, transparent liquids (refracted background, highlights, faint tint) or coloured ones
with partial alpha, lighting, blur, sensor noise and a JPEG round trip.

"seen" and "unseen" splits use disjoint container shapes, container colours, liquids, wall and
table textures. Same seed -> byte-identical files.
"""

from __future__ import annotations

import argparse
import copy
import io
import json
import math
import os
import pickle
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

from .geometry import (
    DEFAULT_K,
    DEFAULT_BASE_FROM_CAMERA,
    gravity_up_cam,
    inv_T,
    lifting_plane,
    make_T,
    normalize,
    project,
    rot_axis_angle,
    transform,
    write_matrix_txt,
)

RENDER_VERSION = 2
G = 9.81
UP = np.array([0.0, 0.0, 1.0])

# ----------------------------------------------------------------------------------------------
# Split vocabularies (disjoint between seen and unseen)
SHAPES = {
    "seen": ["cup", "bottle", "bowl", "jar"],
    "unseen": ["tumbler", "flask", "basin", "jug"],
}
LIQUIDS = {
    # name: (kind, rgb, alpha)
    "water": ("clear", (0.97, 0.99, 1.0), 0.9),
    "juice": ("colour", (1.0, 0.58, 0.08), 0.85),
    "milk": ("colour", (0.96, 0.95, 0.92), 0.93),
    "cola": ("colour", (0.28, 0.13, 0.06), 0.9),
    "sparkling": ("clear", (0.92, 0.98, 1.0), 0.9),
    "tea": ("colour", (0.78, 0.46, 0.14), 0.6),
    "wine": ("colour", (0.45, 0.04, 0.10), 0.85),
    "smoothie": ("colour", (0.46, 0.70, 0.25), 0.92),
}
LIQUID_SPLIT = {"seen": ["water", "juice", "milk", "cola"], "unseen": ["sparkling", "tea", "wine", "smoothie"]}
WALLS = {"seen": ["curtain", "plain", "stripes"], "unseen": ["bricks", "blotches"]}
TABLES = {"seen": ["marble", "wood", "plain"], "unseen": ["checker", "granite"]}
# container colours: hue bins of 30 degrees, even bins seen, odd bins unseen; greys/whites seen,
# black unseen; clear glass seen, amber glass unseen.


def _rng(*keys) -> np.random.Generator:
    return np.random.default_rng([int(k) for k in keys])


def _hsv(h, s, v):
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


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
    return {"kind": "opaque", "rgb": _hsv(h, rng.uniform(0.35, 0.9), rng.uniform(0.45, 0.95))}


def sample_style(rng, split: str) -> dict:
    return {
        "split": split,
        "source_shape": str(rng.choice(SHAPES[split])),
        "target_shape": str(rng.choice(SHAPES[split])),
        "source_material": sample_material(rng, split),
        "target_material": sample_material(rng, split),
        "label_band": bool(rng.random() < 0.5),
        "label_rgb": _hsv(rng.random(), rng.uniform(0, 0.8), rng.uniform(0.5, 1.0)),
        "liquid": str(rng.choice(LIQUID_SPLIT[split])),
        "wall": str(rng.choice(WALLS[split])),
        "table": str(rng.choice(TABLES[split])),
        "wall_rgb": _hsv(rng.random(), rng.uniform(0, 0.5), rng.uniform(0.05, 0.75)),
        "table_rgb": _hsv(rng.random(), rng.uniform(0, 0.5), rng.uniform(0.1, 0.8)),
        "arm_rgb": [(0.92, 0.92, 0.9), (0.7, 0.72, 0.75), (0.2, 0.2, 0.22)][int(rng.integers(0, 3))],
        "tex_seed": int(rng.integers(0, 2**31)),
    }


# ----------------------------------------------------------------------------------------------
# Container shapes: radius profile r(s), s in [0,1] from bottom to mouth, relative to r_body.
def profile(shape: str, s: np.ndarray, neck: float) -> np.ndarray:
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


# ----------------------------------------------------------------------------------------------
# Scene geometry
@dataclass
class SceneParams:
    K: np.ndarray
    width: int
    height: int
    base_from_camera: np.ndarray
    table_z: float
    table_front_x: float
    wall_x: float
    target: Container
    target_xy: np.ndarray
    source: Container
    pour_dir: np.ndarray  # horizontal unit vector (base) the neck tilts towards
    tilt: float  # radians from upright
    roll: float  # radians, rotation about the neck axis (makes z not exactly horizontal)
    z_sign: float
    source_t_base: np.ndarray
    pouring: bool
    v0: float
    w0: float  # stream diameter at the lip (m)
    wobble_amp: float
    wobble_freq: float
    wobble_phase: float
    arm_dir: np.ndarray
    light_cam: np.ndarray
    extra: dict = field(default_factory=dict)


def source_rotation_base(pour_dir, tilt, roll, z_sign) -> np.ndarray:
    """Columns x, y (neck), z (tilt axis) of the source container's frame in the base frame."""
    e = normalize(pour_dir)
    zax = normalize(np.cross(UP, e))
    y = math.cos(tilt) * UP + math.sin(tilt) * e
    # roll about the neck axis: z is then no longer exactly horizontal
    Rr = rot_axis_angle(y, roll)
    zax = Rr @ zax
    zax = z_sign * zax
    x = np.cross(y, zax)
    return np.stack([x, y, zax], axis=1)


def lip_point_obj(src: Container, R_base_from_source: np.ndarray) -> np.ndarray:
    """Lowest point of the mouth rim (object frame)."""
    y_top = src.height / 2
    rm = src.mouth_radius
    ang = np.linspace(0, 2 * np.pi, 361)[:-1]
    rim = np.stack([rm * np.cos(ang), np.full_like(ang, y_top), rm * np.sin(ang)], 1)
    heights = rim @ R_base_from_source.T @ UP
    return rim[int(np.argmin(heights))]


def stream_curve(params: SceneParams, base_from_source: np.ndarray, dt: float = 0.0005, t_max: float = 1.0):
    """Ballistic stream in the lifting plane, base frame. Returns dict with points, radii, landing."""
    R = base_from_source[:3, :3]
    t0 = base_from_source[:3, 3]
    n = R[:, 2] - np.dot(R[:, 2], UP) * UP
    n = normalize(n)
    lip = transform(base_from_source, lip_point_obj(params.source, R)[None])[0]
    lip = lip - np.dot(lip - t0, n) * n  # onto the plane
    d = R[:, 1] - np.dot(R[:, 1], n) * n
    d = normalize(d)
    v0 = params.v0 * d
    ts = np.arange(0.0, t_max, dt)
    pts = lip[None] + ts[:, None] * v0[None] + 0.5 * ts[:, None] ** 2 * np.array([0, 0, -G])[None]
    vel = v0[None] + ts[:, None] * np.array([0, 0, -G])[None]
    speed = np.linalg.norm(vel, axis=1)
    # landing
    tgt = params.target
    mouth_z = params.table_z + tgt.height
    hd = np.linalg.norm(pts[:, :2] - params.target_xy[None], axis=1)
    end, kind = len(ts) - 1, "none"
    for i in range(1, len(ts)):
        z = pts[i, 2]
        if pts[i - 1, 2] >= mouth_z > z and hd[i] < tgt.mouth_radius:
            end, kind = i, "target"
            break
        if z < mouth_z and z > params.table_z:
            s = (z - params.table_z) / tgt.height
            if hd[i] < float(tgt.radius(s)):
                end, kind = i, "target_wall"
                break
        if z <= params.table_z:
            end, kind = i, "table"
            break
    pts, speed = pts[: end + 1], speed[: end + 1]
    # in-plane wobble perpendicular to the curve's direction
    tang = np.gradient(pts, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True) + 1e-12
    perp = np.cross(n[None], tang)
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    amp = params.wobble_amp * np.clip(arc / 0.03, 0, 1)
    pts = pts + perp * (amp * np.sin(params.wobble_freq * arc + params.wobble_phase))[:, None]
    radius = 0.5 * params.w0 * np.sqrt(params.v0 / np.maximum(speed, 1e-6))
    return {"points": pts, "radius": radius, "landing": pts[-1].copy(), "landing_kind": kind,
            "plane_normal": n, "lip": lip, "arc_length": float(arc[-1])}


def place_source_for_pour(params: SceneParams, offset_xy, drop: float) -> np.ndarray:
    """Source container origin (base) so the ballistic stream crosses the target's mouth plane at
    target centre + offset_xy, the lip being ``drop`` metres above the mouth."""
    R = source_rotation_base(params.pour_dir, params.tilt, params.roll, params.z_sign)
    base_from_source = make_T(R, np.zeros(3))
    n = normalize(R[:, 2] - np.dot(R[:, 2], UP) * UP)
    lip = R @ lip_point_obj(params.source, R)
    lip = lip - np.dot(lip, n) * n
    d = normalize(R[:, 1] - np.dot(R[:, 1], n) * n)
    vz = params.v0 * d[2]
    # solve lip_z + vz t - g t^2/2 = lip_z - drop
    tt = (vz + math.sqrt(vz * vz + 2 * G * drop)) / G
    disp = params.v0 * d * tt + 0.5 * tt * tt * np.array([0, 0, -G])
    cross = lip + disp
    mouth = np.array([params.target_xy[0] + offset_xy[0], params.target_xy[1] + offset_xy[1],
                      params.table_z + params.target.height])
    del base_from_source
    return mouth - cross


def scene_geometry(params: SceneParams) -> dict:
    """All poses and the ground-truth stream for one frame."""
    R_src = source_rotation_base(params.pour_dir, params.tilt, params.roll, params.z_sign)
    base_from_source = make_T(R_src, params.source_t_base)
    camera_from_base = inv_T(params.base_from_camera)
    camera_from_source = camera_from_base @ base_from_source
    base_from_target = make_T(np.eye(3), [params.target_xy[0], params.target_xy[1], params.table_z + params.target.height / 2])
    camera_from_target = camera_from_base @ base_from_target
    geo = {"base_from_source": base_from_source, "camera_from_source": camera_from_source, "base_from_target": base_from_target,
           "camera_from_target": camera_from_target, "camera_from_base": camera_from_base}
    if params.pouring:
        st = stream_curve(params, base_from_source)
        geo["stream_base"] = st["points"]
        geo["stream_cam"] = transform(camera_from_base, st["points"])
        geo["stream_radius"] = st["radius"]
        geo["landing_base"] = st["landing"]
        geo["landing_cam"] = transform(camera_from_base, st["landing"][None])[0]
        geo["landing_kind"] = st["landing_kind"]
    return geo


# ----------------------------------------------------------------------------------------------
# Procedural textures (world coordinates in metres)
def _noise(seed: int, a: np.ndarray, b: np.ndarray, scale: float, octaves: int = 3) -> np.ndarray:
    out = np.zeros_like(a, dtype=np.float64)
    amp, tot = 1.0, 0.0
    g = 64
    for o in range(octaves):
        grid = _rng(seed, o).random((g, g))
        x = a * scale * (2**o)
        y = b * scale * (2**o)
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = x - x0, y - y0
        fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
        i0, j0 = x0.astype(np.int64) % g, y0.astype(np.int64) % g
        i1, j1 = (i0 + 1) % g, (j0 + 1) % g
        v = (grid[i0, j0] * (1 - fx) * (1 - fy) + grid[i1, j0] * fx * (1 - fy)
             + grid[i0, j1] * (1 - fx) * fy + grid[i1, j1] * fx * fy)
        out += amp * v
        tot += amp
        amp *= 0.5
    return out / tot


def texture(kind: str, a, b, rgb, seed: int) -> np.ndarray:
    rgb = np.asarray(rgb, dtype=np.float64)
    n = _noise(seed, a, b, 8.0, 3)
    if kind == "plain":
        f = 0.85 + 0.3 * n
        return np.clip(rgb[None, None] * f[..., None], 0, 1)
    if kind == "curtain":
        fold = 0.55 + 0.45 * np.sin(a * 60 + 3 * _noise(seed + 1, a, b, 3.0, 2))
        return np.clip(rgb[None, None] * 0.5 * (0.6 + 0.6 * fold)[..., None] * (0.9 + 0.2 * n)[..., None], 0, 1)
    if kind == "stripes":
        st = (np.floor(a * 12 + 0.0) % 2)[..., None]
        c2 = 1 - 0.7 * rgb
        return np.clip((rgb * st + c2 * (1 - st)) * (0.9 + 0.2 * n)[..., None], 0, 1)
    if kind == "bricks":
        row = np.floor(b * 14)
        off = (row % 2) * 0.5
        col = a * 7 + off
        mortar = ((b * 14 - row) < 0.1) | ((col - np.floor(col)) < 0.05)
        base = np.array([0.55, 0.25, 0.18]) * (0.7 + 0.6 * rgb.mean())
        c = base[None, None] * (0.8 + 0.4 * _noise(seed + 2, np.floor(col), row, 0.9, 1))[..., None]
        c[mortar] = [0.75, 0.73, 0.7]
        return np.clip(c * (0.9 + 0.2 * n)[..., None], 0, 1)
    if kind == "blotches":
        m = _noise(seed + 3, a, b, 4.0, 3)
        c2 = np.array(_hsv((seed % 97) / 97.0, 0.6, 0.7))
        t = np.clip((m - 0.45) * 8, 0, 1)[..., None]
        return np.clip(rgb * (1 - t) + c2 * t, 0, 1)
    if kind == "marble":
        turb = _noise(seed + 4, a, b, 3.0, 4)
        vein = np.abs(np.sin(a * 25 + b * 11 + 9 * turb)) ** 18
        base = rgb * 0.35
        return np.clip(base[None, None] * (0.9 + 0.2 * n)[..., None] + vein[..., None] * 0.8, 0, 1)
    if kind == "wood":
        ring = np.sin((a + 0.04 * _noise(seed + 5, a, b * 0.2, 6.0, 3)) * 180)
        c1 = np.array([0.55, 0.35, 0.18]) * (0.6 + 0.5 * rgb.mean())
        return np.clip(c1[None, None] * (0.8 + 0.2 * ring + 0.15 * n)[..., None], 0, 1)
    if kind == "checker":
        ch = ((np.floor(a * 20) + np.floor(b * 20)) % 2)[..., None]
        c2 = np.array([0.95, 0.95, 0.95])
        return np.clip((rgb * ch + c2 * (1 - ch)) * (0.92 + 0.16 * n)[..., None], 0, 1)
    if kind == "granite":
        speck = (_noise(seed + 6, a, b, 150.0, 1) > 0.7).astype(np.float64)
        c = rgb * 0.6 * (0.8 + 0.4 * n)[..., None] * (1 - 0.4 * speck[..., None]) + 0.25 * speck[..., None] * (_noise(seed + 7, a, b, 90, 1) > 0.6)[..., None]
        return np.clip(c, 0, 1)
    raise ValueError(kind)


def background_layers(params: SceneParams, style: dict) -> dict:
    """The background's parts that do not depend on the target: the lit wall image (H,W,3), the
    table's pixels (``on_table`` mask), their base x/y (``table_xy``, H,W,2) and texture
    (``table``), and the table's dark front face (``below`` mask, ``below_rgb``)."""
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
    return {"wall": img, "on_table": on_table, "table_xy": pt[..., :2], "table": tab, "below": below,
            "below_rgb": np.array(style["table_rgb"]) * 0.25}


def target_shadow(table_xy: np.ndarray, params: SceneParams) -> np.ndarray:
    """The target's soft contact shadow: the brightness factor at table points ``table_xy`` (...,2)."""
    d = np.linalg.norm(table_xy - params.target_xy, axis=-1)
    return 1 - 0.45 * np.exp(-np.maximum(d - params.target.r_body * 0.9, 0) ** 2 / (2 * 0.015**2))


def render_background(params: SceneParams, style: dict) -> np.ndarray:
    layers = background_layers(params, style)
    img, on_table = layers["wall"], layers["on_table"]
    tab = layers["table"] * target_shadow(layers["table_xy"], params)[..., None]
    img[on_table] = tab[on_table]
    img[layers["below"]] = layers["below_rgb"]
    return img


# ----------------------------------------------------------------------------------------------
# Meshes and painter's-algorithm rendering
def container_faces(c: Container, material: dict, label: tuple | None, n_ang: int = 28, n_s: int = 14):
    """List of (vertices (k,3) object frame, normal (3,), rgb, alpha, inner) faces.
    Object frame: axis +y, origin at the centre of the height."""
    s = np.linspace(0, 1, n_s + 1)
    r = c.radius(s)
    y = (s - 0.5) * c.height
    th = min(0.004, 0.25 * float(r.min()))
    ang = np.linspace(0, 2 * np.pi, n_ang + 1)
    ca, sa = np.cos(ang), np.sin(ang)
    base = np.asarray(material["rgb"], dtype=np.float64)
    alpha = float(material.get("alpha", 1.0)) if material["kind"] == "glass" else 1.0
    faces = []
    dr = np.gradient(r, y)
    for k in range(n_s):
        col = base
        if label is not None and 0.25 < s[k] < 0.6:
            col = np.asarray(label)
        for a in range(n_ang):
            am = 0.5 * (ang[a] + ang[a + 1])
            nrm = normalize([math.cos(am), -0.5 * (dr[k] + dr[k + 1]), math.sin(am)])
            vo = np.array([[r[k] * ca[a], y[k], r[k] * sa[a]], [r[k] * ca[a + 1], y[k], r[k] * sa[a + 1]],
                           [r[k + 1] * ca[a + 1], y[k + 1], r[k + 1] * sa[a + 1]], [r[k + 1] * ca[a], y[k + 1], r[k + 1] * sa[a]]])
            faces.append((vo, nrm, col, alpha, False))
            ri0, ri1 = r[k] - th, r[k + 1] - th
            vi = np.array([[ri0 * ca[a], y[k] + (th if k == 0 else 0), ri0 * sa[a]], [ri0 * ca[a + 1], y[k] + (th if k == 0 else 0), ri0 * sa[a + 1]],
                           [ri1 * ca[a + 1], y[k + 1], ri1 * sa[a + 1]], [ri1 * ca[a], y[k + 1], ri1 * sa[a]]])
            faces.append((vi, -nrm, base * 0.8, alpha, True))
    # bottom (outer, normal -y) and inner bottom (normal +y) as fans of quads
    for a in range(n_ang):
        vb = np.array([[0, y[0], 0], [r[0] * ca[a], y[0], r[0] * sa[a]], [r[0] * ca[a + 1], y[0], r[0] * sa[a + 1]]])
        faces.append((vb, np.array([0, -1.0, 0]), base, alpha, False))
        ri = r[0] - th
        vib = np.array([[0, y[0] + th, 0], [ri * ca[a], y[0] + th, ri * sa[a]], [ri * ca[a + 1], y[0] + th, ri * sa[a + 1]]])
        faces.append((vib, np.array([0, 1.0, 0]), base * 0.7, alpha, True))
        rt, rti = r[-1], r[-1] - th
        vr = np.array([[rt * ca[a], y[-1], rt * sa[a]], [rt * ca[a + 1], y[-1], rt * sa[a + 1]],
                       [rti * ca[a + 1], y[-1], rti * sa[a + 1]], [rti * ca[a], y[-1], rti * sa[a]]])
        faces.append((vr, np.array([0, 1.0, 0]), base, alpha, False))
    return faces


def box_faces(size, rgb):
    sx, sy, sz = np.asarray(size) / 2
    faces = []
    rgb = np.asarray(rgb, dtype=np.float64)
    for axis in range(3):
        for sign in (-1, 1):
            nrm = np.zeros(3)
            nrm[axis] = sign
            o1, o2 = [i for i in range(3) if i != axis]
            quad = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign
                p[o1], p[o2] = a, b
                quad.append(p * [sx, sy, sz])
            faces.append((np.array(quad), nrm, rgb, 1.0, False))
    return faces


def draw_faces(img2x: Image.Image, faces, camera_from_object, K, light, ss: int = 2, cull: bool = True):
    """Painter's algorithm: shade and draw faces (far first) on a supersampled RGB image."""
    R, t = camera_from_object[:3, :3], camera_from_object[:3, 3]
    draw = ImageDraw.Draw(img2x, "RGBA")
    items = []
    for verts, nrm, rgb, alpha, inner in faces:
        pc = verts @ R.T + t
        if np.any(pc[:, 2] < 0.05):
            continue
        nc = R @ nrm
        centre = pc.mean(0)
        facing = float(np.dot(nc, -centre))
        if cull and alpha >= 1.0 and facing <= 0:
            continue
        view = normalize(-centre)
        diff = max(0.0, float(np.dot(nc, light)))
        if facing < 0:  # seen from behind (glass): flip for shading
            diff = max(0.0, float(np.dot(-nc, light)))
        hvec = normalize(light + view)
        spec = max(0.0, float(np.dot(nc if facing >= 0 else -nc, hvec))) ** 30
        amb = 0.35 if not inner else 0.22
        col = np.asarray(rgb) * (amb + 0.75 * diff) + (0.5 if alpha < 1 else 0.25) * spec
        a = alpha if alpha >= 1 else min(1.0, alpha + 0.6 * spec)
        uv = project(K, pc) * ss + (ss - 1) / 2.0
        items.append((centre[2], [tuple(p) for p in uv], tuple(int(round(255 * min(1.0, c))) for c in col) + (int(round(255 * a)),)))
    items.sort(key=lambda x: -x[0])
    for _, poly, fill in items:
        draw.polygon(poly, fill=fill)


# ----------------------------------------------------------------------------------------------
# Stream rasterisation and liquid appearance
def rasterize_stream(uv: np.ndarray, rpx: np.ndarray, H: int, W: int):
    """Union of antialiased discs along the projected stream. Returns coverage (H,W) and, per
    pixel, the offset from the nearest disc centre normalised by its radius (H,W,2)."""
    cov = np.zeros((H, W))
    best = np.full((H, W), np.inf)
    off = np.zeros((H, W, 2))
    # resample so consecutive discs are <= 0.35 px apart
    seg = np.linalg.norm(np.diff(uv, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    if s[-1] > 0:
        m = max(2, int(math.ceil(s[-1] / 0.35)) + 1)
        ss = np.linspace(0, s[-1], m)
        uv = np.stack([np.interp(ss, s, uv[:, 0]), np.interp(ss, s, uv[:, 1])], 1)
        rpx = np.interp(ss, s, rpx)
    for (u, v), r in zip(uv, rpx):
        x0, x1 = int(math.floor(u - r - 1)), int(math.ceil(u + r + 1))
        y0, y1 = int(math.floor(v - r - 1)), int(math.ceil(v + r + 1))
        if x1 < 0 or y1 < 0 or x0 >= W or y0 >= H:
            continue
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W - 1), min(y1, H - 1)
        xs = np.arange(x0, x1 + 1) - u
        ys = np.arange(y0, y1 + 1) - v
        dx, dy = np.meshgrid(xs, ys)
        d = np.sqrt(dx * dx + dy * dy)
        c = np.clip(r - d + 0.5, 0, 1)
        sl = (slice(y0, y1 + 1), slice(x0, x1 + 1))
        np.maximum(cov[sl], c, out=cov[sl])
        q = d / r
        better = q < best[sl]
        best[sl] = np.where(better, q, best[sl])
        o = off[sl]
        o[..., 0] = np.where(better, dx / r, o[..., 0])
        o[..., 1] = np.where(better, dy / r, o[..., 1])
    return cov, off


def _sample_bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    H, W = img.shape[:2]
    x = np.clip(x, 0, W - 1.001)
    y = np.clip(y, 0, H - 1.001)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x0 + 1] * fx * (1 - fy)
            + img[y0 + 1, x0] * (1 - fx) * fy + img[y0 + 1, x0 + 1] * fx * fy)


def composite_liquid(img: np.ndarray, cov: np.ndarray, off: np.ndarray, rpx_map, liquid: str, rng, light2d):
    kind, rgb, alpha = LIQUIDS[liquid]
    ys, xs = np.nonzero(cov > 0)
    if len(ys) == 0:
        return img
    c = cov[ys, xs][:, None]
    o = off[ys, xs]
    q = np.clip(np.linalg.norm(o, axis=1), 0, 1)[:, None]
    hl_pos = rng.uniform(0.3, 0.6)
    hl = np.exp(-((o @ light2d - hl_pos) / 0.17) ** 2)[:, None]
    bg = img[ys, xs]
    if kind == "clear":
        k = rng.uniform(0.8, 1.8)
        rr = rpx_map[ys, xs]
        src = _sample_bilinear(img, xs - k * rr * o[:, 0], ys - k * rr * o[:, 1])
        tint = np.asarray(rgb)[None]
        col = src * tint * (1 - 0.45 * q**3) + rng.uniform(0.25, 0.6) * hl + 0.04
        if liquid == "sparkling":
            col = col + 0.25 * (rng.random(len(ys)) < 0.03)[:, None]
        a = c * alpha
    else:
        shade = 0.72 + 0.38 * np.sqrt(np.clip(1 - q**2, 0, 1))
        col = np.asarray(rgb)[None] * shade + rng.uniform(0.15, 0.4) * hl
        a = c * alpha * (0.85 + 0.15 * np.sqrt(np.clip(1 - q**2, 0, 1)))
    out = img.copy()
    out[ys, xs] = np.clip(bg * (1 - a) + col * a, 0, 1)
    return out


# ----------------------------------------------------------------------------------------------
def render_frame(params: SceneParams, style: dict, fx_rng: np.random.Generator, effects: bool = True,
                 distractors: list | None = None, twin: bool = False):
    """Render one frame. Returns (rgb uint8 (H,W,3), mask uint8 (H,W) 0/255, geometry dict).

    ``distractors`` (from :func:`sample_distractors`) are drawn into the scene before the liquid.
    With ``twin`` the geometry dict also holds ``twin_rgb``: the same frame (scene, poses,
    lighting, distractors, blur, noise and JPEG quality) with the stream left out, so that the
    only difference between the two images is the liquid."""
    H, W = params.height, params.width
    geo = scene_geometry(params)
    bg = render_background(params, style)
    ss = 2
    img = Image.fromarray((np.clip(bg, 0, 1) * 255 + 0.5).astype(np.uint8)).resize((W * ss, H * ss), Image.BILINEAR)
    light = normalize(params.light_cam)
    camera_from_base = geo["camera_from_base"]
    # target container (axis = base z); its object frame for drawing: y = up
    Rt = np.stack([np.array([1.0, 0, 0]), UP, np.array([0, -1.0, 0])], 1)  # columns x, y=up, z
    Tt = camera_from_base @ make_T(Rt, geo["base_from_target"][:3, 3])
    draws = []
    draws.append((Tt[2, 3], container_faces(params.target, style["target_material"], None), Tt,
                  style["target_material"]["kind"] != "glass"))
    # arm: a box from the source container towards arm_dir
    Tarm = camera_from_arm(params, geo)
    draws.append((Tarm[2, 3] + 0.05, box_faces(ARM_BOX_M, style["arm_rgb"]), Tarm, True))
    draws.append((geo["camera_from_source"][2, 3], container_faces(params.source, style["source_material"],
                  style["label_rgb"] if style["label_band"] else None), geo["camera_from_source"],
                  style["source_material"]["kind"] != "glass"))
    for _, faces, T, cull in sorted(draws, key=lambda d: -d[0]):
        draw_faces(img, faces, T, params.K, light, ss=ss, cull=cull)
    base = np.asarray(img.reduce(ss), dtype=np.float64) / 255.0
    if distractors:
        base = draw_distractors(base, distractors)
    dry = base
    base, mask = add_stream(base, params, geo, style, fx_rng, light)
    twin_rng = copy.deepcopy(fx_rng)
    rgb = camera_effects(base, fx_rng) if effects else (np.clip(base, 0, 1) * 255 + 0.5).astype(np.uint8)
    if twin:
        geo["twin_rgb"] = camera_effects(dry, twin_rng) if effects else (np.clip(dry, 0, 1) * 255 + 0.5).astype(np.uint8)
    return rgb, mask, geo


ARM_BOX_M = [0.07, 0.07, 0.45]  # the robot arm drawn as a box: width, depth, length (m)


def camera_from_arm(params: SceneParams, geo: dict) -> np.ndarray:
    """The arm box's pose in the camera: from the source container towards ``params.arm_dir``."""
    arm_len = ARM_BOX_M[2]
    a_dir = normalize(params.arm_dir)
    ax = normalize(np.cross(a_dir, UP)) if abs(a_dir[2]) < 0.99 else np.array([1.0, 0, 0])
    ay = np.cross(a_dir, ax)
    R_base_from_arm = np.stack([ax, ay, a_dir], 1)
    arm_centre = geo["base_from_source"][:3, 3] + a_dir * (arm_len / 2 + params.source.r_body * 0.8)
    return geo["camera_from_base"] @ make_T(R_base_from_arm, arm_centre)


def stream_pixels(params: SceneParams, geo: dict) -> tuple:
    """The stream's disc coverage (H,W) in [0,1], sub-pixel offsets, and disc radii (px)."""
    pts = geo["stream_cam"]
    ok = pts[:, 2] > 0.05
    uv = project(params.K, pts[ok])
    rpx = np.maximum(geo["stream_radius"][ok] * params.K[0, 0] / pts[ok, 2], 0.8)
    cov, off = rasterize_stream(uv, rpx, params.height, params.width)
    return cov, off, rpx


def stream_mask(cov: np.ndarray) -> np.ndarray:
    """The ground-truth liquid mask (uint8, 255 = liquid) of a stream coverage."""
    return np.where(cov >= 0.5, 255, 0).astype(np.uint8)


def add_stream(base: np.ndarray, params: SceneParams, geo: dict, style: dict, fx_rng: np.random.Generator, light):
    """The liquid composited over ``base`` (float RGB) and its mask, when the scene pours."""
    H, W = params.height, params.width
    if not params.pouring:
        return base, np.zeros((H, W), np.uint8)
    cov, off, rpx = stream_pixels(params, geo)
    # radius map for the refraction (nearest disc radius ~ use local estimate)
    rmap = np.full((H, W), float(np.median(rpx)) if len(rpx) else 1.0)
    l2 = light[:2] / (np.linalg.norm(light[:2]) + 1e-9)
    return composite_liquid(base, cov, off, rmap, style["liquid"], fx_rng, l2), stream_mask(cov)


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


# ----------------------------------------------------------------------------------------------
# Distractors: thin things that look a little like a stream but are not liquid (label unchanged)
DISTRACTOR_KINDS = ("cable", "specular", "reflection")
DISTRACTOR_PROB = 0.35  # probability that a dataset frame has distractors


def sample_distractors(rng: np.random.Generator, width: int, height: int, prob: float = DISTRACTOR_PROB) -> list:
    """0-2 distractors in image space: dark or coloured cables (smooth curves 2-5 px wide), thin
    bright specular lines (1-2.5 px, nearly straight, e.g. a glass edge or a table edge) and soft
    table reflections (wide, faint, bright streaks)."""
    if rng.random() >= prob:
        return []
    out = []
    for _ in range(int(rng.integers(1, 3))):
        kind = str(rng.choice(DISTRACTOR_KINDS))
        p0 = np.array([rng.uniform(0.1, 0.9) * width, rng.uniform(0.05, 0.95) * height])
        ang = rng.uniform(0, np.pi) if kind != "specular" else rng.normal(np.pi / 2, 0.5)
        length = rng.uniform(0.15, 0.6) * max(width, height)
        bend = rng.normal(0, 0.25 if kind == "cable" else 0.03)
        t = np.linspace(-0.5, 0.5, 64)
        d = np.array([math.cos(ang), math.sin(ang)])
        nrm = np.array([-d[1], d[0]])
        uv = p0[None] + (t[:, None] * length) * d[None] + (bend * length * (t[:, None] ** 2 - 0.25)) * nrm[None]
        if kind == "cable":
            v = rng.uniform(0.03, 0.3)
            rgb = [v, v, v] if rng.random() < 0.7 else list(_hsv(rng.random(), rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.7)))
            out.append({"kind": kind, "uv": uv, "radius": rng.uniform(1.0, 2.5), "rgb": rgb, "alpha": 1.0})
        elif kind == "specular":
            out.append({"kind": kind, "uv": uv, "radius": rng.uniform(0.5, 1.25), "rgb": [1.0, 1.0, 1.0],
                        "alpha": rng.uniform(0.35, 0.8)})
        else:
            out.append({"kind": kind, "uv": uv, "radius": rng.uniform(3.0, 8.0), "rgb": [1.0, 1.0, 0.97],
                        "alpha": rng.uniform(0.08, 0.22)})
    return out


def draw_distractors(base: np.ndarray, distractors: list) -> np.ndarray:
    H, W = base.shape[:2]
    out = base.copy()
    for d in distractors:
        cov, off = rasterize_stream(np.asarray(d["uv"]), np.full(len(d["uv"]), float(d["radius"])), H, W)
        ys, xs = np.nonzero(cov > 0)
        if len(ys) == 0:
            continue
        q = np.clip(np.linalg.norm(off[ys, xs], axis=1), 0, 1)[:, None]
        col = np.asarray(d["rgb"])[None]
        if d["kind"] == "cable":
            col = col * (0.6 + 0.6 * np.sqrt(np.clip(1 - q**2, 0, 1)))  # round shading
        a = cov[ys, xs][:, None] * d["alpha"] * (1 - 0.5 * q**2 if d["kind"] != "cable" else 1.0)
        out[ys, xs] = np.clip(out[ys, xs] * (1 - a) + col * a, 0, 1)
    return out


# ----------------------------------------------------------------------------------------------
def jitter_hand_eye(rng, T=DEFAULT_BASE_FROM_CAMERA, rot_deg=(6.0, 4.0, 2.0), trans=0.03) -> np.ndarray:
    R = T[:3, :3].copy()
    # yaw about base z, pitch about camera x, roll about camera z
    R = rot_axis_angle(UP, math.radians(rng.uniform(-rot_deg[0], rot_deg[0]))) @ R
    R = R @ rot_axis_angle([1, 0, 0], math.radians(rng.uniform(-rot_deg[1], rot_deg[1])))
    R = R @ rot_axis_angle([0, 0, 1], math.radians(rng.uniform(-rot_deg[2], rot_deg[2])))
    t = T[:3, 3] + rng.uniform(-trans, trans, 3)
    return make_T(R, t)


def sample_params(rng, style, kind: str, K=DEFAULT_K, width=480, height=480) -> SceneParams:
    """kind: 'pour', 'no_pour' (tilted, nothing flows), 'upright', 'out_of_view' (pours, not seen)."""
    base_from_camera = jitter_hand_eye(rng)
    table_z = rng.uniform(0.70, 0.76)
    tgt = sample_container(rng, style["target_shape"], "target")
    src = sample_container(rng, style["source_shape"], "source")
    target_xy = np.array([rng.uniform(0.36, 0.48), rng.uniform(-0.02, 0.2)])
    side = 1.0 if rng.random() < 0.5 else -1.0
    yaw = math.radians(rng.uniform(-35, 35))
    pour_dir = np.array([math.sin(yaw), side * math.cos(yaw), 0.0])  # ~ perpendicular to the view
    if kind == "upright":
        tilt = math.radians(rng.uniform(0, 40))
    else:
        tilt = math.radians(rng.uniform(60, 125))
    p = SceneParams(
        K=np.asarray(K, dtype=np.float64), width=width, height=height, base_from_camera=base_from_camera, table_z=table_z,
        table_front_x=rng.uniform(0.6, 0.7), wall_x=rng.uniform(-0.35, 0.0), target=tgt, target_xy=target_xy,
        source=src, pour_dir=pour_dir, tilt=tilt, roll=math.radians(rng.uniform(-4, 4)),
        z_sign=1.0 if rng.random() < 0.5 else -1.0, source_t_base=np.zeros(3),
        pouring=kind in ("pour", "out_of_view"), v0=rng.uniform(0.12, 0.6), w0=rng.uniform(0.006, 0.013),
        wobble_amp=rng.uniform(0.0, 0.0015), wobble_freq=rng.uniform(80, 250), wobble_phase=rng.uniform(0, 6.3),
        arm_dir=normalize([-1.0, rng.uniform(-0.4, 0.4), rng.uniform(0.6, 1.4)]),
        light_cam=normalize([rng.uniform(-1, 1), rng.uniform(-1.2, -0.2), rng.uniform(-1.0, -0.2)]),
    )
    miss = rng.random() < 0.25
    r_off = tgt.mouth_radius * (rng.uniform(1.2, 2.5) if miss else rng.uniform(0, 0.6))
    a_off = rng.uniform(0, 2 * np.pi)
    drop = rng.uniform(0.04, 0.18)
    # for the tilted-but-not-pouring frames place the container as if it poured (same distribution)
    p.pouring, pour_flag = True, p.pouring
    tilt_keep = p.tilt
    if kind == "upright":
        p.tilt = math.radians(90)
    p.source_t_base = place_source_for_pour(p, [r_off * math.cos(a_off), r_off * math.sin(a_off)], drop)
    p.tilt, p.pouring = tilt_keep, pour_flag
    if kind == "upright":
        p.source_t_base = p.source_t_base + np.array([0, 0, rng.uniform(0.0, 0.06)])
    return p


def _stream_visible_px(p: SceneParams) -> int:
    geo = scene_geometry(p)
    pts = geo["stream_cam"]
    ok = pts[:, 2] > 0.05
    uv = project(p.K, pts[ok])
    inside = (uv[:, 0] > -2) & (uv[:, 0] < p.width + 1) & (uv[:, 1] > -2) & (uv[:, 1] < p.height + 1)
    return int(inside.sum())


def _in_view(p: SceneParams, pt_base, margin=10) -> bool:
    c = transform(inv_T(p.base_from_camera), np.asarray(pt_base)[None])
    uv = project(p.K, c)[0]
    return bool(margin <= uv[0] < p.width - margin and margin <= uv[1] < p.height - margin and c[0, 2] > 0.1)


def sample_frame(seed: int, split: str, index: int, kind: str | None = None, K=DEFAULT_K, width=480, height=480):
    """Deterministic (params, style, effects rng, kind) for frame ``index`` of ``split``."""
    split_id = {"seen": 1, "unseen": 2}[split]
    rng = _rng(seed, split_id, index, 7)
    style = sample_style(rng, split)
    if kind is None:
        r = rng.random()
        kind = "pour" if r < 0.5 else ("no_pour" if r < 0.75 else ("upright" if r < 0.85 else "out_of_view"))
    for attempt in range(50):
        p = sample_params(rng, style, kind, K, width, height)
        if kind == "out_of_view":
            # slide the whole scene sideways (in the base frame) until no stream point is in view
            step = np.array([0, 0.02 * (1 if rng.random() < 0.5 else -1), 0])
            for _ in range(40):
                if _stream_visible_px(p) == 0:
                    break
                p.source_t_base = p.source_t_base + step
                p.target_xy = p.target_xy + step[:2]
            if _stream_visible_px(p) == 0:
                break
            continue
        if not (_in_view(p, p.source_t_base, 20) and _in_view(p, [*p.target_xy, p.table_z + p.target.height], 20)):
            continue
        if kind == "pour":
            geo = scene_geometry(p)
            uv = project(p.K, geo["stream_cam"])
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
            if inside.mean() < 0.8 or geo["stream_cam"][:, 2].min() < 0.1:
                continue
        break
    fx_rng = _rng(seed, split_id, index, 11)
    return p, style, fx_rng, kind


def frame_record(p: SceneParams, style: dict, geo: dict, kind: str, mask: np.ndarray, stride: int = 5) -> dict:
    """JSON-serialisable ground truth for one frame."""
    g = gravity_up_cam(p.base_from_camera)
    t, n = lifting_plane(geo["camera_from_source"], p.base_from_camera)
    rec = {
        "render_version": RENDER_VERSION,
        "kind": kind,
        "label": int(mask.any()),
        "stream_pixels": int((mask > 0).sum()),
        "image_size": [p.width, p.height],
        "camK": p.K.tolist(),
        "Tobj2cam": geo["camera_from_source"].tolist(),
        "Tcam2base": p.base_from_camera.tolist(),
        "object_frame": "origin at the container centre, +y = neck axis (bottom->mouth), z = tilt axis (lifting-plane normal before removing gravity)",
        "g_up_cam": g.tolist(),
        "lifting_plane_normal_cam": n.tolist(),
        "source": {**p.source.as_dict(), "tilt_deg": math.degrees(p.tilt), "material": style["source_material"],
                    "mouth_centre_cam": transform(geo["camera_from_source"], np.array([[0, p.source.height / 2, 0]]))[0].tolist()},
        "target": {**p.target.as_dict(), "material": style["target_material"],
                    "Ttgt2cam": geo["camera_from_target"].tolist(), "Ttgt2base": geo["base_from_target"].tolist(),
                    "frame": "origin at the container centre, axis = base +z",
                    "mouth_centre_base": [float(p.target_xy[0]), float(p.target_xy[1]), float(p.table_z + p.target.height)],
                    "mouth_centre_cam": transform(geo["camera_from_base"], np.array([[p.target_xy[0], p.target_xy[1], p.table_z + p.target.height]]))[0].tolist(),
                    "mouth_radius": p.target.mouth_radius},
        "table_z_base": p.table_z,
        "liquid": style["liquid"] if p.pouring else None,
        "style": {k: style[k] for k in ("split", "source_shape", "target_shape", "liquid", "wall", "table")},
        "pouring": bool(p.pouring),
    }
    if p.pouring:
        sl = slice(None, None, stride)
        idx = list(range(0, len(geo["stream_base"]), stride))
        if idx[-1] != len(geo["stream_base"]) - 1:
            idx.append(len(geo["stream_base"]) - 1)
        rec["stream"] = {
            "points_cam": np.round(geo["stream_cam"][idx], 6).tolist(),
            "points_base": np.round(geo["stream_base"][idx], 6).tolist(),
            "radius_m": np.round(geo["stream_radius"][idx], 6).tolist(),
            "landing_cam": geo["landing_cam"].tolist(),
            "landing_base": geo["landing_base"].tolist(),
            "landing_kind": geo["landing_kind"],
            "v0": p.v0,
            "lip_diameter_m": p.w0,
        }
        del sl
    return rec


def _save_png(path, arr):
    Image.fromarray(arr).save(path, format="PNG", compress_level=6)


def write_frame_files(meta_dir, name, rec, p, geo):
    write_matrix_txt(os.path.join(meta_dir, f"{name}_camK.txt"), p.K)
    write_matrix_txt(os.path.join(meta_dir, f"{name}_Tobj2cam.txt"), geo["camera_from_source"])
    write_matrix_txt(os.path.join(meta_dir, f"{name}_Tcam2base.txt"), p.base_from_camera)
    with open(os.path.join(meta_dir, f"{name}_scene.json"), "w") as f:
        json.dump(rec, f, indent=None, separators=(",", ":"), sort_keys=True)


DEFAULT_COUNTS = {"seen": {"train": 2000, "val": 150, "test": 300}, "unseen": {"train": 0, "val": 150, "test": 300}}


def _render_dataset_frame(a) -> list:
    """Render and write one planned dataset frame (and its twin). -> [(name, label, is_twin)]."""
    out, domain, split, seed, idx, pair, K, width, height, save_train_masks, distractor_prob = a
    split_id = {"seen": 1, "unseen": 2}[domain]
    img_dir = os.path.join(out, domain, "JPEGImages", split)
    ann_dir = os.path.join(out, domain, "Annotations", split)
    meta_dir = os.path.join(out, domain, "Meta", split)
    name = f"{idx:06d}_rgb"
    p, style, fx_rng, kind = sample_frame(seed, domain, idx, K=K, width=width, height=height)
    dis = sample_distractors(_rng(seed, split_id, idx, 19), width, height, distractor_prob)
    rgb, mask, geo = render_frame(p, style, fx_rng, distractors=dis, twin=pair)
    rec = frame_record(p, style, geo, kind, mask)
    rec["name"], rec["split"], rec["domain"] = name, split, domain
    rec["distractors"] = [d["kind"] for d in dis]
    done = []

    def emit(nm, im, m, r):
        _save_png(os.path.join(img_dir, nm + ".png"), im)
        if split != "train" or save_train_masks:
            _save_png(os.path.join(ann_dir, nm + ".png"), m)
        write_frame_files(meta_dir, nm, r, p, geo)

    emit(name, rgb, mask, rec)
    done.append((name, int(rec["label"]), 0))
    if pair:
        tname = f"{idx + 1:06d}_rgb"
        trec = {k: v for k, v in rec.items() if k != "stream"}
        trec.update({"name": tname, "label": 0, "stream_pixels": 0, "kind": "twin", "twin_of": name,
                     "pouring": False, "liquid": None})
        emit(tname, geo["twin_rgb"], np.zeros_like(mask), trec)
        done.append((tname, 0, 1))
    return done


def render_dataset(out: str, seed: int = 1, counts=None, K=DEFAULT_K, width=480, height=480, progress=True,
                   save_train_masks: bool = True, pair_splits=("train",), distractor_prob: float = DISTRACTOR_PROB,
                   workers: int = 1):
    """Write the dataset in the PourIt! layout:
    out/{seen,unseen}/JPEGImages/{split}/NNNNNN_rgb.png, Annotations/{val,test}/NNNNNN_rgb.png,
    {split}.txt (names "NNNNNN_rgb"), cls_labels_onehot.npy (pickled dict name -> float32 [0|1]),
    plus Meta/{split}/NNNNNN_rgb_{camK,Tobj2cam,Tcam2base}.txt and NNNNNN_rgb_scene.json.
    Names are unique over the splits of a domain (train, val, test numbered consecutively).
    ``save_train_masks`` also writes Annotations/train (not in the public layout; the trainer's
    optional pixel loss reads them).
    Paired renders: in the splits of ``pair_splits`` every positive frame is followed by its
    negative twin (the next name; same scene, poses, lighting, distractors and camera noise, the
    stream left out; its scene json has ``twin_of``), so that the labels differ by the liquid only.
    Distractors (cables, specular lines, reflections) appear in ``distractor_prob`` of the scenes.
    ``workers`` > 1 renders frames in parallel processes; the files are the same for any count.
    """
    counts = counts or DEFAULT_COUNTS
    try:
        from tqdm import tqdm
    except Exception:  # pragma: no cover
        tqdm = None
    summary = {"render_version": RENDER_VERSION, "seed": seed, "counts": counts, "domains": {},
               "paired_splits": list(pair_splits), "distractor_prob": distractor_prob}
    for domain in ("seen", "unseen"):
        labels = {}
        idx = 0
        dstats = {}
        for split in ("train", "val", "test"):
            n = counts.get(domain, {}).get(split, 0)
            img_dir = os.path.join(out, domain, "JPEGImages", split)
            ann_dir = os.path.join(out, domain, "Annotations", split)
            meta_dir = os.path.join(out, domain, "Meta", split)
            for d in (img_dir, meta_dir) + ((ann_dir,) if (split != "train" or save_train_masks) else ()):
                os.makedirs(d, exist_ok=True)
            names = []
            bar = tqdm(total=n, desc=f"{domain}/{split}", leave=False) if (progress and tqdm is not None and n > 0) else None
            # plan the frames first (cheap: scene sampling only), then render them in any order
            jobs = []
            written = 0
            while written < n:
                p, style, fx_rng, kind = sample_frame(seed, domain, idx, K=K, width=width, height=height)
                pair = split in pair_splits and written + 1 < n and kind == "pour"
                jobs.append((idx, pair))
                idx += 2 if pair else 1
                written += 2 if pair else 1
            args = [(out, domain, split, seed, j, pair, K, width, height, save_train_masks, distractor_prob)
                    for j, pair in jobs]
            if workers > 1 and len(args) > 1:
                import multiprocessing as mp

                with mp.get_context("fork").Pool(workers) as pool:
                    results = []
                    for r in pool.imap(_render_dataset_frame, args, chunksize=4):
                        results.append(r)
                        if bar is not None:
                            bar.update(len(r))
            else:
                results = []
                for a_ in args:
                    results.append(_render_dataset_frame(a_))
                    if bar is not None:
                        bar.update(len(results[-1]))
            npos = ntwin = 0
            for r in results:
                for name, label, is_twin in r:
                    labels[name] = np.array([float(label)], dtype=np.float32)
                    names.append(name)
                    npos += label
                    ntwin += is_twin
            if bar is not None:
                bar.close()
            with open(os.path.join(out, domain, f"{split}.txt"), "w") as f:
                f.write("".join(nm + "\n" for nm in names))
            dstats[split] = {"frames": n, "positives": npos, "twins": ntwin}
        with open(os.path.join(out, domain, "cls_labels_onehot.npy"), "wb") as f:
            pickle.dump(labels, f, protocol=4)
        summary["domains"][domain] = dstats
    summary["vocabulary"] = {"shapes": SHAPES, "liquids": LIQUID_SPLIT, "walls": WALLS, "tables": TABLES}
    with open(os.path.join(out, "dataset.json"), "w") as f:
        json.dump(summary, f, indent=1, sort_keys=True)
    return summary


# ----------------------------------------------------------------------------------------------
# Sequence mode
def sequence_frame_params(plan: dict, ts: float):
    """The scene of a pour sequence at time ``ts`` (s): (SceneParams, tilt)."""
    base, tilt_max, tilt_pour = plan["base"], plan["tilt_max"], plan["tilt_pour"]
    duration, t_up, t_hold = plan["duration"], plan["t_up"], plan["t_hold"]
    if ts < t_up:
        tilt = tilt_max * 0.5 * (1 - math.cos(math.pi * ts / t_up))
    elif ts < t_up + t_hold:
        tilt = tilt_max
    else:
        f = min(1.0, (ts - t_up - t_hold) / max(duration - t_up - t_hold, 1e-6))
        tilt = tilt_max * 0.5 * (1 + math.cos(math.pi * f))
    if plan["target_motion"] == "static":
        dxy = np.zeros(2)
    elif plan["target_motion"] == "linear":
        dxy = plan["v_lin"] * ts
    else:
        amps, freqs, phases = plan["amps"], plan["freqs"], plan["phases"]
        dxy = (amps * np.sin(2 * np.pi * freqs * ts + phases)).sum(0) - (amps * np.sin(phases)).sum(0)
    p = SceneParams(**{**base.__dict__})
    p.tilt = tilt
    # the robot rotates the container about its pouring lip, as in a real pour: one fixed
    # point of the rim (the lowest one at full tilt). Taking the lowest rim point of each
    # frame instead is ill-defined when upright (every rim point is equally low) and made
    # the first frame jump by the mouth's diameter.
    Rt = source_rotation_base(p.pour_dir, tilt, p.roll, p.z_sign)
    p.source_t_base = plan["lip_world"] - Rt @ plan["lip_obj"]
    # ... approaching from above (no offset once tilted past the pouring angle)
    p.source_t_base = p.source_t_base + UP * p.source.height * max(0.0, 1.0 - tilt / tilt_pour)
    p.target_xy = base.target_xy + dxy
    p.pouring = tilt > tilt_pour
    p.v0 = base.v0 * math.sqrt(max(tilt - tilt_pour, 0.0) / max(tilt_max - tilt_pour, 1e-6)) if p.pouring else base.v0
    p.v0 = max(p.v0, 0.05)
    p.w0 = base.w0 * (0.5 + 0.5 * math.sqrt(max(tilt - tilt_pour, 0.0) / max(tilt_max - tilt_pour, 1e-6)))
    return p, tilt


def sequence_plan(seed: int = 1, duration: float = 8.0, target_motion: str = "static", split: str = "seen",
                  K=DEFAULT_K, width=480, height=480):
    """The time-independent part of a pour sequence: (plan for :func:`sequence_frame_params`, style)."""
    assert target_motion in ("static", "linear", "random")
    rng = _rng(seed, 3, {"static": 0, "linear": 1, "random": 2}[target_motion], 5)
    style = sample_style(rng, split)
    for _ in range(50):
        base = sample_params(rng, style, "pour", K, width, height)
        if _in_view(base, base.source_t_base, 40):
            break
    tilt_max = base.tilt
    R_max = source_rotation_base(base.pour_dir, tilt_max, base.roll, base.z_sign)
    lip_obj = lip_point_obj(base.source, R_max)
    lip_world = base.source_t_base + R_max @ lip_obj
    tilt_pour = math.radians(rng.uniform(45, 60))
    tilt_pour = min(tilt_pour, tilt_max - math.radians(8))
    t_up, t_hold = 0.3 * duration, 0.4 * duration
    v_lin = np.array([0.0, rng.uniform(0.01, 0.03) * (1 if rng.random() < 0.5 else -1)])
    freqs = rng.uniform(0.1, 0.5, (3, 2))
    phases = rng.uniform(0, 2 * np.pi, (3, 2))
    amps = rng.uniform(0.005, 0.015, (3, 2))
    plan = {"base": base, "tilt_max": tilt_max, "tilt_pour": tilt_pour, "lip_obj": lip_obj, "lip_world": lip_world,
            "duration": duration, "t_up": t_up, "t_hold": t_hold, "target_motion": target_motion, "v_lin": v_lin,
            "freqs": freqs, "phases": phases, "amps": amps}
    return plan, style


def render_sequence(out: str, seed: int = 1, duration: float = 8.0, rate: float = 30.0, target_motion: str = "static",
                    split: str = "seen", K=DEFAULT_K, width=480, height=480, progress=True):
    """A pour over time: the container tilts up about its lip (pouring starts past a threshold
    angle), holds, tilts back down; the target is static, moves linearly, or moves randomly (smooth random walk).
    Writes out/frames/NNNNNN_{rgb,mask}.png, per-frame camK/Tobj2cam/Tcam2base txt and
    NNNNNN_scene.json (with "timestamp" in seconds), and out/sequence.json."""
    assert target_motion in ("static", "linear", "random")
    plan, style = sequence_plan(seed, duration, target_motion, split, K, width, height)
    tilt_max, tilt_pour = plan["tilt_max"], plan["tilt_pour"]
    n = int(round(duration * rate))
    frames_dir = os.path.join(out, "frames")
    os.makedirs(frames_dir, exist_ok=True)
    stamps, labels = [], []
    it = range(n)
    try:
        from tqdm import tqdm
        if progress:
            it = tqdm(it, desc="sequence", leave=False)
    except Exception:  # pragma: no cover
        pass
    for i in it:
        ts = i / rate
        p, tilt = sequence_frame_params(plan, ts)
        fx_rng = _rng(seed, 3, i, 13)
        rgb, mask, geo = render_frame(p, style, fx_rng)
        kind = "pour" if p.pouring else ("no_pour" if tilt > math.radians(40) else "upright")
        rec = frame_record(p, style, geo, kind, mask)
        name = f"{i:06d}"
        rec["name"], rec["timestamp"], rec["frame_index"] = name, ts, i
        rec["target_motion"] = target_motion
        _save_png(os.path.join(frames_dir, name + "_rgb.png"), rgb)
        _save_png(os.path.join(frames_dir, name + "_mask.png"), mask)
        write_frame_files(frames_dir, name, rec, p, geo)
        stamps.append(ts)
        labels.append(rec["label"])
    seq = {"render_version": RENDER_VERSION, "seed": seed, "rate_hz": rate, "duration_s": duration,
           "frames": n, "target_motion": target_motion, "split": split, "timestamps": stamps, "labels": labels,
           "tilt_max_deg": math.degrees(tilt_max), "tilt_pour_deg": math.degrees(tilt_pour),
           "style": {k: style[k] for k in ("source_shape", "target_shape", "liquid", "wall", "table")}}
    with open(os.path.join(out, "sequence.json"), "w") as f:
        json.dump(seq, f, indent=1, sort_keys=True)
    return seq


def _parse_counts(s: str):
    # "seen:train=2000,val=150,test=300;unseen:val=150,test=300"
    counts = {"seen": {}, "unseen": {}}
    for part in s.split(";"):
        if not part.strip():
            continue
        dom, rest = part.split(":")
        for kv in rest.split(","):
            k, v = kv.split("=")
            counts[dom.strip()][k.strip()] = int(v)
    return counts


def main(argv=None):
    ap = argparse.ArgumentParser(prog="pourit-render", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--counts", default=None,
                    help='frames per domain/split, e.g. "seen:train=2000,val=150,test=300;unseen:val=150,test=300"')
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the default counts")
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--camK", default=None, help="3x3 intrinsics txt (default: the real frames' K)")
    ap.add_argument("--sequence", action="store_true", help="render one pour over time instead of a dataset")
    ap.add_argument("--rate", type=float, default=30.0, help="sequence frame rate (Hz)")
    ap.add_argument("--duration", type=float, default=8.0, help="sequence duration (s)")
    ap.add_argument("--target-motion", default="static", choices=["static", "linear", "random"])
    ap.add_argument("--split", default="seen", choices=["seen", "unseen"], help="sequence appearance vocabulary")
    ap.add_argument("--backgrounds", default=None,
                    help="composite the stream onto real photographs instead: a directory of <frame>_bg.png with "
                         "their _camK/_Tobj2cam/_Tcam2base.txt (see pourit_train.backgrounds from-examples); the "
                         "composite options below apply (pourit_train.composite)")
    ap.add_argument("--generic", default=None, help="with --backgrounds: scikit-image backgrounds to add, or 'none'")
    ap.add_argument("--domain", default=None, help="with --backgrounds: domain directory name (default realbg)")
    ap.add_argument("--composite-counts", default=None, help='with --backgrounds: e.g. "train=400,val=50,test=50"')
    ap.add_argument("--workers", type=int, default=1, help="parallel rendering processes (same files for any count)")
    ap.add_argument("--no-pairs", action="store_true", help="no negative twins in the training split")
    ap.add_argument("--distractor-prob", type=float, default=DISTRACTOR_PROB,
                    help="fraction of scenes with distractors (cables, specular lines, reflections)")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.backgrounds:
        from . import composite

        cargs = ["--backgrounds", a.backgrounds, "--out", a.out, "--seed", str(a.seed)]
        for flag, v in (("--generic", a.generic), ("--domain", a.domain), ("--counts", a.composite_counts)):
            if v is not None:
                cargs += [flag, v]
        return composite.main(cargs + (["--no-progress"] if a.no_progress else []))
    K = np.loadtxt(a.camK) if a.camK else DEFAULT_K
    if a.sequence:
        seq = render_sequence(a.out, a.seed, a.duration, a.rate, a.target_motion, a.split, K, a.width, a.height,
                              progress=not a.no_progress)
        print(json.dumps({k: seq[k] for k in ("frames", "rate_hz", "target_motion")}))
        return 0
    counts = _parse_counts(a.counts) if a.counts else {
        d: {s: int(round(v * a.scale)) for s, v in c.items()} for d, c in DEFAULT_COUNTS.items()}
    summ = render_dataset(a.out, a.seed, counts, K, a.width, a.height, progress=not a.no_progress,
                          pair_splits=() if a.no_pairs else ("train",), distractor_prob=a.distractor_prob,
                          workers=a.workers)
    print(json.dumps(summ["domains"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
