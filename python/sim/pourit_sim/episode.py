"""One episode with the daemon in the loop.

Lockstep (``run_lockstep``): simulated time advances one camera period per frame. For frame k at
t_k = k / rate the simulator publishes the target pose, the source pose, (oracle: the mask) and
the image, all stamped t_k, then waits (at most ``link.command_wait_s`` of wall time) for the
daemon's command stamped t_k. That command reaches the arm at t_k + the perception latency
(simulated) and the arm executes it ``robot.latency_s`` later. A command that does not come is a
missed command: the arm goes on with its last one until its deadline or its own timeout brakes
it. With ``daemon.clock = "sim"`` the daemon's watchdog HOLDs are stamped on the simulated time
and reach the arm too; on the system clock they are counted, not executed (in lockstep the
daemon's wall clock is not the simulated one).

Real-time (``run_realtime``): simulated time is wall time since the start, and the stamps are
the wall clock (``time.time_ns()`` at the start plus simulated time: the daemon's own clock, which
stamps its watchdog HOLDs before the first image); frames go out at ``camera.realtime_rate_hz``
(a frame is published when it is rendered: the render time is the camera's latency; a tick
missed by more than a quarter period is skipped, as a camera drops a frame, and counted as late)
and every command, the watchdog's included, reaches the arm when it arrives.

The arm (both modes) passes every command it receives through the command gate of pourit_arm
(``GatedArm``: docs/arm.md, "synced" clocks, now = the simulated time of its arrival at the arm):
only an accepted command reaches ``world.command``, and its velocity stops at its deadline plus
the arm's latency (or earlier, at the arm's ``robot.command_timeout_s``). The result's ``gate``
counts the decisions.

Onset (lockstep only): every frame's feedback, truth and poured volume is kept as an
``onset.OnsetFrame``; the result's ``onset`` is ``onset.onset_summary`` of them (t0, the detection,
its latency, the volume poured before it, the stream at t0 + 0.2 s, false onsets before t0). An
onset episode runs only up to ``until_s`` (``onset.run_until``: t0 + onset.window_s + onset.tail_s).

Perception: ``model`` (the daemon runs the shipped model on the images), ``oracle`` (the daemon
takes the renderer's ground-truth mask from camera/mask; run it with --oracle-mask), ``open-loop``
(no daemon: the arm never moves; the baseline).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from pourit_train.geometry import inv_T

from pourit_arm.gate import CommandGate, GateConfig, Move
from pourit_arm.wire import WireError, decode_command

from . import messages as M
from . import onset, world
from .config import SimConfig
from .noise import PoseNoise, add_metric, container_points
from .render import FrameRenderer, render_mask
from .world import n_frames

PERCEPTIONS = ("model", "oracle", "open-loop")
PERCEPTION_GAPS = ("NO_LIQUID", "EMPTY_MASK", "NO_STREAM")  # invalid-feedback reasons a coasting arm rides through
EPOCH_NS = 1_000_000_000  # capture stamp of simulated time 0 (ns)


#: The hold reasons of the daemon's watchdog (a frame's own command never has them).
WATCHDOG = ("STALE_FEEDBACK", "NO_FEEDBACK")


def stamp_of(t: float) -> int:
    return EPOCH_NS + int(round(t * 1e9))


def time_of(stamp_ns: int) -> float:
    return (stamp_ns - EPOCH_NS) * 1e-9


class GatedArm:
    """The simulated arm's command gate (pourit_arm, docs/arm.md) with synced clocks: a stamp
    ``epoch_ns + t`` is simulated time t, and a command's arrival at the arm is the gate's now."""

    def __init__(self, cfg: SimConfig, epoch_ns: int = EPOCH_NS):
        self.gate = CommandGate(GateConfig(clock="synced", max_lifetime_ms=cfg.robot.max_command_lifetime_ms))
        self.epoch_ns = epoch_ns
        self.undecodable = 0

    def ns(self, t: float) -> int:
        return self.epoch_ns + int(round(t * 1e9))

    def s(self, stamp_ns: int) -> float:
        return (stamp_ns - self.epoch_ns) * 1e-9

    def offer(self, payload: bytes, t_arrival: float):
        """The order after the command in ``payload`` arrived at simulated time ``t_arrival``
        (``Move`` or ``Stop("hold", ...)``), or None when the gate refused it."""
        try:
            c = decode_command(payload)
        except WireError:
            self.undecodable += 1
            return None
        now = self.ns(t_arrival)
        if not self.gate.offer(c, now).accepted:
            return None
        return self.gate.poll(now)

    def apply(self, ep: world.Episode, state: world.State, t_arrival: float, order, velocity=None) -> world.State:
        """``order`` (from ``offer``) reaching the arm at ``t_arrival``: a Move's velocity until its
        deadline, a HOLD's zero velocity; ``velocity`` replaces the order's (the coasting what-if),
        acting until the accepted command's deadline."""
        until = self.s(self.gate.current.local_deadline_ns)
        if velocity is None:
            velocity = (order.vx, order.vy) if isinstance(order, Move) else (0.0, 0.0)
        return world.command(ep, state, t_arrival, velocity, until)

    def counters(self) -> dict:
        c = self.gate.counters
        return {"accepted": c["accepted"], "rejected": c["rejected"], "undecodable": self.undecodable}


