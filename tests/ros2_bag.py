"""pourit sessions as ROS 2 messages: a rosbag2 writer and a live publisher over :mod:`ros2_peer`.

A pourit session (docs/session-format.md) is an MCAP of Foxglove protobuf messages; this module
reads it with the ``mcap`` + ``mcap-protobuf-support`` packages (the schemas stored in the file,
as the independent reader of tests/test_sessions.py does), converts the inputs to the ROS 2
messages and topics pourit uses by default (:data:`DEFAULT_TOPICS`), and either writes them as a
rosbag2 bag (rosbags' writer, MCAP storage) or publishes them over a :class:`ros2_peer.Ros2Peer`.

Time: every session message's log time is the capture time of what it describes and its payload
carries the same capture stamp (the Foxglove ``timestamp`` field); the bag keeps both: log time
= the session's log time, ``header.stamp`` = the session message's own ``timestamp``.

Frames: the session's ``camera`` frame is the optical frame (x right, y down, z forward); in ROS
it is named ``camera_optical_frame`` (REP-103's ``_optical`` suffix), the base stays ``base``.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Mapping

import numpy as np

from ros2_peer import QOS_DEFAULT, QOS_TF_STATIC, QoS, new_typestore, to_msg

CAMERA_FRAME = "camera_optical_frame"
BASE_FRAME = "base_link"

#: session topic -> (ROS topic, ROS type): the ROS names pourit uses by default.
DEFAULT_TOPICS: dict[str, tuple[str, str]] = {
    "/camera/image": ("/camera/image_raw", "sensor_msgs/msg/Image"),
    "/camera/calibration": ("/camera/camera_info", "sensor_msgs/msg/CameraInfo"),
    "/pose/camera_from_source": ("/pourit/source_pose", "geometry_msgs/msg/PoseStamped"),
    "/pose/camera_from_target": ("/pourit/target_pose", "geometry_msgs/msg/PoseStamped"),
    "/tf/base_from_camera": ("/tf_static", "tf2_msgs/msg/TFMessage"),
}

#: DEFAULT_TOPICS with the images as they come compressed (the session's own JPEG bytes).
COMPRESSED_TOPICS: dict[str, tuple[str, str]] = {**DEFAULT_TOPICS, "/camera/image": ("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage")}

#: The QoS each ROS topic is offered with (rosbag2 metadata, and the live publishers): /tf_static
#: is transient local (tf2_ros' static broadcaster), the rest rclcpp's default QoS(10).
TOPIC_QOS: dict[str, QoS] = {"/tf_static": QOS_TF_STATIC}

#: Bytes per pixel of the raw encodings pourit accepts (session-format.md, /camera/image).
RAW_BPP = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


@dataclass
class SessionMessage:
    """One decoded session message."""

    topic: str
    schema: str
    log_time: int
    proto: object


def read_session(session_mcap: Path) -> list[SessionMessage]:
    """Every message of a session, decoded with the schemas in the file, in log-time order (ties
    in file order, as pourit's replay reads them)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(session_mcap, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = [SessionMessage(c.topic, s.name, m.log_time, p)
                for s, c, m, p in reader.iter_decoded_messages(log_time_order=False)]
    msgs.sort(key=lambda m: m.log_time)  # stable: ties keep file order
    return msgs


def stamp(ts) -> dict:
    """A google.protobuf.Timestamp (foxglove ``timestamp``) as builtin_interfaces/Time fields."""
    return {"sec": int(ts.seconds), "nanosec": int(ts.nanos)}


def stamp_ns(ts) -> int:
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


