"""The secure deployment modes on loopback: the shipped config/zenoh-secure.json5 (mutual TLS and
access control by certificate name) and config/zenoh-usrpwd.json5 (username/password and access
control by user), with credentials from scripts/make-zenoh-credentials.sh.

Judged from the outside: a peer's connection attempt, what the daemon's status says it received
(queried by an allowed reader) and what a robot-side subscriber receives.

- a peer without a certificate, or with one from another CA, cannot connect;
- an authenticated peer that is not allowed to (CN/user "intruder") publishes the sample session's
  inputs and puts on `command`: the daemon receives none of the inputs, and the robot's subscriber
  receives the daemon's commands but not the intruder's;
- the camera may publish only camera/**, the pose estimator only pose/** and tf/**: each publishing
  every input gets only its own through; together they drive the daemon (processed frames,
  TRACK commands), and the example subscriber (python/examples/subscriber.py) prints them over TLS;
- usrpwd: a wrong password or none cannot connect; the right one can;
- a daemon whose configuration requires security it would not get refuses to start (exit 2).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rust_tools import REPO, binary, ort_library
from test_daemon import EXAMPLE, finish, free_port
from test_sessions import SAMPLE, run

zenoh = pytest.importorskip("zenoh")

BASE = "pourit/v1/robot1"
SCRIPT = REPO / "scripts/make-zenoh-credentials.sh"
MARK = b"INTRUDER-COMMAND"


@pytest.fixture(scope="module")
def bins() -> dict:
    return {"daemon": binary("POURIT_DAEMON_RELEASE", "release pourit-daemon binary"),
            "cli": binary("POURIT_CLI_RELEASE", "release pourit-cli binary")}


def credentials(where: Path, tls_port: int, tcp_port: int) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make the test credentials")
    env = dict(os.environ, POURIT_TLS_ENDPOINT=f"tls/127.0.0.1:{tls_port}", POURIT_TCP_ENDPOINT=f"tcp/127.0.0.1:{tcp_port}")
    r = subprocess.run(["bash", str(SCRIPT), str(where / "certs"), "intruder"], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return where / "certs"


def open_client(path: Path, **overrides):
    conf = zenoh.Config.from_file(str(path))
    for k, v in overrides.items():
        conf.insert_json5(k.replace(".", "/"), v)
    return zenoh.open(conf)


def status(session) -> dict:
    for _ in range(20):
        for reply in session.get(f"{BASE}/status", timeout=2.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.2)
    raise AssertionError("no status reply")


def start_daemon(bins, model, where: Path, zenoh_file: str, port_from: str, port_to: str, require: list[str], *extra):
    """The sample's robot.toml pointing at a copy of the shipped Zenoh file (its port replaced),
    run with `where` as the working directory (the file's certs/ paths are relative to it)."""
    text = (REPO / "config" / zenoh_file).read_text()
    assert port_from in text
    (where / zenoh_file).write_text(text.replace(port_from, port_to))
    config = where / f"robot-{zenoh_file}.toml"
    config.write_text((SAMPLE / "robot.toml").read_text() + "\n[zenoh]\n" + f'config_file = "{zenoh_file}"\nlisten = []\n'
                      + f"require = {json.dumps(require)}\naccept_network_calibration = true\n")
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library(), POURIT_LOG="info,zenoh=warn")
    log = open(where / f"daemon-{zenoh_file}.log", "w")
    p = subprocess.Popen([str(bins["daemon"]), "--config", str(config), "--model", str(model), "--threads", "1", *extra],
                         cwd=where, stderr=log, env=env)
    return p, config


def wait_alive(daemon, client: Path, log: Path):
    """An allowed reader's session once the daemon listens and its liveliness token is seen."""
    deadline = time.monotonic() + 60
    reader = None
    while time.monotonic() < deadline and daemon.poll() is None:
        try:
            reader = reader or open_client(client)
            if any(r.ok is not None for r in reader.liveliness().get(f"{BASE}/alive", timeout=1.0)):
                return reader
        except zenoh.ZError:
            pass
        time.sleep(0.3)
    raise AssertionError(f"daemon not alive: {log.read_text()}")


def publish(bins, zconf: Path, *extra, duration=2.5):
    r = run(bins["cli"], "publish", SAMPLE / "session.mcap", "--zenoh-config", zconf, "--warmup", "1", "--duration", str(duration), *extra, timeout=120)
    assert r.returncode == 0, r.stderr
    return r


def delta(after: dict, before: dict) -> dict:
    a, b = after["messages_received"], before["messages_received"]
    return {k: a[k] - b.get(k, 0) for k in a if a[k] - b.get(k, 0)}


