"""ArmClient over real Zenoh: a second session on a loopback TCP port (multicast scouting off)
plays the daemon, puts encoded Commands with fresh and expired deadlines and declares and
undeclares the liveliness token; the client's orders follow. Generous timeouts; no assertion on
how long anything took or how many polls happened."""

from __future__ import annotations

import functools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from pourit_arm.client import ArmClient
from pourit_arm.gate import Move, Stop

ROBOT = "armtest"
BASE = f"pourit/v1/{ROBOT}"
WAIT_S = 20.0  # generous: the CI machine has 2 busy cores
# Commands here live 30 s (or 2 s where expiry is the point), so that no delivery delay of a busy
# machine decides a test; the gate refuses lifetimes over max_lifetime_ms, so it is raised.
LIFETIME_MS = 60_000


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@functools.lru_cache(maxsize=1)
def command_class():
    """pourit.v1.Command from the committed descriptor set, as a daemon-side encoder."""
    from pathlib import Path

    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString((Path(__file__).resolve().parents[3] / "proto/pourit/v1/pourit.fds").read_bytes())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("pourit.v1.Command"))


def encode(stamp_ns, deadline_ns, mode="TRACK", v=(0.0, 0.0), hold=0) -> bytes:
    """A pourit.v1.Command as the daemon encodes it."""
    m = command_class()(stamp_ns=stamp_ns, deadline_ns=deadline_ns, frame_id="base", mode={"TRACK": 1, "HOLD": 2}[mode], hold_reason=hold)
    m.velocity_base_xy.x, m.velocity_base_xy.y = v
    return m.SerializeToString()


class FakeDaemon:
    """A Zenoh peer listening on loopback that publishes commands and holds the liveliness token."""

    def __init__(self, port: int):
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.pub = self.session.declare_publisher(f"{BASE}/command", encoding=zenoh.Encoding("application/protobuf;pourit.v1.Command"))
        self.token = None

    def wait_subscriber(self):
        until(lambda: self.pub.matching_status.matching, "the client's command subscriber reaches the daemon")

    def put(self, payload: bytes):
        self.pub.put(payload)

    def alive(self, on: bool):
        if on:
            self.token = self.session.liveliness().declare_token(f"{BASE}/alive")
        else:
            self.token.undeclare()
            self.token = None

    def close(self):
        self.pub.undeclare()
        self.session.close()


def until(pred, what: str, timeout_s: float = WAIT_S):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting until {what}")


@pytest.fixture
def rig():
    port = free_port()
    daemon = FakeDaemon(port)
    changes = []
    lock = threading.Lock()

    def on_order(ch):
        with lock:
            changes.append(ch)

    client = ArmClient(ROBOT, connect=[f"tcp/127.0.0.1:{port}"], on_order=on_order, max_lifetime_ms=LIFETIME_MS)
    try:
        daemon.wait_subscriber()
        yield daemon, client, changes
    finally:
        client.close()
        daemon.close()


def labels(changes) -> list:
    out = []
    for ch in list(changes):
        lab = ch.order.label
        if not out or out[-1] != lab:
            out.append(lab)
    return out


