"""The fleet's Zenoh router for the tests: the real `zenohd` binary when it is installed
(`scripts/setup.sh --zenohd` builds it into .tools/bin; `POURIT_ZENOHD` names another), else the
router-mode session of the same engine in scripts/zenoh-router.py. Both take the shipped
config/fleet files unchanged; `--listen` / `--connect` replace the file's endpoints.

Faults are injected on the process as an operator would see them: SIGKILL (a crash), SIGSTOP /
SIGCONT (a stalled router: its sockets stay open, the kernel keeps accepting bytes, nothing is
read or forwarded)."""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts/zenoh-router.py"


def zenohd_path() -> Path | None:
    """The zenohd binary to test against, if any."""
    env = os.environ.get("POURIT_ZENOHD")
    if env:
        return Path(env)
    local = REPO / ".tools/bin/zenohd"
    if local.exists():
        return local
    found = shutil.which("zenohd")
    return Path(found) if found else None


def kinds() -> list[str]:
    """The router kinds available here: always the in-process engine, zenohd when installed."""
    return ["engine"] + (["zenohd"] if zenohd_path() else [])


def default_kind() -> str:
    """zenohd when installed (the real thing), else the engine."""
    return "zenohd" if zenohd_path() else "engine"


def _port_of(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1].split("#")[0].split("?")[0])


def listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Router:
    """One router process (kind "zenohd" or "engine") from `config`, started in `cwd` (relative
    paths in the file resolve there)."""

    def __init__(self, kind: str, config: Path, cwd: Path, listen: str, connect: list[str] | None = None, log_name: str = "router.log"):
        self.kind, self.config, self.cwd, self.listen, self.connect = kind, config, cwd, listen, list(connect or [])
        self.log = cwd / log_name
        self.proc: subprocess.Popen | None = None

    def command(self) -> list[str]:
        if self.kind == "zenohd":
            exe = zenohd_path()
            assert exe is not None, "zenohd is not installed"
            cmd = [str(exe), "-c", str(self.config), "-l", self.listen]
            for e in self.connect:
                cmd += ["-e", e]
            return cmd
        cmd = [sys.executable, str(SCRIPT), "--config", str(self.config), "--listen", self.listen]
        for e in self.connect:
            cmd += ["--connect", e]
        return cmd

    def start(self, timeout: float = 30.0) -> float:
        """Starts the router; returns the time (time.time()) it was seen listening."""
        env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "warn"))
        self.proc = subprocess.Popen(self.command(), cwd=self.cwd, stdout=open(self.log, "a"), stderr=subprocess.STDOUT, env=env)
        port = _port_of(self.listen)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.kind} router exited ({self.proc.returncode}):\n{self.log.read_text()[-3000:]}")
            if listening(port):
                return time.time()
            time.sleep(0.005)
        raise AssertionError(f"{self.kind} router not listening on {self.listen} after {timeout} s:\n{self.log.read_text()[-3000:]}")

    def kill(self) -> float:
        assert self.proc is not None
        self.proc.kill()
        t = time.time()
        self.proc.wait()
        return t

    def stall(self) -> float:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGSTOP)
        return time.time()

    def resume(self) -> float:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGCONT)
        return time.time()

    def stop(self):
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGCONT)
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