@dataclass
class Events:
    """Robustness events in simulated time (s)."""

    kill_daemon_at_s: float | None = None  # SIGKILL the daemon at the first frame at or after this
    restart_after_s: float = 0.3  # ... and start it again this much simulated time later
    pose_gap_at_s: float | None = None  # publish no pose for pose_gap_s from here
    pose_gap_s: float = 0.3


class Camera:
    """The pictures of one episode (renderer appearance; the effects' generator per frame)."""

    def __init__(self, ep: world.Episode, cfg: SimConfig, prebuild: bool = False):
        self.ep, self.cfg = ep, cfg
        self._renderer = FrameRenderer(ep.base, ep.style) if prebuild else None

    def _fx_rng(self, k: int):
        return np.random.default_rng([self.ep.seed, world.SCENARIO_ID[self.ep.scenario], self.ep.index, int(k), 13])

    def shoot(self, truth: world.Truth, k: int, picture: bool, mask: bool):
        """(rgb or None, mask or None) of frame k."""
        p = world.scene_params(self.ep, truth)
        if picture:
            if self._renderer is None:
                self._renderer = FrameRenderer(self.ep.base, self.ep.style)
            rgb, m, _ = self._renderer.render(p, self._fx_rng(k))
            return rgb, (m if mask else None)
        if mask:
            return None, render_mask(p)[0]
        return None, None

    def encode(self, rgb: np.ndarray) -> tuple:
        c = self.cfg.camera
        if c.image_format == "png":
            return M.encode_png(rgb, c.png_compress_level), "png"
        return M.encode_jpeg(rgb, c.jpeg_quality), "jpeg"


