"""The onset metric (pourit_sim.onset) on hand-made frame records, the dry and onset episodes of
the world, the lockstep loop's onset bookkeeping against a scripted daemon, the [onset]
configuration and the onset tables. No Zenoh, no binaries."""

import math
import time

import numpy as np
import pytest

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from pourit_train.geometry import inv_T, transform

from pourit_sim import messages as M
from pourit_sim import physics, world
from pourit_sim.bench import ONSET_GOAL, bins, onset_stats, onset_tables, summarize, tables
from pourit_sim.config import ConfigError, SimConfig, config_from_dict
from pourit_sim.episode import run_lockstep
from pourit_sim.link import Received
from pourit_sim.onset import (OnsetFrame, StreamProbe, frame_record, onset_summary, pour_start_time, run_until,
                              stream_probe)

RATE = 30.0
WINDOW = 1.5
R = 0.03  # mouth radius (m)
T0_INDEX = 16  # first pouring frame of the records below


def frame(k: int, pouring: bool | None = None, model: str | None = None, dist: float = 0.0, valid: bool = True,
          poured: float | None = None, arm=(0.0, 0.0)) -> OnsetFrame:
    """Frame k at 30 Hz; pouring from T0_INDEX on; feedback ``model`` (None: none) landing ``dist``
    (m) from the true landing point (0.1, 0.2)."""
    pouring = k >= T0_INDEX if pouring is None else pouring
    true_xy = (0.1, 0.2)
    return OnsetFrame(t_s=k / RATE, pouring=pouring, poured_ml=poured if poured is not None else max(0, k - T0_INDEX) * 0.1,
                      arm_xy_m=arm, feedback_valid=model is not None and valid, landing_model=model,
                      landing_xy_m=None if model is None else (true_xy[0] + dist, true_xy[1]), true_landing_xy_m=true_xy,
                      mouth_radius_m=R)


def records(n: int = 80, **observed_at) -> list[OnsetFrame]:
    """n frames; ``observed_at`` maps "k<index>" to (model, dist) of that frame's feedback."""
    out = []
    for k in range(n):
        model, dist = observed_at.get(f"k{k}", (None, 0.0))
        out.append(frame(k, model=model, dist=dist))
    return out


def fixed_probe(t, arm_xy):
    return StreamProbe(flow_ml_s=2.5, width_px=6.0)


def summary_of(frames, probe=fixed_probe):
    return onset_summary(frames, WINDOW, RATE, probe)


def test_two_consecutive_observed_frames_near_the_truth_are_a_detection():
    o = summary_of(records(k20=("OBSERVED", 0.0), k21=("PARABOLA", 0.01)))
    assert o["t0_s"] == pytest.approx(T0_INDEX / RATE)
    assert o["t_det_s"] == pytest.approx(20 / RATE) and o["latency_s"] == pytest.approx(4 / RATE)
    assert o["missed"] is False and o["poured_before_det_ml"] == pytest.approx(0.4) and o["first_observed_s"] == o["t_det_s"]
    assert o["flow_ml_s_at_t0_plus_0_2"] == 2.5 and o["stream_width_px_at_t0_plus_0_2"] == 6.0


def test_a_run_of_one_observed_frame_does_not_count():
    o = summary_of(records(k20=("OBSERVED", 0.0), k22=("LINEAR", 0.0), k23=("OBSERVED", 0.0)))
    assert o["t_det_s"] == pytest.approx(22 / RATE)
    assert summary_of(records(k20=("OBSERVED", 0.0), k22=("OBSERVED", 0.0)))["missed"] is True


def test_predicted_feedback_does_not_count():
    assert summary_of(records(k20=("PREDICTED", 0.0), k21=("PREDICTED", 0.0)))["missed"] is True
    # a predicted frame breaks a run
    o = summary_of(records(k20=("OBSERVED", 0.0), k21=("PREDICTED", 0.0), k22=("OBSERVED", 0.0), k23=("OBSERVED", 0.0)))
    assert o["t_det_s"] == pytest.approx(22 / RATE)


