#!/usr/bin/env python3
"""The ROS 2 reference fixtures of crates/pourit-ros2, made with rosbags' ROS 2 Jazzy type store.

Writes crates/pourit-ros2/tests/fixtures/:
  values.json      one populated message of every type (plain JSON: numbers, strings, lists)
  <pkg>__msg__<Type>.cdr     rosbags' serialize_cdr of that message (CDR little-endian)
  <pkg>__msg__<Type>.be.cdr  the same in CDR big-endian
  hashes.json      rosbags' hash_rihs01 of every type
  msgdefs.json     rosbags' generate_msgdef(ros_version=2) of every type (the ros2msg schema text)

pourit_msgs/msg/Feedback is registered into the store from ros2/pourit_msgs/msg/Feedback.msg.

With --check DIR: DIR holds what the Rust side wrote (the `ros2_encode` example: <name>.cdr and
values.json of the Rust structs); every message is deserialised with rosbags' deserialize_cdr and
compared with both value sets. Exit status 1 on any difference.

Run with the project virtualenv: .venv/bin/python scripts/gen-ros2-fixtures.py (rosbags 0.11.9).
"""

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "crates/pourit-ros2/tests/fixtures"
FEEDBACK_MSG = ROOT / "ros2/pourit_msgs/msg/Feedback.msg"

DTYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}


def typestore():
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(FEEDBACK_MSG.read_text(), "pourit_msgs/msg/Feedback"))
    return ts


def build(ts, typ, value):
    """A rosbags message of `typ` from a JSON-like dict."""
    _consts, fields = ts.fielddefs[typ]
    return ts.types[typ](**{name: convert(ts, desc, value[name]) for name, desc in fields})


def convert(ts, desc, value):
    kind, rest = desc
    if kind == Nodetype.NAME:
        return build(ts, rest, value)
    if kind == Nodetype.BASE:
        base = rest[0]
        return float(value) if base.startswith("float") else bool(value) if base == "bool" else value
    (sub_kind, sub_rest), _count = rest
    if sub_kind == Nodetype.BASE and sub_rest[0] != "string":
        return np.array(value, dtype=DTYPES[sub_rest[0]])
    return [convert(ts, (sub_kind, sub_rest), v) for v in value]


def to_plain(ts, typ, msg):
    """The JSON-like dict of a rosbags message (the inverse of `build`)."""
    _consts, fields = ts.fielddefs[typ]
    return {name: plain(ts, desc, getattr(msg, name)) for name, desc in fields}


def plain(ts, desc, value):
    kind, rest = desc
    if kind == Nodetype.NAME:
        return to_plain(ts, rest, value)
    if kind == Nodetype.BASE:
        return value.item() if hasattr(value, "item") else value
    (sub_kind, sub_rest), _count = rest
    if sub_kind == Nodetype.BASE and sub_rest[0] != "string":
        return np.asarray(value).tolist()
    return [plain(ts, (sub_kind, sub_rest), v) for v in value]