class Tally:
    """Per-episode accounting shared by both modes."""

    def __init__(self, ep: world.Episode, cfg: SimConfig):
        self.ep, self.cfg = ep, cfg
        self.frames = []
        self.commands = {"track": 0, "hold": 0}
        self.hold_reasons: dict[str, int] = {}
        self.missed = 0
        self.watchdog = 0
        self.late = 0
        self.first_track_t = None
        self.add = {"source": [], "target": []}
        self.dropped_poses = {"source": 0, "target": 0}
        self.flow_err = [0.0, 0.0]
        self.final_error = None
        self.landing_est_err = []
        self.valid_pouring = 0
        self.predicted_pouring = 0
        self.pouring_frames = 0
        self.onset_frames: list[onset.OnsetFrame] = []

    def command(self, msg: dict, t: float):
        mode = msg.get("mode", "UNSPECIFIED")
        if mode == "TRACK":
            self.commands["track"] += 1
            if self.first_track_t is None:
                self.first_track_t = t
        else:
            self.commands["hold"] += 1
            r = msg.get("hold_reason", "?")
            if r == "INVALID_FEEDBACK":
                r = f"INVALID_FEEDBACK:{msg.get('invalid_feedback_reason', '?')}"
            self.hold_reasons[r] = self.hold_reasons.get(r, 0) + 1

    def truth(self, tr: world.Truth, period: float):
        if tr.flow.pouring and tr.landing_error is not None:
            self.flow_err[0] += tr.flow.q * tr.landing_error * period
            self.flow_err[1] += tr.flow.q * period
        a, b = self.ep.profile.full_flow_interval
        if a <= tr.t <= b and tr.flow.pouring and tr.landing_error is not None:
            self.final_error = tr.landing_error

    def feedback(self, fb: dict | None, tr: world.Truth, state: world.State | None = None):
        """A frame's feedback (None: none received) and truth; with the ``state`` at its capture (lockstep)
        the frame is also an onset record."""
        if state is not None:
            self.onset_frames.append(onset.frame_record(fb, tr, state))
        if not tr.flow.pouring:
            return
        self.pouring_frames += 1
        if fb and fb.get("valid") and fb.get("landing_point") and tr.landing.point is not None:
            self.valid_pouring += 1
            self.predicted_pouring += fb.get("landing_model") == "PREDICTED"
            est = np.array(fb["landing_point"][:2])
            self.landing_est_err.append(float(np.linalg.norm(est - tr.landing.point[:2])))

    def result(self, state: world.State, perception: str, mode: str, wall_s: float, extra: dict) -> dict:
        ep, cfg = self.ep, self.cfg
        poured = state.poured_m3
        spill_frac = state.spilled_m3 / poured if poured > 0 else 0.0
        pour_start_s = ep.profile.times[1]
        ttfc = None if self.first_track_t is None else self.first_track_t - pour_start_s
        est = np.array(self.landing_est_err) if self.landing_est_err else None
        return {
            "episode": ep.summary(), "perception": perception, "mode": mode,
            "success": bool(poured > 0 and spill_frac <= cfg.success.max_spill_fraction),
            "poured_ml": poured * 1e6, "inside_ml": state.inside_m3 * 1e6, "spilled_ml": state.spilled_m3 * 1e6,
            "spill_fraction": spill_frac,
            "final_landing_error_m": self.final_error,
            "mean_landing_error_m": self.flow_err[0] / self.flow_err[1] if self.flow_err[1] > 0 else None,
            "time_to_first_valid_command_s": ttfc,
            "frames": len(self.frames), "commands": dict(self.commands), "hold_reasons": dict(self.hold_reasons),
            "missed_commands": self.missed, "watchdog_holds": self.watchdog, "late_commands": self.late,
            "pouring_frames": self.pouring_frames, "valid_feedback_pouring": self.valid_pouring, "predicted_feedback_pouring": self.predicted_pouring,
            "perceived_landing_error_m": None if est is None else {"median": float(np.median(est)), "p90": float(np.quantile(est, 0.9)), "n": int(len(est))},
            "add_source_m": float(np.mean(self.add["source"])) if self.add["source"] else None,
            "add_target_m": float(np.mean(self.add["target"])) if self.add["target"] else None,
            "dropped_poses": dict(self.dropped_poses),
            "arm_final_m": [float(x) for x in state.arm.p],
            "onset": onset.onset_summary(self.onset_frames, cfg.onset.window_s, cfg.camera.rate_hz,
                                         lambda t, arm_xy: onset.stream_probe(ep, t, arm_xy)) if self.onset_frames else None,
            "wall_s": wall_s, **extra,
        }


