"""The hand-written pourit.v1.Command decoder against protobuf's own, with classes built from the
committed descriptor set proto/pourit/v1/pourit.fds: random messages (unknown fields, repeated
fields, wrong wire types, out-of-range enum numbers), every truncation of them, random bytes."""

from __future__ import annotations

import math
import random
import struct
from pathlib import Path

import pytest

from pourit_arm import wire
from pourit_arm.wire import Command, WireError, decode_command

FDS = Path(__file__).resolve().parents[3] / "proto/pourit/v1/pourit.fds"


@pytest.fixture(scope="module")
def pb():
    """The pourit.v1 descriptor pool's Command class and the enum descriptors."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(FDS.read_bytes())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("pourit.v1.Command"))


def enum_names(pb, field: str) -> tuple:
    e = pb.DESCRIPTOR.fields_by_name[field].enum_type
    prefix = e.values_by_number[0].name.rsplit("UNSPECIFIED", 1)[0]
    return tuple(e.values_by_number[i].name[len(prefix):] for i in range(len(e.values)))


def test_enum_names_are_the_protos(pb):
    assert enum_names(pb, "mode") == wire.MODES
    assert enum_names(pb, "hold_reason") == wire.HOLD_REASONS
    assert enum_names(pb, "invalid_feedback_reason") == wire.INVALID_REASONS


def test_the_decoder_knows_every_field_of_the_message(pb):
    # a field added to the .proto must be added here (and to docs/arm.md)
    assert {f.name: f.number for f in pb.DESCRIPTOR.fields} == {
        "stamp_ns": 1, "frame_id": 2, "feedback_stamp_ns": 3, "mode": 4, "hold_reason": 5, "invalid_feedback_reason": 6,
        "velocity_base_xy": 7, "error_base_xy": 8, "deadline_ns": 9}


def expected(pb, m) -> Command:
    """What the decoder must give for the protobuf message ``m``."""

    def name(field, names):
        v = getattr(m, field)
        return names[v] if 0 <= v < len(names) else f"UNKNOWN_{v}"

    return Command(stamp_ns=m.stamp_ns, deadline_ns=m.deadline_ns, frame_id=m.frame_id,
                   feedback_stamp_ns=m.feedback_stamp_ns if m.HasField("feedback_stamp_ns") else None,
                   mode=name("mode", wire.MODES), hold_reason=name("hold_reason", wire.HOLD_REASONS),
                   invalid_feedback_reason=name("invalid_feedback_reason", wire.INVALID_REASONS),
                   velocity=(m.velocity_base_xy.x, m.velocity_base_xy.y),
                   error=(m.error_base_xy.x, m.error_base_xy.y) if m.HasField("error_base_xy") else None)


def same(a: Command, b: Command) -> bool:
    """Equal, doubles compared bit for bit (NaN payloads, -0.0)."""

    def bits(xy):
        return None if xy is None else struct.pack("<2d", *xy)

    return (a.stamp_ns, a.deadline_ns, a.frame_id, a.feedback_stamp_ns, a.mode, a.hold_reason, a.invalid_feedback_reason) == \
           (b.stamp_ns, b.deadline_ns, b.frame_id, b.feedback_stamp_ns, b.mode, b.hold_reason, b.invalid_feedback_reason) and \
        bits(a.velocity) == bits(b.velocity) and bits(a.error) == bits(b.error)


# -- raw protobuf encoding, for unknown fields and hand-made payloads
def varint(v: int) -> bytes:
    v &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def tag(field: int, wtype: int) -> bytes:
    return varint(field << 3 | wtype)


def random_unknown(rng: random.Random, depth: int = 0) -> bytes:
    """One unknown field (or a known number with another wire type) of any wire type."""
    f = rng.choice([1, 2, 4, 7, 9, 10, 15, 16, 100, 2047, 536_870_911])  # known numbers get a mismatched type below
    known_type = {1: 0, 2: 2, 4: 0, 7: 2, 9: 0}.get(f)
    w = rng.choice([t for t in (0, 1, 2, 3, 5) if t != known_type])
    if w == 3 and depth > 2:
        w = 0
    if w == 0:
        return tag(f, 0) + varint(rng.getrandbits(rng.choice([1, 7, 32, 64])))
    if w == 1:
        return tag(f, 1) + rng.randbytes(8)
    if w == 5:
        return tag(f, 5) + rng.randbytes(4)
    if w == 2:
        body = rng.randbytes(rng.randint(0, 12))
        return tag(f, 2) + varint(len(body)) + body
    inner = b"".join(random_unknown(rng, depth + 1) for _ in range(rng.randint(0, 3)))
    return tag(f, 3) + inner + tag(f, 4)


def random_double(rng: random.Random) -> float:
    return rng.choice([0.0, -0.0, rng.uniform(-1, 1), rng.uniform(-1e300, 1e300), math.inf, -math.inf, math.nan,
                       struct.unpack("<d", rng.randbytes(8))[0]])


def random_message(pb, rng: random.Random) -> bytes:
    m = pb()
    if rng.random() < 0.9:
        m.stamp_ns = rng.choice([rng.getrandbits(64), 1_767_225_600 * 10**9 + rng.getrandbits(40), 1])
    if rng.random() < 0.8:
        m.deadline_ns = rng.choice([rng.getrandbits(64), m.stamp_ns + 200_000_000 if m.stamp_ns < 2**63 else 0])
    if rng.random() < 0.7:
        m.frame_id = rng.choice(["base", "", "é ∂ 漢字 🤖", "x" * rng.randint(100, 300)])
    if rng.random() < 0.5:
        m.feedback_stamp_ns = rng.getrandbits(rng.choice([1, 63, 64]))
    for field, n in (("mode", 3), ("hold_reason", 5), ("invalid_feedback_reason", 10)):
        if rng.random() < 0.8:
            setattr(m, field, rng.choice([rng.randrange(n), rng.randrange(n), n, 1000, -1, -(2**31), 2**31 - 1]))
    if rng.random() < 0.8:
        m.velocity_base_xy.x = random_double(rng)
        if rng.random() < 0.8:
            m.velocity_base_xy.y = random_double(rng)
    if rng.random() < 0.5:
        m.error_base_xy.SetInParent()
        if rng.random() < 0.7:
            m.error_base_xy.x, m.error_base_xy.y = random_double(rng), random_double(rng)
    data = m.SerializeToString()
    # unknown fields between the known ones, repeated known fields (last wins / merge)
    parts = [data]
    for _ in range(rng.choice([0, 0, 1, 3])):
        parts.insert(rng.randint(0, len(parts)), random_unknown(rng))
    if rng.random() < 0.2:
        parts.append(tag(7, 2) + varint(9) + tag(2, 1) + struct.pack("<d", random_double(rng)))  # merges into velocity
    if rng.random() < 0.2:
        parts.append(tag(1, 0) + varint(rng.getrandbits(64)))  # a second stamp_ns wins
    return b"".join(parts)


def decode_both(pb, data: bytes):
    """(protobuf's Command or None when it refuses, ours or None when it raises WireError)."""
    from google.protobuf.message import DecodeError

    try:
        ref = expected(pb, pb.FromString(data))
    except DecodeError:
        ref = None
    try:
        ours = decode_command(data)
    except WireError:
        ours = None
    return ref, ours


def test_random_messages_decode_as_protobuf_decodes_them(pb):
    rng = random.Random(11)
    for _ in range(3000):
        data = random_message(pb, rng)
        ref, ours = decode_both(pb, data)
        assert ref is not None, data.hex()
        assert ours is not None and same(ours, ref), (data.hex(), ours, ref)


def test_every_truncation_fails_or_decodes_as_protobuf_does(pb):
    rng = random.Random(12)
    refused = 0
    for _ in range(300):
        data = random_message(pb, rng)
        for n in range(len(data)):
            ref, ours = decode_both(pb, data[:n])
            assert (ref is None) == (ours is None), (data[:n].hex(), ref, ours)
            if ref is None:
                refused += 1
            else:
                assert same(ours, ref), data[:n].hex()
    assert refused > 1000  # most truncations cut a field


def test_random_bytes_fail_or_decode_as_protobuf_does(pb):
    rng = random.Random(13)
    refused = 0
    for _ in range(20000):
        data = rng.randbytes(rng.randint(0, 24))
        ref, ours = decode_both(pb, data)
        assert (ref is None) == (ours is None), (data.hex(), ref, ours)
        refused += ref is None
        if ref is not None:
            assert same(ours, ref), data.hex()
    assert refused > 1000


def test_a_daemon_command_decodes(pb):
    m = pb(stamp_ns=1_767_225_600_000_000_000, deadline_ns=1_767_225_600_200_000_000, frame_id="base", mode=2, hold_reason=3,
           invalid_feedback_reason=1, feedback_stamp_ns=1_767_225_599_900_000_000)
    m.velocity_base_xy.x, m.velocity_base_xy.y = 0.0, 0.0
    c = decode_command(m.SerializeToString())
    assert c == Command(stamp_ns=1_767_225_600_000_000_000, deadline_ns=1_767_225_600_200_000_000, frame_id="base",
                        feedback_stamp_ns=1_767_225_599_900_000_000, mode="HOLD", hold_reason="INVALID_FEEDBACK",
                        invalid_feedback_reason="NO_LIQUID", velocity=(0.0, 0.0), error=None)
    assert decode_command(b"") == Command()


@pytest.mark.parametrize("data, match", [
    (b"\x08", "truncated varint \\(field 1\\)"),
    (b"\x08" + b"\xff" * 10 + b"\x01", "longer than 10 bytes"),
    (b"\x12\x05base", "field 2 length 5 runs past the end"),
    (b"\x3a\x08\x09" + b"\x00" * 7, "truncated double velocity_base_xy.x"),
    (b"\x00\x01", "field number 0"),
    (b"\x0e", "invalid wire type 6"),
    (b"\x0c", "unexpected end-group \\(field 1\\)"),
    (b"\x5b\x08\x01", "group field 11 not closed"),
    (b"\x5b\x64", "group field 11 closed by end-group 12"),
    (b"\x3a\x01\x0c", "unexpected end-group \\(velocity_base_xy field 1\\)"),
    (b"\x3a\x03\x0b\x08\x01", "group velocity_base_xy field 1 not closed"),
    (b"\x12\x02\xc3\x28", "frame_id is not UTF-8"),
    (b"\x3a\x02\x09\x00", "truncated double"),
    (b"\x3d\x00\x00", "truncated 4-byte value"),
    (b"\x80\x80\x80\x80\x80\x01", "tag at byte 0 does not fit 32 bits"),
])
def test_malformed_payloads_raise_wire_error_naming_the_problem(pb, data, match):
    with pytest.raises(WireError, match=match):
        decode_command(data)
    ref, _ = decode_both(pb, data)
    assert ref is None  # protobuf refuses them too


def test_not_bytes_is_a_wire_error():
    with pytest.raises(WireError, match="must be bytes"):
        decode_command(12)
    assert decode_command(bytearray(b"\x08\x05")).stamp_ns == 5 and decode_command(memoryview(b"\x48\x07")).deadline_ns == 7


def test_deep_groups_are_refused_not_a_recursion_error():
    data = tag(11, 3) * 5000 + tag(11, 4) * 5000
    with pytest.raises(WireError, match="nested deeper"):
        decode_command(data)
