"""The closed-loop simulator (python/sim, docs/sim.md) with the release daemon in the loop, on
loopback:

1. a short oracle bench (2 episodes per scenario, both workers): every pour succeeds; every
   recorded session passes `pourit-cli info` and replays with --oracle-mask to the very feedback
   the live daemon published (the same frame processor);
2. the bench at n = 5 with the shipped int8 model and the daemon's defaults (30 Hz, simulated
   time); one episode with the test model: it tracks, and its session replays to the same feedback;
3. robustness: the daemon SIGKILLed mid-pour and restarted (no command while it is gone, the arm
   at rest, tracking after), and a 300 ms pose gap (HOLD, at rest, tracking resumes).

Binaries: POURIT_DAEMON_RELEASE / POURIT_CLI_RELEASE (scripts/test.sh builds them; missing: skip,
or fail under POURIT_REQUIRE_RUST=1).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from rust_tools import REPO, binary, ort_library

pytest.importorskip("pourit_sim")
mcap_reader = pytest.importorskip("mcap.reader")


@pytest.fixture(scope="module")
def env(model):
    daemon = binary("POURIT_DAEMON_RELEASE", "release pourit-daemon binary")
    cli = binary("POURIT_CLI_RELEASE", "release pourit-cli binary")
    return dict(os.environ, POURIT_DAEMON=str(daemon), POURIT_CLI=str(cli), POURIT_MODEL=str(model), ORT_DYLIB_PATH=ort_library())


def sim(env, *args, timeout=600):
    return subprocess.run([sys.executable, "-m", "pourit_sim.cli", *map(str, args)], env=env, capture_output=True, text=True,
                          timeout=timeout)


def feedback_by_stamp(path) -> dict:
    out = {}
    with open(path, "rb") as f:
        for _, ch, msg in mcap_reader.make_reader(f).iter_messages(topics=["/pourit/feedback"]):
            out[msg.log_time] = msg.data
    return out


def replay_matches(env, session, tmp, *flags):
    out = tmp / (session.stem + ".replay.mcap")
    r = subprocess.run([env["POURIT_CLI"], "replay", str(session), "--model", env["POURIT_MODEL"], "--threads", "1",
                        "--no-images", "--out", str(out), *flags], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    live, replayed = feedback_by_stamp(session), feedback_by_stamp(out)
    assert live and set(live) <= set(replayed)
    assert [s for s in live if live[s] != replayed[s]] == []
    return r.stdout + r.stderr


def test_oracle_bench_succeeds_and_its_sessions_replay(env, tmp_path):
    out, rec = tmp_path / "bench", tmp_path / "rec"
    r = sim(env, "bench", "--episodes", 2, "--scenarios", "static,linear,random", "--perception", "oracle", "--workers", 2,
            "--out", out, "--record-dir", rec, "--no-progress")
    assert r.returncode == 0, r.stderr
    results = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(results) == 6 and all("error" not in x for x in results), [x.get("error") for x in results]
    bad = [(x["key"], x["spill_fraction"]) for x in results if not x["success"]]
    assert bad == []
    assert all(x["missed_commands"] == 0 and x["time_to_first_valid_command_s"] <= 0.2 for x in results)
    # --clock sim: every watchdog HOLD (before the pour: no feedback yet) is stamped with a time
    # the simulator published on the clock key, so the simulator could execute each one
    assert all(x["clock"] == "sim" and x["watchdog_holds"] > 0 and x["watchdog_holds_executed"] == x["watchdog_holds"]
               for x in results), [(x["watchdog_holds"], x["watchdog_holds_executed"]) for x in results]
    summary = json.loads((out / "bench.json").read_text())
    assert {sc: summary["bench"][sc]["oracle"]["success_pct"] for sc in ("static", "linear", "random")} == \
        {"static": 100.0, "linear": 100.0, "random": 100.0}
    assert "| static | 93.3 |" in (out / "bench.md").read_text()
    sessions = sorted(rec.glob("*.mcap"))
    assert len(sessions) == 6
    for s in sessions[:3]:
        info = subprocess.run([env["POURIT_CLI"], "info", str(s)], env=env, capture_output=True, text=True, timeout=60)
        assert info.returncode == 0, info.stderr
        assert "/ground_truth" in info.stdout and "session format 1" in info.stdout
        replay_matches(env, s, tmp_path, "--oracle-mask")
    print(f"\noracle bench: {len(results)} episodes, spill max {max(x['spill_fraction'] for x in results) * 100:.3f} %")


def test_bench_at_n5_with_the_shipped_model_and_defaults(env, tmp_path):
    """The headline bench, small: the shipped (int8) model, the daemon's defaults (tracking on, its
    own [control]), 30 Hz on simulated time, 5 episodes per scenario. docs/sim.md's n = 30 run
    gave 29/30 static (the one failure, index 0, is an onset the model does not see for 1.27 s)
    and this size of run 14/15; the bounds leave room for one more failure on another CPU."""
    from pourit_sim.daemon import DEFAULT_MODEL

    out = tmp_path / "bench5"
    r = sim(dict(env, POURIT_MODEL=str(DEFAULT_MODEL)), "bench", "--episodes", 5, "--scenarios", "static,linear,random",
            "--perception", "model", "--workers", 2, "--out", out, "--no-progress", timeout=1200)
    assert r.returncode == 0, r.stderr
    results = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(results) == 15 and all("error" not in x for x in results), [x.get("error") for x in results]
    assert all(x["rate_hz"] == 30.0 and x["clock"] == "sim" and x["missed_commands"] == 0 for x in results)
    wins = {sc: sum(x["success"] for x in results if x["task"]["scenario"] == sc) for sc in ("static", "linear", "random")}
    assert sum(wins.values()) >= 13 and min(wins.values()) >= 4, wins
    # the tracker predicted through perception gaps while pouring, and most pouring frames are valid
    assert sum(x["predicted_feedback_pouring"] for x in results) > 0
    assert sum(x["valid_feedback_pouring"] for x in results) >= 0.9 * sum(x["pouring_frames"] for x in results)
    print(f"\nmodel bench n=5: {wins}")


def test_model_episode_tracks_and_replays(env, tmp_path):
    session = tmp_path / "model.mcap"
    r = sim(env, "episode", "--scenario", "static", "--index", 1, "--perception", "model", "--record", session,
            "--json", tmp_path / "model.json", "--work", tmp_path / "work")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "model.json").read_text())
    assert res["commands"]["track"] >= 20 and res["missed_commands"] == 0
    assert res["valid_feedback_pouring"] >= 0.8 * res["pouring_frames"]
    replay_matches(env, session, tmp_path)


def test_daemon_restart_and_pose_gap(env, tmp_path):
    r = sim(env, "robustness", "--out", tmp_path)
    report = json.loads((tmp_path / "robustness.json").read_text())
    assert r.returncode == 0 and report["ok"], json.dumps(report["checks"], indent=1) + r.stderr
    print(f"\nrobustness: {report['checks']}")
