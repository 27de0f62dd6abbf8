"""Link faults on the fleet's router, as the arms see them (issue 28, docs/fleet.md "Link faults").

Four robots' daemons (--oracle-mask, --record), their cameras (`pourit-cli publish --loop` of a
simulated episode whose pour lasts the whole run) and their arms (`pourit-arm watch`, the
Python client: robots 1-3 with synced clocks, robot 4 in arrival mode; robot 1 also through the
Rust client, the pourit-arm crate's `arm_watch` example) through one router running the shipped
config/fleet/router.json5 with the shipped client files (scripts/make-zenoh-credentials.sh):
the real `zenohd` when it is installed (tests/fleet_router.py), and always the in-process engine.

Faults on the router process, in this order: SIGKILL and a restart on the same port 2 s later;
SIGSTOP for 3 s then SIGCONT; SIGSTOP for 12 s then SIGCONT (a stalled router: its sockets stay
open, nothing is read or forwarded). Judged from the arms' JSON lines and the recordings alone:

- no arm accepts a command past its deadline (synced: its arrival on the wall clock is before
  deadline_ns; arrival mode: its lateness over the fastest transit seen is under the lifetime),
  nor one older than the newest it accepted; every move order ends by its command's deadline;
- every arm is stopped within 500 ms of the fault (the move it had ends at its deadline or
  earlier, by a HOLD, expiry or a lost daemon) and accepts no TRACK until the router is back;
- every arm accepts a TRACK again within 500 ms of the router listening again (printed; the
  bound is asserted with the margin below on a loaded machine);
- every daemon's recording holds every frame it processed.

The measured figures are printed (pytest -s): stop latency, TRACK resume, how many stale
commands reached each arm after the stall and how old the oldest was.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rust_tools import binary, require

pytest.importorskip("zenoh")
pytest.importorskip("mcap.reader")
pytest.importorskip("pourit_sim")
pytest.importorskip("pourit_arm")

import fleet_router  # noqa: E402
from test_daemon import _example, free_port  # noqa: E402
from test_fleet import (FLEET, fleet_sections, images_published, kill_left, make_credentials, open_file,  # noqa: E402
                        recording, render_episode, start_daemons, statuses, stop, wait_alive)

ROBOTS = [f"robot{k}" for k in range(1, 5)]
LIFETIME_S = 0.200  # control.command_lifetime_ms, config/robot.toml default
STOP_WITHIN_S = 0.5  # the bound: every arm stopped within 500 ms of the fault
RESUME_WITHIN_S = 0.5  # TRACK again within 500 ms of the router listening again
# Margin for a loaded machine (two busy loops on the 2 cores): the bound printed is the measured
# one; the assertion allows this much scheduling delay on top (no figure here depends on it).
LOAD_MARGIN_S = 0.5
# A pour that lasts the whole run: the oracle mask shows a stream in every frame after the ramp.
SIM_CONFIG = """[camera]
oracle_picture = "mask"
[pour]
approach_s = 0.2
aim_s = 0.2
ramp_s = 0.6
hold_s = 7.0
return_s = 0.3
settle_s = 0.1
"""
# The faults, with how long each lasts and how long the run goes on after it.
FAULTS = [("kill", 2.0, 4.0), ("stall", 3.0, 5.0), ("stall", 12.0, 4.0)]
# (the episode loops every 8.4 s of which 7 s pour: these times put every fault and every return
# of the router in a pour, so the arms are moving when the link dies and TRACK is due when it returns)
WARM_S = 4.0


@pytest.fixture(scope="module")
def bins() -> dict:
    out = {"daemon": binary("POURIT_DAEMON_RELEASE", "release pourit-daemon binary"),
           "cli": binary("POURIT_CLI_RELEASE", "release pourit-cli binary")}
    rust_arm = os.environ.get("POURIT_ARM_WATCH")
    if rust_arm or os.environ.get("POURIT_REQUIRE_RUST") == "1":
        require("the Rust arm client (POURIT_ARM_WATCH: pourit-arm's arm_watch example)", Path(rust_arm) if rust_arm else None)
        out["arm_watch"] = Path(rust_arm)
    return out


@pytest.fixture(scope="module")
def episode(bins, tmp_path_factory):
    """A simulated oracle episode with a long pour, and the robot.toml sections of its calibration."""
    return render_episode(bins, tmp_path_factory.mktemp("episode"), SIM_CONFIG, timeout=600)


def start_arms(bins, where: Path, certs: Path) -> dict:
    """`pourit-arm watch` per robot (robot4 in arrival mode), plus the Rust client for robot1."""
    arms = {}
    for r in ROBOTS:
        clock = "arrival" if r == "robot4" else "synced"
        arms[r] = (clock, subprocess.Popen(
            [sys.executable, "-m", "pourit_arm.cli", "watch", "--robot-id", r, "--zenoh-config", str(certs / f"arm-{r}-usrpwd.json5"),
             "--clock", clock, "--jsonl", str(where / f"arm-{r}.jsonl")],
            stdout=subprocess.DEVNULL, stderr=open(where / f"arm-{r}.log", "w")))
    if "arm_watch" in bins:
        arms["robot1-rust"] = ("synced", subprocess.Popen(
            [str(bins["arm_watch"]), "--robot-id", "robot1", "--zenoh-config", str(certs / "arm-robot1-usrpwd.json5"),
             "--clock", "synced", "--jsonl", str(where / "arm-robot1-rust.jsonl")],
            stdout=subprocess.DEVNULL, stderr=open(where / "arm-robot1-rust.log", "w")))
    return arms


def read_lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def link_fault_kinds() -> list[str]:
    """The routers to fault: POURIT_LINK_FAULT_ROUTERS (comma-separated, e.g. "engine"), else
    every kind installed here. scripts/test.sh (CI) runs the engine only: in one of three zenohd
    runs here a stalled zenohd lost a reconnected client's declarations (docs/fleet.md), a Zenoh
    fault the arm clients now recover from but the daemons' and cameras' sessions have no guard
    for, so CI would be red by chance; scripts/link-faults.sh runs the zenohd case."""
    env = os.environ.get("POURIT_LINK_FAULT_ROUTERS")
    if not env:
        return fleet_router.kinds()
    want = [k.strip() for k in env.split(",") if k.strip()]
    unknown = [k for k in want if k not in ("engine", "zenohd")]
    assert not unknown, f"POURIT_LINK_FAULT_ROUTERS: unknown router kinds {unknown}"
    return [k for k in want if k in fleet_router.kinds()] or ["engine"]


@pytest.fixture(scope="module", params=link_fault_kinds())
def faults(request, bins, episode, tmp_path_factory):
    kind = request.param
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make the test credentials")
    where = tmp_path_factory.mktemp(f"faults-{kind}")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    make_credentials(where, [*ROBOTS, *(f"camera-{r}" for r in ROBOTS), *(f"arm-{r}" for r in ROBOTS), "supervisor"],
                     POURIT_TCP_ENDPOINT=endpoint)
    text = (FLEET / "router.json5").read_text()
    assert '"tcp/127.0.0.1:7447"' in text
    (where / "router.json5").write_text(text.replace('"tcp/127.0.0.1:7447"', f'"{endpoint}"'))
    config = where / "robot.toml"
    config.write_text(episode["calibration"] + fleet_sections().replace("../../certs/", "certs/"))
    certs = where / "certs"
    router = fleet_router.Router(kind, where / "router.json5", where, endpoint)
    router.start()
    daemons = start_daemons(bins, where, config, lambda r: ["--zenoh-config", str(certs / f"{r}-usrpwd.json5")])
    arms: dict = {}
    pubs: dict = {}
    supervisor = None
    out = {"kind": kind, "events": []}
    try:
        supervisor = open_file(certs / "supervisor-usrpwd.json5")
        wait_alive(supervisor, daemons, where)
        arms = start_arms(bins, where, certs)
        time.sleep(2.0)
        total = 1.5 + WARM_S + sum(d + after for _, d, after in FAULTS) + 1.0
        pubs = {r: subprocess.Popen([str(bins["cli"]), "publish", str(episode["session"]), "--zenoh-config", str(certs / f"camera-{r}-usrpwd.json5"),
                                     "--robot-id", r, "--warmup", "1.5", "--loop", "--duration", f"{total:.1f}"],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for r in ROBOTS}
        time.sleep(1.5 + WARM_S)
        for what, dur, after in FAULTS:
            if what == "kill":
                t_fault = router.kill()
                time.sleep(dur)
                t_back = router.start()
            else:
                t_fault = router.stall()
                time.sleep(dur)
                t_back = router.resume()
            out["events"].append({"fault": f"{'SIGKILL' if what == 'kill' else 'SIGSTOP'} {dur:.0f} s", "t_fault": t_fault, "t_back": t_back})
            time.sleep(after)
        out["published"] = {}
        for r, p in pubs.items():
            o, e = p.communicate(timeout=120)
            assert p.returncode == 0, e
            out["published"][r] = images_published(e)
        time.sleep(1.0)
        out["final"] = statuses(supervisor)
        for _, p in arms.values():
            p.send_signal(signal.SIGTERM)
        for name, (_, p) in arms.items():
            assert p.wait(timeout=30) == 0, (where / f"arm-{name}.log").read_text()
        out["rc"] = stop(daemons)
    finally:
        kill_left(daemons)
        for p in [*pubs.values(), *(p for _, p in arms.values())]:
            if p.poll() is None:
                p.kill()
                p.wait()
        if supervisor is not None:
            supervisor.close()
        router.stop()
    out["arms"] = {name: {"clock": clock, "lines": read_lines(where / f"arm-{name}.jsonl")} for name, (clock, _) in arms.items()}
    classes = _example().message_classes()
    out["recordings"] = {r: recording(where / f"{r}.mcap", classes) for r in ROBOTS}
    out["logs"] = {r: (where / f"daemon-{r}.log").read_text() for r in ROBOTS}
    return out


S = 1e-9


def commands(lines):
    return [x for x in lines if x["kind"] == "command" and x["stamp_ns"] is not None]


def orders(lines):
    return [x for x in lines if x["kind"] == "order"]


def test_no_arm_accepts_a_late_or_older_command(faults):
    for name, arm in faults["arms"].items():
        cmds = commands(arm["lines"])
        accepted = [c for c in cmds if c["decision"] == "accepted"]
        assert len(accepted) > 300, (name, len(accepted))
        newest = None
        fastest = None  # arrival mode: the fastest transit seen (arrival - stamp), recomputed here
        for c in cmds:
            sample = c["now_ns"] - c["stamp_ns"]
            if arm["clock"] == "arrival" and c["deadline_ns"] and c["deadline_ns"] >= c["stamp_ns"]:
                fastest = sample if fastest is None else min(fastest, sample)
            if c["decision"] != "accepted":
                continue
            lifetime = c["deadline_ns"] - c["stamp_ns"]
            assert 0 < lifetime <= 1_000_000_000, (name, c)
            if arm["clock"] == "synced":
                # the arrival on the arm's wall clock (one host: the stamps' clock) before the deadline
                assert c["now_ns"] < c["deadline_ns"], (name, c)
            else:
                # late by less than the lifetime over the fastest transit (200 ppm of a minute's rise: 12 ms)
                assert sample - fastest < lifetime + 12_000_000, (name, c, fastest)
            # and truly young: the wall clock at the line against the capture stamp
            assert (c["wall_ns"] - c["stamp_ns"]) * S < LIFETIME_S + LOAD_MARGIN_S, (name, c)
            assert newest is None or c["stamp_ns"] >= newest, (name, c, newest)
            newest = c["stamp_ns"]


def test_every_move_ends_by_its_commands_deadline(faults):
    for name, arm in faults["arms"].items():
        deadlines = {c["local_deadline_ns"] for c in commands(arm["lines"]) if c["decision"] == "accepted"}
        os_ = orders(arm["lines"])
        moves = [o for o in os_ if o["order"] == "move"]
        assert moves, name
        for i, o in enumerate(os_):
            if o["order"] != "move":
                continue
            assert o["until_ns"] in deadlines, (name, o)
            assert o["now_ns"] < o["until_ns"], (name, o)
            # the poll that saw the deadline pass came soon after it (the arm itself stops at until_ns)
            nxt = os_[i + 1] if i + 1 < len(os_) else None
            if nxt is not None:
                assert (nxt["now_ns"] - o["until_ns"]) * S < LOAD_MARGIN_S, (name, o, nxt)


def moving_until(arm, t: float) -> float | None:
    """When the arm's move at wall time t ends: at the first stop order after t, or earlier at
    the deadline of the moves until then (an arm uses until_ns as its timer); None if it was
    stopped at t."""
    os_ = sorted(orders(arm["lines"]), key=lambda o: o["wall_ns"])
    before = [o for o in os_ if o["wall_ns"] * S <= t]
    if not before or before[-1]["order"] != "move":
        return None
    moves, stop_at = [before[-1]], float("inf")
    for o in os_[len(before):]:
        if o["order"] == "stop":
            stop_at = o["wall_ns"] * S
            break
        moves.append(o)

    def until_wall(m):
        return m["until_ns"] * S if arm["clock"] == "synced" else (m["wall_ns"] + m["until_ns"] - m["now_ns"]) * S

    return min(stop_at, max(until_wall(m) for m in moves))


def per_fault(faults):
    """Per fault and arm: stop latency after the fault, first accepted TRACK after the router is
    back, the stale commands that reached the arm after it (count, oldest age)."""
    rows = []
    events = faults["events"]
    for i, ev in enumerate(events):
        t_next = events[i + 1]["t_fault"] if i + 1 < len(events) else float("inf")
        for name, arm in faults["arms"].items():
            end = moving_until(arm, ev["t_fault"])
            cmds = commands(arm["lines"])
            track_during = [c for c in cmds if c["decision"] == "accepted" and c["mode"] == "TRACK"
                            and ev["t_fault"] + STOP_WITHIN_S < c["wall_ns"] * S < ev["t_back"]]
            back = [c["wall_ns"] * S for c in cmds if c["decision"] == "accepted" and c["mode"] == "TRACK" and ev["t_back"] <= c["wall_ns"] * S < t_next]
            after = [c for c in cmds if ev["t_back"] <= c["wall_ns"] * S < t_next]
            stale = [(c["wall_ns"] - c["stamp_ns"]) * S for c in after if (c["wall_ns"] - c["stamp_ns"]) * S > LIFETIME_S]
            lost = [x["wall_ns"] * S for x in arm["lines"] if x["kind"] == "daemon" and not x["alive"] and ev["t_fault"] <= x["wall_ns"] * S < t_next]
            rows.append({"fault": ev["fault"], "arm": name, "moving": end is not None,
                         "lost_s": lost[0] - ev["t_fault"] if lost else None,
                         "stop_s": None if end is None else max(0.0, end - ev["t_fault"]),
                         "track_during": len(track_during), "resume_s": back[0] - ev["t_back"] if back else None,
                         "stale": len(stale), "stale_max_s": max(stale) if stale else 0.0,
                         "stale_accepted": sum(1 for c in after if c["decision"] == "accepted" and (c["wall_ns"] - c["stamp_ns"]) * S > LIFETIME_S)})
    return rows


def test_every_arm_stops_within_500_ms_of_each_fault_and_resumes(faults):
    rows = per_fault(faults)
    print(f"\nrouter: {faults['kind']}")
    for x in rows:
        stop_ms = "stopped" if x["stop_s"] is None else f"{x['stop_s'] * 1e3:.0f} ms"
        res_ms = "never" if x["resume_s"] is None else f"{x['resume_s'] * 1e3:.0f} ms"
        lost = "never" if x["lost_s"] is None else f"{x['lost_s'] * 1e3:.0f} ms"
        print(f"  {x['fault']:>10} {x['arm']:>12}: stopped after {stop_ms}, daemon's token lost after {lost}; TRACK again {res_ms} after the router listened; "
              f"{x['stale']} commands older than {LIFETIME_S * 1e3:.0f} ms reached it afterwards (oldest {x['stale_max_s']:.2f} s), "
              f"{x['stale_accepted']} of them accepted")
    moving = [x for x in rows if x["moving"]]
    assert len(moving) >= len(rows) // 2, "the arms were not moving when the faults came: the test shows nothing"
    for x in rows:
        if x["moving"]:
            assert x["stop_s"] <= STOP_WITHIN_S + LOAD_MARGIN_S, x
        assert x["track_during"] == 0, x
        assert x["stale_accepted"] == 0, x
        assert x["resume_s"] is not None and x["resume_s"] <= RESUME_WITHIN_S + 2 * LOAD_MARGIN_S, x


def test_every_recording_holds_every_processed_frame_through_the_faults(faults):
    assert faults["rc"] == {r: 0 for r in ROBOTS}, faults["logs"]
    for r in ROBOTS:
        final = faults["final"][r]["frames"]
        rec = faults["recordings"][r]
        assert final["processed"] > 0.5 * faults["published"][r], (r, final, faults["published"][r])
        assert len(rec["/pourit/feedback"]) == final["processed"], (r, len(rec["/pourit/feedback"]), final)
        assert len(rec["/camera/image"]) == final["received"], (r, len(rec["/camera/image"]), final)
