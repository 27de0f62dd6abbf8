"""What the live view costs the daemon, measured on loopback in one run:

- frame time (the daemon's image received -> feedback published, from `publish --measure`) with
  no viewer vs one connected viewer that reads everything, alternated (A B A B ...);
- resident memory of the daemon while a viewer subscribes to everything and then stops reading for
  STALL seconds (sampled every second), and the drops the daemon counted.

Usage: .venv/bin/python scripts/bench-viewer.py [--seconds 30] [--rounds 2] [--stall 60] [--session S] [--viewers N]
(--session: e.g. a copy with raw rgb8 frames from scripts/make-raw-session.py; --viewers: how many
reading viewers the "with" runs have, default 1.)
Needs the release binaries (cargo build --release -p pourit-cli -p pourit-daemon) and the test
extra (websockets). Results: out/bench-viewer/summary.json.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from foxglove_ws import FoxgloveClient  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Daemon:
    def __init__(self, out: Path, model: str, threads: int, session: Path):
        self.session = session
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.port = free_port()
        self.log = open(out / "daemon.log", "w")
        env = dict(os.environ, POURIT_LOG="warn")
        self.proc = subprocess.Popen([str(REPO / "target/release/pourit-daemon"), "--config", str(REPO / "data/sample/robot.toml"), "--model", model,
                                      "--listen", self.endpoint, "--no-multicast-scouting", "--threads", str(threads), "--viewer", f"127.0.0.1:{self.port}"],
                                     stderr=self.log, env=env)
        time.sleep(2.0)
        assert self.proc.poll() is None, (out / "daemon.log").read_text()

    def publish(self, seconds: float, out_json: Path):
        subprocess.run([str(REPO / "target/release/pourit-cli"), "publish", str(self.session), "--loop", "--duration", str(seconds),
                        "--connect", self.endpoint, "--no-multicast-scouting", "--measure", "--measure-json", str(out_json)],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return json.loads(out_json.read_text())

    def stop(self):
        self.proc.terminate()
        self.proc.wait(30)
        self.log.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="publishing time per measurement")
    ap.add_argument("--rounds", type=int, default=2, help="A/B rounds (no viewer, one viewer)")
    ap.add_argument("--stall", type=float, default=60.0, help="seconds the stalled viewer reads nothing")
    ap.add_argument("--model", default=str(REPO / "models/pourit-lite0.int8.onnx"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=str(REPO / "out/bench-viewer"))
    ap.add_argument("--session", default=str(REPO / "data/sample/session.mcap"), help="the session published in a loop (its frames must fit data/sample/robot.toml)")
    ap.add_argument("--viewers", type=int, default=1, help="reading viewers during the 'with' runs")
    a = ap.parse_args()
    if not os.environ.get("ORT_DYLIB_PATH"):
        os.environ["ORT_DYLIB_PATH"] = sorted(glob.glob(str(REPO / ".venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.*")))[0]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    d = Daemon(out, a.model, a.threads, Path(a.session))
    url = f"ws://127.0.0.1:{d.port}"
    runs = {"none": [], "with": []}
    try:
        for r in range(a.rounds):
            for kind in ("none", "with"):
                clients = [FoxgloveClient(url).start() for _ in range(a.viewers)] if kind == "with" else []
                m = d.publish(a.seconds, out / f"{kind}-{r}.json")
                for client in clients:
                    client.stop()
                if clients:
                    m["viewer_feedback"] = [c.count("/pourit/feedback") for c in clients]
                    m["viewer_images"] = [c.count("/camera/image") for c in clients]
                runs[kind].append(m)
                print(kind, r, "daemon ms", m["daemon_ms"], file=sys.stderr)
        # The stalled viewer.
        base = rss_mb(d.proc.pid)
        stalled = FoxgloveClient(url, read=False).start()
        samples = []
        t0 = time.monotonic()
        pub = subprocess.Popen([str(REPO / "target/release/pourit-cli"), "publish", str(d.session), "--loop", "--duration", str(a.stall),
                                "--connect", d.endpoint, "--no-multicast-scouting", "--measure", "--measure-json", str(out / "stalled.json")],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while pub.poll() is None:
            samples.append((round(time.monotonic() - t0, 1), rss_mb(d.proc.pid)))
            time.sleep(1.0)
        stalled_measure = json.loads((out / "stalled.json").read_text())
        status = subprocess.run([str(REPO / "target/release/pourit-cli"), "status", "--connect", d.endpoint, "--no-multicast-scouting"], capture_output=True, text=True, check=True)
        viewer_stats = json.loads(status.stdout)["daemons"][0]["status"]["viewer"]
        stalled.stop()
    finally:
        d.stop()

    def med(kind, key, q):
        return statistics.median(m[key][q] for m in runs[kind])

    summary = {
        "seconds_per_run": a.seconds, "rounds": a.rounds, "threads": a.threads, "model": Path(a.model).name,
        "session": Path(a.session).name, "viewers": a.viewers,
        "daemon_ms": {k: {"median_of_median": med(k, "daemon_ms", "median"), "median_of_p99": med(k, "daemon_ms", "p99")} for k in runs},
        "feedback_matched": {k: [m.get("feedback_matched") for m in runs[k]] for k in runs},
        "images_published": {k: [m.get("images_published") for m in runs[k]] for k in runs},
        "viewer_feedback": [m.get("viewer_feedback") for m in runs["with"]],
        "stalled": {"seconds": a.stall, "rss_mb_before": base, "rss_mb_max": max(r for _, r in samples), "rss_mb_last": samples[-1][1],
                    "rss_mb_samples": samples, "daemon_ms": stalled_measure["daemon_ms"], "viewer": viewer_stats},
    }
    dm = summary["daemon_ms"]
    summary["ratio_median_with_vs_none"] = dm["with"]["median_of_median"] / dm["none"]["median_of_median"]
    summary["ratio_p99_with_vs_none"] = dm["with"]["median_of_p99"] / dm["none"]["median_of_p99"]
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "stalled"} | {"stalled": {k: v for k, v in summary["stalled"].items() if k != "rss_mb_samples"}}, indent=2))


if __name__ == "__main__":
    main()