def test_invalid_feedback_or_no_landing_model_does_not_count():
    fs = records()
    fs[20] = frame(20, model="OBSERVED", valid=False)
    fs[21] = frame(21, model="OBSERVED")
    assert summary_of(fs)["missed"] is True
    fs[20] = frame(20, model="UNSPECIFIED")
    assert summary_of(fs)["missed"] is True


def test_a_landing_farther_than_the_mouth_radius_does_not_count():
    assert summary_of(records(k20=("OBSERVED", 1.01 * R), k21=("OBSERVED", 0.0)))["missed"] is True
    assert summary_of(records(k20=("OBSERVED", R), k21=("OBSERVED", -R)))["t_det_s"] == pytest.approx(20 / RATE)


def test_no_detection_within_the_window_is_a_miss():
    last = T0_INDEX + int(round(WINDOW * RATE))  # t0 + 1.5 s: still in the window
    o = summary_of(records(**{f"k{last}": ("OBSERVED", 0.0), f"k{last + 1}": ("OBSERVED", 0.0)}))
    assert o["latency_s"] == pytest.approx(WINDOW) and o["missed"] is False
    o = summary_of(records(**{f"k{last + 1}": ("OBSERVED", 0.0), f"k{last + 2}": ("OBSERVED", 0.0)}))
    assert o["missed"] is True and o["latency_s"] is None and o["t_det_s"] is None and o["poured_before_det_ml"] is None
    assert o["t0_s"] == pytest.approx(T0_INDEX / RATE) and o["flow_ml_s_at_t0_plus_0_2"] == 2.5


def test_false_onsets_are_observed_frames_before_t0_only():
    o = summary_of(records(k3=("OBSERVED", 0.0), k4=("PARABOLA", 0.5), k5=("PREDICTED", 0.0), k30=("OBSERVED", 0.5),
                           k31=("OBSERVED", 0.5)))
    assert o["false_onset_frames"] == 2  # k3, k4: a far landing is still an observation; PREDICTED is not
    assert o["no_liquid_frames"] == T0_INDEX and o["no_liquid_s"] == pytest.approx(T0_INDEX / RATE)
    assert o["missed"] is True and o["first_observed_s"] == pytest.approx(30 / RATE)  # k30, k31 land 0.5 m away


def test_a_dry_pour_is_all_no_liquid_video():
    fs = [frame(k, pouring=False, model="OBSERVED" if k in (40, 41, 42) else None) for k in range(200)]
    o = summary_of(fs, probe=lambda t, a: pytest.fail("a dry pour has no stream to probe"))
    assert o["false_onset_frames"] == 3 and o["no_liquid_frames"] == 200 and o["no_liquid_s"] == pytest.approx(200 / RATE)
    assert o["t0_s"] is None and o["missed"] is None and o["latency_s"] is None
    assert o["flow_ml_s_at_t0_plus_0_2"] is None


def test_the_probe_is_taken_0_2_s_after_t0_with_the_arm_of_that_frame():
    calls = []
    fs = [frame(k, arm=(0.001 * k, 0.0)) for k in range(40)]
    onset_summary(fs, WINDOW, RATE, lambda t, arm: calls.append((t, arm)) or StreamProbe(1.0, 5.0))
    (t, arm), = calls
    assert t == pytest.approx(T0_INDEX / RATE + 0.2) and arm == pytest.approx((0.001 * (T0_INDEX + 6), 0.0))


