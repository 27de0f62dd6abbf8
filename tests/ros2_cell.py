"""The sample session as a real ROS 2 robot cell records it: a rosbag2 (rosbags' writer, Jazzy
types) or a live peer's messages, with the transforms in a tf tree and the camera as a driver
publishes it.

- the camera driver's image: ``rectified`` (``image_rect``, the sample's JPEG bytes through
  image_transport, and a CameraInfo with a real lens: plumb_bob with non-zero D, K of the raw
  image, P = the rectified intrinsics = the sample's) or ``raw`` (``image_raw``, rgb8: each frame
  distorted through a known wide-angle lens with OpenCV, and a CameraInfo with that lens's K and D);
- the hand-eye as a static chain ``base_link -> camera_link -> camera_color_optical_frame`` (the
  calibration, then the driver's optical rotation);
- the source cup in the gripper: ``base_link -> arm_base`` (static), ``arm_base -> wrist ->
  tool0`` on /tf at 100 Hz from the arm's driver, 3.7 ms out of phase with the images and
  published 12 ms after their stamps, and a static grasp ``tool0 -> held_cup``;
- the target from a fiducial detector: ``camera_color_optical_frame -> tag36h11:3`` on /tf at the
  image stamps, 28 ms after them, and a static ``tag36h11:3 -> target_cup``.

Every stamp is the sample's plus :data:`T0` (a real epoch); the arm's samples come from the
sample's source poses interpolated at 100 Hz (linear translation, slerp rotation).
"""
from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pourit_sim.messages import quat_from_matrix

import ros2_bag
from ros2_peer import QOS_DEFAULT, QOS_TF_STATIC, new_typestore, to_msg

T0 = 1_767_225_600_000_000_000
MS = 1_000_000
BASE = "base_link"
CAMERA_LINK = "camera_link"
OPTICAL = "camera_color_optical_frame"
SOURCE = "held_cup"
TARGET = "target_cup"
TAG = "tag36h11:3"

#: The lens of the raw camera (plumb_bob: k1 k2 p1 p2 k3), a wide-angle one.
RAW_LENS = [-0.281, 0.0712, 0.00023, -0.00011, -0.0074]
#: The raw lens the rectified variant's driver reports (K of the raw image, and D): it must be ignored.
RECT_RAW_K = [612.0, 0.0, 241.5, 0.0, 611.0, 246.5, 0.0, 0.0, 1.0]
RECT_RAW_D = [-0.12, 0.031, 0.0004, -0.0002, 0.0]

#: What the cell's robot.toml says of its ROS 2 topics and frames (appended to the sample's).
def ros2_section(kind: str) -> str:
    image = 'compressed_image_topic = "/camera/color/image_rect/compressed"\nimage_topic = ""\nimages = "rectified"' if kind == "rectified" \
        else 'image_topic = "/camera/color/image_raw"\ncompressed_image_topic = ""\nimages = "raw"'
    return f"""
[ros2]
{image}
camera_info_topic = "/camera/color/camera_info"
source_pose_topic = ""
target_pose_topic = ""
base_frame = "{BASE}"
camera_frame = "{OPTICAL}"
source_frame = "{SOURCE}"
target_frame = "{TARGET}"
"""


# --- rigid transforms as 4x4 matrices --------------------------------------------------------

def mat(t, q) -> np.ndarray:
    """A 4x4 from a translation and a quaternion (x, y, z, w)."""
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = t
    return m


def quat(m: np.ndarray) -> list[float]:
    """The quaternion (x, y, z, w) of a 4x4's rotation."""
    return [float(v) for v in quat_from_matrix(m[:3, :3])]