class Publisher:
    """Composes and publishes (and records) one frame's inputs."""

    def __init__(self, ep: world.Episode, cfg: SimConfig, perception: str, link, recorder, camera: Camera):
        self.ep, self.cfg, self.perception, self.link, self.rec, self.camera = ep, cfg, perception, link, recorder, camera
        rng = np.random.default_rng([ep.seed, world.SCENARIO_ID[ep.scenario], ep.index, 29])
        self.noise = {"source": PoseNoise(cfg.noise, np.random.default_rng(rng.integers(2**63))),
                      "target": PoseNoise(cfg.noise, np.random.default_rng(rng.integers(2**63)))}
        self.points = {"source": container_points(ep.base.source, "y"), "target": container_points(ep.base.target, "z")}
        self.camera_from_base = inv_T(ep.base_from_camera)

    def _out(self, kind: str, stamp: int, payload: bytes):
        if self.link is not None:
            self.link.put(kind, payload)
        if self.rec is not None:
            self.rec.add(kind, stamp, payload)

    def static(self, stamp: int):
        """Calibration and hand-eye, recorded for viewers only: the daemon takes them from its
        robot.toml (it ignores network calibration by default), so they are not published."""
        if self.rec is None:
            return
        b = self.ep.base
        self.rec.add("calibration", stamp, M.camera_calibration(b.K, b.width, b.height, stamp))
        self.rec.add("tf", stamp, M.frame_transform(self.ep.base_from_camera, "base", "camera", stamp))

    def frame(self, tr: world.Truth, k: int, stamp: int, tally: Tally, poses_off: bool) -> float | None:
        """Publishes the frame's inputs; the wall time (time.monotonic) its image went out."""
        talk = self.link is not None or self.rec is not None
        poses = {"target": self.camera_from_base @ tr.base_from_target, "source": self.camera_from_base @ tr.base_from_source}
        for name in ("target", "source"):
            T = self.noise[name].apply(poses[name], tr.t)
            if T is None or poses_off:
                tally.dropped_poses[name] += 1
                continue
            tally.add[name].append(add_metric(poses[name], T, self.points[name]))
            if talk:
                self._out(name, stamp, M.frame_transform(T, "camera", name, stamp))
        if not talk:
            return None
        oracle = self.perception == "oracle"
        picture = not (oracle and self.cfg.camera.oracle_picture == "mask")
        rgb, mask = self.camera.shoot(tr, k, picture=picture, mask=oracle)
        if oracle:
            self._out("mask", stamp, M.compressed_image(M.encode_png(mask, 1), "png", stamp))
        if rgb is None:
            rgb = np.repeat(mask[..., None], 3, axis=2)
        data, fmt = self.camera.encode(rgb)
        msg = M.compressed_image(data, fmt, stamp)
        sent = time.monotonic()
        self._out("image", stamp, msg)
        if self.rec is not None:
            lp = tr.landing.point if tr.flow.pouring else None
            self.rec.add("ground_truth", stamp, M.ground_truth(stamp, tr.flow.pouring, lp, tr.mouth_center, tr.mouth_radius))
        return sent


def _state_record(tr: world.Truth, s: world.State) -> dict:
    return {"t_s": tr.t, "tilt_deg": math.degrees(tr.tilt), "pouring": tr.flow.pouring, "flow_ml_s": tr.flow.q * 1e6,
            "arm_p_m": list(s.arm.p), "arm_v_m_s": list(s.arm.v), "target_xy_m": [float(x) for x in tr.target_xy],
            "landing_error_m": tr.landing_error, "inside_fraction": tr.inside_fraction,
            "poured_ml": s.poured_m3 * 1e6, "spilled_ml": s.spilled_m3 * 1e6}


