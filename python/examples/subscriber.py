#!/usr/bin/env python3
"""A robot-side subscriber for pourit-daemon, in Python (eclipse-zenoh from PyPI).

Prints one JSON line per message on `<prefix>/<robot_id>/command` (pourit.v1.Command) and
`<prefix>/<robot_id>/feedback` (pourit.v1.Feedback), decoded with protobuf classes built from the
committed descriptor set proto/pourit/v1/pourit.fds (compiled from proto/pourit/v1/pourit.proto),
or, with --json, the daemon's JSON mirror `<prefix>/<robot_id>/feedback/json` (no protobuf needed).

    python python/examples/subscriber.py --connect tcp/127.0.0.1:7447 --count 100

With a secure daemon (docs/hardening.md), pass the client configuration made for this identity;
it carries the endpoint and the credentials (mutual TLS or username/password):

    python python/examples/subscriber.py --zenoh-config certs/robot-tls.json5 --count 100

A robot controller does the same: act on `command` (mode TRACK: velocity_base_xy in the base frame,
m/s; mode HOLD: stop correcting), and treat silence longer than the timeout as HOLD too.
"""
from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from pathlib import Path

import zenoh

REPO = Path(__file__).resolve().parents[2]
FDS = REPO / "proto/pourit/v1/pourit.fds"


def message_classes(fds_path: Path = FDS) -> dict:
    """pourit.v1 message classes from the descriptor set: {"Feedback": cls, "Command": cls, ...}."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_path.read_bytes())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return {name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"pourit.v1.{name}")) for name in ("Feedback", "Command", "GroundTruth")}


def zenoh_config(connect: list[str], listen: list[str], mode: str | None, multicast: bool, file: str | None = None) -> zenoh.Config:
    """A Zenoh JSON5 file (if given: its mode, endpoints and credentials unless overridden), or
    Zenoh's defaults, with the given settings on top."""
    conf = zenoh.Config.from_file(file) if file else zenoh.Config()
    if mode or not file:
        conf.insert_json5("mode", json.dumps(mode or "peer"))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if multicast or not file:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    return conf


def decode(key: str, encoding: str, payload: bytes, classes: dict | None) -> dict:
    """One received sample as a dict (`kind`, `key`, `encoding`, `received_s` and the message's fields)."""
    from google.protobuf import json_format

    out = {"key": key, "encoding": encoding, "received_s": time.time()}
    if key.endswith("/feedback/json"):
        out.update(kind="feedback_json", **json.loads(payload))
    elif classes is not None and encoding.startswith("application/protobuf"):
        schema = encoding.split(";", 1)[1] if ";" in encoding else ""
        name = schema.rsplit(".", 1)[-1]
        cls = classes.get(name)
        if cls is None or not schema.startswith("pourit.v1."):
            out.update(kind="unknown", schema=schema)
        else:
            msg = cls.FromString(payload)
            out.update(kind=name.lower(), **json_format.MessageToDict(msg, preserving_proto_field_name=True, use_integers_for_enums=False))
    else:
        out.update(kind="unknown")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", action="append", default=[], help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--mode", default=None, help="peer (default without --zenoh-config), client or router")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 configuration file, e.g. a client configuration with TLS certificates")
    ap.add_argument("--multicast-scouting", action="store_true", help="enable multicast scouting (off by default here)")
    ap.add_argument("--prefix", default="pourit/v1")
    ap.add_argument("--robot-id", default="robot1")
    ap.add_argument("--json", action="store_true", help="use the JSON mirror of feedback instead of protobuf")
    ap.add_argument("--count", type=int, default=0, help="stop after this many messages (0: never)")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: never)")
    args = ap.parse_args(argv)

    base = f"{args.prefix.rstrip('/')}/{args.robot_id}"
    classes = message_classes()  # commands are protobuf in both modes
    keys = [f"{base}/command", f"{base}/feedback/json" if args.json else f"{base}/feedback"]
    inbox: queue.Queue = queue.Queue(maxsize=10_000)

    def on_sample(sample) -> None:
        try:
            inbox.put_nowait((str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes()))
        except queue.Full:
            pass

    conf = zenoh_config(args.connect, args.listen, args.mode, args.multicast_scouting, args.zenoh_config)
    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    n = 0
    with zenoh.open(conf) as session:
        subs = [session.declare_subscriber(k, on_sample) for k in keys]
        print(json.dumps({"kind": "ready", "keys": keys}), flush=True)
        while (args.count <= 0 or n < args.count) and (deadline is None or time.monotonic() < deadline):
            try:
                key, enc, payload = inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                line = decode(key, enc, payload, classes)
            except Exception as e:  # a bad payload must not stop a robot's subscriber
                line = {"kind": "undecodable", "key": key, "encoding": enc, "error": str(e)}
            print(json.dumps(line), flush=True)
            n += 1
        for s in subs:
            s.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
