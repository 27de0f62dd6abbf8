"""The live view: `pourit-cli replay --viewer` and `pourit-daemon --viewer` as Foxglove WebSocket
servers, observed by a client written against the published protocol (tests/foxglove_ws.py).

1. replay: the viewer gets every channel and every message of replay's output session, with the
   same schemas and byte-identical payloads; the output session is byte-identical to a replay
   without a viewer;
2. daemon: a viewer connected for the whole pour, one that connects and leaves mid-pour and one
   that sends garbage (closed with 1008, counted in the status); the viewer's feedback is
   byte-identical to what the daemon recorded and to replay's for the same frames, and the
   daemon runs on.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
import tomllib

import pytest

from foxglove_ws import FoxgloveClient, wait_for
from rust_tools import REPO, ort_library
from test_daemon import bins, finish, free_port, publish, wait_alive, zconf  # noqa: F401 - bins is a fixture
from test_sessions import SAMPLE, frame_own_feedback, read_raw, run

pytest.importorskip("websockets")
zenoh = pytest.importorskip("zenoh")


def mcap_messages(path) -> dict[tuple[str, str], list[bytes]]:
    """(topic, schema name) -> payloads in file order, by the independent MCAP reader."""
    out: dict[tuple[str, str], list[bytes]] = {}
    for schema, channel, msg in read_raw(path)[0]:
        out.setdefault((channel.topic, schema.name), []).append(msg.data)
    return out


def wait_port(port: int, proc, timeout: float = 60):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the server exited"
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listens on {port}")


def client_payloads(c: FoxgloveClient) -> dict[tuple[str, str], list[bytes]]:
    by_topic = {ch["topic"]: ch["schemaName"] for ch in c.channels.values()}
    return {(t, by_topic[t]): [p for _, p in msgs] for t, msgs in c.messages.items()}


@pytest.fixture(scope="module")
def replayed(bins, model, tmp_path_factory):
    """A replay at twice real time with the client connected from the start."""
    tmp_path = tmp_path_factory.mktemp("viewer-replay")
    port = free_port()
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library())
    common = ["replay", str(SAMPLE / "session.mcap"), "--config", str(SAMPLE / "robot.toml"), "--model", str(model), "--threads", "1"]
    proc = subprocess.Popen([str(bins["cli"]), *common, "--out", str(tmp_path / "v.mcap"), "--viewer", f"127.0.0.1:{port}", "--rate", "2", "--viewer-wait-s", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        wait_port(port, proc)
        client = FoxgloveClient(f"ws://127.0.0.1:{port}").start()
        rc, _, err = finish(proc, 120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0, err
    assert client.closed.wait(20), "the server did not close the connection at the end"
    client.stop()
    return {"client": client, "tmp": tmp_path, "common": common, "stderr": err}


def test_replay_serves_every_message_of_its_output(replayed, bins):
    client, tmp_path, common, err = replayed["client"], replayed["tmp"], replayed["common"], replayed["stderr"]
    assert "viewer: " in err and " dropped" in err, err
    assert client.server_info["name"] == "pourit-cli replay" and client.server_info["capabilities"] == []

    written = mcap_messages(tmp_path / "v.mcap")
    served = client_payloads(client)
    status = served.pop(("/pourit/status", "pourit.v1.Status"))
    # Every channel of the output session and only those (plus status), with the same counts and bytes.
    assert set(served) == set(written)
    assert {k: len(v) for k, v in served.items()} == {k: len(v) for k, v in written.items()}
    for k in written:
        assert served[k] == written[k], k
    assert len(written[("/pourit/feedback", "pourit.v1.Feedback")]) == 90
    # The advertised schemas decode every message (protobuf from the base64 descriptor set).
    feedback = client.decode("/pourit/feedback")
    assert [f.stamp_ns for f in feedback] == sorted(f.stamp_ns for f in feedback)
    scenes = client.decode("/pourit/scene")
    assert len(scenes) == len(feedback)
    # The scene shows what the feedback says (decoded independently from its own channel): the
    # landing point, and the mouth rim as a horizontal circle of the configured radius.
    cfg = tomllib.loads((SAMPLE / "robot.toml").read_text())
    radius = cfg["target"]["mouth_radius_m"]
    checked = 0
    for fb, scene in zip(feedback, scenes):
        by_id = {e.id: e for e in scene.entities}
        assert set(by_id) == {"pourit.stream", "pourit.source", "pourit.target"}
        # The containers in their own frames, as robot.toml describes them.
        src, tgt = by_id["pourit.source"], by_id["pourit.target"]
        assert (src.frame_id, tgt.frame_id, src.frame_locked, tgt.frame_locked) == ("source", "target", True, True)
        (neck,) = src.spheres
        assert [neck.pose.position.x, neck.pose.position.y, neck.pose.position.z] == cfg["source"]["neck_point_m"]
        mc = cfg["target"]["mouth_center_m"]
        (own_rim,) = tgt.lines
        assert all(abs(((p.x - mc[0]) ** 2 + (p.y - mc[1]) ** 2) ** 0.5 - radius) < 1e-9 and p.z == mc[2] for p in own_rim.points)
        e = by_id["pourit.stream"]
        assert e.frame_id == "base"
        if not fb.HasField("mouth_center_base"):
            continue
        c = fb.mouth_center_base
        (rim,) = [ln for ln in e.lines if ln.type == ln.LINE_LOOP]
        assert len(rim.points) == 48
        for p in rim.points:
            assert abs(((p.x - c.x) ** 2 + (p.y - c.y) ** 2) ** 0.5 - radius) < 1e-9 and abs(p.z - c.z) < 1e-12
        if fb.HasField("landing_point_base"):
            lp = fb.landing_point_base
            assert any(abs(s.pose.position.x - lp.x) < 1e-9 and abs(s.pose.position.y - lp.y) < 1e-9 and abs(s.pose.position.z - lp.z) < 1e-9 for s in e.spheres)
            checked += 1
        assert len(e.spheres) <= 4 + 300
    assert checked >= 10, checked
    tfs = client.decode("/tf/base_from_camera")
    assert {(t.parent_frame_id, t.child_frame_id) for t in tfs} == {("base", "camera")}
    last = json.loads(status[-1])
    assert last["viewer"]["messages_dropped"] == 0 and last["frames"] >= 1

    # The output session does not depend on the viewer.
    r = run(bins["cli"], *common, "--out", tmp_path / "plain.mcap")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "plain.mcap").read_bytes() == (tmp_path / "v.mcap").read_bytes()


def test_the_layout_opens_served_channels_and_existing_fields(replayed):
    """docs/foxglove-layout.json names only channels replay serves, and every plotted path is a
    field of the channel's advertised schema."""
    client = replayed["client"]
    layout = json.loads((REPO / "docs/foxglove-layout.json").read_text())
    served = {c["topic"] for c in client.channels.values()}
    named = set()
    fields = []
    for pid, cfg in layout["configById"].items():
        mode = cfg.get("imageMode", {})
        named |= {t for t in (mode.get("imageTopic"), mode.get("calibrationTopic")) if t}
        named |= set(mode.get("annotations", {})) | set(cfg.get("topics", {}))
        if "topicPath" in cfg:
            named.add(cfg["topicPath"])
        for p in cfg.get("paths", []):
            topic, _, path = p["value"].partition(".")
            named.add(topic)
            fields.append((topic, path.split(".")))
    assert named <= served, named - served
    # Every panel in the configuration is placed in the layout tree.
    placed = set()

    def walk(node):
        if isinstance(node, str):
            placed.add(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert placed == set(layout["configById"])
    for topic, path in fields:
        msg = client.decode(topic)[0]
        d = msg.DESCRIPTOR
        for part in path:
            assert part in d.fields_by_name, (topic, path)
            f = d.fields_by_name[part]
            d = f.message_type
            assert (d is None) == (part == path[-1]), (topic, path)


def test_replay_refuses_a_remote_viewer_address_without_allow(bins, model, tmp_path):
    r = run(bins["cli"], "replay", SAMPLE / "session.mcap", "--model", model, "--viewer", "0.0.0.0:0", "--viewer-wait-s", "0")
    assert r.returncode == 2, r.stderr
    assert "no authentication" in r.stderr and "--viewer-allow-remote" in r.stderr


def test_daemon_serves_the_live_pour_and_disconnects_garbage(bins, model, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    config = tmp_path / "robot.toml"
    config.write_text((SAMPLE / "robot.toml").read_text() + "\n[zenoh]\naccept_network_calibration = true\n\n[viewer]\nstatus_period_ms = 200\n")
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library(), POURIT_LOG="info,zenoh=warn")
    log = open(tmp_path / "daemon.log", "w")
    daemon = subprocess.Popen([str(bins["daemon"]), "--config", str(config), "--model", str(model), "--listen", endpoint, "--no-multicast-scouting",
                               "--record", str(tmp_path / "live.mcap"), "--threads", "1", "--viewer", f"127.0.0.1:{port}"], stderr=log, env=env)
    session = zenoh.open(zconf(endpoint))
    try:
        wait_alive(session, daemon, tmp_path / "daemon.log")
        url = f"ws://127.0.0.1:{port}"
        whole = FoxgloveClient(url).start()
        # robot.toml's calibration and hand-eye are there before any frame.
        wait_for(lambda: whole.count("/tf/base_from_camera") >= 1 and whole.count("/camera/calibration") >= 1, 10, "latched calibration")

        garbage = FoxgloveClient(url, subscribe=False).start()
        garbage.send_raw("this is not a protocol message")
        assert garbage.closed.wait(10)
        assert garbage.close_code == 1008, garbage.error

        import threading

        result = {}
        t = threading.Thread(target=lambda: result.setdefault("r", publish(bins, endpoint, "--keep-stamps")))
        t.start()
        time.sleep(1.0)
        visitor = FoxgloveClient(url).start()
        time.sleep(1.0)
        visitor.stop()
        t.join(120)
        assert result["r"].returncode == 0, result["r"].stderr
        time.sleep(1.0)
        assert daemon.poll() is None
        statuses = whole.decode("/pourit/status")
        daemon.send_signal(signal.SIGTERM)
        rc = daemon.wait(timeout=30)
        whole.stop()
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
        session.close()
        log.close()
    assert rc == 0, (tmp_path / "daemon.log").read_text()
    daemon_log = (tmp_path / "daemon.log").read_text()
    assert "malformed" in daemon_log, daemon_log

    topics = {c["topic"] for c in whole.channels.values()}
    assert {"/camera/image", "/camera/calibration", "/tf/base_from_camera", "/pose/camera_from_source", "/pose/camera_from_target",
            "/pourit/overlay", "/pourit/scene", "/pourit/feedback", "/pourit/command", "/pourit/status"} <= topics, topics
    recorded = mcap_messages(tmp_path / "live.mcap")
    served = client_payloads(whole)
    # Nothing was published before the pour but HOLDs: the viewer got every frame's messages
    # exactly as recorded (and as published), in order.
    for key in [("/pourit/feedback", "pourit.v1.Feedback"), ("/pourit/overlay", "foxglove.ImageAnnotations"), ("/pourit/scene", "foxglove.SceneUpdate"),
                ("/camera/image", "foxglove.CompressedImage"), ("/pose/camera_from_source", "foxglove.FrameTransform")]:
        assert served[key] == recorded[key], (key, len(served.get(key, [])), len(recorded.get(key, [])))
    cmd = ("/pourit/command", "pourit.v1.Command")
    assert served[cmd] == recorded[cmd][len(recorded[cmd]) - len(served[cmd]):]
    assert len(served[("/pourit/feedback", "pourit.v1.Feedback")]) >= 20

    # The feedback equals replay's for the same frames (replay has no viewer).
    r = run(bins["cli"], "replay", SAMPLE / "session.mcap", "--config", SAMPLE / "robot.toml", "--model", model, "--threads", "1", "--no-images", "--out", tmp_path / "replay.mcap")
    assert r.returncode == 0, r.stderr
    Feedback = type(whole.decode("/pourit/feedback")[0])
    replayed = {Feedback.FromString(p).stamp_ns: p for p in mcap_messages(tmp_path / "replay.mcap")[("/pourit/feedback", "pourit.v1.Feedback")]}
    live = served[("/pourit/feedback", "pourit.v1.Feedback")]
    # Per frame: the stream tracker's estimate depends on which frames the daemon processed.
    pairs = [(frame_own_feedback(Feedback, replayed[Feedback.FromString(p).stamp_ns]), frame_own_feedback(Feedback, p)) for p in live]
    assert all(a == b for a, b in pairs if a is not None and b is not None) and sum(a is not None and b is not None for a, b in pairs) >= 15

    viewer = statuses[-1]["viewer"]
    assert viewer["clients_refused"].get("malformed_message") == 1, viewer
    assert viewer["clients_total"] == 3 and viewer["clients_connected"] == 1, viewer
    assert viewer["messages_dropped"] == 0, viewer
    assert visitor.count("/pourit/feedback") >= 1
