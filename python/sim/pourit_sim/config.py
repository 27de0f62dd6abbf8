"""The simulator's configuration: every number that matters, with its unit, default and check.

``SimConfig()`` is the default configuration (the values documented in docs/sim.md and in
``pourit_sim/default.toml``, which is generated from these dataclasses and checked by the tests).
``load_config(path)`` reads a TOML file whose sections and keys are a subset of these; an
unknown key, a wrong type or an out-of-range value is a ``ConfigError`` naming the key, e.g.
``sim config `robot.max_speed_m_s`: must be > 0, got -1.0``.

Ranges are ``[low, high]`` lists; a value is drawn uniformly from the range per episode.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib


class ConfigError(ValueError):
    """A bad configuration value; the message names the key."""


def _f(default, doc: str, check: str = "", choices: tuple = ()):
    """A config field: ``doc`` is its documentation (unit first), ``check`` one of '>0', '>=0',
    '(0,1)', '[0,1]', '[0,1)', 'range>0', 'range>=0', 'int>0', 'int>=0', 'nonempty', 'bins>0' (a non-empty,
    strictly increasing list of numbers > 0: the edges between bins)."""
    kw = {"metadata": {"doc": doc, "check": check, "choices": choices}}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda d=tuple(default): d, **kw)
    return field(default=default, **kw)


@dataclass(frozen=True)
class CameraConfig:
    rate_hz: float = _f(30.0, "camera frames per simulated second in lockstep mode (Hz): the camera's "
                        "rate (docs/sim.md, 'Budget')", ">0")
    realtime_rate_hz: float = _f(6.0, "camera rate of the real-time mode (Hz): a frame renders in about "
                                 "0.14 s on one core here, and the period must stay below the daemon's "
                                 "200 ms feedback timeout", ">0")
    image_format: str = _f("png", "image encoding on camera/image: png (lossless: the model sees the "
                           "rendered pixels exactly, as in training) or jpeg", choices=("png", "jpeg"))
    jpeg_quality: int = _f(95, "JPEG quality when image_format = jpeg (1-100)", "int>0")
    oracle_picture: str = _f("render", "the picture sent with an oracle mask (the daemon does not look at it "
                             "with --oracle-mask): 'render' (the renderer's frame) or 'mask' (the mask as a grey "
                             "picture, 6x cheaper; the bench uses it)", choices=("render", "mask"))
    png_compress_level: int = _f(1, "zlib level of the PNG encoder (0-9; 1 is fast, same pixels)", "int>=0")


@dataclass(frozen=True)
class SceneConfig:
    split: str = _f("seen", "renderer appearance vocabulary (the shipped model was trained on 'seen')",
                    choices=("seen", "unseen"))
    source_shapes: tuple = _f(("cup", "bottle", "jar"), "source container shapes drawn from (renderer "
                              "shapes)", "nonempty")
    target_shapes: tuple = _f(("cup", "bowl", "jar"), "target container shapes drawn from (a narrow "
                              "bottle is not a pouring target)", "nonempty")
    offset_mouth_radii: tuple = _f((0.0, 1.2), "initial offset, in radii of the target's mouth: distance "
                                   "between the mouth centre and where the reference stream (offset_reference) "
                                   "lands at the start; direction uniform", "range>=0")
    offset_reference: str = _f("onset", "which stream the initial offset refers to: 'onset' (the first "
                               "liquid: the arm starts the pour over the target, as a careful pourer does) "
                               "or 'full_flow' (the stream at full tilt)", choices=("onset", "full_flow"))
    drop_m: tuple = _f((0.06, 0.14), "height of the pouring lip above the target's mouth (m)", "range>0")
    v0_m_s: tuple = _f((0.15, 0.45), "exit speed of the stream at full flow (m/s); Torricelli's "
                       "v = sqrt(2 g h) for a head h of 1.1-10 mm over the lip", "range>0")
    w0_m: tuple = _f((0.006, 0.011), "stream diameter at the lip at full flow (m); renderer 0.006-0.013",
                     "range>0")
    view_margin_px: float = _f(25.0, "the lip, the target's mouth over the whole episode and the stream's "
                               "landing points stay this far inside the image (pixels)", ">=0")
    max_attempts: int = _f(200, "scene draws before giving up on a seed (count)", "int>0")


@dataclass(frozen=True)
class PourConfig:
    tilt_pour_deg: tuple = _f((45.0, 60.0), "tilt from upright at which liquid starts to flow (deg; "
                              "renderer sequence_plan)", "range>0")
    tilt_max_deg: tuple = _f((85.0, 110.0), "tilt at full flow (deg)", "range>0")
    min_tilt_span_deg: float = _f(20.0, "tilt_max - tilt_pour is at least this (deg)", ">0")
    start_below_deg: float = _f(8.0, "the episode starts this far below the pour threshold (deg)", ">0")
    approach_s: float = _f(0.5, "tilt from the start to the threshold (s)", ">0")
    aim_s: float = _f(0.5, "trickle: tilt from the threshold to aim_fraction of the tilt span (s)", ">=0")
    aim_fraction: float = _f(0.05, "flow fraction f = (tilt - tilt_pour) / span reached at the end of "
                             "the trickle (unitless)", "[0,1)")
    ramp_s: float = _f(2.0, "tilt from the trickle to full flow (s)", ">0")
    hold_s: float = _f(3.0, "full flow (s)", ">0")
    return_s: float = _f(1.0, "tilt back to start_below_deg under the threshold (s)", ">0")
    settle_s: float = _f(0.3, "simulated after the tilt-back (s)", ">=0")
    v0_floor_m_s: float = _f(0.05, "smallest exit speed while flowing (m/s; the renderer's clamp)", ">0")


@dataclass(frozen=True)
class RobotConfig:
    latency_s: float = _f(0.05, "from a command's arrival to the arm starting to execute it (s)", ">=0")
    max_speed_m_s: float = _f(0.15, "the arm's horizontal speed limit for the container (m/s)", ">0")
    max_accel_m_s2: float = _f(1.0, "the arm's acceleration limit (m/s^2)", ">0")
    command_timeout_s: float = _f(0.25, "the arm brakes to rest when its last command is older than "
                                  "this (s): silence is HOLD", ">0")
    coast_on_perception_gap_s: float = _f(0.0, "what-if, off by default: the arm keeps executing the last TRACK "
                                          "through a HOLD for a perception gap (no_liquid, empty_mask, no_stream) "
                                          "for up to this long after that TRACK (s). 0: every HOLD stops the arm "
                                          "(the daemon's contract). It measures what a controller that coasts "
                                          "through short perception gaps would gain", ">=0")
    workspace_radius_m: float = _f(0.35, "the container stays within this horizontal distance of its "
                                   "start (m); velocity out of the disc is cut", ">0")
    max_command_lifetime_ms: int = _f(1000, "the arm's command gate (pourit_arm, docs/arm.md; synced clocks: the "
                                      "simulated time): a command whose deadline_ns - stamp_ns exceeds this is refused "
                                      "(ms). Every command passes the gate at its arrival; an accepted one acts until "
                                      "its deadline plus latency_s, a refused one (expired, older, no deadline, ...) not at all",
                                      "int>0")


@dataclass(frozen=True)
class TargetConfig:
    linear_speed_m_s: tuple = _f((0.01, 0.03), "speed of a linearly moving target (m/s); direction "
                                 "uniform in the horizontal plane", "range>0")
    random_speed_m_s: tuple = _f((0.01, 0.03), "rms speed of a randomly moving target (m/s)", "range>0")
    random_freq_hz: tuple = _f((0.1, 0.5), "frequencies of the random motion's components (Hz)", "range>0")
    random_components: int = _f(3, "sinusoids per axis of the random motion (count)", "int>0")


@dataclass(frozen=True)
class NoiseConfig:
    rotation_deg: float = _f(0.0, "std of the pose rotation noise per axis (deg; axis-angle, object "
                             "frame)", ">=0")
    translation_m: float = _f(0.0, "std of the pose translation noise per axis (m; camera frame)", ">=0")
    dropout: float = _f(0.0, "probability that a pose message is not published (per pose)", "[0,1)")
    correlation_s: float = _f(0.0, "time constant of the noise (s): 0 = white (independent per frame), "
                              "else a first-order Gauss-Markov process", ">=0")


@dataclass(frozen=True)
class PerceptionConfig:
    latency: str = _f("measured", "lockstep: simulated time from a frame's capture to its command's arrival "
                      "at the robot: 'measured' (the wall time from publishing the frame's image to receiving its "
                      "command: the daemon's processing and transport on this machine) or 'fixed' (latency_s)",
                      choices=("measured", "fixed"))
    latency_s: float = _f(0.03, "lockstep, latency = 'fixed': the latency (s); also a watchdog HOLD's (which "
                          "has no image)", ">=0")


@dataclass(frozen=True)
class LinkConfig:
    command_wait_s: float = _f(3.0, "lockstep: wall-clock wait for the command of a frame; no command "
                               "by then is a missed command (s)", ">0")
    feedback_wait_s: float = _f(0.2, "lockstep: after the command, extra wait for the frame's feedback "
                                "(s)", ">=0")
    startup_timeout_s: float = _f(60.0, "wait for the daemon's liveliness token (s)", ">0")
    settle_s: float = _f(0.3, "after the daemon is alive, wait this long before the first frame (s)", ">=0")


@dataclass(frozen=True)
class PhysicsConfig:
    dt_s: float = _f(0.005, "physics step (s): volumes are integrated with the trapezoidal rule on "
                     "it, the arm exactly", ">0")


@dataclass(frozen=True)
class SuccessConfig:
    max_spill_fraction: float = _f(0.01, "an episode succeeds when at most this fraction of the poured "
                                   "volume lands outside the target's mouth (the paper's 'without "
                                   "spilling')", "[0,1)")


@dataclass(frozen=True)
class ControlConfig:
    """Overrides of the daemon's [control] section in the simulator's robot.toml; an unset key keeps the daemon's default (config/robot.toml)."""

    kp: float = _f(None, "proportional gain (1/s)", "opt>=0")
    ki: float = _f(None, "integral gain (1/s^2)", "opt>=0")
    deadband_m: float = _f(None, "deadband of the landing error (m)", "opt>=0")
    max_speed_m_s: float = _f(None, "speed limit of the correction (m/s)", "opt>0")
    max_accel_m_s2: float = _f(None, "acceleration limit of the correction (m/s^2)", "opt>0")
    integral_limit_m_s: float = _f(None, "clamp of the integral term (m/s)", "opt>=0")
    feedback_timeout_ms: int = _f(None, "feedback older than this gives HOLD (ms, an integer)", "optint>0")
    target_feedforward: float = _f(None, "gain on the target mouth's velocity added to the command", "opt>=0")
    latency_compensation_s: float = _f(None, "latency the error is predicted over (s)", "opt>=0")

    def overrides(self) -> dict:
        """The keys set, for the daemon's robot.toml."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}


@dataclass(frozen=True)
class DaemonConfig:
    threads: int = _f(1, "the daemon's inference threads (count)", "int>0")
    pose_health_reference_hz: float = _f(0.0, "0: the daemon's own [pose_health] limits (10 deg, 2 cm per frame). "
                                         "> 0: the rate those per-frame limits are meant for; the robot.toml scales them by "
                                         "this / camera rate, the same limits per second (the 10 Hz bench's 20: 2 cm per "
                                         "frame at 10 Hz; at 30 Hz it would be 6.7 mm, below the frame-to-frame jitter of a "
                                         "4 mm-noise pose, docs/sim.md) (Hz)", ">=0")
    clock: str = _f("sim", "lockstep: the daemon's loop clock: 'sim' (pourit-daemon --clock sim follows the time the "
                    "simulator publishes on the clock key before each frame, so its watchdog, staleness and "
                    "controller run on simulated time and its watchdog HOLDs act on the arm) or 'system' (its own "
                    "wall clock: watchdog HOLDs are counted, not executed). Real-time mode always uses 'system'",
                    choices=("sim", "system"))
    tracking: bool = _f(True, "the daemon's stream tracker ([tracking] enabled; true, its default, predicts the "
                        "feedback through short perception gaps and gates outliers; false judges every frame alone)",
                        choices=(True, False))


@dataclass(frozen=True)
class OnsetConfig:
    """The onset benchmark (`pourit-sim onset`, docs/sim.md 'Onset benchmark'): how soon the daemon sees a pour start."""

    window_s: float = _f(1.5, "detection window (s): a pour whose first detection comes later than this after the "
                         "first liquid leaves the lip (t0) is a miss", ">0")
    tail_s: float = _f(0.1, "an onset episode runs up to t0 + window_s + this (simulated s), not to the end of its "
                       "pour, so that a run of observed frames starting at the window's end is still confirmed", ">=0")
    aim_fraction: tuple = _f((0.02, 0.6), "onset episodes only: the pour profile's aim_fraction (the trickle's flow "
                             "fraction) is drawn log-uniformly from this range per episode (from the episode's own "
                             "seeded generator), which spreads the flow at t0 + 0.2 s from below 1 to 8 ml/s and more; "
                             "closed-loop episodes keep pour.aim_fraction (unitless, in (0, 1))", "range>0")
    flow_bins_ml_s: tuple = _f((1.0, 2.0, 4.0, 8.0), "edges of the flow-rate bins of the onset tables, flow at "
                               "t0 + 0.2 s (ml/s): [1, 2, 4, 8] gives < 1, 1-2, 2-4, 4-8, >= 8", "bins>0")
    width_bins_px: tuple = _f((5.0, 6.0, 7.0), "edges of the stream-width bins of the onset tables: the lip "
                              "diameter w0 at t0 + 0.2 s in the image, w0 fx / depth of the lip (pixels); [5, 6, 7] "
                              "gives < 5, 5-6, 6-7, >= 7 (the 120 onset episodes of seed 1 span 4.2-12.1 px, median 6.5)",
                              "bins>0")


@dataclass(frozen=True)
class SimConfig:
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    pour: PourConfig = field(default_factory=PourConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    success: SuccessConfig = field(default_factory=SuccessConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    onset: OnsetConfig = field(default_factory=OnsetConfig)

    def __post_init__(self):
        validate(self)

    def replace(self, **sections) -> "SimConfig":
        """A copy with some sections' keys replaced: ``cfg.replace(noise={"rotation_deg": 2})``."""
        new = {}
        for f in dataclasses.fields(self):
            sec = getattr(self, f.name)
            if f.name in sections:
                upd = sections[f.name]
                if isinstance(upd, dict):
                    sec = _section_from_dict(type(sec), {**dataclasses.asdict(sec), **upd}, f.name)
                else:
                    sec = upd
            new[f.name] = sec
        unknown = set(sections) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ConfigError(f"sim config: unknown section(s) {sorted(unknown)}")
        return SimConfig(**new)

    def as_dict(self) -> dict:
        return {f.name: _plain(dataclasses.asdict(getattr(self, f.name))) for f in dataclasses.fields(self)}


