"""A rig: one simulator Zenoh session (listening on a loopback port) and, per episode, a fresh
pourit-daemon configured for that episode's cell (its robot.toml) and connected to it."""

from __future__ import annotations

import time
from pathlib import Path

from . import world
from .config import SimConfig
from .daemon import DaemonProcess, robot_toml
from .episode import Events, run_lockstep, run_realtime
from .recorder import SessionRecorder


def episode_robot_toml(ep: world.Episode, cfg: SimConfig) -> str:
    b = ep.base
    return robot_toml(b.K, b.width, b.height, b.base_from_camera, ep.lip_obj, b.target.height, b.target.mouth_radius, cfg)


class Rig:
    def __init__(self, cfg: SimConfig, workdir: Path, robot_id: str = "sim0", port: int | None = None):
        from .link import ZenohLink, free_port

        self.cfg = cfg
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.robot_id = robot_id
        self.endpoint = f"tcp/127.0.0.1:{port or free_port()}"
        self.link = ZenohLink(self.endpoint, robot_id=robot_id)

    def close(self):
        self.link.close()

    def run(self, ep: world.Episode, perception: str, mode: str = "lockstep", record: Path | None = None,
            events: Events | None = None, cfg: SimConfig | None = None, daemon_record: Path | None = None,
            until_s: float | None = None) -> dict:
        """One episode with a fresh daemon; ``until_s`` (lockstep only): run the frames up to this
        simulated time (s) only."""
        cfg = cfg or self.cfg
        if until_s is not None and mode != "lockstep":
            raise ValueError(f"until_s is for lockstep episodes, got mode {mode!r}")
        name = f"{ep.scenario}-{ep.seed}-{ep.index}-{perception}" + ("-dry" if ep.dry else "")
        toml_text = episode_robot_toml(ep, cfg)
        toml_path = self.workdir / f"{name}.toml"
        toml_path.write_text(toml_text)
        rec = SessionRecorder(record, toml_text, ep.summary(), cfg.as_dict()) if record else None
        daemon = None
        try:
            if perception != "open-loop":
                daemon = DaemonProcess(toml_path, self.endpoint, self.robot_id, perception == "oracle", cfg.daemon.threads,
                                       self.workdir / f"{name}.daemon.log", record=daemon_record,
                                       clock_sim=mode == "lockstep" and cfg.daemon.clock == "sim")
                t0 = time.monotonic()
                daemon.start()
                if not self.link.wait_alive(cfg.link.startup_timeout_s, daemon.proc):
                    raise RuntimeError(f"pourit-daemon did not come up within link.startup_timeout_s = "
                                       f"{cfg.link.startup_timeout_s} s:\n{daemon.log_tail()}")
                time.sleep(cfg.link.settle_s)
                self.link.take()
                startup = time.monotonic() - t0
            else:
                startup = 0.0
            if mode == "lockstep":
                res = run_lockstep(ep, cfg, perception, self.link if daemon else None, daemon, rec, events, until_s=until_s)
            elif mode == "realtime":
                res = run_realtime(ep, cfg, perception, self.link if daemon else None, rec)
            else:
                raise ValueError(f"mode must be lockstep or realtime, got {mode!r}")
            res["daemon_startup_s"] = startup
            if daemon is not None:
                rc = daemon.stop()
                res["daemon_exit"] = rc
                daemon = None
            if record:
                res["record"] = str(record)
            return res
        finally:
            if daemon is not None:
                daemon.stop()
            if rec is not None:
                rec.close()
