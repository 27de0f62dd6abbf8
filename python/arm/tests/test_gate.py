"""The command gate against the shared vectors (tests/fixtures/arm_gate_vectors.json, which the Rust
gate is tested on too) and property tests on random command streams."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path
from types import SimpleNamespace

import pytest

from pourit_arm.gate import REASONS, CommandGate, Decision, GateConfig, GateConfigError, Move, Stop

VECTORS = Path(__file__).resolve().parents[3] / "tests/fixtures/arm_gate_vectors.json"
MS = 1_000_000


def load_vectors() -> list:
    return json.loads(VECTORS.read_text())["scenarios"]


def _float(v):
    if isinstance(v, str):
        return {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}[v]
    return float(v)


def command_of(d: dict) -> SimpleNamespace:
    return SimpleNamespace(stamp_ns=d["stamp_ns"], deadline_ns=d["deadline_ns"], mode=d["mode"], hold_reason=d["hold_reason"],
                           velocity=tuple(_float(v) for v in d["velocity"]))


def expected_order(e: dict):
    if e["order"] == "move":
        return Move(e["velocity"][0], e["velocity"][1], e["until_ns"])
    return Stop(e["reason"], e.get("hold_reason"))


def run_scenario(sc: dict) -> None:
    gate = CommandGate(GateConfig.from_dict(sc["config"]))
    for i, st in enumerate(sc["steps"]):
        where = f"{sc['name']} step {i}: {st.get('note', '')}"
        op = st["op"]
        if op == "offer":
            d = gate.offer(command_of(st["command"]), st["now_ns"])
            assert d.name == st["expect"]["decision"], where
            if "local_deadline_ns" in st["expect"]:
                assert d.local_deadline_ns == st["expect"]["local_deadline_ns"], where
        elif op == "daemon":
            gate.daemon(st["alive"], st["now_ns"])
        elif op == "poll":
            assert gate.poll(st["now_ns"]) == expected_order(st["expect"]), where
        elif op == "counters":
            c = gate.counters
            assert c["accepted"] == st["expect"]["accepted"], where
            assert c["rejected"] == {r: st["expect"]["rejected"].get(r, 0) for r in REASONS}, where
        else:
            raise AssertionError(f"{where}: unknown op {op!r}")


@pytest.mark.parametrize("scenario", load_vectors(), ids=lambda s: s["name"])
def test_shared_vectors(scenario):
    run_scenario(scenario)


def test_the_vectors_cover_every_reason_order_and_clock():
    decisions, stops, clocks = set(), set(), set()
    for sc in load_vectors():
        clocks.add(sc["config"]["clock"])
        for st in sc["steps"]:
            if st["op"] == "offer":
                decisions.add(st["expect"]["decision"])
            elif st["op"] == "poll":
                stops.add(st["expect"].get("reason", "move"))
    assert decisions == {"accepted", *REASONS}
    assert stops == {"move", "daemon_lost", "no_command", "expired", "hold"}
    assert clocks == {"synced", "arrival"}


def test_a_vector_with_a_wrong_expectation_fails():
    sc = next(s for s in load_vectors() if s["name"] == "synced_track_moves_until_its_deadline")
    bad = json.loads(json.dumps(sc))
    bad["steps"][3]["now_ns"] += 1  # one ns later the TRACK has expired
    with pytest.raises(AssertionError):
        run_scenario(bad)


def cmd(stamp, deadline, mode="TRACK", v=(0.0, 0.0), hold="UNSPECIFIED"):
    return SimpleNamespace(stamp_ns=stamp, deadline_ns=deadline, mode=mode, hold_reason=hold, velocity=v)


# -- configuration and inputs
def test_config_errors_name_the_setting():
    with pytest.raises(GateConfigError, match="`clock`"):
        GateConfig(clock="ntp")
    with pytest.raises(GateConfigError, match="`max_lifetime_ms`"):
        GateConfig(max_lifetime_ms=0)
    with pytest.raises(GateConfigError, match="`drift_ppm`"):
        GateConfig(drift_ppm=-1)
    with pytest.raises(GateConfigError, match="`drift_ppm`"):
        GateConfig(drift_ppm=1.5)
    with pytest.raises(GateConfigError, match="unknown"):
        GateConfig.from_dict({"clock": "synced", "lifetime": 3})


def test_time_must_be_integer_nanoseconds():
    g = CommandGate()
    with pytest.raises(TypeError, match="now_ns"):
        g.offer(cmd(1, 2), 1.5)
    with pytest.raises(TypeError, match="now_ns"):
        g.poll(None)


def test_non_integer_stamps_are_malformed():
    g = CommandGate()
    assert g.offer(cmd(1.0, 2 * MS), 0) == Decision(False, "malformed")
    assert g.offer(cmd(1, None), 0) == Decision(False, "malformed")
    assert g.offer(SimpleNamespace(stamp_ns=1, deadline_ns=2, mode="TRACK", hold_reason="", velocity=None), 0).reason == "malformed"


def test_orders_transitions_are_counted_by_kind():
    g = CommandGate()
    g.poll(0)
    g.offer(cmd(0, 200 * MS, v=(0.1, 0.0)), 1)
    g.poll(2)
    g.offer(cmd(10, 210 * MS, v=(0.2, 0.0)), 11)
    g.poll(12)  # still a move: a new velocity is no new kind
    g.poll(210 * MS)
    g.daemon(False, 210 * MS)
    g.poll(210 * MS + 1)
    c = g.counters
    assert c["orders"] == {"stop:no_command": 1, "move": 1, "stop:expired": 1, "stop:daemon_lost": 1}
    assert c["transitions"] == 4 and c["daemon"] == {"alive": 0, "lost": 1}
    assert g.last_order == Stop("daemon_lost")


def test_order_does_not_record():
    g = CommandGate()
    g.offer(cmd(0, 200 * MS, v=(0.1, 0.0)), 1)
    assert g.order(5) == Move(0.1, 0.0, 200 * MS)
    assert g.counters["transitions"] == 0 and g.last_order is None


# -- properties over random streams
def random_stream(rng: random.Random, arrival: bool):
    """(kind, x, now_ns) events: a daemon publishing every 33 ms (sometimes twice for a stamp) with
    jittery transit, stalls that deliver a queue at once (sometimes shuffled), bad commands, lost
    and restored daemons, polls at random instants; in arrival mode the arm's clock is offset."""
    offset = rng.choice([0, -3 * 3600 * 10**9, 5 * 10**12]) if arrival else 0
    t_cam = 1_767_225_600 * 10**9
    events = []
    pending = []
    now = t_cam + offset
    for _ in range(rng.randint(20, 200)):
        t_cam += rng.choice([33 * MS] * 6 + [0, 1, 50 * MS])
        life = rng.choice([200 * MS] * 12 + [0, 1500 * MS, 10 * MS])
        deadline = rng.choice([t_cam + life] * 15 + [0, t_cam - 1])
        mode = rng.choice(["TRACK"] * 12 + ["HOLD"] * 3 + ["UNSPECIFIED"])
        v = (rng.uniform(-0.1, 0.1), rng.choice([rng.uniform(-0.1, 0.1)] * 15 + [math.nan]))
        hold = rng.choice(["NO_FEEDBACK", "STALE_FEEDBACK"]) if mode == "HOLD" else "UNSPECIFIED"
        pending.append(cmd(t_cam, deadline, mode, v, hold))
        if rng.random() < 0.8 or len(pending) > 80:  # deliver what is queued
            if rng.random() < 0.25:
                rng.shuffle(pending)
            for c in pending:
                now = max(now, t_cam + offset + rng.randint(1 * MS, 30 * MS))
                events.append(("offer", c, now))
                if rng.random() < 0.3:
                    events.append(("poll", None, now + rng.randint(0, 300 * MS)))
            pending = []
        else:  # a stall: the camera's time goes on, nothing is delivered
            t_cam += rng.choice([0, 100 * MS, 400 * MS, 2 * 10**9])
        if rng.random() < 0.03:
            events.append(("daemon", rng.random() < 0.6, now))
        events.append(("poll", None, now + rng.randint(0, 40 * MS)))
    return events


