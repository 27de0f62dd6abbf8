"""pourit-daemon live over Zenoh (loopback only: tcp on 127.0.0.1, multicast scouting off).

One run of the release daemon on the sample session, driven by `pourit-cli publish`, observed
by a Python Zenoh subscriber (this file) and by the example subscriber python/examples/subscriber.py:

1. before any input: watchdog HOLDs (no_feedback) at the fixed 20 Hz rate;
2. the session published with its recorded stamps: every feedback the daemon published is
   byte-identical to replay's feedback for that frame (the same frame processor);
3. the session again with the pose stream cut mid-pour: HOLD within 200 ms of the last pose (measured);
4. a restarted publisher: the daemon resumes (valid feedback and TRACK commands again); then the
   camera stops mid-pour: the watchdog's HOLD within 200 ms of the last TRACK command;
5. garbage on every input key (undecodable, wrong schema, NaN pose, wrong image size): counted in
   the status, the daemon keeps running;
6. SIGTERM: exit 0, the --record session is a valid MCAP (independent reader) and replays;
7. record == replay: replaying that recording gives the commands the daemon published, byte for
   byte and in order, the watchdog's timer HOLDs among them.

Binaries: POURIT_DAEMON_RELEASE / POURIT_CLI_RELEASE (scripts/test.sh builds them; missing: skip,
or fail under POURIT_REQUIRE_RUST=1). Model: POURIT_MODEL, else models/pourit-lite0.onnx.
"""
from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from rust_tools import REPO, binary, ort_library
from test_sessions import SAMPLE, frame_own_feedback, run

zenoh = pytest.importorskip("zenoh")
mcap_reader = pytest.importorskip("mcap.reader")
fox_tf = pytest.importorskip("foxglove_schemas_protobuf.FrameTransform_pb2")
fox_img = pytest.importorskip("foxglove_schemas_protobuf.CompressedImage_pb2")

BASE = "pourit/v1/robot1"
EXAMPLE = REPO / "python/examples/subscriber.py"
HOLD_LIMIT_S = 0.200