def values():
    """One populated message of every type: odd-length strings (padding), non-empty sequences,
    dyadic floats (exact in JSON, f32 and f64)."""
    time = {"sec": 1700000123, "nanosec": 456789012}
    header = {"stamp": time, "frame_id": "camera_optical"}
    base_header = {"stamp": {"sec": 42, "nanosec": 7}, "frame_id": "base"}
    vec = {"x": 1.5, "y": -2.25, "z": 0.125}
    point = {"x": 0.5, "y": 0.25, "z": -1.0}
    quat = {"x": 0.5, "y": -0.5, "z": 0.5, "w": 0.5}
    pose = {"position": point, "orientation": quat}
    transform = {"translation": vec, "rotation": quat}
    tstamped = {"header": base_header, "child_frame_id": "source_cup", "transform": transform}
    twist = {"linear": vec, "angular": {"x": -0.0625, "y": 0.0, "z": 3.0}}
    color = {"r": 1.0, "g": 0.5, "b": 0.25, "a": 0.75}
    compressed = {"header": header, "format": "jpeg", "data": [255, 216, 255, 224, 1, 2, 3]}
    roi = {"x_offset": 1, "y_offset": 2, "height": 3, "width": 4, "do_rectify": True}
    marker = {
        "header": base_header, "ns": "pourit_stream", "id": 3, "type": 4, "action": 0,
        "pose": pose, "scale": {"x": 0.01, "y": 0.0, "z": 0.0} | {"x": 0.015625},
        "color": color, "lifetime": {"sec": 0, "nanosec": 500000000}, "frame_locked": True,
        "points": [point, {"x": 0.0, "y": 0.0, "z": 0.0}, vec],
        "colors": [color, {"r": 0.0, "g": 1.0, "b": 0.0, "a": 1.0}],
        "texture_resource": "tex", "texture": compressed,
        "uv_coordinates": [{"u": 0.25, "v": 0.75}, {"u": 1.0, "v": 0.0}],
        "text": "pour", "mesh_resource": "package://pourit/cup.dae",
        "mesh_file": {"filename": "a.stl", "data": [1, 2, 3, 4, 5]},
        "mesh_use_embedded_materials": True,
    }
    marker2 = marker | {"id": -1, "type": 9, "action": 2, "points": [], "colors": [], "text": "z",
                        "uv_coordinates": [], "frame_locked": False}
    feedback = {
        "header": base_header, "valid": True, "invalid_reason": 0, "liquid_probability": 0.875,
        "mask_pixels": 1234, "lowest_point": point, "landing_point": vec, "landing_model": 2,
        "mouth_center": {"x": 0.5, "y": 0.0, "z": 0.0}, "offset": {"x": -0.25, "y": 0.125, "z": 0.0},
        "distance": 0.279508, "inside_mouth": -1, "stream_length": 0.0625,
        "source_pose_skew_ns": -1500000, "target_pose_skew_ns": 33333333, "track_state": 1,
        "track_since_observation_ns": 0, "track_landing_point": point, "track_lowest_point": vec,
        "track_landing_velocity": {"x": 0.0, "y": -0.5, "z": -2.0},
        "track_landing_variance": {"x": 0.0001220703125, "y": 0.000244140625, "z": 0.0},
        "track_gated": False, "predicted_from": 7,
    }
    feedback["distance"] = 0.279296875
    return {
        "builtin_interfaces/msg/Time": time,
        "builtin_interfaces/msg/Duration": {"sec": -3, "nanosec": 250000000},
        "std_msgs/msg/Header": header,
        "std_msgs/msg/ColorRGBA": color,
        "sensor_msgs/msg/Image": {"header": header, "height": 2, "width": 3, "encoding": "rgb8",
                                  "is_bigendian": 0, "step": 9, "data": list(range(10, 28))},
        "sensor_msgs/msg/CompressedImage": compressed,
        "sensor_msgs/msg/RegionOfInterest": roi,
        "sensor_msgs/msg/CameraInfo": {
            "header": header, "height": 480, "width": 640, "distortion_model": "plumb_bob",
            "d": [0.125, -0.25, 0.0, 0.5, -0.0625],
            "k": [600.5, 0.0, 320.25, 0.0, 601.75, 240.5, 0.0, 0.0, 1.0],
            "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "p": [600.5, 0.0, 320.25, -0.5, 0.0, 601.75, 240.5, 0.0, 0.0, 0.0, 1.0, 0.0],
            "binning_x": 1, "binning_y": 2, "roi": roi,
        },
        "geometry_msgs/msg/Vector3": vec,
        "geometry_msgs/msg/Point": point,
        "geometry_msgs/msg/Quaternion": quat,
        "geometry_msgs/msg/Pose": pose,
        "geometry_msgs/msg/PoseStamped": {"header": base_header, "pose": pose},
        "geometry_msgs/msg/Transform": transform,
        "geometry_msgs/msg/TransformStamped": tstamped,
        "geometry_msgs/msg/Twist": twist,
        "geometry_msgs/msg/TwistStamped": {"header": base_header, "twist": twist},
        "geometry_msgs/msg/PointStamped": {"header": header, "point": point},
        "tf2_msgs/msg/TFMessage": {"transforms": [tstamped, tstamped | {"child_frame_id": "tgt"}]},
        "visualization_msgs/msg/UVCoordinate": {"u": 0.25, "v": 0.75},
        "visualization_msgs/msg/MeshFile": {"filename": "a.stl", "data": [1, 2, 3, 4, 5]},
        "visualization_msgs/msg/Marker": marker,
        "visualization_msgs/msg/MarkerArray": {"markers": [marker, marker2]},
        "pourit_msgs/msg/Feedback": feedback,
    }


