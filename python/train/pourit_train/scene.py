"""A synthetic pouring scene: its parameters, its geometry from first principles and its sampling
(numpy only; metres, radians, base frame unless named otherwise).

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
- the stream (``stream_curve``, built from ``stream_physics``) leaves the lowest point of the mouth
  rim (projected onto the lifting plane) with an initial velocity along the neck axis (projected
  onto the plane) and falls ballistically under gravity. Every ground-truth stream point lies
  exactly in the runtime's lifting plane (through t, normal n = z - (z.g) g). Its width follows
  mass continuity (diameter ~ v^-1/2, so it thins as it accelerates), with a small in-plane
  wobble. It ends where it enters the target's mouth, hits the target's wall, or reaches the
  table: that is the landing point.

``sample_frame`` draws frame ``index`` of a split (its scene, style and effects generator) from
keyed generators (``seeds``), so the same seed gives the same scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .containers import Container, lip_point_obj, sample_container
from .geometry import (
    DEFAULT_BASE_FROM_CAMERA,
    DEFAULT_K,
    UP,
    inv_T,
    make_T,
    normalize,
    project,
    rot_axis_angle,
    transform,
)
from .lifting import lifting_plane_base, onto_plane
from .seeds import keyed_rng
from .stream_physics import G, ballistic, exit_direction, jet_radius, wobble
from .styles import sample_style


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




def stream_curve(params: SceneParams, base_from_source: np.ndarray, dt: float = 0.0005, t_max: float = 1.0):
    """Ballistic stream in the lifting plane, base frame, until it lands (in the target's mouth,
    on the target's wall or on the table). Returns dict with points, radii, landing."""
    R = base_from_source[:3, :3]
    t0, n = lifting_plane_base(base_from_source)
    lip = onto_plane(transform(base_from_source, lip_point_obj(params.source, R)[None])[0], t0, n)
    ts = np.arange(0.0, t_max, dt)
    pts, speed = ballistic(lip, params.v0 * exit_direction(R, n), ts)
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
    pts, arc = wobble(pts, n, params.wobble_amp, params.wobble_freq, params.wobble_phase)
    radius = jet_radius(params.w0, params.v0, speed)
    return {"points": pts, "radius": radius, "landing": pts[-1].copy(), "landing_kind": kind,
            "plane_normal": n, "lip": lip, "arc_length": float(arc[-1])}


def place_source_for_pour(params: SceneParams, offset_xy, drop: float) -> np.ndarray:
    """Source container origin (base) so the ballistic stream crosses the target's mouth plane at
    target centre + offset_xy, the lip being ``drop`` metres above the mouth."""
    R = source_rotation_base(params.pour_dir, params.tilt, params.roll, params.z_sign)
    t, n = lifting_plane_base(make_T(R, np.zeros(3)))
    lip = onto_plane(R @ lip_point_obj(params.source, R), t, n)
    d = exit_direction(R, n)
    vz = params.v0 * d[2]
    # solve lip_z + vz t - g t^2/2 = lip_z - drop
    tt = (vz + math.sqrt(vz * vz + 2 * G * drop)) / G
    disp = params.v0 * d * tt + 0.5 * tt * tt * np.array([0, 0, -G])
    cross = lip + disp
    mouth = np.array([params.target_xy[0] + offset_xy[0], params.target_xy[1] + offset_xy[1],
                      params.table_z + params.target.height])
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



def jitter_hand_eye(rng, T=DEFAULT_BASE_FROM_CAMERA, rot_deg=(6.0, 4.0, 2.0), trans=0.03) -> np.ndarray:
    """``T`` (base_from_camera) turned by uniform random yaw, pitch and roll within ``rot_deg``
    (degrees) and shifted by up to ``trans`` metres per axis."""
    R = T[:3, :3].copy()
    # yaw about base z, pitch about camera x, roll about camera z
    R = rot_axis_angle(UP, math.radians(rng.uniform(-rot_deg[0], rot_deg[0]))) @ R
    R = R @ rot_axis_angle([1, 0, 0], math.radians(rng.uniform(-rot_deg[1], rot_deg[1])))
    R = R @ rot_axis_angle([0, 0, 1], math.radians(rng.uniform(-rot_deg[2], rot_deg[2])))
    t = T[:3, 3] + rng.uniform(-trans, trans, 3)
    return make_T(R, t)


# A trickle (kind "trickle"): the tilt just past the pour threshold, a slow exit and a thin lip
# stream, as the simulator's pour onsets are (python/sim: tilt_pour 45-60 deg, v0 from its 0.05 m/s
# floor, w0 half its full-flow width).
TRICKLE_TILT_DEG = (40.0, 70.0)
TRICKLE_V0_M_S = (0.04, 0.15)
TRICKLE_W0_M = (0.0025, 0.007)


def sample_params(rng, style, kind: str, K=DEFAULT_K, width=480, height=480) -> SceneParams:
    """kind: 'pour', 'trickle' (a pour's first second: a thin, slow stream at a tilt just past the
    pour threshold), 'no_pour' (tilted, nothing flows), 'upright', 'out_of_view' (pours, not seen)."""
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
    elif kind == "trickle":
        tilt = math.radians(rng.uniform(*TRICKLE_TILT_DEG))
    else:
        tilt = math.radians(rng.uniform(60, 125))
    p = SceneParams(
        K=np.asarray(K, dtype=np.float64), width=width, height=height, base_from_camera=base_from_camera, table_z=table_z,
        table_front_x=rng.uniform(0.6, 0.7), wall_x=rng.uniform(-0.35, 0.0), target=tgt, target_xy=target_xy,
        source=src, pour_dir=pour_dir, tilt=tilt, roll=math.radians(rng.uniform(-4, 4)),
        z_sign=1.0 if rng.random() < 0.5 else -1.0, source_t_base=np.zeros(3),
        pouring=kind in ("pour", "trickle", "out_of_view"), v0=rng.uniform(0.12, 0.6), w0=rng.uniform(0.006, 0.013),
        wobble_amp=rng.uniform(0.0, 0.0015), wobble_freq=rng.uniform(80, 250), wobble_phase=rng.uniform(0, 6.3),
        arm_dir=normalize([-1.0, rng.uniform(-0.4, 0.4), rng.uniform(0.6, 1.4)]),
        light_cam=normalize([rng.uniform(-1, 1), rng.uniform(-1.2, -0.2), rng.uniform(-1.0, -0.2)]),
    )
    if kind == "trickle":
        p.v0, p.w0 = rng.uniform(*TRICKLE_V0_M_S), rng.uniform(*TRICKLE_W0_M)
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


def in_view(p: SceneParams, pt_base, margin=10) -> bool:
    """Whether the base point ``pt_base`` projects at least ``margin`` px inside the image, in front of the camera."""
    c = transform(inv_T(p.base_from_camera), np.asarray(pt_base)[None])
    uv = project(p.K, c)[0]
    return bool(margin <= uv[0] < p.width - margin and margin <= uv[1] < p.height - margin and c[0, 2] > 0.1)


def sample_frame(seed: int, split: str, index: int, kind: str | None = None, K=DEFAULT_K, width=480, height=480,
                 trickle_prob: float = 0.0):
    """Deterministic (params, style, effects rng, kind) for frame ``index`` of ``split``. A drawn
    'pour' becomes a 'trickle' with probability ``trickle_prob`` (0: the datasets of before, frame
    for frame)."""
    split_id = {"seen": 1, "unseen": 2}[split]
    rng = keyed_rng(seed, split_id, index, 7)
    style = sample_style(rng, split)
    if kind is None:
        r = rng.random()
        kind = "pour" if r < 0.5 else ("no_pour" if r < 0.75 else ("upright" if r < 0.85 else "out_of_view"))
        if kind == "pour" and trickle_prob > 0 and rng.random() < trickle_prob:
            kind = "trickle"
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
        if not (in_view(p, p.source_t_base, 20) and in_view(p, [*p.target_xy, p.table_z + p.target.height], 20)):
            continue
        if kind in ("pour", "trickle"):
            geo = scene_geometry(p)
            uv = project(p.K, geo["stream_cam"])
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
            if inside.mean() < 0.8 or geo["stream_cam"][:, 2].min() < 0.1:
                continue
        break
    fx_rng = keyed_rng(seed, split_id, index, 11)
    return p, style, fx_rng, kind