# -- the world: onset and dry episodes
def test_onset_episodes_draw_their_trickle_and_keep_the_scene():
    cfg = SimConfig()
    lo, hi = cfg.onset.aim_fraction
    aims = []
    for i in range(30):
        closed = world.make_episode(1, "linear", i, cfg)
        ep = world.make_episode(1, "linear", i, cfg, onset=True)
        assert ep.profile.aim_fraction == pytest.approx(world.make_episode(1, "linear", i, cfg, onset=True).profile.aim_fraction)
        assert closed.profile.aim_fraction == pytest.approx(cfg.pour.aim_fraction)
        assert np.array_equal(ep.offset, closed.offset) and np.array_equal(ep.lip_world0, closed.lip_world0)
        assert ep.motion.velocity == closed.motion.velocity and ep.profile.times == closed.profile.times
        aims.append(ep.profile.aim_fraction)
    assert lo <= min(aims) and max(aims) <= hi and len(set(aims)) == 30
    # log-uniform: the median is near the geometric mean, far below the arithmetic one
    assert abs(math.log(np.median(aims)) - 0.5 * (math.log(lo) + math.log(hi))) < 0.8


def test_a_dry_episode_has_the_same_motion_and_no_liquid():
    cfg = SimConfig()
    wet, ep = world.make_episode(1, "random", 2, cfg), world.make_episode(1, "random", 2, cfg, dry=True)
    assert ep.dry and ep.summary()["dry"] and not wet.dry
    s = world.initial_state(ep)
    for t in np.arange(0.0, ep.duration, 0.25):
        s = world.advance(ep, s, t)
        tr, tw = world.observe(ep, s), world.observe(wet, world.State(t=t, arm=s.arm))
        assert not tr.flow.pouring and tr.flow.q == 0.0
        assert np.array_equal(tr.base_from_source, tw.base_from_source) and np.array_equal(tr.target_xy, tw.target_xy)
        assert not world.scene_params(ep, tr).pouring
    assert s.poured_m3 == 0.0 and s.spilled_m3 == 0.0 and s.inside_m3 == 0.0
    assert pour_start_time(ep, RATE) is None and run_until(ep, cfg) is None


def test_pour_start_and_the_onset_run_length():
    cfg = SimConfig()
    ep = world.make_episode(1, "static", 0, cfg, onset=True)
    t0 = pour_start_time(ep, RATE)
    k0 = int(round(t0 * RATE))
    assert world.observe(ep, world.State(t=t0, arm=physics.Arm())).flow.pouring
    assert not world.observe(ep, world.State(t=(k0 - 1) / RATE, arm=physics.Arm())).flow.pouring
    assert t0 > ep.profile.times[1] - 1e-9
    assert run_until(ep, cfg) == pytest.approx(t0 + cfg.onset.window_s + cfg.onset.tail_s)


def test_stream_probe_is_the_flow_and_the_lip_diameter_in_pixels():
    cfg = SimConfig()
    ep = world.make_episode(1, "static", 3, cfg, onset=True)
    t, arm = 0.8, (0.01, -0.02)
    p = stream_probe(ep, t, arm)
    fl = physics.flow(ep.profile.tilt(t), ep.profile.tilt_pour, ep.profile.tilt_max, ep.v0_full, ep.w0_full, ep.v0_floor)
    assert p.flow_ml_s == pytest.approx(fl.q * 1e6)
    tr = world.observe(ep, world.State(t=t, arm=physics.Arm(p=arm)))
    lip, _ = physics.stream_start(tr.base_from_source, ep.base.source)
    z = transform(inv_T(ep.base_from_camera), lip[None])[0, 2]
    assert p.width_px == pytest.approx(fl.w0 * ep.base.K[0, 0] / z)
    assert 1.0 < p.width_px < 30.0


def test_frame_record_takes_the_feedback_truth_and_state():
    cfg = SimConfig()
    ep = world.make_episode(1, "static", 0, cfg)
    s = world.advance(ep, world.initial_state(ep), 1.0)
    tr = world.observe(ep, s)
    f = frame_record({"valid": True, "landing_model": "OBSERVED", "landing_point": (0.1, 0.2, 0.3)}, tr, s)
    assert f.pouring and f.feedback_valid and f.landing_model == "OBSERVED" and f.landing_xy_m == (0.1, 0.2)
    assert f.poured_ml == pytest.approx(s.poured_m3 * 1e6) and f.poured_ml > 0 and f.mouth_radius_m == ep.mouth_radius
    assert f.true_landing_xy_m == pytest.approx(tuple(tr.landing.point[:2]))
    none = frame_record(None, tr, s)
    assert not none.feedback_valid and none.landing_model is None and none.landing_xy_m is None


