"""Uncompressed camera frames (`foxglove.RawImage` on /camera/image) through replay.

Independent ground truth: the sample session's JPEG frames are decoded once here (Pillow) and
written twice, as lossless PNG (`foxglove.CompressedImage`) and as raw `rgb8` / `bgr8` frames.
The pixels the frame path sees are then the same, so the replayed feedback must be byte-identical;
a raw frame of the wrong size or with too few bytes is skipped with its reason.
"""
from __future__ import annotations

import io
import json

import pytest

from test_sessions import SAMPLE, cli, jsonl, read_raw, replay, write_session  # noqa: F401  (cli: a fixture)

PIL = pytest.importorskip("PIL.Image")
fox_img = pytest.importorskip("foxglove_schemas_protobuf.CompressedImage_pb2")
fox_raw = pytest.importorskip("foxglove_schemas_protobuf.RawImage_pb2")
from google.protobuf import descriptor_pb2  # noqa: E402  (after the skips)


class Schema:
    def __init__(self, name: str, data: bytes):
        self.name, self.encoding, self.data = name, "protobuf", data


def descriptor_set(file) -> bytes:
    out, seen = descriptor_pb2.FileDescriptorSet(), set()

    def add(f):
        if f.name in seen:
            return
        for d in f.dependencies:
            add(d)
        seen.add(f.name)
        p = descriptor_pb2.FileDescriptorProto()
        f.CopyToProto(p)
        out.file.append(p)

    add(file)
    return out.SerializeToString()


RAW = Schema("foxglove.RawImage", descriptor_set(fox_raw.DESCRIPTOR))


def converted(msgs, encoding: str | None, size_change=(0, 0), cut=0):
    """The sample's messages with every image re-encoded: PNG (encoding None) or raw."""
    out = []
    for s, c, m in msgs:
        if c.topic != "/camera/image":
            out.append((s, c, m.log_time, m.data))
            continue
        src = fox_img.CompressedImage.FromString(m.data)
        img = PIL.open(io.BytesIO(src.data)).convert("RGB")
        if encoding is None:
            buf = io.BytesIO()
            img.save(buf, format="PNG")
            msg = fox_img.CompressedImage(timestamp=src.timestamp, frame_id=src.frame_id, format="png", data=buf.getvalue())
            out.append((s, c, m.log_time, msg.SerializeToString()))
            continue
        if size_change != (0, 0):
            img = img.resize((img.width + size_change[0], img.height + size_change[1]))
        rgb = img.tobytes()
        if encoding == "bgr8":
            b = bytearray(rgb)
            b[0::3], b[2::3] = rgb[2::3], rgb[0::3]
            rgb = bytes(b)
        data = rgb[: len(rgb) - cut] if cut else rgb
        msg = fox_raw.RawImage(timestamp=src.timestamp, frame_id=src.frame_id, width=img.width, height=img.height, encoding=encoding, step=img.width * 3, data=data)
        out.append((RAW, c, m.log_time, msg.SerializeToString()))
    return out


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    msgs, meta = read_raw(SAMPLE / "session.mcap")
    return tmp_path_factory.mktemp("raw"), msgs, meta


def test_raw_frames_give_the_same_feedback_as_the_same_pixels_compressed(cli, model, sample):
    tmp, msgs, meta = sample
    results = {}
    for name, enc in [("png", None), ("rgb8", "rgb8"), ("bgr8", "bgr8")]:
        p = tmp / f"{name}.mcap"
        write_session(p, converted(msgs, enc), meta)
        r, out, jl = replay(cli, model, p, tmp, "--threads", "1", "--no-images", name=f"{name}.out")
        assert r.returncode == 0, r.stderr
        results[name] = jl.read_bytes()
        summary = json.loads((tmp / f"{name}.out.summary.json").read_text())
        assert summary["processed"] == 90, summary
        if enc:
            # The output session keeps the raw frames with their schema.
            out_msgs, _ = read_raw(out)
            schemas = {s.name for s, c, _ in out_msgs if c.topic == "/camera/image"}
            assert schemas == {"foxglove.RawImage"}, schemas
    assert results["rgb8"] == results["png"]
    assert results["bgr8"] == results["png"]
    lines = jsonl(tmp / "png.out.jsonl")
    assert sum(x["feedback"]["valid"] for x in lines) >= 50


@pytest.mark.parametrize("change,cut,kind", [((16, 0), 0, "wrong_image_size"), ((0, 0), 100, "corrupt_image")])
def test_bad_raw_frames_are_skipped_with_their_reason(cli, model, sample, change, cut, kind):
    tmp, msgs, meta = sample
    p = tmp / f"bad-{kind}.mcap"
    write_session(p, converted(msgs, "rgb8", change, cut), meta)
    r, _, _ = replay(cli, model, p, tmp, "--threads", "1", "--no-images", name=f"bad-{kind}.out")
    assert r.returncode == 2, r.stderr
    assert f"90 frames skipped: {kind}" in r.stderr, r.stderr
