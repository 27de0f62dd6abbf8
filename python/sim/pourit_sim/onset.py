"""Onset latency of one episode: how soon after liquid first leaves the lip the daemon's feedback
sees the stream land where it does (docs/sim.md, 'Onset benchmark').

Definitions (per episode, over its lockstep frames in capture order):

- t0: the capture time of the first frame at which liquid leaves the lip (``Truth.flow.pouring``);
- an *observed* frame: the daemon's feedback for it is valid with a landing model that is a
  measurement (``OBSERVED_LANDING_MODELS``: not the tracker's PREDICTED, not none);
- a *detecting* frame: observed, and its landing point (``landing_point[:2]``, base frame) is within
  ``MATCH_MOUTH_RADII`` mouth radii of the true landing point;
- t_det: the capture time of the first frame at or after t0 that starts a run of at least
  ``DETECTION_RUN_FRAMES`` consecutive detecting frames; latency = t_det - t0; a *miss* when there
  is no such frame with t_det - t0 <= ``onset.window_s``;
- the volume poured before detection: the poured volume at t_det;
- for a diagnosis, the first observed frame at or after t0, wherever it lands (``first_observed_s``);
- false onsets: observed frames while no liquid leaves the lip (the frames before t0; every frame
  of a dry pour, which has no t0);
- the stream at ``PROBE_DELAY_S`` after t0: its flow rate and its width in the image (the lip
  diameter w0 times fx over the lip's depth in the camera frame).

``onset_summary`` is a pure function of the records (``OnsetFrame``, one per frame; ``frame_record``
makes one from the loop's feedback, truth and state) and of a probe for the stream at a time
(``stream_probe`` for an episode).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from pourit_train.geometry import inv_T, transform

from . import physics, world
from .config import SimConfig

#: Landing models of a measured landing point (pourit.v1 LandingModel); PREDICTED is the stream
#: tracker's prediction through a perception gap, UNSPECIFIED no landing point.
OBSERVED_LANDING_MODELS = ("OBSERVED", "PARABOLA", "LINEAR")
DETECTION_RUN_FRAMES = 2  # consecutive detecting frames that make a detection (the first one's time is t_det)
MATCH_MOUTH_RADII = 1.0  # a detecting frame's landing point is within this many mouth radii of the true one
PROBE_DELAY_S = 0.2  # the stream's flow rate and width are taken this long after t0 (s)
TIME_EPS_S = 1e-9  # frame times are k / rate: comparisons of times allow this much rounding (s)


@dataclass(frozen=True)
class OnsetFrame:
    """What the onset metric needs of one lockstep frame (base frame, metres)."""

    t_s: float  # capture time
    pouring: bool  # liquid leaves the lip
    poured_ml: float  # volume poured up to t_s
    arm_xy_m: tuple[float, float]  # the arm's displacement at t_s
    feedback_valid: bool  # the daemon's feedback for this frame is valid (False: invalid or none received)
    landing_model: str | None  # its landing model (None: no feedback)
    landing_xy_m: tuple[float, float] | None  # its landing point, horizontal part
    true_landing_xy_m: tuple[float, float] | None  # the true landing point (None: the stream never reaches the mouth plane)
    mouth_radius_m: float


@dataclass(frozen=True)
class StreamProbe:
    flow_ml_s: float  # flow rate at the lip
    width_px: float  # lip diameter w0 in the image: w0 fx / depth of the lip


def frame_record(fb: dict | None, tr: world.Truth, state: world.State) -> OnsetFrame:
    """The record of a frame from the daemon's decoded feedback (``messages.decode_feedback``; None:
    none received), the truth at its capture time and the state (poured volume, arm) then."""
    lp = fb.get("landing_point") if fb else None
    true_lp = tr.landing.point
    return OnsetFrame(t_s=float(tr.t), pouring=bool(tr.flow.pouring), poured_ml=float(state.poured_m3 * 1e6),
                      arm_xy_m=(float(state.arm.p[0]), float(state.arm.p[1])),
                      feedback_valid=bool(fb and fb.get("valid")), landing_model=fb.get("landing_model") if fb else None,
                      landing_xy_m=None if lp is None else (float(lp[0]), float(lp[1])),
                      true_landing_xy_m=None if true_lp is None else (float(true_lp[0]), float(true_lp[1])),
                      mouth_radius_m=float(tr.mouth_radius))


def observed(f: OnsetFrame) -> bool:
    """Valid feedback with a measured landing point."""
    return f.feedback_valid and f.landing_model in OBSERVED_LANDING_MODELS and f.landing_xy_m is not None


def detects(f: OnsetFrame) -> bool:
    """Observed, and within ``MATCH_MOUTH_RADII`` mouth radii of the true landing point."""
    if not observed(f) or f.true_landing_xy_m is None:
        return False
    d = math.dist(f.landing_xy_m, f.true_landing_xy_m)
    return d <= MATCH_MOUTH_RADII * f.mouth_radius_m


def onset_summary(frames: Sequence[OnsetFrame], window_s: float, rate_hz: float,
                  probe: Callable[[float, tuple[float, float]], StreamProbe]) -> dict:
    """The onset metrics of one episode's frames (capture order, one per frame); ``probe(t, arm_xy)``
    is the stream at time t with the arm at arm_xy (``stream_probe``). Without a pouring frame (a dry
    pour) every frame is no-liquid video and t0, the detection and the probe are None."""
    t0_index = next((i for i, f in enumerate(frames) if f.pouring), None)
    no_liquid = frames if t0_index is None else frames[:t0_index]
    out = {"t0_s": None, "t_det_s": None, "latency_s": None, "missed": None, "poured_before_det_ml": None, "first_observed_s": None,
           "flow_ml_s_at_t0_plus_0_2": None, "stream_width_px_at_t0_plus_0_2": None,
           "false_onset_frames": sum(observed(f) for f in no_liquid), "no_liquid_frames": len(no_liquid),
           "no_liquid_s": len(no_liquid) / rate_hz}
    if t0_index is None:
        return out
    t0 = frames[t0_index].t_s
    det = None
    for i in range(t0_index, len(frames) - DETECTION_RUN_FRAMES + 1):
        if frames[i].t_s - t0 > window_s + TIME_EPS_S:
            break
        if all(detects(frames[j]) for j in range(i, i + DETECTION_RUN_FRAMES)):
            det = frames[i]
            break
    first_observed = next((f for f in frames[t0_index:] if observed(f)), None)
    t_probe = t0 + PROBE_DELAY_S
    arm_then = [f.arm_xy_m for f in frames if f.t_s <= t_probe + TIME_EPS_S][-1]
    s = probe(t_probe, arm_then)
    out.update(t0_s=t0, missed=det is None, first_observed_s=None if first_observed is None else first_observed.t_s, flow_ml_s_at_t0_plus_0_2=s.flow_ml_s, stream_width_px_at_t0_plus_0_2=s.width_px)
    if det is not None:
        out.update(t_det_s=det.t_s, latency_s=det.t_s - t0, poured_before_det_ml=det.poured_ml)
    return out


def stream_probe(ep: world.Episode, t: float, arm_xy: tuple[float, float]) -> StreamProbe:
    """The stream of ``ep`` at time ``t`` with the arm displaced by ``arm_xy``: its flow rate
    (``physics.flow`` at the profile's tilt) and the lip diameter w0 in pixels, w0 fx / z, z the depth
    in the camera frame of the lip the stream leaves from (``physics.stream_start``)."""
    tr = world.observe(ep, world.State(t=t, arm=physics.Arm(p=(float(arm_xy[0]), float(arm_xy[1])))))
    depth = float(transform(inv_T(ep.base_from_camera), np.atleast_2d(tr.landing.lip))[0, 2])
    return StreamProbe(flow_ml_s=tr.flow.q * 1e6, width_px=tr.flow.w0 * float(ep.base.K[0, 0]) / depth)


def pour_start_time(ep: world.Episode, rate_hz: float) -> float | None:
    """t0 of a lockstep run of ``ep`` at ``rate_hz`` (the first frame time k / rate at which liquid
    leaves the lip; it depends on the tilt profile only), None for a dry pour."""
    period = 1.0 / rate_hz
    for k in range(world.n_frames(ep, rate_hz)):
        t = k * period
        if world.observe(ep, world.State(t=t, arm=physics.Arm())).flow.pouring:
            return t
    return None


def run_until(ep: world.Episode, cfg: SimConfig) -> float | None:
    """The simulated time an onset episode runs to: t0 + ``onset.window_s`` + ``onset.tail_s`` (None:
    no liquid ever leaves the lip, run it to its end)."""
    t0 = pour_start_time(ep, cfg.camera.rate_hz)
    return None if t0 is None else t0 + cfg.onset.window_s + cfg.onset.tail_s