def file_stem(typ):
    return typ.replace("/", "__")


def same(a, b, path="msg"):
    """The differences between two JSON-like values (floats compared in f32 when either side
    came from a float32 field is not known here, so exactly: the values are dyadic)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{path}: keys {sorted(a)} != {sorted(b)}"]
        return [d for k in a for d in same(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in same(x, y, f"{path}[{i}]")]
    if isinstance(a, float) or isinstance(b, float):
        if not (math.isclose(float(a), float(b), rel_tol=0, abs_tol=0) or float(a) == float(b)):
            return [f"{path}: {a!r} != {b!r}"]
        return []
    if a != b:
        return [f"{path}: {a!r} != {b!r}"]
    return []


def generate():
    ts = typestore()
    vals = values()
    FIXTURES.mkdir(parents=True, exist_ok=True)
    hashes, msgdefs = {}, {}
    for typ, value in vals.items():
        msg = build(ts, typ, value)
        assert same(to_plain(ts, typ, msg), value) == [], typ
        (FIXTURES / f"{file_stem(typ)}.cdr").write_bytes(bytes(ts.serialize_cdr(msg, typ)))
        (FIXTURES / f"{file_stem(typ)}.be.cdr").write_bytes(
            bytes(ts.serialize_cdr(msg, typ, little_endian=False)))
        hashes[typ] = ts.hash_rihs01(typ)
        msgdefs[typ] = ts.generate_msgdef(typ, ros_version=2)[0]
    (FIXTURES / "values.json").write_text(json.dumps(vals, indent=1) + "\n")
    (FIXTURES / "hashes.json").write_text(json.dumps(hashes, indent=1) + "\n")
    (FIXTURES / "msgdefs.json").write_text(json.dumps(msgdefs, indent=1) + "\n")
    print(f"wrote {len(vals)} types to {FIXTURES}")


def check(rust_dir):
    """rosbags decodes what the Rust side wrote: every message equals Rust's own values and the
    reference values."""
    ts = typestore()
    reference = values()
    rust_values = json.loads((rust_dir / "values.json").read_text())
    problems = []
    if sorted(rust_values) != sorted(reference):
        problems.append(f"types: {sorted(rust_values)} != {sorted(reference)}")
    for typ in reference:
        data = (rust_dir / f"{file_stem(typ)}.cdr").read_bytes()
        try:
            decoded = to_plain(ts, typ, ts.deserialize_cdr(data, typ))
        except Exception as e:  # noqa: BLE001 - report and go on
            problems.append(f"{typ}: rosbags cannot decode the Rust bytes: {e!r}")
            continue
        problems += [f"{typ} vs rust values: {d}" for d in same(decoded, rust_values.get(typ))]
        problems += [f"{typ} vs reference: {d}" for d in same(decoded, reference[typ])]
    for p in problems:
        print(p, file=sys.stderr)
    print(f"checked {len(reference)} types from {rust_dir}: {len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", type=Path, metavar="DIR", help="decode the Rust side's bytes in DIR")
    args = ap.parse_args()
    sys.exit(check(args.check) if args.check else generate())
