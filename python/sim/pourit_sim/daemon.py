"""The daemon under test: its robot.toml for a simulated episode, and its process.

Binaries and files come from the environment, else from this repository:
``POURIT_DAEMON`` (default ``target/release/pourit-daemon``), ``POURIT_CLI``
(``target/release/pourit-cli``), ``POURIT_MODEL`` (default ``DEFAULT_MODEL``, the shipped int8
model that config/robot.toml names; ``POURIT_MODEL=models/pourit-lite0.onnx`` selects the fp32
one) and ``ORT_DYLIB_PATH`` (default: the library the ``onnxruntime`` wheel ships).
"""

from __future__ import annotations

import glob
import os
import signal
import subprocess
from pathlib import Path

import numpy as np

from .config import SimConfig
from .messages import REPO


def _path(var: str, default: Path, what: str) -> Path:
    p = Path(os.environ.get(var) or default)
    if not p.is_file():
        raise FileNotFoundError(f"{what} not found at {p} (set {var})")
    return p


def daemon_binary() -> Path:
    return _path("POURIT_DAEMON", REPO / "target/release/pourit-daemon", "pourit-daemon")


def cli_binary() -> Path:
    return _path("POURIT_CLI", REPO / "target/release/pourit-cli", "pourit-cli")


#: The shipped model, as config/robot.toml's [model] path: the int8 (static QDQ) quantisation of the
#: fp32 ``models/pourit-lite0.onnx`` (docs/model.md).
DEFAULT_MODEL = REPO / "models/pourit-lite0.int8.onnx"


def model_path() -> Path:
    """The model the daemon runs (``--model``): ``POURIT_MODEL``, else ``DEFAULT_MODEL``."""
    return _path("POURIT_MODEL", DEFAULT_MODEL, "ONNX model")


def ort_library() -> str:
    if os.environ.get("ORT_DYLIB_PATH"):
        return os.environ["ORT_DYLIB_PATH"]
    import onnxruntime

    libs = sorted(x for x in glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), "capi", "libonnxruntime.so*"))
                  if "providers" not in x)
    if not libs:
        raise FileNotFoundError("no libonnxruntime.so in the onnxruntime wheel (set ORT_DYLIB_PATH)")
    return libs[-1]


def _row(r) -> str:
    return "[" + ", ".join(repr(float(x)) for x in r) + "]"


def robot_toml(K: np.ndarray, width: int, height: int, base_from_camera: np.ndarray, pour_lip_source: np.ndarray,
               target_height: float, target_mouth_radius: float, cfg: SimConfig) -> str:
    """The daemon's configuration for a simulated cell: the simulated camera's intrinsics and
    hand-eye, the source's neck point = the rim point the stream leaves from (renderer source
    frame: origin at the centre, +y = neck axis; robot.toml: "where the stream leaves the
    container"), the target's mouth centre [0, 0, h/2] and radius (target frame: origin at the
    centre, z up), the sim config's [control] overrides (none by default: the daemon's gains), the [pose_health]
    limits scaled to the camera rate when `daemon.pose_health_reference_hz` > 0 (default 0: the
    daemon's), and [tracking] enabled (`daemon.tracking`). Every other key keeps its default
    (config/robot.toml)."""
    control = "\n".join(f"{k} = {v!r}" for k, v in cfg.control.overrides().items())
    ref = cfg.daemon.pose_health_reference_hz
    pose_health = "" if ref == 0 else (
        f"[pose_health]\n# DeepIM's limits (10 deg, 0.01 m per frame at {ref:g} Hz) at {cfg.camera.rate_hz:g} Hz\n"
        f"max_mean_rotation_deg = {10.0 * ref / cfg.camera.rate_hz!r}\nmax_mean_translation_m = {0.01 * ref / cfg.camera.rate_hz!r}\n")
    rows = ",\n".join("  " + _row(r) for r in base_from_camera)
    return f"""# Written by pourit-sim for one simulated episode (docs/sim.md); every other key has its
# default (config/robot.toml).

[camera]
fx = {float(K[0, 0])!r}
fy = {float(K[1, 1])!r}
cx = {float(K[0, 2])!r}
cy = {float(K[1, 2])!r}
width = {int(width)}
height = {int(height)}

[hand_eye]
base_from_camera = [
{rows},
]

[source]
# the pouring lip: the rim point the stream leaves from
neck_point_m = {_row(pour_lip_source)}

[target]
mouth_center_m = [0.0, 0.0, {target_height / 2!r}]
mouth_radius_m = {float(target_mouth_radius)!r}

[control]
# the simulator's overrides (sim config [control]); every other key: the daemon's default
{control}

[tracking]
enabled = {"true" if cfg.daemon.tracking else "false"}

{pose_health}
[zenoh]
mode = "peer"
multicast_scouting = false
# The simulator is the camera: it publishes the calibration and hand-eye it renders with. Accept
# them (off by default in the daemon), so that the daemon and a replay of the recorded episode
# see the same inputs.
accept_network_calibration = true
"""


class DaemonProcess:
    """One pourit-daemon connected to the simulator's endpoint."""

    def __init__(self, config_path: Path, endpoint: str, robot_id: str, oracle: bool, threads: int, log_path: Path,
                 record: Path | None = None, clock_sim: bool = False):
        self.args = [str(daemon_binary()), "--config", str(config_path), "--model", str(model_path()),
                     "--connect", endpoint, "--no-multicast-scouting", "--robot-id", robot_id, "--threads", str(threads)]
        if oracle:
            self.args.append("--oracle-mask")
        if clock_sim:
            self.args += ["--clock", "sim"]
        if record is not None:
            self.args += ["--record", str(record)]
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None
        self._log = None

    def start(self):
        from .link import free_port

        env = dict(os.environ, ORT_DYLIB_PATH=ort_library(), POURIT_LOG=os.environ.get("POURIT_LOG", "warn"))
        self._log = open(self.log_path, "a")
        # its own loopback listener (the daemon's default, tcp/127.0.0.1:7447, is one per machine)
        self.listen = f"tcp/127.0.0.1:{free_port()}"
        self.proc = subprocess.Popen(self.args + ["--listen", self.listen], stdout=self._log, stderr=self._log, env=env)
        return self

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self):
        """SIGKILL (the robustness test's crash)."""
        if self.running():
            self.proc.kill()
            self.proc.wait()

    def stop(self, timeout_s: float = 20.0) -> int | None:
        rc = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    rc = self.proc.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    rc = self.proc.wait()
            else:
                rc = self.proc.returncode
        if self._log is not None:
            self._log.close()
            self._log = None
        return rc

    def log_tail(self, n: int = 20) -> str:
        try:
            return "\n".join(Path(self.log_path).read_text().splitlines()[-n:])
        except OSError:
            return ""