# -- the lockstep loop against a scripted daemon
class TruthfulDaemon:
    """HOLDs every frame (the arm stays put) and sends feedback OBSERVED at the true landing point
    from ``from_s`` on, invalid before."""

    def __init__(self, ep: world.Episode, from_s: float):
        self.ep, self.from_s, self.inbox, self.images = ep, from_s, [], 0

    def put_clock(self, stamp_ns):
        pass

    def put(self, kind, payload):
        if kind != "image":
            return
        self.images += 1
        stamp = CompressedImage.FromString(payload).timestamp.ToNanoseconds()
        t = (stamp - 1_000_000_000) * 1e-9
        C, F = M.pourit_classes()["Command"], M.pourit_classes()["Feedback"]
        c = C(stamp_ns=stamp, frame_id="base", mode=2, hold_reason=1, deadline_ns=stamp + 200_000_000).SerializeToString()
        tr = world.observe(self.ep, world.State(t=t, arm=physics.Arm()))
        f = F(stamp_ns=stamp, frame_id="base")
        if t >= self.from_s - 1e-9 and tr.flow.pouring:
            f.valid, f.landing_model = True, 1
            f.landing_point_base.x, f.landing_point_base.y, f.landing_point_base.z = (float(x) for x in tr.landing.point)
        fb = f.SerializeToString()
        now = time.monotonic()
        self.inbox += [Received("command", now, c, M.decode_command(c)), Received("feedback", now, fb, M.decode_feedback(fb))]

    def wait_for(self, pred, timeout_s):
        return any(pred(r) for r in self.inbox)

    def take(self):
        out, self.inbox = self.inbox, []
        return out


def test_the_lockstep_result_has_the_onset_and_stops_at_until():
    cfg = SimConfig().replace(camera={"oracle_picture": "mask"}, perception={"latency": "fixed"})
    ep = world.make_episode(1, "static", 1, cfg, onset=True)
    t0, until = pour_start_time(ep, RATE), run_until(ep, cfg)
    link = TruthfulDaemon(ep, t0 + 3 / RATE)
    res = run_lockstep(ep, cfg, "oracle", link, until_s=until)
    assert link.images == res["frames"] == int(math.floor(until * RATE + 1e-9)) + 1 and res["until_s"] == until
    o = res["onset"]
    assert o["t0_s"] == pytest.approx(t0) and o["latency_s"] == pytest.approx(3 / RATE) and o["missed"] is False
    assert o["false_onset_frames"] == 0 and o["no_liquid_frames"] == int(round(t0 * RATE))
    assert 0 < o["poured_before_det_ml"] < res["poured_ml"]
    assert o["flow_ml_s_at_t0_plus_0_2"] == pytest.approx(stream_probe(ep, t0 + 0.2, (0.0, 0.0)).flow_ml_s)


def test_open_loop_sees_nothing_and_a_dry_pour_pours_nothing():
    cfg = SimConfig()
    ep = world.make_episode(1, "linear", 0, cfg, onset=True)
    o = run_lockstep(ep, cfg, "open-loop", until_s=run_until(ep, cfg))["onset"]
    assert o["missed"] is True and o["false_onset_frames"] == 0
    res = run_lockstep(world.make_episode(1, "linear", 0, cfg, dry=True), cfg, "open-loop")
    assert res["poured_ml"] == 0.0 and res["onset"]["t0_s"] is None and res["onset"]["no_liquid_frames"] == res["frames"]