def run_lockstep(ep: world.Episode, cfg: SimConfig, perception: str, link=None, daemon=None, recorder=None,
                 events: Events | None = None, on_frame=None, until_s: float | None = None) -> dict:
    """One lockstep episode; ``link`` (ZenohLink or a test double) and ``daemon`` (DaemonProcess,
    for the robustness events) are None in open loop. ``until_s``: run only the frames captured up
    to this simulated time (s; None: the whole episode); the volumes are then those up to it."""
    if perception not in PERCEPTIONS:
        raise ValueError(f"perception must be one of {PERCEPTIONS}, got {perception!r}")
    if perception != "open-loop" and link is None:
        raise ValueError(f"perception {perception!r} needs a link to the daemon")
    events = events or Events()
    wall0 = time.monotonic()
    rate = cfg.camera.rate_hz
    period = 1.0 / rate
    camera = Camera(ep, cfg)
    pub = Publisher(ep, cfg, perception, link if perception != "open-loop" else None, recorder, camera)
    tally = Tally(ep, cfg)
    state = world.initial_state(ep)
    pub.static(stamp_of(0.0))
    down_since = None
    restarts = []
    hold_while_down = 0
    track_after_restart = 0
    gap_frames = {"during": [], "after": []}
    last_track = None
    coasted = 0
    # --clock sim: the daemon's time is the simulator's; its watchdog HOLDs are stamped on it and act.
    sim_clock = perception != "open-loop" and cfg.daemon.clock == "sim"
    clock_sent: dict[int, float] = {}
    latencies: list[float] = []
    watchdog_executed = 0
    arm = GatedArm(cfg)

    def latency(sent_wall: float | None, r) -> float:
        """Capture to arrival at the robot: measured (wall time from publishing to receiving) or fixed."""
        if cfg.perception.latency == "fixed" or sent_wall is None:
            return cfg.perception.latency_s
        return max(0.0, r.wall_s - sent_wall)

    frames = n_frames(ep, rate)
    if until_s is not None:
        frames = min(frames, int(math.floor(until_s * rate + 1e-9)) + 1)
    end = ep.duration if until_s is None else min(ep.duration, until_s)
    for k in range(frames):
        t = k * period
        state = world.advance(ep, state, t)
        tr = world.observe(ep, state)
        tally.truth(tr, period)
        stamp = stamp_of(t)
        # robustness events
        if daemon is not None and events.kill_daemon_at_s is not None and down_since is None and not restarts and t >= events.kill_daemon_at_s:
            daemon.kill()
            down_since = t
        if daemon is not None and down_since is not None and t >= down_since + events.restart_after_s:
            daemon.start()
            w0 = time.monotonic()
            ok = link.wait_alive(cfg.link.startup_timeout_s, daemon.proc)
            if not ok:
                raise RuntimeError(f"the restarted daemon did not come up:\n{daemon.log_tail()}")
            time.sleep(cfg.link.settle_s)
            restarts.append({"killed_at_s": down_since, "restarted_at_s": t, "startup_wall_s": time.monotonic() - w0})
            down_since = None
        gap = events.pose_gap_at_s is not None and events.pose_gap_at_s <= t < events.pose_gap_at_s + events.pose_gap_s
        if sim_clock:
            clock_sent[stamp] = time.monotonic()
            link.put_clock(stamp)
        image_sent = pub.frame(tr, k, stamp, tally, poses_off=gap)
        cmd = fb = None
        if perception != "open-loop":
            got = link.wait_for(lambda r: r.kind == "command" and r.msg.get("stamp_ns") == stamp and r.msg.get("hold_reason") not in WATCHDOG,
                                cfg.link.command_wait_s if down_since is None else min(cfg.link.command_wait_s, 0.5))
            if got and cfg.link.feedback_wait_s > 0:
                link.wait_for(lambda r: r.kind == "feedback" and r.msg.get("stamp_ns") == stamp, cfg.link.feedback_wait_s)
            arrivals = []  # (simulated arrival at the arm, "frame" | "watchdog", received)
            for r in link.take():
                s_ns = r.msg.get("stamp_ns")
                if r.kind == "command":
                    # a frame's own command is TRACK or HOLD for its feedback; a watchdog HOLD (no or
                    # stale feedback) carries the loop clock's time, on --clock sim a frame's stamp too
                    if s_ns == stamp and cmd is None and r.msg.get("hold_reason") not in WATCHDOG:
                        cmd = r
                    elif r.msg.get("hold_reason") in WATCHDOG:
                        tally.watchdog += 1
                        # On the system clock its stamp is the daemon's wall time: counted, not executed.
                        if sim_clock and s_ns in clock_sent:
                            arrivals.append((time_of(s_ns) + latency(clock_sent[s_ns], r), "watchdog", r))
                            if recorder is not None:
                                recorder.add("command", s_ns, r.payload)
                    else:
                        tally.late += 1
                elif r.kind == "feedback" and s_ns == stamp:
                    fb = r
            if cmd is None:
                tally.missed += 1
                if down_since is not None:
                    hold_while_down += 1
            else:
                tally.command(cmd.msg, t)
                lat = latency(image_sent, cmd)
                latencies.append(lat)
                arrivals.append((t + lat, "frame", cmd))
                if restarts and cmd.msg["mode"] == "TRACK":
                    track_after_restart += 1
                if recorder is not None:
                    recorder.add("command", stamp, cmd.payload)
            # the arm's gate decides in the order the commands reach the arm (stable: receipt order on ties)
            for t_arr, kind, r in sorted(arrivals, key=lambda a: a[0]):
                order = arm.offer(r.payload, t_arr)
                if order is None:
                    continue  # refused: the arm goes on with what it was doing
                v = None
                if kind == "watchdog":
                    watchdog_executed += 1
                elif isinstance(order, Move):
                    last_track = (t, (order.vx, order.vy))
                elif (cfg.robot.coast_on_perception_gap_s > 0 and last_track is not None
                      and r.msg["invalid_feedback_reason"] in PERCEPTION_GAPS
                      and t - last_track[0] <= cfg.robot.coast_on_perception_gap_s + 1e-9):
                    v = last_track[1]  # the what-if: keep the last TRACK's velocity through the gap
                    coasted += 1
                state = arm.apply(ep, state, t_arr, order, v)
            if fb is not None and recorder is not None:
                recorder.add("feedback", stamp, fb.payload)
            if events.pose_gap_at_s is not None and cmd is not None:
                key = "during" if gap else ("after" if t >= events.pose_gap_at_s + events.pose_gap_s else None)
                if key:
                    gap_frames[key].append({"t_s": t, "mode": cmd.msg["mode"], "hold_reason": cmd.msg["hold_reason"],
                                            "invalid_feedback_reason": cmd.msg["invalid_feedback_reason"],
                                            "arm_speed_m_s": float(np.linalg.norm(state.arm.v))})
        tally.feedback(fb.msg if fb else None, tr, state)
        row = {"k": k, "t_s": t, "pouring": tr.flow.pouring, "landing_error_m": tr.landing_error,
               "mode": cmd.msg["mode"] if cmd else None, "valid": fb.msg.get("valid") if fb else None}
        tally.frames.append(row)
        if recorder is not None:
            recorder.add_state(stamp, _state_record(tr, state))
        if on_frame is not None:
            on_frame(k, tr, state, cmd.msg if cmd else None)
    state = world.advance(ep, state, max(state.t, end))
    extra = {"rate_hz": rate, "until_s": until_s, "coasted_holds": coasted, "clock": cfg.daemon.clock if perception != "open-loop" else None,
             "watchdog_holds_executed": watchdog_executed, "gate": arm.counters(),
             "latency_median_s": float(np.median(latencies)) if latencies else None,
             "latency_p90_s": float(np.quantile(latencies, 0.9)) if latencies else None}
    if events.kill_daemon_at_s is not None:
        extra["restart"] = {"restarts": restarts, "missed_while_down": hold_while_down, "track_after_restart": track_after_restart}
    if events.pose_gap_at_s is not None:
        extra["pose_gap"] = gap_frames
    return tally.result(state, perception, "lockstep", time.monotonic() - wall0, extra)


