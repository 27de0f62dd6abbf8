"""Record == replay for every output byte when the daemon is overloaded.

The release daemon (one inference thread) is fed the sample session in a loop at 4x its rate
(120 Hz) while two busy loops load the cores, so it drops most frames (latest frame wins). It
records with `--record`; `pourit-cli replay` of that recording must give the same messages on
every output channel (feedback, commands, scene; the daemon records no pictures), byte for
byte and in order, and the same loop events. How many frames are dropped depends on the machine:
the test prints it and asserts only what holds at any speed (every processed frame has its
feedback, received = processed + dropped).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from rust_tools import binary, ort_library
from test_daemon import free_port
from test_sessions import SAMPLE, run

mcap_reader = pytest.importorskip("mcap.reader")

#: Output channels of a session (pourit-session's topics.rs); the loop's events are compared too.
OUTPUTS = ("/pourit/feedback", "/pourit/command", "/pourit/scene", "/pourit/overlay", "/pourit/mask", "/pourit/cam", "/pourit/loop")


def messages(path, topic: str) -> list[bytes]:
    with open(path, "rb") as f:
        return [bytes(m.data) for _, _, m in mcap_reader.make_reader(f).iter_messages(topics=[topic])]


def busy_loops(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def test_an_overloaded_daemons_recording_replays_to_the_same_bytes_on_every_output(model, tmp_path):
    daemon_bin = binary("POURIT_DAEMON_RELEASE", "release pourit-daemon binary")
    cli = binary("POURIT_CLI_RELEASE", "release pourit-cli binary")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library(), POURIT_LOG="warn")
    record = tmp_path / "live.mcap"
    log = open(tmp_path / "daemon.log", "w")
    daemon = subprocess.Popen([str(daemon_bin), "--config", str(SAMPLE / "robot.toml"), "--model", str(model), "--listen", endpoint,
                               "--no-multicast-scouting", "--threads", "1", "--record", str(record)], stderr=log, env=env)
    load = []
    try:
        time.sleep(1.0)
        assert daemon.poll() is None, (tmp_path / "daemon.log").read_text()
        load = busy_loops(2)
        r = run(cli, "publish", SAMPLE / "session.mcap", "--connect", endpoint, "--no-multicast-scouting", "--warmup", "1",
                "--loop", "--rate", "4", "--duration", "8", timeout=120)
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
        status = run(cli, "status", "--connect", endpoint, "--no-multicast-scouting", timeout=30)
        assert status.returncode == 0, status.stderr
        frames = json.loads(status.stdout)["daemons"][0]["status"]["frames"]
    finally:
        for p in load:
            p.kill()
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(timeout=60)
        except subprocess.TimeoutExpired:
            daemon.kill()
        log.close()
    assert daemon.returncode == 0, (tmp_path / "daemon.log").read_text()
    assert frames["received"] == frames["processed"] + frames["dropped"], frames

    out = tmp_path / "replay.mcap"
    r = run(cli, "replay", record, "--model", model, "--threads", "1", "--no-images", "--out", out, "--summary-json", tmp_path / "replay.json", timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "replay.json").read_text())["schedule"] == "recorded"
    compared = {}
    for topic in OUTPUTS:
        live, replayed = messages(record, topic), messages(out, topic)
        first = next((i for i, (a, b) in enumerate(zip(live, replayed)) if a != b), None)
        assert first is None and len(live) == len(replayed), (topic, first, len(live), len(replayed))
        compared[topic] = len(live)
    fb = compared["/pourit/feedback"]
    assert fb == frames["processed"] and compared["/pourit/command"] >= fb > 0, (compared, frames)
    print(f"\noverloaded daemon: {frames['received']} frames received, {frames['processed']} processed, {frames['dropped']} dropped; "
          f"replay == recording on {compared}")
