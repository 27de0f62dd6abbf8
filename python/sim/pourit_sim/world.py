"""One episode's world: drawn once from a seed (``make_episode``), then advanced in time by pure
functions (``advance``, ``observe``, ``scene_params``). Time is a value (seconds since the
episode's start); nothing here reads a clock.

The scene comes from the renderer (``pourit_train.scene.sample_params``: camera and hand-eye,
table, wall, containers, light, appearance). The simulator then places the source container with
``place_source_for_pour`` so that its full-flow stream would land ``offset`` away from the target's
mouth centre if the arm never moved, and replaces the renderer's fixed pour by the pour profile
and the arm of ``physics``: the arm rotates the container about its pouring lip (as a person and
the renderer's sequence mode do) and translates it horizontally by the commanded velocity.

Two variants for the onset benchmark (docs/sim.md, 'Onset benchmark'): an *onset* episode draws its
pour profile's trickle (``aim_fraction``) from ``onset.aim_fraction``, and a *dry* episode is the
same motion with an empty source container: no liquid ever leaves the lip (the flow is never
pouring, the renderer draws no stream, the volumes stay 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pourit_train.containers import lip_point_obj
from pourit_train.geometry import DEFAULT_K, inv_T, make_T, project, transform
from pourit_train.scene import SceneParams, place_source_for_pour, sample_params, source_rotation_base
from pourit_train.styles import SHAPES, sample_style

from . import physics
from .config import SimConfig

SCENARIOS = ("static", "linear", "random")
SCENARIO_ID = {"static": 0, "linear": 1, "random": 2}


@dataclass(frozen=True)
class Episode:
    """Everything about an episode that does not change with time."""

    seed: int
    scenario: str
    index: int
    base: SceneParams  # the renderer's scene at full tilt, before the arm moves
    style: dict
    profile: physics.PourProfile
    v0_full: float
    w0_full: float
    v0_floor: float
    lip_obj: np.ndarray  # the pouring lip, source frame (the rim point lowest at full tilt)
    lip_world0: np.ndarray  # the lip in the base frame at the start (m)
    target_xy0: np.ndarray  # target centre at the start (base, m)
    motion: physics.TargetMotion
    offset: np.ndarray  # designed initial offset: full-flow landing minus mouth centre at t = 0 (m)
    drop: float  # lip height above the mouth (m)
    limits: physics.ArmLimits
    dt: float
    dry: bool = False  # an empty source container: the same motion, no liquid

    @property
    def duration(self) -> float:
        return self.profile.duration

    @property
    def mouth_z(self) -> float:
        return float(self.base.table_z + self.base.target.height)

    @property
    def mouth_radius(self) -> float:
        return float(self.base.target.mouth_radius)

    @property
    def base_from_camera(self) -> np.ndarray:
        return self.base.base_from_camera

    def summary(self) -> dict:
        b = self.base
        return {"seed": self.seed, "scenario": self.scenario, "index": self.index,
                "source": b.source.as_dict(), "target": b.target.as_dict(),
                "liquid": self.style["liquid"], "split": self.style["split"],
                "tilt_pour_deg": math.degrees(self.profile.tilt_pour), "tilt_max_deg": math.degrees(self.profile.tilt_max),
                "v0_full_m_s": self.v0_full, "w0_full_m": self.w0_full, "drop_m": self.drop,
                "offset_m": [float(x) for x in self.offset], "offset_norm_m": float(np.linalg.norm(self.offset)),
                "aim_fraction": self.profile.aim_fraction, "dry": self.dry,
                "target_motion": self.motion.kind,
                "target_velocity_m_s": [float(x) for x in self.motion.velocity] if self.motion.kind == "linear" else None,
                "duration_s": self.duration}


@dataclass(frozen=True)
class State:
    t: float
    arm: physics.Arm
    poured_m3: float = 0.0
    inside_m3: float = 0.0
    spilled_m3: float = 0.0
    # trapezoid bookkeeping: flow rate and inside share at time t
    q: float = 0.0
    f_in: float = 1.0


@dataclass(frozen=True)
class Truth:
    """The world at one instant (base frame, metres)."""

    t: float
    tilt: float
    flow: physics.Flow
    base_from_source: np.ndarray
    base_from_target: np.ndarray
    target_xy: np.ndarray
    mouth_center: np.ndarray
    mouth_radius: float
    landing: physics.Landing
    inside_fraction: float  # share of the stream's cross-section inside the mouth (1 when not pouring)
    landing_error: float | None  # horizontal distance landing point - mouth centre (m)


def _arm_limits(cfg: SimConfig) -> physics.ArmLimits:
    r = cfg.robot
    return physics.ArmLimits(r.latency_s, r.max_speed_m_s, r.max_accel_m_s2, r.command_timeout_s, r.workspace_radius_m)


def _in_view(base: SceneParams, pts_base, margin: float) -> bool:
    c = transform(inv_T(base.base_from_camera), np.atleast_2d(pts_base))
    if np.any(c[:, 2] < 0.1):
        return False
    uv = project(base.K, c)
    return bool(np.all((uv[:, 0] >= margin) & (uv[:, 0] < base.width - margin) & (uv[:, 1] >= margin) & (uv[:, 1] < base.height - margin)))


class SceneError(RuntimeError):
    pass


ONSET_AIM_STREAM = 103  # the last seed word of an onset episode's aim_fraction generator


def onset_aim_fraction(seed: int, scenario: str, index: int, cfg: SimConfig) -> float:
    """The trickle's flow fraction of onset episode ``index``: log-uniform in ``onset.aim_fraction``,
    from a generator of the episode's own seed (the scene stays the closed-loop episode's)."""
    lo, hi = cfg.onset.aim_fraction
    rng = np.random.default_rng([int(seed), SCENARIO_ID[scenario], int(index), ONSET_AIM_STREAM])
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def make_episode(seed: int, scenario: str, index: int, cfg: SimConfig, onset: bool = False, dry: bool = False) -> Episode:
    """The episode ``index`` of ``scenario`` for ``seed``: the same arguments give the same world.
    ``onset``: the pour profile's aim_fraction is ``onset_aim_fraction`` (else ``pour.aim_fraction``);
    ``dry``: the source container is empty. Neither changes the scene, the offset or the motion."""
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {SCENARIOS}, got {scenario!r}")
    sc, pc = cfg.scene, cfg.pour
    aim_fraction = onset_aim_fraction(seed, scenario, index, cfg) if onset else pc.aim_fraction
    rng = np.random.default_rng([int(seed), SCENARIO_ID[scenario], int(index), 101])
    for _attempt in range(sc.max_attempts):
        style = sample_style(rng, sc.split)
        style["source_shape"] = str(rng.choice(list(sc.source_shapes)))
        style["target_shape"] = str(rng.choice(list(sc.target_shapes)))
        base = sample_params(rng, style, "pour", DEFAULT_K, 480, 480)
        base.v0 = float(rng.uniform(*sc.v0_m_s))
        base.w0 = float(rng.uniform(*sc.w0_m))
        tilt_pour = math.radians(rng.uniform(*pc.tilt_pour_deg))
        tilt_max = max(math.radians(rng.uniform(*pc.tilt_max_deg)), tilt_pour + math.radians(pc.min_tilt_span_deg))
        base.tilt, base.pouring = tilt_max, True
        r_off = rng.uniform(*sc.offset_mouth_radii) * base.target.mouth_radius
        a_off = rng.uniform(0, 2 * np.pi)
        offset = np.array([r_off * math.cos(a_off), r_off * math.sin(a_off)])
        drop = float(rng.uniform(*sc.drop_m))
        # the full-flow stream aimed at the mouth centre, then the lip moved so that the stream
        # of the reference flow lands `offset` from the centre (a horizontal move of the lip moves
        # the whole stream by the same vector)
        base.source_t_base = place_source_for_pour(base, np.zeros(2), drop)
        R_max = source_rotation_base(base.pour_dir, tilt_max, base.roll, base.z_sign)
        lip_obj = lip_point_obj(base.source, R_max)
        lip_world0 = base.source_t_base + R_max @ lip_obj
        tilt_ref = tilt_max if sc.offset_reference == "full_flow" else tilt_pour + ONSET_DTILT
        ref = _reference_landing(base, lip_obj, lip_world0, tilt_ref, tilt_pour, tilt_max, pc.v0_floor_m_s)
        if ref is None:
            continue
        mouth_xy = base.target_xy
        lip_world0 = lip_world0 + np.array([*(mouth_xy + offset - ref[:2]), 0.0])
        base.source_t_base = lip_world0 - R_max @ lip_obj
        profile = physics.PourProfile.build(tilt_pour, tilt_max, math.radians(pc.start_below_deg), pc.approach_s, pc.aim_s,
                                            aim_fraction, pc.ramp_s, pc.hold_s, pc.return_s, pc.settle_s)
        if scenario == "static":
            motion = physics.TargetMotion("static")
        elif scenario == "linear":
            motion = physics.linear_motion(rng, cfg.target.linear_speed_m_s)
        else:
            motion = physics.random_motion(rng, float(rng.uniform(*cfg.target.random_speed_m_s)), cfg.target.random_freq_hz,
                                           cfg.target.random_components)
        ep = Episode(seed=int(seed), scenario=scenario, index=int(index), base=base, style=style, profile=profile,
                     v0_full=base.v0, w0_full=base.w0, v0_floor=pc.v0_floor_m_s, lip_obj=lip_obj, lip_world0=lip_world0,
                     target_xy0=base.target_xy.copy(), motion=motion, offset=offset, drop=drop, limits=_arm_limits(cfg),
                     dt=cfg.physics.dt_s, dry=dry)
        if _episode_in_view(ep, sc.view_margin_px):
            return ep
    raise SceneError(f"no scene in view after scene.max_attempts = {sc.max_attempts} draws (seed {seed}, "
                     f"{scenario} #{index}); lower scene.view_margin_px or the offset/speed ranges")


ONSET_DTILT = 1e-4  # rad past the threshold: "the onset stream"


def _reference_landing(base, lip_obj, lip_world, tilt, tilt_pour, tilt_max, v0_floor):
    R = source_rotation_base(base.pour_dir, tilt, base.roll, base.z_sign)
    T = make_T(R, lip_world - R @ lip_obj)
    fl = physics.flow(tilt, tilt_pour, tilt_max, base.v0, base.w0, v0_floor)
    ld = physics.landing(T, base.source, fl.v0, fl.w0, float(base.table_z + base.target.height))
    return ld.point


def _episode_in_view(ep: Episode, margin: float) -> bool:
    """The lip, the container, the target's mouth over the whole episode, and the stream's landing
    at the onset and at full flow (if the arm stayed put) are in the image."""
    base = ep.base
    pts = [ep.lip_world0, base.source_t_base]
    for t in np.arange(0.0, ep.duration + 1e-9, 0.25):
        xy = ep.target_xy0 + ep.motion.offset(t)
        pts.append([xy[0], xy[1], ep.mouth_z])
        pts.append([xy[0], xy[1], base.table_z])
    for tilt in (ep.profile.tilt_pour + ONSET_DTILT, ep.profile.tilt_max):
        T = _base_from_source(ep, tilt, np.zeros(2))
        fl = physics.flow(tilt, ep.profile.tilt_pour, ep.profile.tilt_max, ep.v0_full, ep.w0_full, ep.v0_floor)
        ld = physics.landing(T, base.source, fl.v0, fl.w0, ep.mouth_z)
        if ld.point is None:
            return False
        pts.append(ld.point)
    return _in_view(base, np.array(pts, float), margin)


def _base_from_source(ep: Episode, tilt: float, arm_p: np.ndarray) -> np.ndarray:
    b = ep.base
    R = source_rotation_base(b.pour_dir, tilt, b.roll, b.z_sign)
    lip = ep.lip_world0 + np.array([arm_p[0], arm_p[1], 0.0])
    return make_T(R, lip - R @ ep.lip_obj)


def n_frames(ep: Episode, rate: float) -> int:
    """Frames of a lockstep run of the whole episode at ``rate`` (Hz): k / rate for k = 0 .. n - 1."""
    return int(math.floor(ep.duration * rate + 1e-9)) + 1


def initial_state(ep: Episode) -> State:
    s = State(t=0.0, arm=physics.Arm())
    tr = observe(ep, s)
    return replace(s, q=tr.flow.q, f_in=tr.inside_fraction)


def observe(ep: Episode, state: State) -> Truth:
    """The true world at ``state.t`` (a dry episode's flow is never pouring; its landing is where
    the stream would land)."""
    t = state.t
    tilt = ep.profile.tilt(t)
    fl = physics.flow(tilt, ep.profile.tilt_pour, ep.profile.tilt_max, ep.v0_full, ep.w0_full, ep.v0_floor)
    if ep.dry:
        fl = replace(fl, pouring=False, q=0.0)
    T_src = _base_from_source(ep, tilt, np.asarray(state.arm.p))
    target_xy = ep.target_xy0 + ep.motion.offset(t)
    b = ep.base
    T_tgt = make_T(np.eye(3), [target_xy[0], target_xy[1], b.table_z + b.target.height / 2])
    mouth = np.array([target_xy[0], target_xy[1], ep.mouth_z])
    ld = physics.landing(T_src, b.source, fl.v0, fl.w0, ep.mouth_z)
    if ld.point is None:
        f_in, err = 0.0, None
    else:
        err = float(np.linalg.norm(ld.point[:2] - mouth[:2]))
        f_in = physics.inside_fraction(err, ld.radius, ep.mouth_radius) if fl.pouring else 1.0
    return Truth(t=t, tilt=tilt, flow=fl, base_from_source=T_src, base_from_target=T_tgt, target_xy=target_xy,
                 mouth_center=mouth, mouth_radius=ep.mouth_radius, landing=ld, inside_fraction=f_in, landing_error=err)


def command(ep: Episode, state: State, t_arrival: float, velocity, until: float | None = None) -> State:
    """A velocity command (m/s, base x/y; HOLD = (0, 0)) reaching the arm at ``t_arrival``; it
    acts until ``until`` (its local deadline, s; None: until the arm's own timeout), each moment
    delayed by the arm's latency."""
    return replace(state, arm=physics.arm_command(state.arm, t_arrival, velocity, ep.limits, until))


def advance(ep: Episode, state: State, t_end: float) -> State:
    """The world from ``state.t`` to ``t_end``, in physics steps of at most ``ep.dt``: the arm
    exactly, the poured / inside / spilled volumes by the trapezoidal rule on Q and Q f_in."""
    if t_end < state.t:
        raise ValueError(f"advance: t_end {t_end} is before the state's time {state.t}")
    s = state
    n = max(1, int(math.ceil((t_end - s.t) / ep.dt - 1e-9))) if t_end > s.t else 0
    t0 = s.t
    for i in range(n):
        t1 = t0 + (t_end - t0) * (i + 1) / n
        arm = physics.arm_advance(s.arm, s.t, t1, ep.limits)
        s1 = replace(s, t=t1, arm=arm)
        tr = observe(ep, s1)
        h = t1 - s.t
        dq = 0.5 * h * (s.q + tr.flow.q)
        dout = 0.5 * h * (s.q * (1.0 - s.f_in) + tr.flow.q * (1.0 - tr.inside_fraction))
        s = replace(s1, poured_m3=s.poured_m3 + dq, inside_m3=s.inside_m3 + (dq - dout), spilled_m3=s.spilled_m3 + dout,
                    q=tr.flow.q, f_in=tr.inside_fraction)
    return s


def scene_params(ep: Episode, truth: Truth) -> SceneParams:
    """The renderer's scene for the world at ``truth.t``."""
    p = SceneParams(**{**ep.base.__dict__})
    p.tilt = truth.tilt
    p.source_t_base = truth.base_from_source[:3, 3].copy()
    p.target_xy = truth.target_xy.copy()
    p.pouring = truth.flow.pouring
    p.v0 = truth.flow.v0
    p.w0 = truth.flow.w0
    return p


def shapes_ok(split: str, shapes) -> bool:
    return all(s in SHAPES[split] for s in shapes)
