"""The sample session as a rosbag2 bag (tests/ros2_bag.py), checked from outside the writer:
the bag is re-read with rosbags' AnyReader and with the plain ``mcap`` reader, and its content is
compared with the session decoded independently (the ``mcap`` raw reader + the foxglove protobuf
classes + Pillow, not ros2_bag's own decoding path)."""

from __future__ import annotations

import io
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

pytest.importorskip("rosbags")
mcap_reader = pytest.importorskip("mcap.reader")
fox_img = pytest.importorskip("foxglove_schemas_protobuf.CompressedImage_pb2")
fox_raw = pytest.importorskip("foxglove_schemas_protobuf.RawImage_pb2")
fox_cal = pytest.importorskip("foxglove_schemas_protobuf.CameraCalibration_pb2")
fox_tf = pytest.importorskip("foxglove_schemas_protobuf.FrameTransform_pb2")

import ros2_bag  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data/sample/session.mcap"


def independent_session(path: Path):
    """{session topic: [(log_time, decoded proto)]} via the raw reader and the foxglove classes."""
    classes = {"foxglove.CompressedImage": fox_img.CompressedImage, "foxglove.RawImage": fox_raw.RawImage,
               "foxglove.CameraCalibration": fox_cal.CameraCalibration, "foxglove.FrameTransform": fox_tf.FrameTransform}
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in mcap_reader.make_reader(f).iter_messages(log_time_order=True):
            if channel.topic in ros2_bag.DEFAULT_TOPICS:
                out.setdefault(channel.topic, []).append((message.log_time, classes[schema.name].FromString(message.data)))
    return out


def ns(ts) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


def header_ns(h) -> int:
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    if not SAMPLE.exists():
        pytest.skip(f"{SAMPLE} missing")
    out = tmp_path_factory.mktemp("bag") / "sample_bag"
    return ros2_bag.write_rosbag2_from_session(SAMPLE, out)


def read_bag(mcap_path: Path):
    from rosbags.highlevel import AnyReader

    msgs = []
    with AnyReader([mcap_path.parent]) as reader:
        conns = {c.topic: c for c in reader.connections}
        for conn, t, raw in reader.messages():
            msgs.append((conn.topic, conn.msgtype, t, reader.deserialize(raw, conn.msgtype)))
    return conns, msgs


def test_bag_layout(bag):
    from ruamel.yaml import YAML  # rosbags' own YAML dependency

    assert bag.suffix == ".mcap" and bag.exists() and (bag.parent / "metadata.yaml").exists()
    meta = YAML(typ="safe").load((bag.parent / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    ts = ros2_bag.new_typestore()
    info = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]}
    assert {k: v["type"] for k, v in info.items()} == dict(ros2_bag.DEFAULT_TOPICS.values())
    for name, t in info.items():
        assert t["type_description_hash"] == ts.hash_rihs01(t["type"])
        assert t["serialization_format"] == "cdr"
    assert info["/tf_static"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    # the same file through the plain MCAP reader: ros2msg schemas, cdr messages (what ROS tools expect)
    with open(bag, "rb") as f:
        summary = mcap_reader.make_reader(f).get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}


def test_bag_equals_the_session(bag):
    from PIL import Image

    session = independent_session(SAMPLE)
    conns, msgs = read_bag(bag)
    counts = Counter(t for t, _, _, _ in msgs)
    expected = {ros: len(session.get(s, [])) for s, (ros, _) in ros2_bag.DEFAULT_TOPICS.items()}
    assert dict(counts) == expected
    assert expected == {"/camera/image_raw": 90, "/camera/camera_info": 1, "/pourit/source_pose": 90,
                        "/pourit/target_pose": 90, "/tf_static": 1}
    by_topic: dict[str, list] = {}
    for topic, msgtype, t, m in msgs:
        assert msgtype == dict(ros2_bag.DEFAULT_TOPICS.values())[topic]
        by_topic.setdefault(topic, []).append((t, m))
    assert [t for _, _, t, _ in msgs] == sorted(t for _, _, t, _ in msgs)

    for (lt, img), (t, m) in zip(session["/camera/image"], by_topic["/camera/image_raw"]):
        assert t == lt and header_ns(m.header) == ns(img.timestamp) and m.header.frame_id == "camera_optical_frame"
        rgb = np.asarray(Image.open(io.BytesIO(img.data)).convert("RGB"))
        assert (m.height, m.width, m.encoding, m.step, m.is_bigendian) == (rgb.shape[0], rgb.shape[1], "rgb8", 3 * rgb.shape[1], 0)
        assert np.array_equal(np.asarray(m.data).reshape(rgb.shape), rgb)

    (lt, cal), = session["/camera/calibration"]
    (t, info), = by_topic["/camera/camera_info"]
    K = np.array(cal.K)
    assert t == lt and header_ns(info.header) == ns(cal.timestamp) and info.header.frame_id == "camera_optical_frame"
    assert (info.width, info.height, info.distortion_model) == (cal.width, cal.height, "plumb_bob")
    assert np.array_equal(info.k, K) and np.array_equal(info.d, np.zeros(5)) and np.array_equal(info.r, np.eye(3).reshape(-1))
    assert np.array_equal(np.asarray(info.p).reshape(3, 4), np.hstack([K.reshape(3, 3), np.zeros((3, 1))]))

    for stopic, rtopic in (("/pose/camera_from_source", "/pourit/source_pose"), ("/pose/camera_from_target", "/pourit/target_pose")):
        for (lt, tf), (t, m) in zip(session[stopic], by_topic[rtopic]):
            assert t == lt and header_ns(m.header) == ns(tf.timestamp) and m.header.frame_id == "camera_optical_frame"
            p, q = m.pose.position, m.pose.orientation
            assert (p.x, p.y, p.z) == (tf.translation.x, tf.translation.y, tf.translation.z)
            assert (q.x, q.y, q.z, q.w) == (tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w)

    (lt, he), = session["/tf/base_from_camera"]
    (t, tfm), = by_topic["/tf_static"]
    (ts_,) = tfm.transforms
    assert t == lt and header_ns(ts_.header) == ns(he.timestamp)
    assert (ts_.header.frame_id, ts_.child_frame_id) == ("base_link", "camera_optical_frame")
    tr, rot = ts_.transform.translation, ts_.transform.rotation
    assert (tr.x, tr.y, tr.z, rot.x, rot.y, rot.z, rot.w) == (he.translation.x, he.translation.y, he.translation.z,
                                                              he.rotation.x, he.rotation.y, he.rotation.z, he.rotation.w)


def test_topic_selection_and_existing_dir(tmp_path):
    if not SAMPLE.exists():
        pytest.skip(f"{SAMPLE} missing")
    out = tmp_path / "poses"
    out.mkdir()  # an empty directory is replaced
    path = ros2_bag.write_rosbag2_from_session(SAMPLE, out, topics=["/pourit/source_pose", "/tf_static"])
    _, msgs = read_bag(path)
    assert Counter(t for t, _, _, _ in msgs) == {"/pourit/source_pose": 90, "/tf_static": 1}
    with pytest.raises(FileExistsError):
        ros2_bag.write_rosbag2_from_session(SAMPLE, out)
    with pytest.raises(KeyError):
        ros2_bag.write_rosbag2_from_session(SAMPLE, tmp_path / "x", topics=["/nope"])