def _plain(d: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def _check(key: str, value, check: str, choices: tuple):
    def bad(msg):
        raise ConfigError(f"sim config `{key}`: {msg}, got {value!r}")

    if check.startswith("opt"):
        if value is None:
            return
        check = check[3:]
    if choices:
        if value not in choices:
            bad(f"must be one of {list(choices)}")
        return
    if check.startswith("range"):
        if not (isinstance(value, (tuple, list)) and len(value) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
            bad("must be a [low, high] pair of numbers")
        lo, hi = value
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            bad("must have finite low <= high")
        if check == "range>0" and lo <= 0:
            bad("must be > 0")
        if check == "range>=0" and lo < 0:
            bad("must be >= 0")
        return
    if check == "nonempty":
        if not (isinstance(value, (tuple, list)) and len(value) > 0 and all(isinstance(x, str) for x in value)):
            bad("must be a non-empty list of strings")
        return
    if check == "bins>0":
        if not (isinstance(value, (tuple, list)) and len(value) > 0
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value)):
            bad("must be a non-empty list of finite numbers")
        if value[0] <= 0 or any(b <= a for a, b in zip(value, value[1:])):
            bad("must be > 0 and strictly increasing")
        return
    if check.startswith("int"):
        if not isinstance(value, int) or isinstance(value, bool):
            bad("must be an integer")
        if check == "int>0" and value <= 0:
            bad("must be > 0")
        if check == "int>=0" and value < 0:
            bad("must be >= 0")
        return
    if check:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            bad("must be a finite number")
        ok = {">0": value > 0, ">=0": value >= 0, "(0,1)": 0 < value < 1, "[0,1]": 0 <= value <= 1,
              "[0,1)": 0 <= value < 1}[check]
        if not ok:
            bad(f"must be {'in ' + check if check[0] in '([' else check[0:-1] + ' ' + check[-1]}")


def validate(cfg: SimConfig) -> None:
    for sf in dataclasses.fields(cfg):
        sec = getattr(cfg, sf.name)
        for f in dataclasses.fields(sec):
            _check(f"{sf.name}.{f.name}", getattr(sec, f.name), f.metadata.get("check", ""), f.metadata.get("choices", ()))
    if cfg.camera.jpeg_quality > 100:
        raise ConfigError(f"sim config `camera.jpeg_quality`: must be <= 100, got {cfg.camera.jpeg_quality}")
    if cfg.camera.png_compress_level > 9:
        raise ConfigError(f"sim config `camera.png_compress_level`: must be <= 9, got {cfg.camera.png_compress_level}")
    if cfg.pour.tilt_max_deg[1] >= 180:
        raise ConfigError(f"sim config `pour.tilt_max_deg`: must be < 180, got {list(cfg.pour.tilt_max_deg)}")
    if cfg.pour.tilt_pour_deg[0] <= cfg.pour.start_below_deg:
        raise ConfigError(f"sim config `pour.start_below_deg`: must be below the smallest pour threshold "
                          f"{cfg.pour.tilt_pour_deg[0]}, got {cfg.pour.start_below_deg}")
    if cfg.pour.tilt_max_deg[1] - cfg.pour.tilt_pour_deg[0] < cfg.pour.min_tilt_span_deg:
        raise ConfigError(f"sim config `pour.min_tilt_span_deg`: no tilt_max in {list(cfg.pour.tilt_max_deg)} is "
                          f"{cfg.pour.min_tilt_span_deg} deg past a tilt_pour in {list(cfg.pour.tilt_pour_deg)}")
    from pourit_train.styles import SHAPES

    for key in ("source_shapes", "target_shapes"):
        for s in getattr(cfg.scene, key):
            if s not in SHAPES[cfg.scene.split]:
                raise ConfigError(f"sim config `scene.{key}`: {s!r} is not a shape of the renderer's "
                                  f"{cfg.scene.split!r} split {SHAPES[cfg.scene.split]}")
    if cfg.onset.aim_fraction[1] >= 1:
        raise ConfigError(f"sim config `onset.aim_fraction`: must be < 1 (a flow fraction below full flow), "
                          f"got {list(cfg.onset.aim_fraction)}")
    if cfg.control.kp == 0 and cfg.control.ki == 0:  # both set to 0
        raise ConfigError("sim config `control.kp`: kp and ki must not both be 0, got 0")


def _section_from_dict(cls, d: dict, name: str):
    known = {f.name: f for f in dataclasses.fields(cls)}
    for k in d:
        if k not in known:
            raise ConfigError(f"sim config `{name}.{k}`: unknown key (known: {sorted(known)})")
    vals = {}
    for k, v in d.items():
        default = known[k].default if known[k].default is not dataclasses.MISSING else known[k].default_factory()
        if isinstance(default, tuple):
            if not isinstance(v, (list, tuple)):
                raise ConfigError(f"sim config `{name}.{k}`: must be a list, got {v!r}")
            v = tuple(v)
        elif isinstance(v, int) and not isinstance(v, bool) and (isinstance(default, float) or (default is None and known[k].type in ("float", float))):
            v = float(v)
        vals[k] = v
    return cls(**vals)


def config_from_dict(d: dict) -> SimConfig:
    known = {f.name: f for f in dataclasses.fields(SimConfig)}
    sections = {}
    for name, sec in d.items():
        if name not in known:
            raise ConfigError(f"sim config `{name}`: unknown section (known: {sorted(known)})")
        if not isinstance(sec, dict):
            raise ConfigError(f"sim config `{name}`: must be a table, got {sec!r}")
        sections[name] = _section_from_dict(known[name].default_factory, sec, name)
    return SimConfig(**sections)


def load_config(path: str | Path | None) -> SimConfig:
    """The configuration of a TOML file (``None``: the defaults)."""
    if path is None:
        return SimConfig()
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"sim config file {str(p)!r} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"sim config file {str(p)!r}: {e}") from None
    return config_from_dict(data)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def default_toml() -> str:
    """The documented default configuration as TOML (pourit_sim/default.toml is this text)."""
    cfg = SimConfig()
    lines = ["# pourit-sim configuration: every key with its unit and default (generated from",
             "# pourit_sim/config.py by `pourit-sim config`; a file passed with --config may set any subset).", ""]
    for sf in dataclasses.fields(cfg):
        sec = getattr(cfg, sf.name)
        lines.append(f"[{sf.name}]")
        if sec.__doc__ and not sec.__doc__.startswith(type(sec).__name__ + "("):
            lines.append(f"# {sec.__doc__.strip()}")
        for f in dataclasses.fields(sec):
            lines.append(f"# {f.metadata['doc']}")
            v = getattr(sec, f.name)
            lines.append(f"# {f.name} = (unset: the daemon's default)" if v is None else f"{f.name} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)
