"""Integrity of sessions (docs/session-format.md, "Integrity"): the CRCs MCAP carries, checked
by `pourit-cli info` and `replay` on copies of the committed sample with one byte changed:

* a flipped bit inside an image payload, inside a pose payload, in a chunk header (its CRC
  field: the chunk is corrupt; its time range: only the data-section CRC sees it);
* a file written without CRCs (every CRC field zeroed) is unverifiable, not corrupt;
* default replay skips a corrupt chunk's messages as a counted, named skip (`corrupt_chunk`),
  exit 0; `--strict` exits 2;
* every file the independent reader (the Python `mcap` package, `validate_crcs=True`) rejects
  for a CRC, of a seeded set of mutated copies, pourit reports as corrupt (or unreadable);
* the files pourit writes (replay --out in both formats, make-session) pass that reader's CRC
  checks and carry non-zero chunk CRCs (record and the daemon's recorder use the same
  SessionWriter; crates/pourit-session/tests/mutation.rs checks the writers' CRCs too).

The byte positions are found by walking the file's records here (not with pourit's code).
Runs the release binary POURIT_CLI_RELEASE (missing: skip, or fail under POURIT_REQUIRE_RUST=1).
"""
from __future__ import annotations

import json
import os
import random
import struct
import subprocess
import zlib
from pathlib import Path

import pytest
from rust_tools import REPO, binary, ort_library

SAMPLE = REPO / "data/sample"
stream_reader = pytest.importorskip("mcap.stream_reader")


@pytest.fixture(scope="module")
def cli() -> Path:
    return binary("POURIT_CLI_RELEASE", "release pourit-cli binary")


@pytest.fixture(scope="module")
def model() -> Path:
    p = Path(os.environ.get("POURIT_MODEL", REPO / "models/pourit-lite0.int8.onnx"))
    if not p.exists():
        pytest.skip(f"model {p} not found")
    return p