def _example():
    spec = importlib.util.spec_from_file_location("pourit_subscriber_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bins() -> dict:
    return {"daemon": binary("POURIT_DAEMON_RELEASE", "release pourit-daemon binary"),
            "cli": binary("POURIT_CLI_RELEASE", "release pourit-cli binary")}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zconf(endpoint: str):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def finish(proc, timeout: float):
    """(returncode, stdout, stderr) of a child process, killed if it runs past `timeout` s."""
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err


def wait_alive(session, daemon, log_path, timeout: float = 60):
    """Waits for the daemon's liveliness token (it has declared its subscribers); fails with its
    log if it exits."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and daemon.poll() is None:
        try:
            if any(r.ok is not None for r in session.liveliness().get(f"{BASE}/alive", timeout=1.0)):
                break
        except zenoh.ZError:
            pass
        time.sleep(0.2)
    assert daemon.poll() is None, log_path.read_text()


def query_status(session) -> dict | None:
    for reply in session.get(f"{BASE}/status", timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


def publish(bins, endpoint, *extra, timeout=120):
    return run(bins["cli"], "publish", SAMPLE / "session.mcap", "--connect", endpoint, "--no-multicast-scouting", "--warmup", "1", *extra, timeout=timeout)


@pytest.fixture(scope="module")
def live(bins, model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    classes = _example().message_classes()
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library(), POURIT_LOG="info,zenoh=warn")
    daemon_log = open(tmp / "daemon.log", "w")
    # Replay takes the session's calibration; for the daemon to see the same inputs it must
    # accept the calibration published with the session (off by default).
    config = tmp / "robot.toml"
    config.write_text((SAMPLE / "robot.toml").read_text() + "\n[zenoh]\naccept_network_calibration = true\n")
    daemon = subprocess.Popen([str(bins["daemon"]), "--config", str(config), "--model", str(model), "--listen", endpoint,
                               "--no-multicast-scouting", "--record", str(tmp / "live.mcap"), "--threads", "1"], stderr=daemon_log, env=env)
    got: list[tuple[float, str, str, bytes]] = []
    lock = threading.Lock()

    def on_sample(s):
        with lock:
            got.append((time.time(), str(s.key_expr), str(s.encoding), s.payload.to_bytes()))

    out = {"tmp": tmp, "endpoint": endpoint, "classes": classes}
    session = zenoh.open(zconf(endpoint))
    try:
        wait_alive(session, daemon, tmp / "daemon.log")
        sub = session.declare_subscriber(f"{BASE}/**", on_sample)
        example = subprocess.Popen([sys.executable, str(EXAMPLE), "--connect", endpoint, "--count", "200", "--duration", "90"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(1.5)  # watchdog HOLDs before any input
        out["idle"] = (time.time() - 1.0, time.time())

        t0 = time.time()
        r = publish(bins, endpoint, "--keep-stamps")
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
        out["phase1"] = (t0, time.time())
        out["status1"] = query_status(session)

        t0 = time.time()
        r = publish(bins, endpoint, "--stop-poses-after", "0.55")
        assert r.returncode == 0, r.stderr
        m = re.search(r"last pose published at unix ([0-9.]+)", r.stderr)
        assert m, r.stderr
        out["last_pose_unix"] = float(m.group(1))
        time.sleep(0.5)
        out["phase2"] = (t0, time.time())

        t0 = time.time()
        r = publish(bins, endpoint)
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
        out["phase3"] = (t0, time.time())
        out["status3"] = query_status(session)

        # The camera stops mid-pour (valid frames at 0.47-0.8 s of the session).
        t0 = time.time()
        r = publish(bins, endpoint, "--duration", "0.7")
        assert r.returncode == 0, r.stderr
        time.sleep(0.6)
        out["phase4"] = (t0, time.time())

        # Garbage on every input key.
        t0 = time.time()
        inputs = {"camera/image": "foxglove.CompressedImage", "camera/calibration": "foxglove.CameraCalibration",
                  "tf/base_from_camera": "foxglove.FrameTransform", "pose/source": "foxglove.FrameTransform", "pose/target": "foxglove.FrameTransform"}
        now_ns = time.time_ns()
        nan_pose = fox_tf.FrameTransform(parent_frame_id="camera", child_frame_id="source")
        nan_pose.timestamp.FromNanoseconds(now_ns)
        nan_pose.translation.x, nan_pose.translation.y, nan_pose.translation.z = float("nan"), 0.0, 0.5
        nan_pose.rotation.w = 1.0
        import io

        from PIL import Image

        buf = io.BytesIO()
        Image.new("RGB", (64, 48), (10, 20, 30)).save(buf, format="JPEG")
        small = fox_img.CompressedImage(frame_id="camera", format="jpeg", data=buf.getvalue())
        small.timestamp.FromNanoseconds(now_ns)
        for _ in range(3):
            for key, schema in inputs.items():
                session.put(f"{BASE}/{key}", b"\xff" * 37, encoding=zenoh.Encoding(f"application/protobuf;{schema}"))
                session.put(f"{BASE}/{key}", b"\x08\x01", encoding=zenoh.Encoding("application/protobuf;not.This"))
                session.put(f"{BASE}/{key}", b"{}", encoding=zenoh.Encoding("application/json"))
            session.put(f"{BASE}/pose/source", nan_pose.SerializeToString(), encoding=zenoh.Encoding("application/protobuf;foxglove.FrameTransform"))
            time.sleep(0.05)
        session.put(f"{BASE}/camera/image", small.SerializeToString(), encoding=zenoh.Encoding("application/protobuf;foxglove.CompressedImage"))
        time.sleep(1.0)
        out["garbage_status"] = query_status(session)
        out["garbage"] = (t0, time.time())
        out["alive_after_garbage"] = daemon.poll() is None

        t_term = time.time()
        daemon.send_signal(signal.SIGTERM)
        out["rc"] = daemon.wait(timeout=30)
        out["term_s"] = time.time() - t_term
        out["example"] = finish(example, 30)
        sub.undeclare()
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
        session.close()
        daemon_log.close()
    out["log"] = (tmp / "daemon.log").read_text()
    with lock:
        out["got"] = list(got)
    return out


def samples(live, suffix, window=None):
    key = f"{BASE}/{suffix}"
    return [(t, enc, p) for t, k, enc, p in live["got"] if k == key and (window is None or window[0] <= t <= window[1])]


def commands(live, window=None):
    cls = live["classes"]["Command"]
    return [(t, cls.FromString(p)) for t, _, p in samples(live, "command", window)]


def test_encodings_on_every_sample(live):
    encs = {k: set() for k in ("feedback", "feedback/json", "command", "overlay")}
    for _, k, enc, _ in live["got"]:
        for suffix in encs:
            if k == f"{BASE}/{suffix}":
                encs[suffix].add(enc)
    assert encs == {"feedback": {"application/protobuf;pourit.v1.Feedback"}, "feedback/json": {"application/json"},
                    "command": {"application/protobuf;pourit.v1.Command"}, "overlay": {"application/protobuf;foxglove.ImageAnnotations"}}


def enum(msg, field: str) -> str:
    """The enum value's name without its type prefix (COMMAND_MODE_HOLD -> HOLD)."""
    f = msg.DESCRIPTOR.fields_by_name[field]
    name = f.enum_type.values_by_number[getattr(msg, field)].name
    prefix = f.enum_type.values_by_number[0].name.rsplit("UNSPECIFIED", 1)[0]
    return name[len(prefix):]


def test_watchdog_holds_at_a_fixed_rate_before_any_input(live):
    c = commands(live, live["idle"])
    assert {(enum(x, "mode"), enum(x, "hold_reason")) for _, x in c} == {("HOLD", "NO_FEEDBACK")}
    # 1 s window at 20 Hz.
    assert 17 <= len(c) <= 23, len(c)


def test_feedback_equals_replay_for_the_processed_frames(live, bins, model):
    tmp = live["tmp"]
    r = run(bins["cli"], "replay", SAMPLE / "session.mcap", "--config", SAMPLE / "robot.toml", "--model", model, "--threads", "1", "--no-images", "--out", tmp / "replay.mcap")
    assert r.returncode == 0, r.stderr
    Feedback = live["classes"]["Feedback"]
    replayed = {}
    with open(tmp / "replay.mcap", "rb") as f:
        for _, ch, msg in mcap_reader.make_reader(f).iter_messages(topics=["/pourit/feedback"]):
            replayed[Feedback.FromString(msg.data).stamp_ns] = msg.data
    assert len(replayed) == 90
    live_fb = [p for _, _, p in samples(live, "feedback", live["phase1"])]
    live_fb = [p for p in live_fb if Feedback.FromString(p).stamp_ns in replayed]
    processed = live["status1"]["frames"]["processed"]
    assert len(live_fb) == processed, (len(live_fb), live["status1"]["frames"])
    assert processed >= 20, live["status1"]["frames"]
    # Per frame (the stream tracker's estimate depends on which frames the daemon processed:
    # test_replaying_the_recording_... compares it whole, against the replay of the recording).
    # Frames predicted in either run are the track's, not the frame's: left out.
    own = [(Feedback.FromString(p).stamp_ns, frame_own_feedback(Feedback, replayed[Feedback.FromString(p).stamp_ns]), frame_own_feedback(Feedback, p)) for p in live_fb]
    mismatched = [s for s, a, b in own if a is not None and b is not None and a != b]
    assert mismatched == [] and sum(a is not None and b is not None for _, a, b in own) >= 20
    # Dropped frames are counted: received = processed + dropped.
    f = live["status1"]["frames"]
    assert f["received"] == 90 and f["processed"] + f["dropped"] == 90, f
    print(f"\nlive feedback == replay feedback on {processed} of 90 frames ({f['dropped']} dropped by latest-frame-wins)")


def test_hold_within_200_ms_after_the_pose_stream_stops(live):
    t_last = live["last_pose_unix"]
    pose_reasons = {"STALE_POSE", "NO_SOURCE_POSE", "NO_TARGET_POSE", "UNHEALTHY_POSE"}
    first = None
    for t, c in commands(live, live["phase2"]):
        if t <= t_last or enum(c, "mode") != "HOLD":
            continue
        if enum(c, "hold_reason") in ("STALE_FEEDBACK", "NO_FEEDBACK") or enum(c, "invalid_feedback_reason") in pose_reasons:
            first = t
            break
    assert first is not None
    latency = first - t_last
    print(f"\nHOLD {latency * 1e3:.1f} ms after the last pose")
    assert 0 < latency <= HOLD_LIMIT_S


def test_watchdog_hold_within_200_ms_after_the_frames_stop(live):
    c = commands(live, live["phase4"])
    track = [t for t, x in c if enum(x, "mode") == "TRACK"]
    assert track, [(enum(x, "mode"), enum(x, "invalid_feedback_reason")) for _, x in c]
    t_track = track[-1]
    after = [(t, x) for t, x in c if t > t_track]
    assert after and all(enum(x, "mode") == "HOLD" for _, x in after)
    t_hold, first = after[0]
    assert enum(first, "hold_reason") == "STALE_FEEDBACK"
    latency = t_hold - t_track
    print(f"\nwatchdog HOLD {latency * 1e3:.1f} ms after the last TRACK command")
    assert 0 < latency <= HOLD_LIMIT_S
    # Then HOLD at 20 Hz until the end of the window.
    span = after[-1][0] - t_hold
    assert span > 0.3 and abs((len(after) - 1) / span - 20) < 3, (len(after), span)


def test_daemon_resumes_after_the_publisher_restarts(live):
    Feedback = live["classes"]["Feedback"]
    fb = [Feedback.FromString(p) for _, _, p in samples(live, "feedback", live["phase3"])]
    assert sum(f.valid for f in fb) >= 5, [f.valid for f in fb]
    track = [c for _, c in commands(live, live["phase3"]) if enum(c, "mode") == "TRACK"]
    assert len(track) >= 5
    s1, s3 = live["status1"]["frames"], live["status3"]["frames"]
    assert s3["received"] == 270 and s3["processed"] > s1["processed"] + 20, (s1, s3)


def test_garbage_is_counted_and_the_daemon_keeps_running(live):
    assert live["alive_after_garbage"]
    bad = live["garbage_status"]["bad_messages"]
    # 3 rounds x 5 keys of undecodable bytes, 5 x 2 of wrong schemas (protobuf + JSON), 3 NaN poses, 1 small image.
    assert bad.get("undecodable", 0) == 15, bad
    assert bad.get("wrong_schema", 0) == 30, bad
    assert bad.get("bad_transform", 0) == 3, bad
    assert bad.get("wrong_image_size", 0) == 1, bad
    # Logged once per kind, not once per message.
    assert live["log"].count('kind="undecodable"') == 1, live["log"][-3000:]


def test_sigterm_finishes_a_replayable_recording(live, bins, model):
    assert live["rc"] == 0, live["log"][-3000:]
    assert live["term_s"] < 10
    topics = {}
    with open(live["tmp"] / "live.mcap", "rb") as f:
        for _, ch, _ in mcap_reader.make_reader(f).iter_messages():
            topics[ch.topic] = topics.get(ch.topic, 0) + 1
    for t in ("/camera/image", "/camera/calibration", "/pose/camera_from_source", "/pose/camera_from_target", "/pourit/feedback", "/pourit/command", "/pourit/overlay"):
        assert topics.get(t, 0) > 0, topics
    # Every decodable image: 3 x 90, the stopped run's, the wrong-size one.
    assert topics["/camera/image"] == live["garbage_status"]["frames"]["received"] > 270
    r = run(bins["cli"], "replay", live["tmp"] / "live.mcap", "--model", model, "--threads", "1", "--no-images", "--summary-json", live["tmp"] / "live-replay.json")
    assert r.returncode == 0, r.stderr
    s = json.loads((live["tmp"] / "live-replay.json").read_text())
    # Replay follows the recorded loop events: it processes the frames the daemon processed.
    assert s["processed"] == live["garbage_status"]["frames"]["processed"] > 0, (s, live["garbage_status"]["frames"])


def recorded(path, topic: str = "/pourit/command") -> list[bytes]:
    """The payloads of a session's topic in file order (the order they were written)."""
    with open(path, "rb") as f:
        return [m.data for _, _, m in mcap_reader.make_reader(f).iter_messages(topics=[topic], log_time_order=False)]


def test_replaying_the_recording_gives_the_commands_the_daemon_published(live, bins, model):
    """Record == replay, HOLDs included: the live run above had gaps in its inputs (the pose
    stream cut mid-pour, pauses between publishers, the camera stopping mid-pour, garbage, then
    no input until SIGTERM), so the watchdog's timer HOLDs (no_feedback, stale_feedback) are among
    its commands. The recording holds the loop's events (arrivals, dispatches, ticks); replaying it
    must give the same commands, byte for byte (modes, reasons, velocities, stamps), in order."""
    assert live["garbage_status"]["record_dropped"] == 0, live["garbage_status"]
    tmp = live["tmp"]
    r = run(bins["cli"], "replay", tmp / "live.mcap", "--model", model, "--threads", "1", "--no-images", "--out", tmp / "live-replay.mcap", "--summary-json", tmp / "live-replay-cmds.json")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp / "live-replay-cmds.json").read_text())["schedule"] == "recorded"
    Command = live["classes"]["Command"]
    published = [p for _, _, p in samples(live, "command")]
    commands_recorded = recorded(tmp / "live.mcap")
    replayed = recorded(tmp / "live-replay.mcap")
    # The subscriber joined after the daemon started: what it saw is the recording's tail.
    skipped = len(commands_recorded) - len(published)
    assert 0 <= skipped <= 60 and commands_recorded[skipped:] == published, (len(commands_recorded), len(published))
    first_diff = next((i for i, (a, b) in enumerate(zip(commands_recorded, replayed)) if a != b), None)
    assert first_diff is None and len(replayed) == len(commands_recorded), (
        first_diff, len(commands_recorded), len(replayed), first_diff is not None and (Command.FromString(commands_recorded[first_diff]), Command.FromString(replayed[first_diff])))
    # The feedback of the same frames, in the same order, byte for byte (tests/test_overload.py
    # checks every output channel of a daemon that drops most frames).
    Feedback = live["classes"]["Feedback"]
    fb_recorded, fb_replayed = recorded(tmp / "live.mcap", "/pourit/feedback"), recorded(tmp / "live-replay.mcap", "/pourit/feedback")
    assert [Feedback.FromString(p).stamp_ns for p in fb_recorded] == [Feedback.FromString(p).stamp_ns for p in fb_replayed] and fb_recorded
    first_fb = next((i for i, (a, b) in enumerate(zip(fb_recorded, fb_replayed)) if a != b), None)
    assert first_fb is None, (first_fb, len(fb_recorded), first_fb is not None and (Feedback.FromString(fb_recorded[first_fb]), Feedback.FromString(fb_replayed[first_fb])))
    kinds = {}
    for p in commands_recorded:
        c = Command.FromString(p)
        key = enum(c, "mode") if enum(c, "mode") == "TRACK" else f"HOLD:{enum(c, 'hold_reason')}"
        kinds[key] = kinds.get(key, 0) + 1
    # The watchdog's HOLDs are there, and so are TRACK commands and per-frame HOLDs.
    assert kinds.get("HOLD:NO_FEEDBACK", 0) >= 20 and kinds.get("HOLD:STALE_FEEDBACK", 0) >= 5 and kinds.get("TRACK", 0) >= 20, kinds
    print(f"\nreplay == daemon on {len(commands_recorded)} commands {kinds}")


def test_example_subscriber_prints_feedback_and_commands(live):
    rc, out, err = live["example"]
    assert rc == 0, err
    lines = [json.loads(x) for x in out.splitlines() if x.strip()]
    kinds = [x["kind"] for x in lines]
    assert kinds[0] == "ready"
    assert kinds.count("command") + kinds.count("feedback") == 200, kinds
    assert "command" in kinds and "feedback" in kinds
    cmd = next(x for x in lines if x["kind"] == "command")
    assert cmd["encoding"] == "application/protobuf;pourit.v1.Command" and "mode" in cmd
