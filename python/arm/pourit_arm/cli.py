"""``pourit-arm``: the arm side on the command line.

    pourit-arm watch --robot-id robot1 [--prefix pourit/v1] [--zenoh-config FILE] [--mode client|peer]
        [--connect EP]... [--listen EP]... [--multicast-scouting] [--clock synced|arrival]
        [--max-lifetime-ms 1000] [--drift-ppm 200] [--poll-hz 200] [--resubscribe-s 1] [--jsonl OUT] [--duration S]

``watch`` runs an ``ArmClient`` and writes one JSON line per received command, per liveliness
change and per order change to ``--jsonl`` (default: standard output), then, at SIGINT, SIGTERM or
after ``--duration`` seconds, a summary line (the counters) to standard output (and to the
``--jsonl`` file). It is "the arm" of fault-injection tests: the lines say what an arm would have
done and when. Exit 0; 2 for a bad argument or Zenoh configuration.

Lines (times in ns: ``wall_ns`` = time.time_ns(), ``monotonic_ns`` = time.monotonic_ns(), ``now_ns``
= the gate's clock, i.e. one of the two):

    {"kind": "command", "wall_ns", "monotonic_ns", "now_ns", "stamp_ns", "deadline_ns", "mode", "hold_reason",
     "velocity", "decision": "accepted" | "rejected", "reason": null | <reason> | "undecodable",
     "local_deadline_ns", "error"}
    {"kind": "daemon", "wall_ns", "monotonic_ns", "now_ns", "alive"}
    {"kind": "order", "wall_ns", "monotonic_ns", "now_ns", "order": "move" | "stop", "reason", "hold_reason",
     "velocity", "until_ns"}
    {"kind": "summary", "robot_id", "clock", "duration_s", "received", "undecodable", "callback_errors", "gate": {...}}
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time

from .gate import Move


class JsonLines:
    """Thread-safe JSON-lines writer, flushed per line (a test may read it while it runs)."""

    def __init__(self, f):
        self.f = f
        self._lock = threading.Lock()

    def write(self, obj: dict):
        line = json.dumps(obj, allow_nan=False, separators=(",", ":"))
        with self._lock:
            self.f.write(line + "\n")
            self.f.flush()


def _finite(v: float):
    return v if math.isfinite(v) else str(v)  # JSON has no NaN or infinity


def command_line(ev) -> dict:
    c, d = ev.command, ev.decision
    out = {"kind": "command", "wall_ns": ev.wall_ns, "monotonic_ns": ev.monotonic_ns, "now_ns": ev.now_ns}
    if c is None:
        out.update(stamp_ns=None, deadline_ns=None, mode=None, hold_reason=None, velocity=None, decision="rejected",
                   reason="undecodable", local_deadline_ns=None, error=ev.error)
    else:
        out.update(stamp_ns=c.stamp_ns, deadline_ns=c.deadline_ns, mode=c.mode, hold_reason=c.hold_reason,
                   velocity=[_finite(v) for v in c.velocity], decision="accepted" if d.accepted else "rejected",
                   reason=d.reason, local_deadline_ns=d.local_deadline_ns, error=None)
    return out


def order_line(ch) -> dict:
    o = ch.order
    out = {"kind": "order", "wall_ns": ch.wall_ns, "monotonic_ns": ch.monotonic_ns, "now_ns": ch.now_ns}
    if isinstance(o, Move):
        out.update(order="move", reason=None, hold_reason=None, velocity=[o.vx, o.vy], until_ns=o.until_ns)
    else:
        out.update(order="stop", reason=o.reason, hold_reason=o.hold_reason, velocity=None, until_ns=None)
    return out


def daemon_line(ev) -> dict:
    return {"kind": "daemon", "wall_ns": ev.wall_ns, "monotonic_ns": ev.monotonic_ns, "now_ns": ev.now_ns, "alive": ev.alive}


def _positive(kind):
    def parse(s):
        v = kind(s)
        if not (v > 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"must be > 0, got {s}")
        return v
    return parse


def _nonnegative_int(s):
    v = int(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s}")
    return v


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pourit-arm", description="The arm side of pourit's command lifetime contract (docs/arm.md)")
    sub = p.add_subparsers(dest="command", required=True)
    w = sub.add_parser("watch", help="act as the arm: log every command's decision and every order change as JSON lines")
    w.add_argument("--robot-id", required=True)
    w.add_argument("--prefix", default="pourit/v1")
    w.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 file (endpoints, credentials)")
    w.add_argument("--mode", choices=["client", "peer"], help="Zenoh mode (default peer, or the file's)")
    w.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="endpoint to connect to (repeatable; default tcp/127.0.0.1:7447 without --zenoh-config/--listen)")
    w.add_argument("--listen", action="append", default=[], metavar="EP", help="endpoint to listen on (repeatable; default none)")
    w.add_argument("--multicast-scouting", action="store_true", help="turn multicast discovery on (off by default)")
    w.add_argument("--clock", choices=["synced", "arrival"], default="synced",
                   help="synced: the arm's clock agrees with the stamps' (chrony/PTP); arrival: no sync (docs/arm.md)")
    w.add_argument("--max-lifetime-ms", type=_positive(int), default=1000)
    w.add_argument("--drift-ppm", type=_nonnegative_int, default=200)
    w.add_argument("--poll-hz", type=_positive(float), default=200.0)
    w.add_argument("--resubscribe-s", type=float, default=1.0,
                   help="declare the subscribers again while the daemon's token is missing this long (0: never)")
    w.add_argument("--jsonl", metavar="OUT", help="write the JSON lines here (default: standard output)")
    w.add_argument("--duration", type=_positive(float), metavar="S", help="stop after S seconds (default: at SIGINT/SIGTERM)")
    return p


def watch(a) -> int:
    from .client import ArmClient

    out_file = open(a.jsonl, "w") if a.jsonl and a.jsonl != "-" else None
    lines = JsonLines(out_file or sys.stdout)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    t0 = time.monotonic()
    try:
        client = ArmClient(a.robot_id, a.prefix, config_file=a.zenoh_config, mode=a.mode, connect=a.connect, listen=a.listen,
                           multicast_scouting=True if a.multicast_scouting else None, clock=a.clock,
                           max_lifetime_ms=a.max_lifetime_ms, drift_ppm=a.drift_ppm, poll_hz=a.poll_hz, resubscribe_s=a.resubscribe_s,
                           on_order=lambda ch: lines.write(order_line(ch)), on_command=lambda ev: lines.write(command_line(ev)),
                           on_daemon=lambda ev: lines.write(daemon_line(ev)))
    except Exception as e:  # zenoh.ZError (bad file, endpoint), ValueError (robot id)
        print(f"pourit-arm watch: {e}", file=sys.stderr)
        if out_file:
            out_file.close()
        return 2
    try:
        stop.wait(a.duration)
    finally:
        client.close()
    summary = {"kind": "summary", "robot_id": a.robot_id, "clock": a.clock, "duration_s": time.monotonic() - t0, **client.stats()}
    if out_file:
        lines.write(summary)
        out_file.close()
    print(json.dumps(summary, separators=(",", ":")), flush=True)
    return 0


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    if a.command == "watch":
        return watch(a)
    return 2  # pragma: no cover (argparse requires a command)


if __name__ == "__main__":
    sys.exit(main())