def decode_image_rgb(img) -> np.ndarray:
    """A foxglove.CompressedImage (``jpeg``/``png``) as an HxWx3 uint8 RGB array (Pillow)."""
    from PIL import Image

    with Image.open(io.BytesIO(img.data)) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def image_msg(schema: str, img, ros_type: str = "sensor_msgs/msg/Image") -> dict:
    header = {"stamp": stamp(img.timestamp), "frame_id": CAMERA_FRAME}
    if ros_type == "sensor_msgs/msg/CompressedImage":
        if schema != "foxglove.CompressedImage":
            raise ValueError(f"/camera/image with schema {schema} as CompressedImage")
        return {"header": header, "format": img.format, "data": np.frombuffer(bytes(img.data), dtype=np.uint8)}
    if schema == "foxglove.CompressedImage":
        rgb = decode_image_rgb(img)
        h, w, _ = rgb.shape
        return {"header": header, "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0,
                "step": 3 * w, "data": rgb.reshape(-1)}
    if schema == "foxglove.RawImage":
        return {"header": header, "height": img.height, "width": img.width, "encoding": img.encoding,
                "is_bigendian": 0, "step": img.step, "data": bytes(img.data)}
    raise ValueError(f"/camera/image with schema {schema}")


def camera_info_msg(cal) -> dict:
    """foxglove.CameraCalibration -> sensor_msgs/CameraInfo: K, plumb_bob with 5 zeros (pourit
    takes rectified images), R = I, P = [K | 0]."""
    k = [float(x) for x in cal.K]
    if len(k) != 9:
        raise ValueError(f"calibration K has {len(k)} values")
    p = [k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0]
    return {"header": {"stamp": stamp(cal.timestamp), "frame_id": CAMERA_FRAME}, "height": cal.height, "width": cal.width,
            "distortion_model": "plumb_bob", "d": np.zeros(5), "k": np.array(k),
            "r": np.eye(3).reshape(-1), "p": np.array(p)}


def _vec(v) -> dict:
    return {"x": float(v.x), "y": float(v.y), "z": float(v.z)}


def _quat(q) -> dict:
    return {"x": float(q.x), "y": float(q.y), "z": float(q.z), "w": float(q.w)}


def pose_msg(tf) -> dict:
    """foxglove.FrameTransform camera <- object -> geometry_msgs/PoseStamped in the camera frame."""
    return {"header": {"stamp": stamp(tf.timestamp), "frame_id": CAMERA_FRAME},
            "pose": {"position": _vec(tf.translation), "orientation": _quat(tf.rotation)}}


def tf_static_msg(tf) -> dict:
    """The hand-eye base <- camera as a tf2_msgs/TFMessage with one TransformStamped."""
    return {"transforms": [{"header": {"stamp": stamp(tf.timestamp), "frame_id": BASE_FRAME},
                            "child_frame_id": CAMERA_FRAME,
                            "transform": {"translation": _vec(tf.translation), "rotation": _quat(tf.rotation)}}]}


def _convert(topic: str, schema: str, proto, ros_type: str) -> dict:
    if topic == "/camera/image":
        return image_msg(schema, proto, ros_type)
    if topic == "/camera/calibration":
        return camera_info_msg(proto)
    if topic in ("/pose/camera_from_source", "/pose/camera_from_target"):
        return pose_msg(proto)
    if topic == "/tf/base_from_camera":
        return tf_static_msg(proto)
    raise KeyError(f"no ROS conversion for session topic {topic}")


def _topic_map(topics) -> dict[str, tuple[str, str]]:
    """``topics``: a mapping like DEFAULT_TOPICS (session topic -> (ROS topic, type)), or an
    iterable of ROS topic names selecting from DEFAULT_TOPICS."""
    if isinstance(topics, Mapping):
        return dict(topics)
    wanted = set(topics)
    out = {k: v for k, v in DEFAULT_TOPICS.items() if v[0] in wanted}
    missing = wanted - {v[0] for v in out.values()}
    if missing:
        raise KeyError(f"unknown ROS topics {sorted(missing)}; known: {[v[0] for v in DEFAULT_TOPICS.values()]}")
    return out


def session_messages(session_mcap: Path, topics=DEFAULT_TOPICS, typestore=None) -> Iterator[tuple[int, str, str, object]]:
    """(log_time ns, ROS topic, ROS type, rosbags message) for each convertible session message,
    in log-time order. Topics outside ``topics`` (ground truth, pourit's outputs) are skipped."""
    typestore = typestore if typestore is not None else new_typestore()
    tmap = _topic_map(topics)
    for m in read_session(session_mcap):
        if m.topic not in tmap:
            continue
        ros_topic, ros_type = tmap[m.topic]
        yield m.log_time, ros_topic, ros_type, to_msg(typestore, ros_type, _convert(m.topic, m.schema, m.proto, ros_type))


