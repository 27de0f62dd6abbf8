"""ROS 2 without a bridge (docs/ros2.md), checked against implementations that are not pourit's:
rosbags (pure-Python rosbag2 reader/writer, CDR serialiser, type store and RIHS01 hashes) and an
rmw_zenoh peer written from rmw_zenoh's design doc (tests/ros2_peer.py, zenoh-python + rosbags).

1. A rosbag2 MCAP that rosbags writes from the sample session replays to the sample's feedback
   (compressed images: byte for byte; raw rgb8 decoded by Pillow: the same frames valid, landing
   points within a JPEG decoder's difference), and `info` reads it with nothing missing.
2. `replay --out-format ros2` writes a rosbag2 bag rosbags reads: TwistStamped = the commands,
   pourit_msgs/Feedback and PointStamped = the feedback, MarkerArray with the stream, the type
   hashes in metadata.yaml = rosbags'.
3. Bad ROS 2 messages in a bag (wrong type, cut CDR, a length that lies, an encoding pourit does
   not take, a pose in another frame) are counted, named skips.
4. Live on loopback: the daemon with `[ros2] enabled` is a node the peer's graph lists with its
   publishers and subscriptions; the peer publishes the sample's CompressedImage (then raw Image)
   /CameraInfo/poses/tf_static and receives TwistStamped commands equal to the daemon's own-key
   commands for the same frames, and feedback equal to replay's for those frames (of the session,
   and of the same raw frames as a bag); samples without the attachment, with a wrong
   type hash, cut CDR or an unsupported encoding are counted by kind and the daemon keeps running.
"""
from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import threading
import time
from pathlib import Path

import pytest

from rust_tools import REPO, binary, ort_library
from test_sessions import SAMPLE, frame_own_feedback, run

rosbags = pytest.importorskip("rosbags")
zenoh = pytest.importorskip("zenoh")

import ros2_bag  # noqa: E402
from ros2_peer import Ros2Peer, encode_attachment, new_typestore, register_msg  # noqa: E402

FEEDBACK_MSG = REPO / "ros2/pourit_msgs/msg/Feedback.msg"
BASE = "pourit/v1/robot1"


@pytest.fixture(scope="module")
def cli():
    return binary("POURIT_CLI_RELEASE", "release pourit-cli binary")


@pytest.fixture(scope="module")
def daemon_bin():
    return binary("POURIT_DAEMON_RELEASE", "release pourit-daemon binary")


def typestore():
    ts = new_typestore()
    register_msg(ts, "pourit_msgs/msg/Feedback", FEEDBACK_MSG.read_text())
    return ts


def jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def own(cli, model, tmp_path_factory):
    """The sample replayed in its own format: JSON lines and output session."""
    tmp = tmp_path_factory.mktemp("own")
    r = run(cli, "replay", SAMPLE / "session.mcap", "--config", SAMPLE / "robot.toml", "--model", model, "--jsonl", tmp / "own.jsonl",
            "--out", tmp / "own.mcap", "--no-images", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    return {"jsonl": tmp / "own.jsonl", "mcap": tmp / "own.mcap"}


def test_a_rosbag2_of_the_sample_replays_to_the_sample_feedback(cli, model, own, tmp_path):
    bag = ros2_bag.write_rosbag2_from_session(SAMPLE / "session.mcap", tmp_path / "compressed", ros2_bag.COMPRESSED_TOPICS)
    raw = ros2_bag.write_rosbag2_from_session(SAMPLE / "session.mcap", tmp_path / "raw")
    info = run(cli, "info", bag, "--json")
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    assert report["rosbag2"] is True and report["missing"] == [] and report["input_issues"] == {}, report
    assert report["valid_inputs"] == {"images": 90, "calibration": 1, "hand_eye": 1, "source_poses": 90, "target_poses": 90}, report
    for b, name in ((bag, "compressed"), (raw, "raw")):
        # No option beyond the sample's robot.toml: [ros2]'s default topic and frame names.
        r = run(cli, "replay", b, "--config", SAMPLE / "robot.toml", "--model", model, "--jsonl", tmp_path / f"{name}.jsonl", "--jobs", "1")
        assert r.returncode == 0, r.stderr
        assert "warning" not in r.stderr, r.stderr
    # The same JPEG bytes through CameraInfo, PoseStamped and /tf_static: the same feedback and
    # commands, byte for byte.
    assert (tmp_path / "compressed.jsonl").read_text() == own["jsonl"].read_text()
    # rgb8 pixels decoded by Pillow instead of pourit's JPEG decoder: the same frames valid, the
    # landing points within 3 mm (measured: 0.08 mm median, 1.9 mm max; docs/ros2.md).
    a, b = jsonl(own["jsonl"]), jsonl(tmp_path / "raw.jsonl")
    assert [x["stamp_ns"] for x in a] == [x["stamp_ns"] for x in b]
    assert [x["feedback"]["valid"] for x in a] == [x["feedback"]["valid"] for x in b]
    worst = max(math.dist(x["feedback"]["landing_point_base"], y["feedback"]["landing_point_base"])
                for x, y in zip(a, b) if x["feedback"]["landing_point_base"] and y["feedback"]["landing_point_base"])
    assert worst < 0.003, worst


def test_replay_writes_a_rosbag2_that_rosbags_reads(cli, model, own, tmp_path):
    from rosbags.highlevel import AnyReader

    out = tmp_path / "out_bag"
    r = run(cli, "replay", SAMPLE / "session.mcap", "--config", SAMPLE / "robot.toml", "--model", model, "--out", out, "--out-format", "ros2", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    ts = typestore()
    got: dict[str, list] = {}
    with AnyReader([out], default_typestore=ts) as reader:
        hashes = {c.topic: c.digest for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        for c, t, data in reader.messages():
            got.setdefault(c.topic, []).append((t, reader.deserialize(data, c.msgtype)))
    expected_types = {
        "/pourit/cmd_vel": "geometry_msgs/msg/TwistStamped", "/pourit/feedback": "pourit_msgs/msg/Feedback",
        "/pourit/landing_point": "geometry_msgs/msg/PointStamped", "/pourit/lowest_point": "geometry_msgs/msg/PointStamped",
        "/pourit/markers": "visualization_msgs/msg/MarkerArray", "/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
        "/camera/camera_info": "sensor_msgs/msg/CameraInfo", "/pourit/source_pose": "geometry_msgs/msg/PoseStamped",
        "/pourit/target_pose": "geometry_msgs/msg/PoseStamped", "/tf_static": "tf2_msgs/msg/TFMessage",
    }
    assert types == expected_types
    for topic, t in types.items():
        assert hashes[topic] == ts.hash_rihs01(t), topic
    lines = jsonl(own["jsonl"])
    ns = lambda stamp: stamp.sec * 1_000_000_000 + stamp.nanosec  # noqa: E731
    twists = {ns(m.header.stamp): m for _, m in got["/pourit/cmd_vel"]}
    feedback = {ns(m.header.stamp): m for _, m in got["/pourit/feedback"]}
    landing = {ns(m.header.stamp): m for _, m in got["/pourit/landing_point"]}
    assert len(feedback) == len(lines) == 90
    tracked = 0
    for line in lines:
        fb, cmd = line["feedback"], line["command"]
        tw = twists[cmd["stamp_ns"]].twist
        if cmd["mode"] == "track":
            tracked += 1
            assert (tw.linear.x, tw.linear.y) == tuple(cmd["velocity_base_xy"])
        else:
            assert (tw.linear.x, tw.linear.y) == (0.0, 0.0)
        assert (tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z) == (0.0, 0.0, 0.0, 0.0)
        f = feedback[line["stamp_ns"]]
        assert f.header.frame_id == "base_link" and f.valid == fb["valid"]
        if fb["landing_point_base"]:
            p = landing[line["stamp_ns"]].point
            assert [p.x, p.y, p.z] == fb["landing_point_base"] == [f.landing_point.x, f.landing_point.y, f.landing_point.z]
            assert f.distance == fb["distance_m"] and f.inside_mouth == int(fb["inside_mouth"])
        else:
            assert line["stamp_ns"] not in landing and math.isnan(f.landing_point.x) and math.isnan(f.distance)
    assert tracked >= 50
    # rviz2's markers: DELETEALL first, then the stream as a LINE_STRIP in the base frame.
    streams = 0
    for _, arr in got["/pourit/markers"]:
        assert arr.markers[0].action == 3
        streams += any(m.ns == "pourit.stream" and m.type == 4 and m.header.frame_id == "base_link" and len(m.points) >= 2 for m in arr.markers)
    assert streams >= 50
    text = (out / "metadata.yaml").read_text()
    assert "version: 9" in text and "storage_identifier: mcap" in text


def _bad_bag(path: Path) -> dict[str, int]:
    """A bag of the sample's inputs (compressed) plus bad messages; returns the expected counts."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    msgs = list(ros2_bag.session_messages(SAMPLE / "session.mcap", ros2_bag.COMPRESSED_TOPICS, ts))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}

        def conn(topic, t):
            if (topic, t) not in conns:
                conns[(topic, t)] = w.add_connection(topic, t, typestore=ts)
            return conns[(topic, t)]

        first = msgs[0][0]
        # A String where an Image belongs (the topic's second connection).
        w.write(conn("/camera/image_raw", "std_msgs/msg/String"), first, bytes(ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="hello"), "std_msgs/msg/String")))
        img = next(m for _, t, _, m in msgs if t == "/camera/image_raw/compressed")
        cdr = bytes(ts.serialize_cdr(img, "sensor_msgs/msg/CompressedImage"))
        w.write(conn("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage"), first, cdr[: len(cdr) // 2])  # cut
        lie = bytearray(cdr)
        # The format string's length at offset 4 + 8 (stamp) + 4 + len("camera_optical_frame\0") padded.
        off = 4 + 8 + 4 + 24
        lie[off:off + 4] = struct.pack("<I", 0xFFFFFFFF)
        w.write(conn("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage"), first, bytes(lie))
        yuv = ts.types["sensor_msgs/msg/Image"](header=img.header, height=2, width=2, encoding="yuv422", is_bigendian=0, step=4,
                                               data=__import__("numpy").zeros(8, dtype="uint8"))
        w.write(conn("/camera/image_raw", "sensor_msgs/msg/Image"), first, bytes(ts.serialize_cdr(yuv, "sensor_msgs/msg/Image")))
        # A pose in a frame the tf tree does not hold (a PoseStamped in any frame of the tree is
        # carried into the camera frame; "world" is not in this bag's tree), and one without a frame.
        pose = next(m for _, t, _, m in msgs if t == "/pourit/source_pose")
        other = ts.types["geometry_msgs/msg/PoseStamped"](header=ts.types["std_msgs/msg/Header"](stamp=pose.header.stamp, frame_id="world"), pose=pose.pose)
        w.write(conn("/pourit/source_pose", "geometry_msgs/msg/PoseStamped"), first, bytes(ts.serialize_cdr(other, "geometry_msgs/msg/PoseStamped")))
        other = ts.types["geometry_msgs/msg/PoseStamped"](header=ts.types["std_msgs/msg/Header"](stamp=pose.header.stamp, frame_id=""), pose=pose.pose)
        w.write(conn("/pourit/source_pose", "geometry_msgs/msg/PoseStamped"), first, bytes(ts.serialize_cdr(other, "geometry_msgs/msg/PoseStamped")))
        for log_time, topic, t, m in msgs:
            w.write(conn(topic, t), log_time, bytes(ts.serialize_cdr(m, t)))
    return {"ros2_wrong_type": 1, "ros2_undecodable": 2, "ros2_unsupported_encoding": 1, "ros2_wrong_frame": 1, "tf_unknown_frame": 1}


def test_bad_ros2_messages_in_a_bag_are_counted_named_skips(cli, model, own, tmp_path):
    expected = _bad_bag(tmp_path / "bad")
    bag = next((tmp_path / "bad").glob("*.mcap"))
    info = run(cli, "info", bag, "--json")
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    assert report["input_issues"] == expected, report
    assert "/camera/image_raw" in report["first_issue"]["ros2_wrong_type"] and "std_msgs" in report["first_issue"]["ros2_wrong_type"]
    assert "yuv422" in report["first_issue"]["ros2_unsupported_encoding"]
    r = run(cli, "replay", bag, "--config", SAMPLE / "robot.toml", "--model", model, "--jsonl", tmp_path / "bad.jsonl",
            "--summary-json", tmp_path / "bad.json", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "bad.json").read_text())
    assert summary["input_issues"] == expected, summary
    assert summary["processed"] == 90
    # The bad messages changed nothing: the frames give the sample's feedback.
    assert (tmp_path / "bad.jsonl").read_text() == own["jsonl"].read_text()


#: The raw-image phase of the live test runs this much later in capture time than the first.
RAW_SHIFT_NS = 10_000_000_000


def publish_shifted(peer, topics, shift_ns: int) -> dict[str, int]:
    """The sample over `peer` at its recorded rate with every header stamp `shift_ns` later."""
    pubs, counts = {}, {}
    t0 = None
    for log_time, topic, t, msg in ros2_bag.session_messages(SAMPLE / "session.mcap", topics, peer.typestore):
        headers = [x.header for x in msg.transforms] if t == "tf2_msgs/msg/TFMessage" else [msg.header]
        for h in headers:
            ns = h.stamp.sec * 1_000_000_000 + h.stamp.nanosec + shift_ns
            h.stamp.sec, h.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        if topic not in pubs:
            pubs[topic] = peer.publisher(topic, t, qos=ros2_bag.TOPIC_QOS.get(topic, ros2_bag.QOS_DEFAULT))
            peer.wait_for_subscribers(pubs[topic], 1, timeout=10)
        t0 = t0 if t0 is not None else (time.monotonic(), log_time)
        delay = t0[0] + (log_time - t0[1]) / 1e9 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        pubs[topic].publish(msg, source_time_ns=log_time + shift_ns)
        counts[topic] = counts.get(topic, 0) + 1
    return counts


def test_the_daemon_is_a_ros2_node_over_rmw_zenoh(daemon_bin, cli, model, own, tmp_path):
    from mcap.reader import make_reader

    from test_daemon import _example, free_port, query_status, wait_alive, zconf

    classes = _example().message_classes()
    Feedback, Command = classes["Feedback"], classes["Command"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer_endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "robot.toml"
    config.write_text((SAMPLE / "robot.toml").read_text() + "\n[zenoh]\naccept_network_calibration = true\n\n[ros2]\nenabled = true\n")
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library(), POURIT_LOG="info,zenoh=warn")
    log = open(tmp_path / "daemon.log", "w")
    # A static transform broadcaster that publishes before the daemon starts (transient local:
    # the daemon must get it from the publisher's cache, as a late-joining ROS node does).
    latched_stamp_ns = 123_456_789
    peer = Ros2Peer(node_name="camera_driver", listen=[peer_endpoint], connect=[], typestore=typestore())
    hand_eye = next(m for _, t, _, m in ros2_bag.session_messages(SAMPLE / "session.mcap", ros2_bag.COMPRESSED_TOPICS, peer.typestore) if t == "/tf_static")
    hand_eye.transforms[0].header.stamp.sec, hand_eye.transforms[0].header.stamp.nanosec = 0, latched_stamp_ns
    static_pub = peer.publisher("/tf_static", "tf2_msgs/msg/TFMessage", qos=ros2_bag.TOPIC_QOS["/tf_static"])
    static_pub.publish(hand_eye)
    daemon = subprocess.Popen([str(daemon_bin), "--config", str(config), "--model", str(model), "--listen", endpoint, "--connect", peer_endpoint,
                               "--no-multicast-scouting", "--threads", "1", "--record", str(tmp_path / "live.mcap")], stderr=log, env=env)
    own_cmds, own_fbs = [], []
    lock = threading.Lock()

    def on_own(s):
        with lock:
            (own_cmds if str(s.key_expr).endswith("/command") else own_fbs).append(s.payload.to_bytes())

    session = zenoh.open(zconf(endpoint))
    try:
        wait_alive(session, daemon, tmp_path / "daemon.log")
        subs = [session.declare_subscriber(f"{BASE}/command", on_own), session.declare_subscriber(f"{BASE}/feedback", on_own)]
        twist_sub = peer.subscribe("/pourit/cmd_vel", "geometry_msgs/msg/TwistStamped")
        fb_sub = peer.subscribe("/pourit/feedback", "pourit_msgs/msg/Feedback")
        graph = peer.wait_for_graph(lambda g: "/pourit" in g.node_names() and len(g.of_node("/pourit").publishers_of("/pourit/feedback")) == 1, timeout=20)
        node = graph.of_node("/pourit")
        topics = node.topic_names_and_types()
        for topic, t in {"/pourit/cmd_vel": "geometry_msgs/msg/TwistStamped", "/pourit/landing_point": "geometry_msgs/msg/PointStamped",
                         "/pourit/lowest_point": "geometry_msgs/msg/PointStamped", "/pourit/markers": "visualization_msgs/msg/MarkerArray",
                         "/pourit/feedback": "pourit_msgs/msg/Feedback"}.items():
            pubs = node.publishers_of(topic)
            assert len(pubs) == 1 and pubs[0].type == t and pubs[0].type_hash == peer.type_hash(t), (topic, pubs)
        for topic, t in {"/camera/image_raw": "sensor_msgs/msg/Image", "/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
                         "/camera/camera_info": "sensor_msgs/msg/CameraInfo", "/pourit/source_pose": "geometry_msgs/msg/PoseStamped",
                         "/pourit/target_pose": "geometry_msgs/msg/PoseStamped", "/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage"}.items():
            ms = node.subscriptions_of(topic)
            assert len(ms) == 1 and ms[0].type == t and ms[0].type_hash == peer.type_hash(t), (topic, ms)
            assert t in topics[topic]
        # From here on both subscribers are matched: what one gets, the other must get.
        time.sleep(0.5)
        with lock:
            own_cmds.clear()
            own_fbs.clear()
            twist_sub.drain()
            fb_sub.drain()
        # The sample as a ROS camera driver and pose estimator publish it (recorded stamps).
        # (without the session's own /tf_static: the latched one is the hand-eye of this pass)
        first_topics = {k: v for k, v in ros2_bag.COMPRESSED_TOPICS.items() if k != "/tf/base_from_camera"}
        counts = ros2_bag.publish_session(peer, SAMPLE / "session.mcap", rate=1.0, topics=first_topics, wait_for_subscribers=1)
        assert counts["/camera/image_raw/compressed"] == 90
        time.sleep(1.0)
        # Again as a camera driver publishing raw sensor_msgs/Image (rgb8), RAW_SHIFT_NS later.
        assert publish_shifted(peer, ros2_bag.DEFAULT_TOPICS, RAW_SHIFT_NS)["/camera/image_raw"] == 90
        time.sleep(1.0)
        # Bad samples, each a counted skip.
        img_pub = peer.publisher("/camera/image_raw", "sensor_msgs/msg/Image")
        peer.wait_for_subscribers(img_pub, 1, timeout=10)
        good = img_pub.serialize({"header": {"frame_id": "camera_optical_frame"}, "height": 2, "width": 2, "encoding": "rgb8", "step": 6, "data": bytes(12)})
        img_pub.publish_raw(good, attachment=None)
        img_pub.publish_raw(good, attachment=None)
        img_pub.publish_raw(good[:20])
        img_pub.publish({"header": {"frame_id": "camera_optical_frame"}, "height": 2, "width": 2, "encoding": "yuv422", "step": 4, "data": bytes(8)})
        wrong_hash = img_pub.keyexpr.rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64
        peer.session.put(wrong_hash, good, attachment=encode_attachment(1, time.time_ns(), bytes(16)))
        time.sleep(1.0)
        status = query_status(session)
        alive = daemon.poll() is None
        with lock:
            cmds = [Command.FromString(b) for b in own_cmds]
            live = [Feedback.FromString(b) for b in own_fbs]
            twists = twist_sub.drain()
            ros_fbs = fb_sub.drain()
        daemon.send_signal(signal.SIGTERM)
        rc = daemon.wait(timeout=30)
        for s in subs:
            s.undeclare()
    finally:
        peer.close()
        session.close()
        if daemon.poll() is None:
            daemon.kill()
        log.close()
    daemon_log = (tmp_path / "daemon.log").read_text()
    assert alive and rc == 0, daemon_log[-3000:]
    bad = status["bad_messages"]
    assert bad.get("ros2_no_attachment") == 2, bad
    assert bad.get("ros2_undecodable") == 1, bad
    assert bad.get("ros2_unsupported_encoding") == 1, bad
    assert bad.get("ros2_wrong_type_hash") == 1, bad
    # Every command the daemon published on its own key reached the ROS subscriber as the
    # TwistStamped of the same stamp and velocity.
    # (how many frames a loaded 2-core machine processes of the 90 published is speed, not asserted:
    # enough for the comparisons to mean something)
    assert len(cmds) >= 20, len(cmds)
    by_stamp = {}
    for t in twists:
        by_stamp.setdefault(t.msg.header.stamp.sec * 1_000_000_000 + t.msg.header.stamp.nanosec, []).append(t.msg.twist)
    track = 0
    missing = [c for c in cmds if c.stamp_ns not in by_stamp]
    assert len(missing) <= 2, missing
    for c in cmds:
        tw = by_stamp.get(c.stamp_ns)
        if not tw:
            continue
        v = (c.velocity_base_xy.x, c.velocity_base_xy.y) if c.mode == 1 else (0.0, 0.0)
        assert any((x.linear.x, x.linear.y) == v for x in tw), (c, tw)
        track += c.mode == 1
    assert track >= 10, track
    # A sample in flight when the lists were taken may be in one and not yet in the other.
    assert abs(len(twists) - len(cmds)) <= 2, (len(twists), len(cmds))
    # What the daemon perceived from the ROS inputs is what replay perceives from the session.
    replay_fb = {}
    with open(own["mcap"], "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=["/pourit/feedback"]):
            fb = Feedback.FromString(m.data)
            replay_fb[fb.stamp_ns] = frame_own_feedback(Feedback, m.data)
    # the two passes told apart by stamp (a pass-1 feedback may still arrive during the second pass on a
    # loaded machine); a feedback neither replay explains fails below
    first_pass = [fb for fb in live if fb.stamp_ns in replay_fb]
    second_pass = [fb for fb in live if fb.stamp_ns not in replay_fb]
    compared = track_dependent = 0
    for fb in first_pass:
        mine = frame_own_feedback(Feedback, fb.SerializeToString())
        if mine is None:
            continue
        if replay_fb[fb.stamp_ns] is None:
            # observed here, predicted in replay: the tracker gated the observation there (its
            # track had every frame; a loaded daemon drops frames and tracks fewer), which is the
            # track's state, not the frame's
            track_dependent += 1
            continue
        assert mine == replay_fb[fb.stamp_ns], fb.stamp_ns
        compared += 1
    # every frame both runs observed gives the same feedback (replay processes all 90)
    print(f"first pass: {compared} frames equal to replay's, {track_dependent} observed live but predicted in replay")
    assert compared >= 10, (compared, track_dependent)
    # The raw frames give what replay of the same raw frames as a rosbag2 gives.
    raw_bag = ros2_bag.write_rosbag2_from_session(SAMPLE / "session.mcap", tmp_path / "raw_bag")
    r = run(cli, "replay", raw_bag, "--config", SAMPLE / "robot.toml", "--model", model, "--out", tmp_path / "raw.mcap", "--no-images", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    raw_fb = {}
    with open(tmp_path / "raw.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=["/pourit/feedback"]):
            raw_fb[Feedback.FromString(m.data).stamp_ns] = frame_own_feedback(Feedback, m.data)
    compared_raw = unexplained = 0
    for fb in second_pass:
        if fb.stamp_ns < RAW_SHIFT_NS:
            unexplained += 1  # neither pass's stamp
            continue
        fb.stamp_ns -= RAW_SHIFT_NS
        mine = frame_own_feedback(Feedback, fb.SerializeToString())
        if mine is None:
            continue
        if fb.stamp_ns not in raw_fb:
            unexplained += 1
            continue
        if raw_fb[fb.stamp_ns] is None:
            continue  # observed live, predicted in replay: the track's state (as above)
        assert mine == raw_fb[fb.stamp_ns], fb.stamp_ns
        compared_raw += 1
    # at most the frame in flight at each pass's end unexplained by either replay
    assert unexplained <= 2 and compared_raw >= 10, (compared_raw, unexplained)
    assert abs(len(ros_fbs) - len(live)) <= 1
    valid_ros = sum(m.msg.valid for m in ros_fbs)
    assert abs(valid_ros - sum(fb.valid for fb in live)) <= 1 and valid_ros >= 10
    # The latched /tf_static published before the daemon started reached it (its recording keeps
    # the hand-eye it used, in the own format, with the broadcaster's stamp; the second pass's
    # /tf_static holds the same transform, so no second hand-eye is recorded).
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    with open(tmp_path / "live.mcap", "rb") as f:
        stamps = [FrameTransform.FromString(m.data).timestamp.ToNanoseconds() for _, _, m in make_reader(f).iter_messages(topics=["/tf/base_from_camera"])]
    assert stamps == [latched_stamp_ns], stamps
    # Record == replay holds for ROS 2 inputs too: the recording keeps them in the own format
    # with the loop's events, and its replay gives the daemon's commands byte for byte, in order.
    from test_daemon import recorded

    r = run(cli, "replay", tmp_path / "live.mcap", "--model", model, "--threads", "1", "--no-images", "--out", tmp_path / "live-replay.mcap",
            "--summary-json", tmp_path / "live-replay.json")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "live-replay.json").read_text())["schedule"] == "recorded"
    commands_recorded, replayed = recorded(tmp_path / "live.mcap"), recorded(tmp_path / "live-replay.mcap")
    assert len(commands_recorded) >= 20 and replayed == commands_recorded, (len(commands_recorded), len(replayed))
