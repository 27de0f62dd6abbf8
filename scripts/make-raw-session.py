#!/usr/bin/env python3
"""Writes a copy of a session whose /camera/image frames are uncompressed `foxglove.RawImage`
(rgb8, decoded here with Pillow), as a camera that publishes raw frames would send them; every
other message is copied as is. For measuring the frame path without image decoding:

    .venv/bin/python scripts/make-raw-session.py data/sample/session.mcap /tmp/raw.mcap
    target/release/pourit-cli bench --session /tmp/raw.mcap     # or replay / publish it
"""
import argparse
import io
import pathlib

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.schema import build_file_descriptor_set
from PIL import Image


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("session", type=pathlib.Path)
    ap.add_argument("out", type=pathlib.Path)
    args = ap.parse_args()
    raw_schema = build_file_descriptor_set(RawImage).SerializeToString()
    with open(args.session, "rb") as f, open(args.out, "wb") as g:
        reader = make_reader(f)
        w = Writer(g)
        w.start(profile="", library="pourit make-raw-session")
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        schemas, channels = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            data = msg.data
            name, sdata = schema.name, schema.data
            if channel.topic == "/camera/image" and schema.name == "foxglove.CompressedImage":
                src = CompressedImage.FromString(msg.data)
                img = Image.open(io.BytesIO(src.data)).convert("RGB")
                data = RawImage(timestamp=src.timestamp, frame_id=src.frame_id, width=img.width, height=img.height,
                                encoding="rgb8", step=img.width * 3, data=img.tobytes()).SerializeToString()
                name, sdata = "foxglove.RawImage", raw_schema
            if name not in schemas:
                schemas[name] = w.register_schema(name, "protobuf", sdata)
            key = (channel.topic, name)
            if key not in channels:
                channels[key] = w.register_channel(channel.topic, "protobuf", schemas[name])
            w.add_message(channels[key], log_time=msg.log_time, data=data, publish_time=msg.publish_time)
        w.finish()
    print(f"{args.out}: raw frames written")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