# -- configuration
@pytest.mark.parametrize("doc,msg", [
    ({"onset": {"window_s": 0.0}}, "`onset.window_s`: must be > 0, got 0.0"),
    ({"onset": {"aim_fraction": [0.0, 0.5]}}, "`onset.aim_fraction`: must be > 0"),
    ({"onset": {"aim_fraction": [0.1, 1.0]}}, "`onset.aim_fraction`: must be < 1"),
    ({"onset": {"aim_fraction": [0.5, 0.1]}}, "`onset.aim_fraction`: must have finite low <= high"),
    ({"onset": {"flow_bins_ml_s": [1, 4, 2]}}, "`onset.flow_bins_ml_s`: must be > 0 and strictly increasing"),
    ({"onset": {"width_bins_px": []}}, "`onset.width_bins_px`: must be a non-empty list of finite numbers"),
    ({"onset": {"width_bins_px": ["4"]}}, "`onset.width_bins_px`: must be a non-empty list of finite numbers"),
    ({"onset": {"tail_s": -0.1}}, "`onset.tail_s`: must be >= 0"),
    ({"onset": {"windows": 1.0}}, "`onset.windows`: unknown key"),
])
def test_bad_onset_values_are_named(doc, msg):
    with pytest.raises(ConfigError) as e:
        config_from_dict(doc)
    assert msg in str(e.value)


def test_onset_defaults():
    o = config_from_dict({"onset": {"flow_bins_ml_s": [1, 2]}}).onset
    assert o.flow_bins_ml_s == (1, 2) and o.window_s == 1.5 and o.aim_fraction == (0.02, 0.6)
    assert SimConfig().onset.flow_bins_ml_s == (1.0, 2.0, 4.0, 8.0)


# -- tables
def onset_dict(latency_ms=None, flow=2.0, width=6.0, false_frames=0, no_liquid=16, dry=False):
    if dry:
        return {"t0_s": None, "first_observed_s": None, "t_det_s": None, "latency_s": None, "missed": None, "poured_before_det_ml": None,
                "flow_ml_s_at_t0_plus_0_2": None, "stream_width_px_at_t0_plus_0_2": None,
                "false_onset_frames": false_frames, "no_liquid_frames": no_liquid, "no_liquid_s": no_liquid / RATE}
    det = latency_ms is not None
    return {"t0_s": 0.5333, "first_observed_s": 0.5333 + latency_ms / 1000 if det else None, "t_det_s": 0.5333 + latency_ms / 1000 if det else None,
            "latency_s": latency_ms / 1000 if det else None, "missed": not det, "poured_before_det_ml": 0.1 * latency_ms / 33 if det else None,
            "flow_ml_s_at_t0_plus_0_2": flow, "stream_width_px_at_t0_plus_0_2": width,
            "false_onset_frames": false_frames, "no_liquid_frames": no_liquid, "no_liquid_s": no_liquid / RATE}


def result(kind, o, scenario="static", perception="model"):
    return {"task": {"kind": kind, "mode": "lockstep", "scenario": scenario, "perception": perception, "noise": None}, "onset": o}


META = {"command": "pourit-sim onset --episodes 3", "seeds": [1], "cpu_model": "Test CPU", "cpu_count": 2, "episodes": 3,
        "scenarios": ["static"], "dry_episodes": 1, "perception": "model", "rate_hz": RATE, "wall_s": 60.0, "workers": 2}


def test_bins_are_labelled_by_their_edges():
    assert [b[2] for b in bins((1.0, 2.0, 4.0, 8.0))] == ["< 1", "1-2", "2-4", "4-8", ">= 8"]
    assert bins((5,))[0][:2] == (None, 5) and bins((5,))[1][:2] == (5, None)


