#!/usr/bin/env python3
"""Writes a long session for memory measurements: the sample session's inputs repeated with
shifted capture stamps until the file reaches --gb gigabytes (session format v1).

    .venv/bin/python scripts/make-long-session.py --out /tmp/long.mcap --gb 2
    /usr/bin/time -v target/release/pourit-cli info /tmp/long.mcap        # Maximum resident set size
"""
import argparse
import pathlib

from mcap.reader import make_reader
from mcap.writer import Writer

REPO = pathlib.Path(__file__).resolve().parent.parent


def restamp(topic: str, data: bytes, shift: int) -> bytes:
    """The payload with its header stamp moved by `shift` ns (ground truth is left out)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    kind = {"/camera/image": CompressedImage, "/pose/camera_from_source": FrameTransform,
            "/pose/camera_from_target": FrameTransform, "/tf/base_from_camera": FrameTransform}.get(topic)
    if kind is None or shift == 0:
        return data
    m = kind()
    m.ParseFromString(data)
    m.timestamp.FromNanoseconds(m.timestamp.ToNanoseconds() + shift)
    return m.SerializeToString()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--session", default=str(REPO / "data/sample/session.mcap"))
    ap.add_argument("--out", required=True)
    ap.add_argument("--gb", type=float, default=2.0)
    a = ap.parse_args()
    with open(a.session, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        meta = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
    with open(a.session, "rb") as f:
        msgs = [(c.topic, s, m.log_time, m.data) for s, c, m in make_reader(f).iter_messages(log_time_order=True) if c.topic != "/ground_truth"]
    span = msgs[-1][2] - msgs[0][2] + 33_333_333
    target = int(a.gb * (1 << 30))
    with open(a.out, "wb") as out:
        w = Writer(out)
        w.start(profile="", library="pourit make-long-session")
        for name, m in meta:
            w.add_metadata(name, m)
        schema_ids, channel_ids = {}, {}
        for topic, s, _, _ in msgs:
            if topic in channel_ids:
                continue
            if s.id not in schema_ids:
                schema_ids[s.id] = w.register_schema(s.name, s.encoding, s.data)
            channel_ids[topic] = w.register_channel(topic, "protobuf", schema_ids[s.id])
        shift = 0
        while out.tell() < target:
            # Every repetition is a later pass: log times and the payloads' header stamps shift.
            for topic, _, t, data in msgs:
                w.add_message(channel_ids[topic], log_time=t + shift, data=restamp(topic, data, shift), publish_time=t + shift)
            shift += span
        w.finish()
    print(f"{a.out}: {pathlib.Path(a.out).stat().st_size / (1 << 30):.2f} GiB, {shift // span} passes of {len(msgs)} messages")


if __name__ == "__main__":
    main()
