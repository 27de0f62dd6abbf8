"""The session format's payloads (docs/session-format.md): Foxglove protobuf messages in, the
``pourit.v1`` messages (from the committed descriptor set proto/pourit/v1/pourit.fds) out.
Pure encoding and decoding; no transport."""

from __future__ import annotations

import io
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

REPO = Path(__file__).resolve().parents[3]
FDS = REPO / "proto/pourit/v1/pourit.fds"

SCHEMA = {
    "image": "foxglove.CompressedImage",
    "mask": "foxglove.CompressedImage",
    "calibration": "foxglove.CameraCalibration",
    "tf": "foxglove.FrameTransform",
    "ground_truth": "pourit.v1.GroundTruth",
    "feedback": "pourit.v1.Feedback",
    "command": "pourit.v1.Command",
}


def fds_path() -> Path:
    """proto/pourit/v1/pourit.fds of this repository (``POURIT_FDS`` overrides)."""
    import os

    p = Path(os.environ.get("POURIT_FDS", FDS))
    if not p.is_file():
        raise FileNotFoundError(f"pourit.v1 descriptor set not found at {p} (set POURIT_FDS)")
    return p


@lru_cache(maxsize=1)
def pourit_classes() -> dict:
    """{"Feedback": cls, "Command": cls, "GroundTruth": cls} built from pourit.fds."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_path().read_bytes())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return {n: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"pourit.v1.{n}"))
            for n in ("Feedback", "Command", "GroundTruth")}


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method), w >= 0."""
    R = np.asarray(R, float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def matrix_from_quat(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def frame_transform(parent_from_child: np.ndarray, parent: str, child: str, stamp_ns: int) -> bytes:
    """foxglove.FrameTransform: the pose of ``child`` in ``parent`` (``parent_from_child``)."""
    T = np.asarray(parent_from_child, float)
    m = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    m.timestamp.FromNanoseconds(int(stamp_ns))
    m.translation.x, m.translation.y, m.translation.z = (float(v) for v in T[:3, 3])
    q = quat_from_matrix(T[:3, :3])
    m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w = (float(v) for v in q)
    return m.SerializeToString()


def encode_png(arr: np.ndarray, level: int = 1) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", compress_level=level)
    return buf.getvalue()


def encode_jpeg(arr: np.ndarray, quality: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def compressed_image(data: bytes, fmt: str, stamp_ns: int, frame_id: str = "camera") -> bytes:
    if fmt not in ("png", "jpeg"):
        raise ValueError(f"compressed_image: format must be png or jpeg, got {fmt!r}")
    m = CompressedImage(frame_id=frame_id, format=fmt, data=data)
    m.timestamp.FromNanoseconds(int(stamp_ns))
    return m.SerializeToString()


def clock(stamp_ns: int) -> bytes:
    """The simulated time as ``google.protobuf.Timestamp`` (the daemon's ``clock`` key, ``--clock sim``)."""
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=stamp_ns // 1_000_000_000, nanos=stamp_ns % 1_000_000_000).SerializeToString()


def camera_calibration(K: np.ndarray, width: int, height: int, stamp_ns: int) -> bytes:
    m = CameraCalibration(frame_id="camera", width=int(width), height=int(height), distortion_model="plumb_bob")
    m.timestamp.FromNanoseconds(int(stamp_ns))
    m.K.extend([float(v) for v in np.asarray(K, float).reshape(-1)])
    m.D.extend([0.0] * 5)
    P = np.zeros((3, 4))
    P[:, :3] = K
    m.P.extend([float(v) for v in P.reshape(-1)])
    m.R.extend([float(v) for v in np.eye(3).reshape(-1)])
    return m.SerializeToString()


def ground_truth(stamp_ns: int, pouring: bool, landing_point, mouth_center, mouth_radius: float) -> bytes:
    GT = pourit_classes()["GroundTruth"]
    m = GT(stamp_ns=int(stamp_ns), frame_id="base", pouring=bool(pouring), mouth_radius_m=float(mouth_radius))
    if landing_point is not None:
        m.landing_point_base.x, m.landing_point_base.y, m.landing_point_base.z = (float(v) for v in landing_point)
    m.mouth_center_base.x, m.mouth_center_base.y, m.mouth_center_base.z = (float(v) for v in mouth_center)
    return m.SerializeToString()


def enum_name(msg, field: str) -> str:
    """An enum field's value name without its type prefix (COMMAND_MODE_HOLD -> HOLD)."""
    f = msg.DESCRIPTOR.fields_by_name[field]
    name = f.enum_type.values_by_number[getattr(msg, field)].name
    prefix = f.enum_type.values_by_number[0].name.rsplit("UNSPECIFIED", 1)[0]
    return name[len(prefix):]


def decode_command(payload: bytes) -> dict:
    c = pourit_classes()["Command"].FromString(payload)
    out = {"stamp_ns": int(c.stamp_ns), "deadline_ns": int(c.deadline_ns), "mode": enum_name(c, "mode"),
           "hold_reason": enum_name(c, "hold_reason"),
           "invalid_feedback_reason": enum_name(c, "invalid_feedback_reason"),
           "velocity": (float(c.velocity_base_xy.x), float(c.velocity_base_xy.y)),
           "feedback_stamp_ns": int(c.feedback_stamp_ns) if c.HasField("feedback_stamp_ns") else None,
           "error": (float(c.error_base_xy.x), float(c.error_base_xy.y)) if c.HasField("error_base_xy") else None}
    return out


def decode_feedback(payload: bytes) -> dict:
    f = pourit_classes()["Feedback"].FromString(payload)

    def v3(name):
        if not f.HasField(name):
            return None
        v = getattr(f, name)
        return (float(v.x), float(v.y), float(v.z))

    return {"stamp_ns": int(f.stamp_ns), "valid": bool(f.valid), "invalid_reason": enum_name(f, "invalid_reason"),
            "liquid_probability": float(f.liquid_probability), "mask_pixels": int(f.mask_pixels),
            "landing_point": v3("landing_point_base"), "mouth_center": v3("mouth_center_base"),
            "landing_model": enum_name(f, "landing_model"),
            "distance_m": float(f.distance_m) if f.HasField("distance_m") else None,
            "inside_mouth": bool(f.inside_mouth) if f.HasField("inside_mouth") else None}