@pytest.mark.parametrize("clock", ["synced", "arrival"])
def test_random_streams_never_move_past_a_deadline_or_for_an_older_stamp(clock):
    rng = random.Random(20260101 + (clock == "arrival"))
    orders = {}
    for _ in range(300):
        g = CommandGate(GateConfig(clock=clock))
        accepted = []  # (stamp, local deadline, command)
        lost = cleared = False
        for kind, x, now in random_stream(rng, clock == "arrival"):
            if kind == "offer":
                d = g.offer(x, now)
                if d.accepted:
                    # never older than the newest accepted; never already expired; only well-formed TRACK/HOLD
                    assert not accepted or x.stamp_ns >= accepted[-1][0]
                    assert d.local_deadline_ns > now and not lost
                    assert x.mode in ("TRACK", "HOLD") and all(math.isfinite(v) for v in x.velocity)
                    assert 0 < x.deadline_ns and x.deadline_ns - x.stamp_ns <= 1000 * MS
                    accepted.append((x.stamp_ns, d.local_deadline_ns, x))
                    cleared = False
            elif kind == "daemon":
                g.daemon(x, now)
                lost = not x
                cleared = cleared or lost  # a lost daemon clears the current command
            else:
                o = g.poll(now)
                orders[o.label] = orders.get(o.label, 0) + 1
                if isinstance(o, Move):
                    stamp, local, c = accepted[-1]  # a Move is the newest accepted command, a TRACK
                    assert c.mode == "TRACK" and (o.vx, o.vy) == c.velocity
                    assert now < o.until_ns == local and not lost and not cleared
                    if clock == "synced":
                        assert o.until_ns == c.deadline_ns
                elif accepted and not cleared and accepted[-1][2].mode == "HOLD":
                    assert o.reason in ("hold", "expired")
        c = g.counters
        assert c["accepted"] == len(accepted)
    # the streams exercise every order
    assert set(orders) == {"move", "stop:hold", "stop:expired", "stop:no_command", "stop:daemon_lost"}, orders
    assert orders["move"] > 500, orders


def test_arrival_local_deadline_never_exceeds_arrival_plus_lifetime():
    """baseline <= now - stamp for the command just offered, so its local deadline is at most its
    arrival plus its lifetime, whatever the offset."""
    rng = random.Random(7)
    for _ in range(200):
        g = CommandGate(GateConfig(clock="arrival", drift_ppm=rng.choice([0, 200, 10_000])))
        for kind, x, now in random_stream(rng, True):
            if kind == "offer":
                d = g.offer(x, now)
                if d.local_deadline_ns is not None:
                    assert d.local_deadline_ns <= now + (x.deadline_ns - x.stamp_ns)