def test_orders_follow_deadlines_holds_and_liveliness(rig):
    daemon, client, changes = rig
    assert client.order() == Stop("no_command")

    daemon.alive(True)
    until(lambda: client.stats()["gate"]["daemon"]["alive"] == 1, "the token is seen")

    now = time.time_ns()
    daemon.put(encode(now, now + 30 * 10**9, v=(0.02, -0.01)))  # fresh: 30 s to live
    until(lambda: isinstance(client.order(), Move), "the TRACK moves the arm")
    assert client.order() == Move(0.02, -0.01, now + 30 * 10**9)

    old = time.time_ns() - 10 * 10**9
    daemon.put(encode(old, old + 200_000_000, v=(0.5, 0.5)))  # expired 9.8 s ago
    daemon.put(b"\x08")  # truncated: undecodable
    until(lambda: client.stats()["gate"]["rejected"]["expired"] == 1 and client.stats()["undecodable"] == 1,
          "the expired and the undecodable command are counted")
    assert client.order() == Move(0.02, -0.01, now + 30 * 10**9)  # neither acted

    now = time.time_ns()
    daemon.put(encode(now, now + 30 * 10**9, mode="HOLD", v=(0.3, 0.0), hold=2))
    until(lambda: client.order() == Stop("hold", "STALE_FEEDBACK"), "the HOLD stops the arm")

    now = time.time_ns()
    daemon.put(encode(now, now + 2 * 10**9, v=(0.01, 0.0)))  # 2 s to live, then nothing more
    until(lambda: any(isinstance(c.order, Move) and c.order.vx == 0.01 for c in list(changes)), "the short TRACK moves the arm")
    until(lambda: client.order() == Stop("expired"), "the poll thread stops the arm at the deadline")
    expired = next(c for c in list(changes) if c.order == Stop("expired"))
    assert expired.now_ns >= now + 2 * 10**9 and isinstance(expired.previous, Move)

    daemon.alive(False)
    until(lambda: client.order() == Stop("daemon_lost"), "the withdrawn token stops the arm")
    now = time.time_ns()
    daemon.put(encode(now, now + 30 * 10**9, v=(0.04, 0.0)))
    until(lambda: client.stats()["gate"]["rejected"]["daemon_lost"] == 1, "a command while the daemon is lost is refused")
    assert client.order() == Stop("daemon_lost")

    daemon.alive(True)
    until(lambda: client.order() == Stop("no_command"), "the token is back; the old command was cleared")
    now = time.time_ns()
    daemon.put(encode(now, now + 30 * 10**9, v=(0.0, 0.03)))
    until(lambda: client.order() == Move(0.0, 0.03, now + 30 * 10**9), "tracking again")

    assert labels(changes) == ["stop:no_command", "move", "stop:hold", "move", "stop:expired", "stop:daemon_lost",
                               "stop:no_command", "move"]
    s = client.stats()
    assert s["gate"]["accepted"] == 4 and s["received"] == 7 and s["callback_errors"] == 0


def test_a_token_present_at_start_is_reported_and_arrival_mode_moves():
    port = free_port()
    daemon = FakeDaemon(port)
    daemon.alive(True)
    client = ArmClient(ROBOT, connect=[f"tcp/127.0.0.1:{port}"], clock="arrival", max_lifetime_ms=LIFETIME_MS)
    try:
        until(lambda: client.stats()["gate"]["daemon"]["alive"] == 1, "the token's history reaches the client")
        daemon.wait_subscriber()
        stamp = 5_000_000_000  # a camera clock far from the arm's monotonic one
        daemon.put(encode(stamp, stamp + 10 * 10**9, v=(0.01, 0.01)))
        until(lambda: isinstance(client.order(), Move), "an arrival-mode command moves the arm")
        o = client.order()
        # the local deadline is the command's arrival (monotonic) plus its 10 s lifetime, at most
        assert o.until_ns <= time.monotonic_ns() + 10 * 10**9
    finally:
        client.close()
        daemon.close()


def test_a_raising_callback_is_counted_not_raised():
    port = free_port()
    daemon = FakeDaemon(port)

    def bad(_):
        raise RuntimeError("callback bug")

    client = ArmClient(ROBOT, connect=[f"tcp/127.0.0.1:{port}"], on_command=bad, max_lifetime_ms=LIFETIME_MS)
    try:
        daemon.wait_subscriber()
        now = time.time_ns()
        daemon.put(encode(now, now + 30 * 10**9, v=(0.01, 0.0)))
        until(lambda: client.stats()["callback_errors"] >= 1, "the callback error is counted")
        until(lambda: isinstance(client.order(), Move), "the command still acts")
    finally:
        client.close()
        daemon.close()


def test_bad_arguments_name_the_problem():
    with pytest.raises(ValueError, match="robot_id"):
        ArmClient("a/b")
    with pytest.raises(ValueError, match="poll_hz"):
        ArmClient("r1", poll_hz=0)
    with pytest.raises(ValueError, match="`clock`"):
        ArmClient("r1", clock="ptp", connect=[f"tcp/127.0.0.1:{free_port()}"])