def rot(axis, angle: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    s = math.sin(angle / 2)
    return mat(t, [a[0] * s, a[1] * s, a[2] * s, math.cos(angle / 2)])


def interpolate(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """Linear translation, slerp rotation."""
    qa, qb = np.array(quat(a)), np.array(quat(b))
    if qa @ qb < 0:
        qb = -qb
    d = min(1.0, float(qa @ qb))
    th = math.acos(d)
    q = qa if th < 1e-12 else (math.sin((1 - s) * th) * qa + math.sin(s * th) * qb) / math.sin(th)
    return mat(a[:3, 3] * (1 - s) + b[:3, 3] * s, q)


def frame_transform_mat(tf) -> np.ndarray:
    return mat([tf.translation.x, tf.translation.y, tf.translation.z], [tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w])


# the driver's optical rotation (REP-103): camera_link <- optical is rpy(-pi/2, 0, -pi/2)
LINK_FROM_OPTICAL = mat([0.0, 0.0, 0.0], [-0.5, 0.5, -0.5, 0.5])
BASE_FROM_ARM = rot([0, 0, 1], 0.4, (0.02, -0.35, 0.71))
GRASP = rot([0, 1, 0], 0.25, (0.0, 0.01, 0.115))      # tool0 <- held_cup
TAG_FROM_TARGET = rot([1, 0, 0], -0.3, (0.0, -0.04, 0.005))


def wrist(t_s: float) -> np.ndarray:
    """arm_base <- wrist: a joint that moves (the arm's shoulder), any smooth motion."""
    return rot([0, 0, 1], 0.3 + 0.2 * math.sin(1.7 * t_s), (0.0, 0.0, 0.33))


# --- the lens ---------------------------------------------------------------------------------

def distort_image(rgb: np.ndarray, k: list[float], d: list[float]) -> np.ndarray:
    """The raw image a lens (K, D) sees of the scene whose ideal (rectified, same K) image is
    ``rgb``: each raw pixel samples the ideal image where its undistorted ray lands (OpenCV)."""
    import cv2

    h, w, _ = rgb.shape
    km = np.array(k, dtype=np.float64).reshape(3, 3)
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    und = cv2.undistortPointsIter(pts, km, np.array(d, dtype=np.float64), None, km, crit).reshape(h, w, 2)
    return cv2.remap(rgb, und[..., 0].astype(np.float32), und[..., 1].astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


# --- the cell's messages ----------------------------------------------------------------------

@dataclass
class CellMessage:
    log_time: int
    topic: str
    type_name: str
    value: dict
    qos: object


def _tf(stamp: int, parent: str, child: str, m: np.ndarray) -> dict:
    return {"header": {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000}, "frame_id": parent},
            "child_frame_id": child,
            "transform": {"translation": dict(zip("xyz", (float(v) for v in m[:3, 3]))), "rotation": dict(zip("xyzw", quat(m)))}}


def _header(stamp: int) -> dict:
    return {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000}, "frame_id": OPTICAL}


def cell_messages(session_mcap: Path, kind: str, omit_child: str | None = None, lens_in_info: bool = True) -> list[CellMessage]:
    """Every message of the cell (module docs), in log-time order. ``kind``: "rectified" or "raw";
    ``omit_child``: a frame whose transform the cell does not publish (a missing link);
    ``lens_in_info``: False gives the raw images with a CameraInfo that says D = 0 (a lens not
    calibrated: what pinhole lifting of the raw images costs)."""
    msgs = ros2_bag.read_session(session_mcap)
    by = lambda topic: [m for m in msgs if m.topic == topic]  # noqa: E731
    (cal,) = by("/camera/calibration")
    (hand,) = by("/tf/base_from_camera")
    k = [float(v) for v in cal.proto.K]
    base_from_optical = frame_transform_mat(hand.proto)
    images = by("/camera/image")
    src = {ros2_bag.stamp_ns(m.proto.timestamp): frame_transform_mat(m.proto) for m in by("/pose/camera_from_source")}
    tgt = {ros2_bag.stamp_ns(m.proto.timestamp): frame_transform_mat(m.proto) for m in by("/pose/camera_from_target")}
    src_t = sorted(src)
    out: list[CellMessage] = []

    statics = [
        _tf(T0, BASE, CAMERA_LINK, base_from_optical @ np.linalg.inv(LINK_FROM_OPTICAL)),
        _tf(T0, CAMERA_LINK, OPTICAL, LINK_FROM_OPTICAL),
        _tf(T0, BASE, "arm_base", BASE_FROM_ARM),
        _tf(T0, "tool0", SOURCE, GRASP),
        _tf(T0, TAG, TARGET, TAG_FROM_TARGET),
    ]
    # each static broadcaster latches its own message; two of them here
    out.append(CellMessage(T0 - 1000 * MS, "/tf_static", "tf2_msgs/msg/TFMessage", {"transforms": statics[:2]}, QOS_TF_STATIC))
    out.append(CellMessage(T0 - 900 * MS, "/tf_static", "tf2_msgs/msg/TFMessage", {"transforms": statics[2:]}, QOS_TF_STATIC))

    # the arm's driver: 100 Hz, 3.7 ms out of phase, 12 ms late
    def camera_from_source(t: int) -> np.ndarray:
        if t <= src_t[0]:
            return src[src_t[0]]
        if t >= src_t[-1]:
            return src[src_t[-1]]
        i = int(np.searchsorted(src_t, t))
        a, b = src_t[i - 1], src_t[i]
        return interpolate(src[a], src[b], (t - a) / (b - a))

    t = src_t[0] - 50 * MS + 3_700_000
    while t <= src_t[-1] + 60 * MS:
        base_from_tool = base_from_optical @ camera_from_source(t) @ np.linalg.inv(GRASP)
        arm_from_tool = np.linalg.inv(BASE_FROM_ARM) @ base_from_tool
        w = wrist(t / 1e9)
        stamp = T0 + t
        out.append(CellMessage(stamp + 12 * MS, "/tf", "tf2_msgs/msg/TFMessage",
                               {"transforms": [_tf(stamp, "arm_base", "wrist", w), _tf(stamp, "wrist", "tool0", np.linalg.inv(w) @ arm_from_tool)]}, QOS_DEFAULT))
        t += 10 * MS

    # the fiducial detector: at the image stamps, 28 ms late
    for s, m in tgt.items():
        out.append(CellMessage(T0 + s + 28 * MS, "/tf", "tf2_msgs/msg/TFMessage", {"transforms": [_tf(T0 + s, OPTICAL, TAG, m @ np.linalg.inv(TAG_FROM_TARGET))]}, QOS_DEFAULT))

    # the camera driver: image and CameraInfo, 5 ms after the stamp
    for m in images:
        s = T0 + ros2_bag.stamp_ns(m.proto.timestamp)
        p = [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0]
        if kind == "rectified":
            info = {"header": _header(s), "height": cal.proto.height, "width": cal.proto.width, "distortion_model": "plumb_bob",
                    "d": np.array(RECT_RAW_D), "k": np.array(RECT_RAW_K), "r": np.eye(3).reshape(-1), "p": np.array(p)}
            img = {"header": _header(s), "format": "rgb8; jpeg compressed bgr8", "data": np.frombuffer(bytes(m.proto.data), dtype=np.uint8)}
            out.append(CellMessage(s + 5 * MS, "/camera/color/image_rect/compressed", "sensor_msgs/msg/CompressedImage", img, QOS_DEFAULT))
        else:
            info = {"header": _header(s), "height": cal.proto.height, "width": cal.proto.width, "distortion_model": "plumb_bob",
                    "d": np.array(RAW_LENS if lens_in_info else [0.0] * 5), "k": np.array(k), "r": np.eye(3).reshape(-1), "p": np.array(p)}
            raw = distort_image(ros2_bag.decode_image_rgb(m.proto), k, RAW_LENS)
            h, w, _ = raw.shape
            img = {"header": _header(s), "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0, "step": 3 * w, "data": raw.reshape(-1)}
            out.append(CellMessage(s + 5 * MS, "/camera/color/image_raw", "sensor_msgs/msg/Image", img, QOS_DEFAULT))
        out.append(CellMessage(s + 5 * MS, "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", info, QOS_DEFAULT))
    if omit_child:
        for c in out:
            if c.type_name == "tf2_msgs/msg/TFMessage":
                c.value = {"transforms": [t for t in c.value["transforms"] if t["child_frame_id"] != omit_child]}
    out.sort(key=lambda c: c.log_time)
    return out


def write_cell_bag(session_mcap: Path, out_dir: Path, kind: str, omit_child: str | None = None, lens_in_info: bool = True) -> Path:
    """The cell as a rosbag2 (MCAP storage) in the new directory ``out_dir``; returns its .mcap."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    typestore = new_typestore()
    conns = {}
    with Writer(Path(out_dir), version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for c in cell_messages(session_mcap, kind, omit_child, lens_in_info):
            if c.topic not in conns:
                conns[c.topic] = writer.add_connection(c.topic, c.type_name, typestore=typestore, offered_qos_profiles=[ros2_bag._rosbags_qos(c.qos)])
            writer.write(conns[c.topic], c.log_time, typestore.serialize_cdr(to_msg(typestore, c.type_name, c.value), c.type_name))
    (mcap,) = sorted(Path(out_dir).glob("*.mcap"))
    return mcap


__all__ = ["T0", "CellMessage", "cell_messages", "distort_image", "ros2_section", "write_cell_bag"]