def run(cli: Path, *args, timeout=300) -> subprocess.CompletedProcess:
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library())
    return subprocess.run([str(cli), *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout)


# ---------------------------------------------------------------------------------------------
# Walking the file's records (independent of pourit's reader).

def records(b: bytes, start=8, end=None):
    """(offset, opcode, body start, body length) of the records in b[start:end]."""
    end = len(b) if end is None else end
    at = start
    while at + 9 <= end:
        op, n = b[at], struct.unpack_from("<Q", b, at + 1)[0]
        if at + 9 + n > end:
            return
        yield at, op, at + 9, n
        at += 9 + n


def chunks(b: bytes):
    """Per chunk: offset, records start/end, and its messages as (topic, data start, data length)."""
    topics, out = {}, []
    for at, op, body, n in records(b):
        if op != 0x06:
            continue
        clen = struct.unpack_from("<I", b, body + 28)[0]
        assert b[body + 32:body + 32 + clen] == b"", "the sample's chunks are uncompressed"
        rstart = body + 32 + clen + 8
        rend = rstart + struct.unpack_from("<Q", b, body + 32 + clen)[0]
        msgs = []
        for _, iop, ib, il in records(b, rstart, rend):
            if iop == 0x04:  # channel: id, schema id, topic
                cid, tl = struct.unpack_from("<H", b, ib)[0], struct.unpack_from("<I", b, ib + 4)[0]
                topics[cid] = b[ib + 8:ib + 8 + tl].decode()
            elif iop == 0x05:  # message: channel, sequence, log time, publish time, data
                msgs.append((topics[struct.unpack_from("<H", b, ib)[0]], ib + 22, il - 22))
        out.append({"offset": at, "body": body, "messages": msgs})
    return out


def python_crc_error(b: bytes) -> str | None:
    """The independent reader's verdict with validate_crcs=True: the CRC error, or None."""
    import io

    try:
        for _ in stream_reader.StreamReader(io.BytesIO(b), validate_crcs=True).records:
            pass
    except stream_reader.CRCValidationError as e:
        return str(e)
    except Exception:  # noqa: BLE001 - any other damage is not a CRC verdict
        return None
    return None


SAMPLE_BYTES = (SAMPLE / "session.mcap").read_bytes()
CHUNKS = chunks(SAMPLE_BYTES)


def flipped(tmp: Path, name: str, at: int, bit: int = 0x10) -> Path:
    b = bytearray(SAMPLE_BYTES)
    b[at] ^= bit
    p = tmp / f"{name}.mcap"
    p.write_bytes(bytes(b))
    return p


def info(cli, p: Path) -> dict:
    r = run(cli, "info", p, "--json")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def replay(cli, model, p: Path, tmp: Path, *extra):
    s = tmp / f"{p.stem}.summary.json"
    r = run(cli, "replay", p, "--model", model, "--threads", "1", "--summary-json", s, *extra)
    return r, (json.loads(s.read_text()) if s.exists() and r.returncode == 0 else None)


def in_chunk(k: int, topic: str) -> int:
    """A byte in the middle of the first `topic` message's data in chunk k."""
    _, start, n = next(m for m in CHUNKS[k]["messages"] if m[0] == topic)
    return start + n // 2


# ---------------------------------------------------------------------------------------------

def test_the_sample_checks_out(cli):
    assert len(CHUNKS) == 3 and python_crc_error(SAMPLE_BYTES) is None
    i = info(cli, SAMPLE / "session.mcap")["integrity"]
    assert not i["corrupt"] and not i["unverifiable"] and i["problems"] == []
    assert i["checks"]["chunks"] == i["checks"]["chunks_ok"] == 3
    assert i["checks"]["data_section"] == {"state": "ok"} and i["checks"]["summary_section"] == {"state": "ok"}


@pytest.mark.parametrize("topic", ["/camera/image", "/pose/camera_from_source"])
def test_flipped_bit_in_a_payload_skips_its_chunk(cli, model, tmp_path, topic):
    p = flipped(tmp_path, topic.strip("/").replace("/", "_"), in_chunk(1, topic))
    assert python_crc_error(p.read_bytes()) is not None
    lost = {}
    for t, _, _ in CHUNKS[1]["messages"]:
        lost[t] = lost.get(t, 0) + 1
    i = info(cli, p)["integrity"]
    assert i["corrupt"] and i["messages_lost"] == len(CHUNKS[1]["messages"]) and i["images_lost"] == lost["/camera/image"]
    [c] = i["checks"]["corrupt_chunks"]
    assert c["index"] == 1 and c["offset"] == CHUNKS[1]["offset"] and c["by_topic"] == lost
    assert c["problem"]["kind"] == "crc_mismatch"
    text = run(cli, "info", p).stdout
    assert "CORRUPT chunk 1" in text and "CRC mismatch" in text and "nothing missing\n" not in text

    r, s = replay(cli, model, p, tmp_path)
    assert r.returncode == 0, r.stderr
    frames = lost["/camera/image"]
    assert s["skipped"] == {"corrupt_chunk": frames}
    assert s["processed"] == 90 - frames and s["images"] == 90 - frames
    ig = s["integrity"]
    assert (ig["corrupt_chunks"], ig["messages_lost_to_corruption"], ig["frames_lost_to_corruption"]) == (1, len(CHUNKS[1]["messages"]), frames)
    assert "CORRUPT chunk 1" in r.stderr and "frames" in r.stderr

    r, _ = replay(cli, model, p, tmp_path, "--strict")
    assert r.returncode == 2 and "corrupt (--strict)" in r.stderr, r.stderr


def test_flipped_bit_in_a_chunk_header(cli, model, tmp_path):
    body = CHUNKS[2]["body"]
    # uncompressed_crc (header byte 24): the chunk no longer matches its CRC.
    p = flipped(tmp_path, "chunk_crc", body + 24, 0x01)
    assert python_crc_error(p.read_bytes()) is not None
    i = info(cli, p)["integrity"]
    assert [c["index"] for c in i["checks"]["corrupt_chunks"]] == [2]
    r, s = replay(cli, model, p, tmp_path)
    assert r.returncode == 0 and s["integrity"]["corrupt_chunks"] == 1 and s["skipped"]["corrupt_chunk"] > 0
    # message_end_time (header byte 8): only the data-section CRC covers it; no message is lost,
    # but the file is reported and --strict refuses it.
    p = flipped(tmp_path, "chunk_time", body + 8, 0x01)
    i = info(cli, p)["integrity"]
    assert i["corrupt"] and i["messages_lost"] == 0 and i["checks"]["data_section"]["state"] == "mismatch"
    r, s = replay(cli, model, p, tmp_path)
    assert r.returncode == 0 and s["processed"] == 90 and s["skipped"] == {}
    assert "data section CRC mismatch" in r.stderr
    r, _ = replay(cli, model, p, tmp_path, "--strict")
    assert r.returncode == 2, r.stderr


def without_crcs(b: bytes) -> bytes:
    """The sample as a writer without CRCs would have written it: every CRC field 0."""
    b = bytearray(b)
    for at, op, body, n in records(b):
        if op == 0x06:
            b[body + 24:body + 28] = bytes(4)
        elif op == 0x0F:
            b[body:body + 4] = bytes(4)
        elif op == 0x02:
            b[body + 16:body + 20] = bytes(4)
    return bytes(b)


def test_file_written_without_crcs_is_unverifiable(cli, model, tmp_path):
    p = tmp_path / "nocrc.mcap"
    p.write_bytes(without_crcs(SAMPLE_BYTES))
    assert python_crc_error(p.read_bytes()) is None
    i = info(cli, p)["integrity"]
    assert not i["corrupt"] and i["unverifiable"]
    assert i["checks"]["unverifiable_chunks"] == [0, 1, 2]
    assert i["checks"]["data_section"] == {"state": "unverifiable"} and i["checks"]["summary_section"] == {"state": "unverifiable"}
    assert "unverifiable (written without CRCs)" in run(cli, "info", p).stdout
    r, s = replay(cli, model, p, tmp_path, "--strict")
    assert r.returncode == 0 and s["processed"] == 90 and s["integrity"]["unverifiable_chunks"] == 3
    assert "unverifiable" in r.stderr


def mutate(rng: random.Random, b: bytes) -> bytes:
    """Bit flips, overwritten length-like fields, cuts, duplicated and swapped byte ranges."""
    b = bytearray(b)
    for _ in range(rng.randint(1, 24) if rng.random() < 0.3 else rng.randint(1, 3)):
        at = rng.randrange(len(b))
        kind = rng.randrange(6)
        if kind <= 1:
            b[at] ^= 1 << rng.randrange(8)
        elif kind == 2:
            v = rng.choice([rng.randrange(64), rng.getrandbits(64), 2**64 - 1])
            w = rng.choice([4, 8])
            b[at:at + w] = v.to_bytes(8, "little")[:w]
        elif kind == 3:
            del b[at:]
        elif kind == 4:
            n = rng.randrange(1, 4096)
            b[at:at] = b[at:at + n]
        else:
            n = rng.randrange(1, 2048)
            j = rng.randrange(len(b))
            if at + n <= len(b) and j + n <= len(b):
                x, y = bytes(b[at:at + n]), bytes(b[j:j + n])
                b[at:at + n], b[j:j + n] = y, x
        if not b:
            break
    return bytes(b)


def test_every_crc_failure_the_independent_reader_sees_is_reported(cli, tmp_path):
    rng = random.Random(20240611)
    flagged = 0
    for k in range(60):
        b = mutate(rng, SAMPLE_BYTES)
        if python_crc_error(b) is None:
            continue
        flagged += 1
        p = tmp_path / f"m{k}.mcap"
        p.write_bytes(b)
        r = run(cli, "info", p, "--json")
        assert "panicked" not in r.stderr and r.returncode in (0, 2), r.stderr
        if r.returncode == 2:
            continue  # not readable as a session at all: named as such
        i = json.loads(r.stdout)
        assert i["integrity"]["corrupt"] or i["read_error"], f"case {k}: Python says {python_crc_error(b)}, pourit: {i['integrity']}"
    assert flagged >= 20, flagged


def check_crcs_written(f: Path):
    """The independent reader's CRC checks pass, every chunk CRC is non-zero, the data-section CRC
    is the file's."""
    b = f.read_bytes()
    assert python_crc_error(b) is None, f
    cs = [body for at, op, body, n in records(b) if op == 0x06]
    assert cs and all(struct.unpack_from("<I", b, body + 24)[0] != 0 for body in cs), f
    ends = [body for at, op, body, n in records(b) if op == 0x0F]
    assert ends and struct.unpack_from("<I", b, ends[0])[0] == zlib.crc32(b[:ends[0] - 9]), f


def test_make_session_writes_crcs(cli, tmp_path):
    from conftest import examples_dir

    d = examples_dir()
    if not os.path.isdir(d):
        pytest.skip(f"real example frames not available at {d} (set POURIT_EXAMPLES)")
    out = tmp_path / "real.mcap"
    r = run(cli, "make-session", "--frames", d, "--out", out)
    assert r.returncode == 0, r.stderr
    check_crcs_written(out)


def test_pourit_writes_crcs(cli, model, tmp_path):
    out = tmp_path / "out.mcap"
    r = run(cli, "replay", SAMPLE / "session.mcap", "--model", model, "--threads", "1", "--out", out, "--no-images")
    assert r.returncode == 0, r.stderr
    bag = tmp_path / "bag"
    r = run(cli, "replay", SAMPLE / "session.mcap", "--model", model, "--threads", "1", "--out", bag, "--out-format", "ros2", "--no-images")
    assert r.returncode == 0, r.stderr
    files = [out, *bag.glob("*.mcap")]
    assert len(files) == 2
    for f in files:
        check_crcs_written(f)