@pytest.fixture(scope="module")
def tls(bins, model, tmp_path_factory):
    where = tmp_path_factory.mktemp("tls")
    port = free_port()
    certs = credentials(where, port, free_port())
    daemon, _ = start_daemon(bins, model, where, "zenoh-secure.json5", "tls/127.0.0.1:7447", f"tls/127.0.0.1:{port}", ["mtls", "access_control"])
    out = {"where": where, "certs": certs, "port": port}
    got: list[bytes] = []
    lock = threading.Lock()

    def on_command(s):
        with lock:
            got.append(bytes(s.payload.to_bytes()))

    try:
        reader = wait_alive(daemon, certs / "viewer-tls.json5", where / "daemon-zenoh-secure.json5.log")
        robot = open_client(certs / "robot-tls.json5")
        robot_sub = robot.declare_subscriber(f"{BASE}/command", on_command)
        time.sleep(0.5)

        # The intruder: a certificate from the CA, but no rule lets it publish.
        s0 = status(reader)
        intruder = open_client(certs / "intruder-tls.json5")
        for _ in range(30):
            intruder.put(f"{BASE}/command", MARK)
            intruder.put(f"{BASE}/feedback", MARK)
            time.sleep(0.02)
        publish(bins, certs / "intruder-tls.json5")
        intruder.close()
        time.sleep(0.5)
        s1 = status(reader)
        with lock:
            out["robot_commands"] = list(got)
        out["intruder"] = (s0, s1)

        # Each allowed identity publishes every input; only its own get through.
        publish(bins, certs / "camera-tls.json5")
        time.sleep(0.3)
        s2 = status(reader)
        publish(bins, certs / "pose-estimator-tls.json5")
        time.sleep(0.3)
        s3 = status(reader)
        out["camera_only"] = delta(s2, s1)
        out["pose_only"] = delta(s3, s2)

        # Together they drive the daemon; the example subscriber listens with the robot's cert.
        example = subprocess.Popen([sys.executable, str(EXAMPLE), "--zenoh-config", str(certs / "robot-tls.json5"), "--count", "150", "--duration", "60"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(2.0)
        cam = subprocess.Popen([str(bins["cli"]), "publish", str(SAMPLE / "session.mcap"), "--zenoh-config", str(certs / "camera-tls.json5"),
                                "--only", "camera", "--warmup", "1", "--duration", "4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        publish(bins, certs / "pose-estimator-tls.json5", "--only", "pose", "--only", "tf", duration=4)
        cam.communicate(timeout=60)
        time.sleep(0.5)
        out["together"] = (s3, status(reader))
        out["example"] = finish(example, 70)
        robot_sub.undeclare()
        robot.close()
        reader.close()
    finally:
        daemon.terminate()
        daemon.wait(timeout=30)
    return out


def test_a_peer_without_a_certificate_cannot_connect(tls):
    certs = tls["certs"]
    with pytest.raises(zenoh.ZError):
        open_client(certs / "robot-tls.json5", **{"transport.link.tls.connect_certificate": "null", "transport.link.tls.connect_private_key": "null"})


def test_a_certificate_from_another_ca_cannot_connect(tls, tmp_path):
    rogue = credentials(tmp_path, tls["port"], free_port())  # a new CA, the same names
    with pytest.raises(zenoh.ZError):
        open_client(rogue / "camera-tls.json5")


def test_an_authenticated_peer_that_is_not_allowed_reaches_nothing(tls):
    s0, s1 = tls["intruder"]
    assert delta(s1, s0) == {}, "inputs from the intruder reached the daemon"
    assert s1["frames"]["received"] == s0["frames"]["received"]
    cmds = tls["robot_commands"]
    assert len(cmds) >= 10, "the robot's subscriber received no commands at all (the test would prove nothing)"
    assert MARK not in cmds


def test_each_identity_publishes_only_its_inputs(tls):
    cam, pose = tls["camera_only"], tls["pose_only"]
    assert cam.get("camera/image", 0) > 30 and cam.get("camera/calibration", 0) >= 1, cam
    assert set(cam) <= {"camera/image", "camera/calibration", "camera/mask"}, cam
    assert pose.get("pose/source", 0) > 30 and pose.get("pose/target", 0) > 30, pose
    assert set(pose) <= {"pose/source", "pose/target", "tf/base_from_camera"}, pose


def test_camera_and_pose_estimator_together_drive_the_daemon(tls):
    before, after = tls["together"]
    # What the two identities' inputs did, not how fast this machine is: the images arrived, every
    # one was processed or dropped for a newer one (the latest frame wins; a loaded machine drops
    # more), and frames were processed. How many is speed (docs/benchmarks.md), not asserted.
    got = {k: after["frames"][k] - before["frames"][k] for k in ("received", "processed", "dropped")}
    skipped = sum(after["frames"]["skipped"].values()) - sum(before["frames"]["skipped"].values())
    assert got["received"] > 30, (before["frames"], after["frames"])
    # (at most the frame in flight and the one waiting for it not yet accounted)
    assert got["received"] - 2 <= got["processed"] + got["dropped"] + skipped <= got["received"], (before["frames"], after["frames"])
    assert got["processed"] >= 5, (before["frames"], after["frames"])
    rc, out, err = tls["example"]
    assert rc == 0, err
    lines = [json.loads(x) for x in out.splitlines() if x.strip()]
    kinds = [x["kind"] for x in lines]
    assert kinds[0] == "ready" and "feedback" in kinds, kinds[:5]
    modes = {x.get("mode") for x in lines if x["kind"] == "command"}
    assert any("TRACK" in str(m) for m in modes), modes


@pytest.fixture(scope="module")
def usrpwd(bins, model, tmp_path_factory):
    where = tmp_path_factory.mktemp("usrpwd")
    port = free_port()
    certs = credentials(where, free_port(), port)
    daemon, _ = start_daemon(bins, model, where, "zenoh-usrpwd.json5", "tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}", ["usrpwd", "access_control"])
    out = {"certs": certs, "port": port}
    try:
        reader = wait_alive(daemon, certs / "viewer-usrpwd.json5", where / "daemon-zenoh-usrpwd.json5.log")
        s0 = status(reader)
        publish(bins, certs / "intruder-usrpwd.json5")
        time.sleep(0.3)
        s1 = status(reader)
        publish(bins, certs / "camera-usrpwd.json5", "--only", "camera")
        time.sleep(0.3)
        s2 = status(reader)
        out["intruder"], out["camera"] = delta(s1, s0), delta(s2, s1)
        out["wrong_password"] = None
        try:
            open_client(certs / "camera-usrpwd.json5", **{"transport.auth.usrpwd.password": '"not-the-password"'}).close()
        except zenoh.ZError as e:
            out["wrong_password"] = str(e)
        out["no_password"] = None
        try:
            open_client(certs / "camera-usrpwd.json5", **{"transport.auth.usrpwd.user": "null", "transport.auth.usrpwd.password": "null"}).close()
        except zenoh.ZError as e:
            out["no_password"] = str(e)
        reader.close()
    finally:
        daemon.terminate()
        daemon.wait(timeout=30)
    return out


def test_usrpwd_rejects_wrong_or_missing_passwords(usrpwd):
    assert usrpwd["wrong_password"] is not None, "a wrong password connected"
    assert usrpwd["no_password"] is not None, "a peer without credentials connected"


def test_usrpwd_the_right_password_publishes_what_its_user_may(usrpwd):
    assert usrpwd["intruder"] == {}, usrpwd["intruder"]
    assert usrpwd["camera"].get("camera/image", 0) > 30, usrpwd["camera"]


def test_a_daemon_asked_for_security_it_would_not_get_refuses_to_start(bins, model, tmp_path):
    port = free_port()
    credentials(tmp_path, port, free_port())
    # The secure file, but a plain TCP listen endpoint from the command line.
    daemon, _ = start_daemon(bins, model, tmp_path, "zenoh-secure.json5", "tls/127.0.0.1:7447", f"tls/127.0.0.1:{port}",
                             ["mtls", "access_control"], "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert daemon.wait(timeout=60) == 2
    log = (tmp_path / "daemon-zenoh-secure.json5.log").read_text()
    assert "not TLS" in log and "listen/endpoints" in log, log
    # Required, but the configuration has no TLS at all (robot.toml's default endpoints).
    plain = tmp_path / "plain.toml"
    plain.write_text((SAMPLE / "robot.toml").read_text() + '\n[zenoh]\nrequire = ["mtls"]\n')
    r = subprocess.run([str(bins["daemon"]), "--config", str(plain), "--model", str(model)], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, ORT_DYLIB_PATH=ort_library()))
    assert r.returncode == 2 and "requires mutual TLS" in r.stderr, r.stderr
    # Access control required but not enabled.
    r = subprocess.run([str(bins["daemon"]), "--config", str(plain), "--model", str(model), "--check-config"], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, ORT_DYLIB_PATH=ort_library()))
    assert r.returncode == 2, r.stderr
    acl = tmp_path / "acl.toml"
    acl.write_text((SAMPLE / "robot.toml").read_text() + '\n[zenoh]\nrequire = ["access_control"]\n')
    r = subprocess.run([str(bins["daemon"]), "--config", str(acl), "--model", str(model)], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, ORT_DYLIB_PATH=ort_library()))
    assert r.returncode == 2 and "access_control/enabled" in r.stderr, r.stderr
