"""A pour over time (``render_sequence``): the container tilts up about its lip (pouring starts
past a threshold angle), holds, tilts back down, while the target is static, moves linearly or
moves randomly. ``sequence_plan`` draws the time-independent part, ``sequence_frame_params`` gives
the scene at a time; the frames are ``render.render_frame``'s with ``dataset.frame_record``'s
ground truth."""

from __future__ import annotations

import json
import math
import os

import numpy as np

from .containers import lip_point_obj
from .dataset import RENDER_VERSION, frame_record
from .frame_files import save_png, write_frame_files
from .geometry import DEFAULT_K, UP
from .render import render_frame
from .scene import SceneParams, in_view, sample_params, source_rotation_base
from .seeds import keyed_rng
from .styles import sample_style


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
    rng = keyed_rng(seed, 3, {"static": 0, "linear": 1, "random": 2}[target_motion], 5)
    style = sample_style(rng, split)
    for _ in range(50):
        base = sample_params(rng, style, "pour", K, width, height)
        if in_view(base, base.source_t_base, 40):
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
                    split: str = "seen", K=DEFAULT_K, width=480, height=480, progress=True, dry: bool = False):
    """A pour over time: the container tilts up about its lip (pouring starts past a threshold
    angle), holds, tilts back down; the target is static, moves linearly, or moves randomly (smooth random walk).
    ``dry``: the same motion with an empty container (no frame has liquid: the negatives a
    detector must not fire on).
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
        if dry:
            p.pouring = False
        fx_rng = keyed_rng(seed, 3, i, 13)
        rgb, mask, geo = render_frame(p, style, fx_rng)
        kind = "pour" if p.pouring else ("no_pour" if tilt > math.radians(40) else "upright")
        rec = frame_record(p, style, geo, kind, mask)
        name = f"{i:06d}"
        rec["name"], rec["timestamp"], rec["frame_index"] = name, ts, i
        rec["target_motion"] = target_motion
        save_png(os.path.join(frames_dir, name + "_rgb.png"), rgb)
        save_png(os.path.join(frames_dir, name + "_mask.png"), mask)
        write_frame_files(frames_dir, name, rec, p.K, geo["camera_from_source"], p.base_from_camera)
        stamps.append(ts)
        labels.append(rec["label"])
    seq = {"render_version": RENDER_VERSION, "seed": seed, "rate_hz": rate, "duration_s": duration,
           "frames": n, "target_motion": target_motion, "split": split, "dry": dry, "timestamps": stamps, "labels": labels,
           "tilt_max_deg": math.degrees(tilt_max), "tilt_pour_deg": math.degrees(tilt_pour),
           "style": {k: style[k] for k in ("source_shape", "target_shape", "liquid", "wall", "table")}}
    with open(os.path.join(out, "sequence.json"), "w") as f:
        json.dump(seq, f, indent=1, sort_keys=True)
    return seq
