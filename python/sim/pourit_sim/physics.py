"""The simulator's physics, from first principles (docs/sim.md, 'Physics'). Pure functions of
time values: no clock, no I/O, no randomness (random draws happen once, in ``world.make_episode``).

- The arm (``Arm``, ``arm_advance``): it executes a commanded horizontal velocity of the source
  container after ``latency``, with a speed limit and an acceleration limit (a vector rate limiter,
  integrated exactly: velocity ramps at ``max_accel`` towards the command, position is the
  integral of that piecewise-linear velocity), and brakes to rest when its last command is older
  than ``command_timeout`` (silence is HOLD) or when the command's deadline (``until``, the arm
  gate's local deadline, docs/arm.md) plus ``latency`` has passed.
- The pour (``PourProfile``, ``flow``): a tilt profile of cosine-eased segments; the stream's exit
  speed follows Torricelli (v = sqrt(2 g h), the head h over the lip growing linearly with the
  tilt past the threshold), its lip diameter the renderer's model, and the flow rate mass
  continuity at the lip, Q = pi/4 w0^2 v0 (the renderer's ``sequence_frame_params``).
- The stream (``landing``): the renderer's ballistic curve (``pourit_train.scene.stream_curve``:
  from the lowest rim point projected onto the lifting plane, along the neck axis projected onto
  that plane, under gravity), crossed analytically with the target's mouth plane; its radius
  there from continuity, r = w0/2 sqrt(v0 / |v|).
- Spill (``inside_fraction``): the share of the stream's cross-section at the mouth plane that
  lies inside the mouth circle (the area of the intersection of two discs).
- The target (``TargetMotion``): static, linear, or a smooth random motion (a sum of sinusoids
  with random frequencies and phases, per axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from pourit_train.containers import lip_point_obj
from pourit_train.geometry import UP
from pourit_train.lifting import lifting_plane_base, onto_plane
from pourit_train.stream_physics import G, exit_direction


# ----------------------------------------------------------------------------------------------
# Geometry of the mouth: how much of a disc lies inside another
def lens_area(d: float, r1: float, r2: float) -> float:
    """Area of the intersection of two discs of radii r1, r2 whose centres are d apart (m^2)."""
    if r1 <= 0 or r2 <= 0:
        raise ValueError(f"lens_area: radii must be > 0, got r1={r1}, r2={r2}")
    d = abs(float(d))
    if d >= r1 + r2:
        return 0.0
    if d <= abs(r1 - r2):
        return math.pi * min(r1, r2) ** 2
    a1 = math.acos(max(-1.0, min(1.0, (d * d + r1 * r1 - r2 * r2) / (2 * d * r1))))
    a2 = math.acos(max(-1.0, min(1.0, (d * d + r2 * r2 - r1 * r1) / (2 * d * r2))))
    tri = 0.5 * math.sqrt(max(0.0, (-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2)))
    return r1 * r1 * a1 + r2 * r2 * a2 - tri


def inside_fraction(d: float, r_stream: float, r_mouth: float) -> float:
    """Share of a stream cross-section (disc of radius r_stream, centre d from the mouth centre)
    inside the mouth (disc of radius r_mouth)."""
    return min(1.0, max(0.0, lens_area(d, r_stream, r_mouth) / (math.pi * r_stream * r_stream)))


# ----------------------------------------------------------------------------------------------
# The arm
@dataclass(frozen=True)
class ArmLimits:
    latency_s: float
    max_speed_m_s: float
    max_accel_m_s2: float
    command_timeout_s: float
    workspace_radius_m: float


@dataclass(frozen=True)
class Arm:
    """The source container's horizontal motion: ``p`` its displacement from the start and ``v``
    its velocity (base x, y; m, m/s); ``cmd`` the velocity it is executing since ``cmd_t``, at the
    latest until ``cmd_until``; ``pending`` the commands received but not yet executing, as
    (execution time, vx, vy, execution end)."""

    p: tuple = (0.0, 0.0)
    v: tuple = (0.0, 0.0)
    cmd: tuple = (0.0, 0.0)
    cmd_t: float | None = None
    pending: tuple = ()
    cmd_until: float = math.inf


def ramp(p: np.ndarray, v: np.ndarray, c: np.ndarray, a: float, dt: float):
    """Exact motion over ``dt`` when the velocity moves at acceleration ``a`` straight towards the
    constant target ``c``: returns (p, v) at the end."""
    dv = c - v
    dist = float(np.linalg.norm(dv))
    if dist == 0.0:
        return p + v * dt, v.copy()
    t_r = dist / a
    if t_r >= dt:
        u = dv / dist
        return p + v * dt + 0.5 * a * dt * dt * u, v + a * dt * u
    return p + 0.5 * (v + c) * t_r + c * (dt - t_r), c.copy()


def clip_speed(c: np.ndarray, vmax: float) -> np.ndarray:
    s = float(np.linalg.norm(c))
    return c * (vmax / s) if s > vmax else c


def arm_command(arm: Arm, t_arrival: float, velocity, lim: ArmLimits, until: float | None = None) -> Arm:
    """A command (velocity, m/s; HOLD = zero) arriving at ``t_arrival``: executed from
    ``t_arrival + latency`` until ``until + latency`` (``until``: the command's deadline on the
    arm's clock, s; None: no deadline), or until the arm's own ``command_timeout``."""
    vx, vy = float(velocity[0]), float(velocity[1])
    if not (math.isfinite(vx) and math.isfinite(vy)):
        raise ValueError(f"arm_command: velocity must be finite, got {velocity}")
    end = math.inf if until is None else float(until) + lim.latency_s
    if math.isnan(end):
        raise ValueError(f"arm_command: until must be a time, got {until}")
    # by execution time; on a tie the command given later executes later (a stable sort)
    pend = tuple(sorted(arm.pending + ((t_arrival + lim.latency_s, vx, vy, end),), key=lambda c: c[0]))
    return replace(arm, pending=pend)


def arm_advance(arm: Arm, t0: float, t1: float, lim: ArmLimits) -> Arm:
    """The arm from time ``t0`` to ``t1`` (exact between events: a pending command starting, the
    command timing out)."""
    if t1 < t0:
        raise ValueError(f"arm_advance: time runs backwards ({t0} -> {t1})")
    p, v = np.array(arm.p, float), np.array(arm.v, float)
    cmd, cmd_t, cmd_until, pending = np.array(arm.cmd, float), arm.cmd_t, arm.cmd_until, list(arm.pending)
    t = t0
    while True:
        # events in (t, t1]: the next pending command, the current command's timeout or deadline
        t_next = t1
        if pending and pending[0][0] < t_next:
            t_next = max(pending[0][0], t)
        expiry = None if cmd_t is None else min(cmd_t + lim.command_timeout_s, cmd_until)
        if expiry is not None and t < expiry < t_next and np.any(cmd != 0):
            t_next = expiry
        c = clip_speed(cmd, lim.max_speed_m_s) if (expiry is None or t < expiry) else np.zeros(2)
        if cmd_t is None:
            c = np.zeros(2)
        p, v = ramp(p, v, c, lim.max_accel_m_s2, t_next - t)
        # workspace: a hard stop at the disc's edge (the outward velocity is cut)
        r = float(np.linalg.norm(p))
        if r > lim.workspace_radius_m:
            n = p / r
            p = n * lim.workspace_radius_m
            out = float(v @ n)
            if out > 0:
                v = v - out * n
        t = t_next
        while pending and pending[0][0] <= t:
            te, vx, vy, cmd_until = pending.pop(0)
            cmd, cmd_t = np.array([vx, vy]), te
        # the expiry of the command executing now (a command that starts after the previous one
        # expired is not expired with it)
        expiry = None if cmd_t is None else min(cmd_t + lim.command_timeout_s, cmd_until)
        if expiry is not None and t >= expiry:
            cmd = np.zeros(2)
        if t >= t1:
            break
    return Arm(p=tuple(p), v=tuple(v), cmd=tuple(cmd), cmd_t=cmd_t, pending=tuple(pending), cmd_until=cmd_until)


# ----------------------------------------------------------------------------------------------
# The pour
@dataclass(frozen=True)
class PourProfile:
    """Tilt keyframes (time s, tilt rad), cosine-eased between them, and the pour threshold and
    full-flow tilt (rad)."""

    times: tuple
    tilts: tuple
    tilt_pour: float
    tilt_max: float

    @staticmethod
    def build(tilt_pour: float, tilt_max: float, start_below: float, approach_s: float, aim_s: float,
              aim_fraction: float, ramp_s: float, hold_s: float, return_s: float, settle_s: float) -> "PourProfile":
        if not tilt_max > tilt_pour > start_below > 0:
            raise ValueError(f"PourProfile: need tilt_max > tilt_pour > start_below > 0, got "
                             f"{tilt_max}, {tilt_pour}, {start_below}")
        th0 = tilt_pour - start_below
        th_aim = tilt_pour + aim_fraction * (tilt_max - tilt_pour)
        ts = np.cumsum([0.0, approach_s, aim_s, ramp_s, hold_s, return_s, settle_s])
        return PourProfile(times=tuple(float(x) for x in ts),
                           tilts=(th0, tilt_pour, th_aim, tilt_max, tilt_max, th0, th0),
                           tilt_pour=tilt_pour, tilt_max=tilt_max)

    @property
    def duration(self) -> float:
        return self.times[-1]

    @property
    def aim_fraction(self) -> float:
        """The flow fraction the trickle reaches (the third keyframe)."""
        return (self.tilts[2] - self.tilt_pour) / (self.tilt_max - self.tilt_pour)

    @property
    def full_flow_interval(self) -> tuple:
        """(start, end) of the full-flow hold (s)."""
        return self.times[3], self.times[4]

    def tilt(self, t: float) -> float:
        ts, th = self.times, self.tilts
        if t <= ts[0]:
            return th[0]
        for i in range(len(ts) - 1):
            if t <= ts[i + 1]:
                span = ts[i + 1] - ts[i]
                s = (t - ts[i]) / span if span > 0 else 1.0
                return th[i] + (th[i + 1] - th[i]) * 0.5 * (1 - math.cos(math.pi * s))
        return th[-1]


@dataclass(frozen=True)
class Flow:
    pouring: bool
    fraction: float  # (tilt - tilt_pour) / (tilt_max - tilt_pour), clipped to [0, 1]
    v0: float  # exit speed (m/s)
    w0: float  # lip diameter (m)
    q: float  # volume flow rate (m^3/s)


def flow(tilt: float, tilt_pour: float, tilt_max: float, v0_full: float, w0_full: float, v0_floor: float) -> Flow:
    """The stream at a tilt (the renderer's sequence model): f = clip((tilt - tilt_pour) / (tilt_max
    - tilt_pour), 0, 1), v0 = max(v0_floor, v0_full sqrt(f)), w0 = w0_full (1 + sqrt(f)) / 2,
    Q = pi/4 w0^2 v0 while tilt > tilt_pour, else 0."""
    f = min(1.0, max(0.0, (tilt - tilt_pour) / (tilt_max - tilt_pour)))
    pouring = tilt > tilt_pour
    v0 = max(v0_floor, v0_full * math.sqrt(f))
    w0 = w0_full * (0.5 + 0.5 * math.sqrt(f))
    q = 0.25 * math.pi * w0 * w0 * v0 if pouring else 0.0
    return Flow(pouring, f, v0, w0, q)


# ----------------------------------------------------------------------------------------------
# The stream
@dataclass(frozen=True)
class Landing:
    lip: np.ndarray  # where the stream leaves (base, m)
    direction: np.ndarray  # unit exit direction (base)
    point: np.ndarray | None  # crossing of the mouth plane (base, m); None: it never gets there
    time_of_flight: float | None  # s
    speed: float | None  # |v| at the crossing (m/s)
    radius: float | None  # stream radius at the crossing (m)


def stream_start(base_from_source: np.ndarray, source) -> tuple:
    """(lip, unit direction) of the stream, as ``scene.stream_curve`` finds them: the lowest rim
    point projected onto the lifting plane, the neck axis projected onto that plane."""
    R = base_from_source[:3, :3]
    t0, n = lifting_plane_base(base_from_source)
    lip = onto_plane(t0 + R @ lip_point_obj(source, R), t0, n)
    return lip, exit_direction(R, n)


def ballistic_crossing(lip: np.ndarray, velocity: np.ndarray, z_plane: float):
    """Where and when the parabola lip + v t - g t^2/2 e_z comes down through z = z_plane:
    (point, t, velocity there), or None when it never reaches that height going down."""
    vz = float(velocity[2])
    disc = vz * vz + 2 * G * (float(lip[2]) - z_plane)
    if disc < 0:
        return None
    t = (vz + math.sqrt(disc)) / G
    if t < 0:
        return None
    pt = lip + velocity * t - 0.5 * G * t * t * UP
    pt[2] = z_plane
    return pt, t, velocity - G * t * UP


def landing(base_from_source: np.ndarray, source, v0: float, w0: float, mouth_z: float) -> Landing:
    lip, d = stream_start(base_from_source, source)
    x = ballistic_crossing(lip, v0 * d, mouth_z)
    if x is None:
        return Landing(lip, d, None, None, None, None)
    pt, t, vel = x
    speed = float(np.linalg.norm(vel))
    return Landing(lip, d, pt, t, speed, 0.5 * w0 * math.sqrt(v0 / speed))


# ----------------------------------------------------------------------------------------------
# The target
@dataclass(frozen=True)
class TargetMotion:
    """Horizontal displacement of the target from its start, as a function of time.

    static: 0. linear: ``velocity * t``. random: per axis j, sum_k a_kj (sin(2 pi f_kj t + phi_kj)
    - sin(phi_kj)), a smooth random path that starts at 0; with a_kj = c / (2 pi f_kj) every
    component has speed amplitude c and the rms speed is sqrt(K) c (K components per axis)."""

    kind: str
    velocity: tuple = (0.0, 0.0)
    amps: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    freqs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    phases: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self):
        if self.kind not in ("static", "linear", "random"):
            raise ValueError(f"TargetMotion: kind must be static, linear or random, got {self.kind!r}")

    def offset(self, t: float) -> np.ndarray:
        if self.kind == "static":
            return np.zeros(2)
        if self.kind == "linear":
            return np.asarray(self.velocity, float) * t
        w = 2 * np.pi * self.freqs
        return (self.amps * (np.sin(w * t + self.phases) - np.sin(self.phases))).sum(0)

    def velocity_at(self, t: float) -> np.ndarray:
        if self.kind == "static":
            return np.zeros(2)
        if self.kind == "linear":
            return np.asarray(self.velocity, float)
        w = 2 * np.pi * self.freqs
        return (self.amps * w * np.cos(w * t + self.phases)).sum(0)


def random_motion(rng: np.random.Generator, rms_speed: float, freq_range, components: int) -> TargetMotion:
    """A random TargetMotion of the given rms speed (m/s)."""
    freqs = rng.uniform(freq_range[0], freq_range[1], (components, 2))
    phases = rng.uniform(0, 2 * np.pi, (components, 2))
    c = rms_speed / math.sqrt(components)
    amps = c / (2 * np.pi * freqs)
    return TargetMotion("random", amps=amps, freqs=freqs, phases=phases)


def linear_motion(rng: np.random.Generator, speed_range) -> TargetMotion:
    speed = rng.uniform(speed_range[0], speed_range[1])
    ang = rng.uniform(0, 2 * np.pi)
    return TargetMotion("linear", velocity=(speed * math.cos(ang), speed * math.sin(ang)))
