"""The Zenoh adapter (the only module that imports zenoh): the simulator is a peer like any camera
driver, pose estimator and robot controller. It listens on a loopback endpoint (the daemon
connects to it, so the simulator's session outlives daemon restarts), publishes the daemon's
inputs under ``<prefix>/<robot_id>/`` with the session format's encodings
(``application/protobuf;<schema>``) and collects ``command`` and ``feedback``.

Every put is express with blocking congestion control: in lockstep nothing may be dropped.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from dataclasses import dataclass

import zenoh

from .messages import SCHEMA, clock, decode_command, decode_feedback

INPUT_KEYS = {"image": "camera/image", "mask": "camera/mask", "calibration": "camera/calibration",
              "tf": "tf/base_from_camera", "source": "pose/source", "target": "pose/target"}
INPUT_SCHEMA = {"image": SCHEMA["image"], "mask": SCHEMA["mask"], "calibration": SCHEMA["calibration"],
                "tf": SCHEMA["tf"], "source": SCHEMA["tf"], "target": SCHEMA["tf"]}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Received:
    kind: str  # "command" | "feedback"
    wall_s: float  # time.monotonic() at arrival
    payload: bytes
    msg: dict


class ZenohLink:
    def __init__(self, endpoint: str, prefix: str = "pourit/v1", robot_id: str = "robot1"):
        self.endpoint = endpoint
        self.base = f"{prefix}/{robot_id}"
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self._cv = threading.Condition()
        self._inbox: list[Received] = []
        self._enc = {k: zenoh.Encoding(f"application/protobuf;{s}") for k, s in INPUT_SCHEMA.items()}
        self._clock_enc = zenoh.Encoding("application/protobuf;google.protobuf.Timestamp")
        self._subs = [self.session.declare_subscriber(f"{self.base}/command", self._on_command),
                      self.session.declare_subscriber(f"{self.base}/feedback", self._on_feedback)]

    # -- inbound
    def _push(self, kind: str, payload: bytes, decode):
        try:
            msg = decode(payload)
        except Exception as e:  # a malformed message is recorded, not fatal
            msg = {"error": str(e)}
        with self._cv:
            self._inbox.append(Received(kind, time.monotonic(), payload, msg))
            self._cv.notify_all()

    def _on_command(self, sample):
        self._push("command", sample.payload.to_bytes(), decode_command)

    def _on_feedback(self, sample):
        self._push("feedback", sample.payload.to_bytes(), decode_feedback)

    def take(self) -> list[Received]:
        """Everything received since the last call, in arrival order."""
        with self._cv:
            out, self._inbox = self._inbox, []
        return out

    def wait_for(self, pred, timeout_s: float) -> bool:
        """Wait until some received item (not yet taken) satisfies ``pred``."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                if any(pred(r) for r in self._inbox):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)

    # -- outbound
    def put(self, kind: str, payload: bytes):
        self.session.put(f"{self.base}/{INPUT_KEYS[kind]}", payload, encoding=self._enc[kind],
                         congestion_control=zenoh.CongestionControl.BLOCK, express=True)

    def put_clock(self, stamp_ns: int):
        """The simulated time on ``clock`` (a daemon started with ``--clock sim`` follows it)."""
        self.session.put(f"{self.base}/clock", clock(stamp_ns), encoding=self._clock_enc,
                         congestion_control=zenoh.CongestionControl.BLOCK, express=True)

    def daemon_alive(self, timeout_s: float = 1.0) -> bool:
        try:
            return any(r.ok is not None for r in self.session.liveliness().get(f"{self.base}/alive", timeout=timeout_s))
        except zenoh.ZError:
            return False

    def wait_alive(self, timeout_s: float, proc=None) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if proc is not None and proc.poll() is not None:
                return False
            if self.daemon_alive(0.5):
                return True
            time.sleep(0.05)
        return False

    def status(self, timeout_s: float = 2.0) -> dict | None:
        for reply in self.session.get(f"{self.base}/status", timeout=timeout_s):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        return None

    def close(self):
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.session.close()