def _rosbags_qos(q: QoS):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    return Qos(QosHistory(q.history), q.depth, QosReliability(q.reliability), QosDurability(q.durability),
               QosTime(*q.deadline), QosTime(*q.lifespan), QosLiveliness(q.liveliness),
               QosTime(*q.liveliness_lease_duration), False)


def write_rosbag2_from_session(session_mcap: Path, out_dir: Path, topics=DEFAULT_TOPICS, version: int = 9) -> Path:
    """Writes the session's inputs as a rosbag2 bag (MCAP storage, format ``version``) in the new
    directory ``out_dir`` (replaced if it exists and is empty; an error if not empty); returns the
    path of its ``.mcap`` (next to ``metadata.yaml``)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    out_dir = Path(out_dir)
    if out_dir.exists():
        if any(out_dir.iterdir()):
            raise FileExistsError(f"{out_dir} exists and is not empty")
        out_dir.rmdir()
    typestore = new_typestore()
    conns = {}
    with Writer(out_dir, version=version, storage_plugin=StoragePlugin.MCAP) as writer:
        for log_time, ros_topic, ros_type, msg in session_messages(session_mcap, topics, typestore):
            if ros_topic not in conns:
                conns[ros_topic] = writer.add_connection(
                    ros_topic, ros_type, typestore=typestore,
                    offered_qos_profiles=[_rosbags_qos(TOPIC_QOS.get(ros_topic, QOS_DEFAULT))])
            writer.write(conns[ros_topic], log_time, typestore.serialize_cdr(msg, ros_type))
    mcaps = sorted(out_dir.glob("*.mcap"))
    if len(mcaps) != 1:
        raise RuntimeError(f"expected one .mcap in {out_dir}, found {mcaps}")
    return mcaps[0]


def publish_session(peer, session_mcap: Path, rate: float | None = 1.0, topics=DEFAULT_TOPICS,
                    limit: int | None = None, wait_for_subscribers: int = 0, timeout: float = 10.0) -> dict[str, int]:
    """Publishes the session's inputs over ``peer`` in log-time order.

    ``rate``: playback speed (1.0 = the session's timing, 2.0 twice as fast; None or 0 = as fast
    as possible). Each sample's attachment source time is its log time (the capture time).
    ``limit``: stop after this many messages. ``wait_for_subscribers``: before the first message,
    wait until that many remote subscriptions exist on the image topic. Returns counts per ROS topic.
    """
    pubs = {}
    counts: dict[str, int] = {}
    start_wall = start_log = None
    for i, (log_time, ros_topic, ros_type, msg) in enumerate(session_messages(session_mcap, topics, peer.typestore)):
        if limit is not None and i >= limit:
            break
        if ros_topic not in pubs:
            pubs[ros_topic] = peer.publisher(ros_topic, ros_type, qos=TOPIC_QOS.get(ros_topic, QOS_DEFAULT))
            if wait_for_subscribers and ros_topic == "/camera/image_raw":
                peer.wait_for_subscribers(pubs[ros_topic], wait_for_subscribers, timeout)
        if rate:
            if start_wall is None:
                start_wall, start_log = time.monotonic(), log_time
            delay = start_wall + (log_time - start_log) / 1e9 / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        pubs[ros_topic].publish(msg, source_time_ns=log_time)
        counts[ros_topic] = counts.get(ros_topic, 0) + 1
    return counts


__all__ = ["BASE_FRAME", "CAMERA_FRAME", "DEFAULT_TOPICS", "TOPIC_QOS", "SessionMessage", "camera_info_msg",
           "decode_image_rgb", "image_msg", "pose_msg", "publish_session", "read_session", "session_messages",
           "stamp", "stamp_ns", "tf_static_msg", "write_rosbag2_from_session"]