def test_onset_tables_stratify_and_report_the_goal_and_false_onsets():
    cfg = SimConfig().onset
    res = [result("onset", onset_dict(33.3, flow=0.5, width=4.5, false_frames=1)),
           result("onset", onset_dict(None, flow=0.8, width=4.8)),
           result("onset", onset_dict(0.0, flow=1.5, width=5.5)),
           result("onset", onset_dict(66.7, flow=3.0, width=6.5)),
           result("onset", onset_dict(100.0, flow=9.0, width=8.0)),
           result("dry", onset_dict(dry=True, false_frames=2, no_liquid=1800)),
           {"error": "boom", "task": {"kind": "onset"}}]
    summary, md = onset_tables(res, cfg, META)
    assert md.startswith("# pourit-sim onset benchmark\n\n`pourit-sim onset --episodes 3`\n\nseeds 1; CPU Test CPU")
    flow = {d["bin"]: d for d in summary["by_flow_ml_s"]}
    assert [d["episodes"] for d in summary["by_flow_ml_s"]] == [2, 1, 1, 0, 1]
    assert flow["< 1"]["misses"] == 1 and flow["< 1"]["latency_median_ms"] == pytest.approx(33.3)
    assert "| < 1 | 33 / 33 | 0.10 / 0.10 | 1 / 2 |" in md and "| 4-8 | — / — | — / — | 0 / 0 |" in md
    g = summary["goal"]
    assert g["episodes"] == 3 and g["misses"] == 0 and g["latency_median_ms"] == pytest.approx(66.7) and g["met"]
    assert g["latency_p90_ms"] == pytest.approx(np.quantile([0.0, 66.7, 100.0], 0.9))
    assert f"| **all >= {ONSET_GOAL['min_flow_ml_s']:g} (goal)** | 67 / 93 |" in md and "**met**" in md
    assert [d["episodes"] for d in summary["by_width_px"]] == [2, 1, 1, 1]
    fo = summary["false_onsets"]
    assert fo["pre_pour"]["frames"] == 1 and fo["pre_pour"]["minutes"] == pytest.approx(5 * 16 / RATE / 60)
    assert fo["dry"]["per_minute"] == pytest.approx(2 / 1.0) and fo["total"]["frames"] == 3
    assert "| dry pours | 1 | 1.00 | 2 | 2.00 |" in md and "1 episode(s) failed" in md


def test_a_miss_in_the_goal_rows_fails_the_goal():
    res = [result("onset", onset_dict(33.3, flow=2.0)), result("onset", onset_dict(None, flow=5.0))]
    summary, md = onset_tables(res, SimConfig().onset, META)
    assert not summary["goal"]["met"] and "**not met**" in md
    slow = [result("onset", onset_dict(300.0, flow=2.0))]
    assert not onset_tables(slow, SimConfig().onset, META)[0]["goal"]["met"]
    trickles = [result("onset", onset_dict(33.3, flow=0.5))]
    assert "**not measured (no pour of at least 1 ml/s)**" in onset_tables(trickles, SimConfig().onset, META)[1]


def test_the_bench_details_have_an_onset_column():
    base = {"success": True, "spill_fraction": 0.0, "spilled_ml": 0.0, "poured_ml": 50.0, "final_landing_error_m": 0.004,
            "mean_landing_error_m": 0.005, "time_to_first_valid_command_s": 0.1, "perceived_landing_error_m": {"median": 0.001},
            "missed_commands": 0, "add_source_m": 0.002, "add_target_m": 0.001, "hold_reasons": {}, "wall_s": 1.0}
    res = [{**result("bench", onset_dict(lat)), **base} for lat in (33.3, 66.7, None)]
    s = summarize(res)
    assert s["onset"]["episodes"] == 3 and s["onset"]["misses"] == 1 and s["onset"]["latency_median_ms"] == pytest.approx(50.0)
    assert onset_stats([]) == {"episodes": 0, "misses": 0, "latency_median_ms": None, "latency_p90_ms": None,
                               "poured_before_det_median_ml": None, "poured_before_det_p90_ml": None}
    meta = {"command": "pourit-sim bench", "seed": 1, "episodes": 3, "rate_hz": RATE, "max_spill_pct": 1.0, "wall_s": 60.0, "workers": 2}
    md = tables(res, ["static"], ["model"], [], meta)[1]
    assert "| onset latency median / p90 (ms), misses |" in md and md.rstrip().endswith("| 50 / 63, 1/3 |")