def test_watch_writes_decisions_orders_and_a_summary(tmp_path):
    port = free_port()
    daemon = FakeDaemon(port)
    out = tmp_path / "arm.jsonl"
    p = subprocess.Popen([sys.executable, "-m", "pourit_arm.cli", "watch", "--robot-id", ROBOT, "--connect",
                          f"tcp/127.0.0.1:{port}", "--jsonl", str(out), "--max-lifetime-ms", str(LIFETIME_MS)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        daemon.wait_subscriber()
        now = time.time_ns()
        daemon.put(encode(now, now + 30 * 10**9, v=(0.02, 0.0)))
        old = now - 10 * 10**9
        daemon.put(encode(old, old + 200_000_000))
        daemon.put(b"\xff")

        def rows():
            return [json.loads(x) for x in out.read_text().splitlines()] if out.exists() else []

        until(lambda: sum(r["kind"] == "command" for r in rows()) == 3, "three command lines")
        p.send_signal(signal.SIGTERM)
        stdout, stderr = p.communicate(timeout=WAIT_S)
    finally:
        if p.poll() is None:
            p.kill()
        daemon.close()
    assert p.returncode == 0, stderr
    lines = rows()
    cmds = [r for r in lines if r["kind"] == "command"]
    assert [(c["decision"], c["reason"]) for c in cmds] == [("accepted", None), ("rejected", "expired"), ("rejected", "undecodable")]
    assert cmds[0]["stamp_ns"] == now and cmds[0]["deadline_ns"] == now + 30 * 10**9 and cmds[0]["mode"] == "TRACK"
    assert cmds[0]["local_deadline_ns"] == now + 30 * 10**9 and cmds[0]["now_ns"] == cmds[0]["wall_ns"]
    assert all(c["monotonic_ns"] > 0 for c in cmds)
    orders = [r for r in lines if r["kind"] == "order"]
    assert orders[0]["order"] == "stop" and orders[0]["reason"] == "no_command"
    assert any(o["order"] == "move" and o["velocity"] == [0.02, 0.0] and o["until_ns"] == now + 30 * 10**9 for o in orders)
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary == lines[-1] and summary["kind"] == "summary"
    assert summary["received"] == 3 and summary["undecodable"] == 1
    assert summary["gate"]["accepted"] == 1 and summary["gate"]["rejected"]["expired"] == 1


def test_watch_bad_zenoh_config_exits_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pourit_arm.cli", "watch", "--robot-id", ROBOT, "--zenoh-config",
                        str(tmp_path / "missing.json5"), "--duration", "1"], capture_output=True, text=True, timeout=60,
                       env={**os.environ})
    assert r.returncode == 2 and "pourit-arm watch:" in r.stderr


def test_subscribers_are_declared_again_while_the_token_is_missing():
    """Without its daemon's token the client re-declares its subscribers every resubscribe_s; with
    the token there it does not, and the re-declared command subscriber still delivers."""
    port = free_port()
    daemon = FakeDaemon(port)
    client = ArmClient(ROBOT, connect=[f"tcp/127.0.0.1:{port}"], max_lifetime_ms=LIFETIME_MS, resubscribe_s=0.2)
    try:
        daemon.wait_subscriber()
        until(lambda: client.stats()["resubscribed"] >= 2, "two re-subscriptions without a token")
        daemon.alive(True)
        until(lambda: client.stats()["gate"]["daemon"]["alive"] >= 1, "the token is seen by a re-declared subscriber")
        time.sleep(0.3)
        n = client.stats()["resubscribed"]
        time.sleep(0.6)
        assert client.stats()["resubscribed"] == n, "re-subscribed while the token was there"
        now = time.time_ns()
        daemon.put(encode(now, now + 30 * 10**9, v=(0.01, 0.0)))
        until(lambda: isinstance(client.order(), Move), "a command through the re-declared subscriber")
        with pytest.raises(ValueError):
            ArmClient(ROBOT, connect=[f"tcp/127.0.0.1:{port}"], resubscribe_s=-1)
    finally:
        client.close()
        daemon.close()
