"""Robustness runs (lockstep, the daemon in the loop):

1. the daemon is SIGKILLed during the full-flow hold and started again ``restart_after_s`` of
   simulated time later: while it is gone no command comes, the arm's own command timeout
   brakes it to rest (silence is HOLD); after the restart the daemon tracks again;
2. the pose stream stops for 300 ms during the full-flow hold: the daemon answers those frames
   with HOLD (stale / missing pose) once the last pose is older than the pairing skew, the arm comes to rest, and tracking resumes after the gap.
"""

from __future__ import annotations

import json
from pathlib import Path

from . import world
from .config import SimConfig
from .episode import Events
from .runner import Rig

SPEED_AT_REST_M_S = 1e-3  # "at rest": below 1 mm/s
POSE_SKEW_S = 0.05  # the daemon's [sync] max_pose_skew_ms default (config/robot.toml)


def run_robustness(cfg: SimConfig, out: Path, seed: int = 1, scenario: str = "linear", perception: str = "oracle",
                   index: int = 0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    # bounded waits while the daemon is known to be gone stay short (see episode.run_lockstep)
    ep = world.make_episode(seed, scenario, index, cfg)
    full0, full1 = ep.profile.full_flow_interval
    kill_at = round(full0 + 0.3, 3)
    gap_at = round(full0 + 0.3, 3)
    rig = Rig(cfg, out / "work")
    try:
        r_kill = rig.run(ep, perception, record=out / "daemon_restart.mcap",
                         events=Events(kill_daemon_at_s=kill_at, restart_after_s=0.5))
        r_gap = rig.run(ep, perception, record=out / "pose_gap.mcap", events=Events(pose_gap_at_s=gap_at, pose_gap_s=0.3))
    finally:
        rig.close()
    checks = {}
    rs = r_kill["restart"]
    checks["daemon_restarted"] = len(rs["restarts"]) == 1
    checks["no_command_while_gone"] = rs["missed_while_down"] >= 4
    checks["arm_at_rest_before_restart"] = _arm_speed_at(out / "daemon_restart.mcap", rs["restarts"][0]["restarted_at_s"] if rs["restarts"] else None) < SPEED_AT_REST_M_S
    checks["tracking_after_restart"] = rs["track_after_restart"] >= 5
    checks["pour_recovers_after_restart"] = bool(r_kill["final_landing_error_m"] is not None and r_kill["final_landing_error_m"] < ep.mouth_radius)
    g = r_gap["pose_gap"]
    during, after = g["during"], g["after"]
    # a frame within the daemon's pose-pairing skew of the last pose before the gap still pairs
    # with it (at 30 Hz the gap's first frame is 33 ms after it): every later frame must HOLD
    during = [c for c in during if c["t_s"] >= gap_at + POSE_SKEW_S - 1e-9]
    checks["hold_during_pose_gap"] = bool(during) and all(c["mode"] == "HOLD" for c in during)
    checks["hold_reason_is_the_pose"] = bool(during) and all(c["invalid_feedback_reason"] in ("STALE_POSE", "NO_SOURCE_POSE", "NO_TARGET_POSE", "UNHEALTHY_POSE") or c["hold_reason"] in ("STALE_FEEDBACK",) for c in during)
    checks["arm_at_rest_in_gap"] = bool(during) and during[-1]["arm_speed_m_s"] < SPEED_AT_REST_M_S
    checks["tracking_resumes_after_gap"] = len(after) >= 3 and any(c["mode"] == "TRACK" for c in after[:3])
    checks["pour_recovers_after_gap"] = bool(r_gap["final_landing_error_m"] is not None and r_gap["final_landing_error_m"] < ep.mouth_radius)
    report = {"ok": all(checks.values()), "checks": checks, "kill_at_s": kill_at, "gap_at_s": gap_at,
              "daemon_restart": _short(r_kill), "pose_gap": _short(r_gap)}
    (out / "robustness.json").write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    return report


def _short(r: dict) -> dict:
    keys = ("success", "spill_fraction", "spilled_ml", "poured_ml", "final_landing_error_m", "commands", "hold_reasons",
            "missed_commands", "restart", "pose_gap", "record")
    return {k: r[k] for k in keys if k in r}


def _arm_speed_at(path: Path, t: float | None) -> float:
    """The arm's speed in the recorded /sim/state at the last frame before simulated time t."""
    if t is None:
        return float("inf")
    from mcap.reader import make_reader

    from .episode import stamp_of

    best = None
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=["/sim/state"]):
            if msg.log_time < stamp_of(t):
                best = json.loads(msg.data)
    if best is None:
        return float("inf")
    vx, vy = best["arm_v_m_s"]
    return (vx * vx + vy * vy) ** 0.5
