"""An episode as an MCAP session, format v1 (docs/session-format.md): the inputs as published,
the daemon's feedback and commands as received, ``/ground_truth`` (pourit.v1.GroundTruth) per
frame, the episode's robot.toml (``pourit.config``: the calibration and hand-eye the daemon used),
and outside the format (ignored by replay) the simulator's state on ``/sim/state`` (JSON) and the
calibration and hand-eye on ``/sim/camera/calibration`` and ``/sim/tf/base_from_camera`` for
viewers. Log time = publish time = the capture stamp the message describes."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

from . import __version__
from .messages import fds_path

TOPICS = {
    "image": ("/camera/image", "foxglove.CompressedImage"),
    "mask": ("/camera/mask", "foxglove.CompressedImage"),
    # outside the format (replay ignores them): for viewers. The daemon takes calibration and
    # hand-eye from its robot.toml (recorded in pourit.config), and so does replay then; a
    # /camera/calibration or /tf/base_from_camera message would win over it in replay, and its
    # quaternion round trip would differ from robot.toml's matrix in the last bits.
    "calibration": ("/sim/camera/calibration", "foxglove.CameraCalibration"),
    "tf": ("/sim/tf/base_from_camera", "foxglove.FrameTransform"),
    "source": ("/pose/camera_from_source", "foxglove.FrameTransform"),
    "target": ("/pose/camera_from_target", "foxglove.FrameTransform"),
    "ground_truth": ("/ground_truth", "pourit.v1.GroundTruth"),
    "feedback": ("/pourit/feedback", "pourit.v1.Feedback"),
    "command": ("/pourit/command", "pourit.v1.Command"),
}

STATE_SCHEMA = {"type": "object", "title": "pourit_sim.State",
                "description": "simulator state per frame (base frame, SI units)"}


class SessionRecorder:
    def __init__(self, path: Path, robot_toml: str, episode: dict, sim_config: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self.w = Writer(self._f, compression=CompressionType.NONE)
        self.w.start(profile="", library=f"pourit-sim {__version__}")
        fox = {"foxglove.CompressedImage": CompressedImage, "foxglove.CameraCalibration": CameraCalibration,
               "foxglove.FrameTransform": FrameTransform}
        pourit_fds = fds_path().read_bytes()
        schema_ids = {}
        for name, cls in fox.items():
            schema_ids[name] = self.w.register_schema(name=name, encoding="protobuf",
                                                      data=build_file_descriptor_set(cls).SerializeToString())
        for name in ("pourit.v1.GroundTruth", "pourit.v1.Feedback", "pourit.v1.Command"):
            schema_ids[name] = self.w.register_schema(name=name, encoding="protobuf", data=pourit_fds)
        self.channels = {k: self.w.register_channel(topic=t, message_encoding="protobuf", schema_id=schema_ids[s])
                         for k, (t, s) in TOPICS.items()}
        sid = self.w.register_schema(name="pourit_sim.State", encoding="jsonschema", data=json.dumps(STATE_SCHEMA).encode())
        self.channels["state"] = self.w.register_channel(topic="/sim/state", message_encoding="json", schema_id=sid)
        self.w.add_metadata("pourit", {"session_format": "1", "pourit_version": __version__, "producer": "pourit-sim"})
        self.w.add_metadata("pourit.config", {"robot.toml": robot_toml})
        self.w.add_metadata("pourit.sim", {"episode": json.dumps(episode, sort_keys=True),
                                           "config": json.dumps(sim_config, sort_keys=True)})
        self.counts = {k: 0 for k in self.channels}

    def add(self, kind: str, stamp_ns: int, data: bytes):
        self.w.add_message(self.channels[kind], log_time=int(stamp_ns), data=data, publish_time=int(stamp_ns))
        self.counts[kind] += 1

    def add_state(self, stamp_ns: int, state: dict):
        self.add("state", stamp_ns, json.dumps(state, sort_keys=True).encode())

    def add_metadata(self, name: str, data: dict):
        self.w.add_metadata(name, {k: str(v) for k, v in data.items()})

    def close(self):
        if self._f is not None:
            self.w.finish()
            self._f.close()
            self._f = None
