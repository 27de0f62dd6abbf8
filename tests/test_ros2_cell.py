"""A ROS 2 robot cell as it is (tests/ros2_cell.py): the sample session recorded as a real cell
records it, a rosbag2 written with rosbags (Jazzy types), with the hand-eye and both containers
only in a tf tree (static chains, the arm's driver at 100 Hz out of phase and late, a fiducial),
and the camera as its driver publishes it (a rectified image with the raw lens in CameraInfo, or
a raw image through a wide-angle lens). Judged against the same frames in pourit's own format:
the pouring frames valid and the landing points where the own format puts them."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time

import pytest

from rust_tools import REPO, binary, ort_library
from test_sessions import SAMPLE, landing_errors, run

pytest.importorskip("rosbags")
pytest.importorskip("cv2")

import ros2_cell  # noqa: E402


@pytest.fixture(scope="module")
def cli():
    return binary("POURIT_CLI_RELEASE", "release pourit-cli binary")


def jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def own(cli, model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("own_cell")
    r = run(cli, "replay", SAMPLE / "session.mcap", "--config", SAMPLE / "robot.toml", "--model", model, "--jsonl", tmp / "own.jsonl", "--no-images", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    return {line["stamp_ns"]: line for line in jsonl(tmp / "own.jsonl")}


def cell_config(tmp_path, kind: str):
    text = (SAMPLE / "robot.toml").read_text().replace('path = "../../models/', f'path = "{(REPO / "models").as_posix()}/')
    cfg = tmp_path / f"cell_{kind}.toml"
    cfg.write_text(text + ros2_cell.ros2_section(kind))
    return cfg


def compare(own: dict, cell_lines: list[dict]) -> dict:
    """Per frame (by the sample's stamp): pouring frames valid, landing point distances."""
    gt = {g["stamp_ns"]: g for g in jsonl(SAMPLE / "ground_truth.jsonl")}
    by = {line["stamp_ns"] - ros2_cell.T0: line for line in cell_lines}
    assert sorted(by) == sorted(own), "the cell gives one line per image, at the image stamps"
    pouring = [s for s in own if gt[s]["pouring"]]
    valid = [s for s in pouring if by[s]["feedback"]["valid"]]
    own_valid = [s for s in pouring if own[s]["feedback"]["valid"]]
    d = sorted(math.dist(by[s]["feedback"]["landing_point_base"], own[s]["feedback"]["landing_point_base"])
               for s in valid if own[s]["feedback"]["landing_point_base"] and by[s]["feedback"]["landing_point_base"])
    p90 = d[min(len(d) - 1, int(math.ceil(0.9 * len(d))) - 1)] if d else math.inf
    return {"pouring": len(pouring), "valid": len(valid), "own_valid": len(own_valid), "n": len(d), "median_m": d[len(d) // 2] if d else math.inf, "p90_m": p90, "max_m": d[-1] if d else math.inf}


def replay_cell(cli, model, tmp_path, bag, kind, name):
    cfg = cell_config(tmp_path, kind)
    info = run(cli, "info", bag, "--config", cfg, "--json")
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    assert report["missing"] == [] and report["input_issues"] == {}, report
    assert report["valid_inputs"]["images"] == 90 and report["valid_inputs"]["source_poses"] == 90 and report["valid_inputs"]["target_poses"] == 90, report
    assert report["tf_chains"]["source container"]["tree"].startswith("connected through"), report["tf_chains"]
    r = run(cli, "replay", bag, "--config", cfg, "--model", model, "--jsonl", tmp_path / f"{name}.jsonl", "--no-images", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr, r.stderr
    return jsonl(tmp_path / f"{name}.jsonl")


def ground_truth_errors(lines):
    """Landing errors against the renderer's truth (observed frames), sorted, in metres."""
    shifted = [dict(line, stamp_ns=line["stamp_ns"] - ros2_cell.T0) for line in lines]
    return landing_errors(shifted, jsonl(SAMPLE / "ground_truth.jsonl"))


def p90(e):
    return e[min(len(e) - 1, int(math.ceil(0.9 * len(e))) - 1)]


def test_a_robot_cells_bag_gives_the_own_formats_feedback(cli, model, own, tmp_path):
    """The cell of the issue: image_rect with the raw lens in CameraInfo, every pose in the tree."""
    bag = ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag_rectified", "rectified")
    c = compare(own, replay_cell(cli, model, tmp_path, bag, "rectified", "cell"))
    print(f"rectified: {c['valid']}/{c['pouring']} pouring frames valid (own format {c['own_valid']}), landing point vs own: "
          f"median {c['median_m'] * 1e3:.2f} mm, p90 {c['p90_m'] * 1e3:.2f} mm, max {c['max_m'] * 1e3:.2f} mm (n={c['n']})")
    assert c["valid"] >= 58, c
    assert c["p90_m"] <= 0.0015, c


def test_a_raw_camera_with_a_wide_angle_lens_lands_where_the_truth_is(cli, model, own, tmp_path):
    """Raw frames through a wide-angle lens (plumb_bob, k1 = -0.28), CameraInfo with its K and D.
    The model sees other pixels than in the own format (the lens resamples and shrinks the scene),
    so frame-by-frame agreement with the own format is perception noise; the measure is the
    renderer's ground truth: with the lens applied the landing points are as accurate as the own
    format's, and more accurate than the same frames lifted through a pinhole (the lens left out
    of CameraInfo). The geometry alone (the same mask through the lens, exactly) is
    crates/pourit-core/tests/analytic_pipeline.rs: within 0.1 mm of the ideal camera's."""
    bag = ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag_raw", "raw")
    lines = replay_cell(cli, model, tmp_path, bag, "raw", "raw")
    c = compare(own, lines)
    pinhole = replay_cell(cli, model, tmp_path, ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag_pinhole", "raw", lens_in_info=False), "raw", "pinhole")
    e_lens, e_pinhole = ground_truth_errors(lines), ground_truth_errors(pinhole)
    e_own = landing_errors(list(own.values()), jsonl(SAMPLE / "ground_truth.jsonl"))
    for name, e in (("own format (rectified)", e_own), ("raw + lens", e_lens), ("raw, lens left out", e_pinhole)):
        print(f"{name}: landing error vs ground truth median {e[len(e) // 2] * 1e3:.2f} mm, p90 {p90(e) * 1e3:.2f} mm (n={len(e)})")
    print(f"raw + lens vs own format: median {c['median_m'] * 1e3:.2f} mm, p90 {c['p90_m'] * 1e3:.2f} mm; {c['valid']}/{c['pouring']} pouring frames valid")
    assert c["valid"] >= 58, c
    assert len(e_lens) >= 55, len(e_lens)
    assert p90(e_lens) <= p90(e_own) + 0.001, (p90(e_lens), p90(e_own))
    assert e_lens[len(e_lens) // 2] <= e_pinhole[len(e_pinhole) // 2], (e_lens[len(e_lens) // 2], e_pinhole[len(e_pinhole) // 2])


def test_info_names_the_missing_link_of_a_chain(cli, tmp_path):
    bag = ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag", "rectified", omit_child=ros2_cell.SOURCE)
    info = run(cli, "info", bag, "--config", cell_config(tmp_path, "rectified"), "--json")
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    (missing,) = [m for m in report["missing"] if "source container" in m]
    assert 'frame "held_cup" never appeared on /tf or /tf_static' in missing, missing
    # the grasp there, the arm's driver silent: the chain is not connected, named by its roots
    bag = ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag2", "rectified", omit_child="wrist")
    report = json.loads(run(cli, "info", bag, "--config", cell_config(tmp_path, "rectified"), "--json").stdout)
    (missing,) = [m for m in report["missing"] if "source container" in m]
    assert 'rooted at "wrist"' in missing and 'rooted at "base_link"' in missing, missing
    assert report["input_issues"].get("tf_not_connected") == 90, report["input_issues"]


ROUTER_CONFIG = """{
  // rmw_zenohd's essentials (DEFAULT_RMW_ZENOH_ROUTER_CONFIG.json5): a router on one port,
  // no multicast scouting, gossip on (the ROS nodes are peers that learn each other through it)
  mode: "router",
  scouting: { multicast: { enabled: false }, gossip: { enabled: true } },
}
"""


@pytest.mark.parametrize("daemon_mode", ["client", "peer"])
def test_a_live_cell_through_a_router_gives_what_its_recording_replays(cli, model, tmp_path, daemon_mode):
    """The rectified cell published live by ROS peers that connect to a router (rmw_zenoh's
    topology; zenohd when installed): the camera driver best effort (sensor-data QoS), the arm's
    driver on /tf at 100 Hz after the images, the detector later still, the static chains latched
    before the daemon started. The daemon as a client of the router and as a peer of it: in both,
    ROS subscribers get its twists with Zenoh timestamps, and replaying its recording gives its
    feedback and commands byte for byte."""
    import fleet_router
    from ros2_peer import QoS, Ros2Peer
    from test_daemon import free_port, recorded

    daemon_bin = binary("POURIT_DAEMON_RELEASE", "release pourit-daemon binary")
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    (tmp_path / "router.json5").write_text(ROUTER_CONFIG)
    router = fleet_router.Router(fleet_router.default_kind(), tmp_path / "router.json5", tmp_path, router_ep)
    router.start()
    cfg = cell_config(tmp_path, "rectified")
    zenoh_lines = f'\n[zenoh]\nmode = "{daemon_mode}"\nconnect = ["{router_ep}"]\nlisten = {"[]" if daemon_mode == "client" else "[" + chr(34) + "tcp/127.0.0.1:" + str(free_port()) + chr(34) + "]"}\nmulticast_scouting = false\naccept_network_calibration = true\n'
    cfg.write_text(cfg.read_text().replace("[ros2]\n", "[ros2]\nenabled = true\n") + zenoh_lines)
    msgs = ros2_cell.cell_messages(SAMPLE / "session.mcap", "rectified")
    sensor_qos = QoS.make(reliability="best_effort", depth=5)
    peer = Ros2Peer(node_name="cell", connect=[router_ep], listen=[f"tcp/127.0.0.1:{free_port()}"], typestore=None)
    daemon = None
    log = open(tmp_path / "daemon.log", "w")
    try:
        pubs = {}

        def pub(c):
            if c.topic not in pubs:
                qos = sensor_qos if c.topic.startswith("/camera/") else c.qos
                pubs[c.topic] = peer.publisher(c.topic, c.type_name, qos=qos)
            return pubs[c.topic]

        # the static chains, latched before the daemon starts (one broadcaster, depth 1: their
        # transforms in one message, as tf2_ros' static broadcaster sends its whole set)
        statics = [c for c in msgs if c.topic == "/tf_static"]
        pub(statics[0]).publish({"transforms": [t for c in statics for t in c.value["transforms"]]})
        env = dict(os.environ, ORT_DYLIB_PATH=ort_library(), POURIT_LOG="info,zenoh=warn")
        daemon = subprocess.Popen([str(daemon_bin), "--config", str(cfg), "--model", str(model), "--threads", "1", "--record", str(tmp_path / "live.mcap")], stderr=log, env=env)
        twist_sub = peer.subscribe("/pourit/cmd_vel", "geometry_msgs/msg/TwistStamped")
        graph = peer.wait_for_graph(lambda g: "/pourit" in g.node_names() and len(g.of_node("/pourit").subscriptions_of("/camera/color/image_rect/compressed")) == 1, timeout=60)
        assert graph is not None
        live = [c for c in msgs if c.topic != "/tf_static"]
        for c in live:
            pub(c)
        peer.wait_for_subscribers(pubs["/camera/color/image_rect/compressed"], 1, timeout=20)
        time.sleep(0.5)
        t0_wall, t0_log = time.monotonic(), live[0].log_time
        for c in live:
            delay = t0_wall + (c.log_time - t0_log) / 1e9 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pubs[c.topic].publish(c.value, source_time_ns=c.log_time)
        time.sleep(1.5)
        twists = twist_sub.drain()
        daemon.send_signal(signal.SIGTERM)
        rc = daemon.wait(timeout=30)
    finally:
        peer.close()
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
        router.stop()
        log.close()
    daemon_log = (tmp_path / "daemon.log").read_text()
    assert rc == 0, daemon_log[-3000:]
    commands = recorded(tmp_path / "live.mcap")
    # (how many of the 90 frames a loaded machine processes is speed, not asserted: enough to mean something)
    assert len(commands) >= 20, (len(commands), daemon_log[-2000:])
    # the ROS subscriber behind the router got the twists, stamped by Zenoh near their publication
    assert abs(len(twists) - len(commands)) <= 2, (len(twists), len(commands))
    assert all(t.zenoh_time_ns is not None and abs(t.zenoh_time_ns - t.recv_time_ns) < 5e9 for t in twists), [(t.zenoh_time_ns, t.recv_time_ns) for t in twists[:3]]
    # the frames went through the tree: the recorded poses are stamped with the images' stamps,
    # and the static hand-eye with its broadcaster's stamp
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from mcap.reader import make_reader

    with open(tmp_path / "live.mcap", "rb") as f:
        got = {}
        for _, ch, m in make_reader(f).iter_messages(topics=["/tf/base_from_camera", "/pose/camera_from_source", "/pose/camera_from_target", "/camera/image"]):
            got.setdefault(ch.topic, []).append(m)
    image_stamps = {m.log_time for m in got["/camera/image"]}
    source_stamps = {FrameTransform.FromString(m.data).timestamp.ToNanoseconds() for m in got["/pose/camera_from_source"]}
    assert len(source_stamps) >= 20 and source_stamps <= image_stamps, (len(source_stamps), sorted(source_stamps - image_stamps)[:3])
    assert [FrameTransform.FromString(m.data).timestamp.ToNanoseconds() for m in got["/tf/base_from_camera"]] == [ros2_cell.T0], "one static hand-eye, its own stamp"
    # record == replay, every byte of feedback and commands, in order
    r = run(cli, "replay", tmp_path / "live.mcap", "--model", model, "--threads", "1", "--no-images", "--out", tmp_path / "replay.mcap", "--summary-json", tmp_path / "replay.json")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "replay.json").read_text())["schedule"] == "recorded"
    assert recorded(tmp_path / "replay.mcap") == commands
    assert recorded(tmp_path / "replay.mcap", "/pourit/feedback") == recorded(tmp_path / "live.mcap", "/pourit/feedback")
    valid = sum(1 for t in twists if t.msg.twist.linear.x != 0 or t.msg.twist.linear.y != 0)
    assert valid >= 5, valid