def run_realtime(ep: world.Episode, cfg: SimConfig, perception: str, link=None, recorder=None) -> dict:
    """One real-time episode: the world runs on the wall clock; the latest command wins."""
    if perception not in PERCEPTIONS:
        raise ValueError(f"perception must be one of {PERCEPTIONS}, got {perception!r}")
    if perception != "open-loop" and link is None:
        raise ValueError(f"perception {perception!r} needs a link to the daemon")
    rate = cfg.camera.realtime_rate_hz
    period = 1.0 / rate
    camera = Camera(ep, cfg, prebuild=True)  # the textures before the clock starts
    pub = Publisher(ep, cfg, perception, link if perception != "open-loop" else None, recorder, camera)
    tally = Tally(ep, cfg)
    state = world.initial_state(ep)
    # stamps on the wall clock, the daemon's (--clock system) own: its watchdog HOLDs before the
    # first image carry it, and the arm's gate compares every stamp with one clock
    epoch_ns, wall0 = time.time_ns(), time.monotonic()
    arm = GatedArm(cfg, epoch_ns)
    pub.static(arm.ns(0.0))
    late_frames = 0
    render_s = []
    k = 0
    frame_stamps = set()
    while True:
        now = time.monotonic() - wall0
        if now > k * period + 0.25 * period:
            # a camera does not queue frames it could not deliver: skip to the next tick
            k_next = int(math.floor(now / period)) + 1
            late_frames += k_next - k
            k = k_next
        t_cap = k * period
        if t_cap > ep.duration + 1e-9:
            break
        now = time.monotonic() - wall0
        if now < t_cap:
            time.sleep(t_cap - now)
        # the world at the capture time, with every command that arrived before it
        state = _apply_arrivals(ep, cfg, state, link, tally, recorder, wall0, t_cap, frame_stamps, perception, arm)
        state = world.advance(ep, state, max(state.t, t_cap))
        tr = world.observe(ep, state)
        tally.truth(tr, period)
        stamp = arm.ns(t_cap)
        frame_stamps.add(stamp)
        r0 = time.monotonic()
        pub.frame(tr, k, stamp, tally, poses_off=False)
        render_s.append(time.monotonic() - r0)
        tally.frames.append({"k": k, "t_s": t_cap, "pouring": tr.flow.pouring, "landing_error_m": tr.landing_error})
        tally.feedback(None, tr)
        if recorder is not None:
            recorder.add_state(stamp, _state_record(tr, state))
        k += 1
    end = ep.duration
    now = time.monotonic() - wall0
    if now < end:
        time.sleep(end - now)
    state = _apply_arrivals(ep, cfg, state, link, tally, recorder, wall0, end, frame_stamps, perception, arm)
    state = world.advance(ep, state, max(state.t, end))
    extra = {"rate_hz": rate, "late_frames": late_frames, "frames_captured": len(render_s), "gate": arm.counters(),
             "render_s": {"median": float(np.median(render_s)), "max": float(np.max(render_s))} if render_s else None}
    res = tally.result(state, perception, "realtime", time.monotonic() - wall0, extra)
    return res


def _apply_arrivals(ep, cfg, state, link, tally, recorder, wall0, t_now, frame_stamps, perception, arm: GatedArm):
    """Advance the world through the commands that arrived up to simulated (= wall) time t_now,
    each offered to the arm's gate at its arrival and, if accepted, executed from then."""
    if link is None or perception == "open-loop":
        return state
    items = sorted(link.take(), key=lambda r: r.wall_s)
    for r in items:
        if r.kind == "feedback":
            if recorder is not None:
                recorder.add("feedback", r.msg.get("stamp_ns", 0), r.payload)
            continue
        t_arr = min(max(r.wall_s - wall0, state.t), t_now)
        state = world.advance(ep, state, t_arr)
        msg = r.msg
        if "mode" not in msg:
            continue
        if msg["stamp_ns"] in frame_stamps:
            tally.command(msg, arm.s(msg["stamp_ns"]))
        else:
            tally.watchdog += 1
        order = arm.offer(r.payload, t_arr)
        if order is not None:
            state = arm.apply(ep, state, t_arr, order)
        if recorder is not None:
            recorder.add("command", msg["stamp_ns"], r.payload)
    return state
