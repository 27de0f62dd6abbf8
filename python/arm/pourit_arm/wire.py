"""``pourit.v1.Command`` from its protobuf bytes, decoded by hand (no protobuf at run time).

The message (proto/pourit/v1/pourit.proto)::

    message Vector2 { double x = 1; double y = 2; }
    message Command {
      uint64 stamp_ns = 1;                    string frame_id = 2;
      optional uint64 feedback_stamp_ns = 3;  CommandMode mode = 4;
      HoldReason hold_reason = 5;             InvalidReason invalid_feedback_reason = 6;
      Vector2 velocity_base_xy = 7;           optional Vector2 error_base_xy = 8;
      uint64 deadline_ns = 9;
    }

Decoding follows protobuf's rules: a field that occurs again replaces a scalar and merges into a
message; a field number this decoder does not know, or a known one with another wire type, is
skipped (groups included); enum numbers the .proto does not name are kept as ``"UNKNOWN_<n>"``.
A truncated or malformed payload (a varint running past the end or over 10 bytes, a length past
the end, field number 0, wire type 6 or 7, an unmatched end-group, a frame_id that is not UTF-8)
raises ``WireError`` and nothing else. Pure: bytes in, a ``Command`` out.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

__all__ = ["Command", "WireError", "decode_command", "MODES", "HOLD_REASONS", "INVALID_REASONS"]

#: enum value names without their type prefix, indexed by number (pourit.proto)
MODES = ("UNSPECIFIED", "TRACK", "HOLD")
HOLD_REASONS = ("UNSPECIFIED", "NO_FEEDBACK", "STALE_FEEDBACK", "INVALID_FEEDBACK", "NON_MONOTONIC_TIME")
INVALID_REASONS = ("UNSPECIFIED", "NO_LIQUID", "EMPTY_MASK", "NO_STREAM", "DEGENERATE_GEOMETRY", "NO_SOURCE_POSE",
                   "NO_TARGET_POSE", "STALE_POSE", "UNHEALTHY_POSE", "EXTRAPOLATION_TOO_FAR")

_U64 = (1 << 64) - 1
_MAX_DEPTH = 100  # nested groups, as protobuf's default recursion limit

VARINT, I64, LEN, SGROUP, EGROUP, I32 = 0, 1, 2, 3, 4, 5


class WireError(ValueError):
    """A payload that is not a well-formed ``pourit.v1.Command``; the message says where and why."""


@dataclass(frozen=True)
class Command:
    """A decoded ``pourit.v1.Command`` (ns, metres, m/s; enum names without their prefix)."""

    stamp_ns: int = 0
    deadline_ns: int = 0
    frame_id: str = ""
    feedback_stamp_ns: int | None = None
    mode: str = "UNSPECIFIED"
    hold_reason: str = "UNSPECIFIED"
    invalid_feedback_reason: str = "UNSPECIFIED"
    velocity: tuple = (0.0, 0.0)
    error: tuple | None = None


def enum_name(names: tuple, value: int) -> str:
    return names[value] if 0 <= value < len(names) else f"UNKNOWN_{value}"


def _varint(buf: bytes, pos: int, end: int, what: str) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= end:
            raise WireError(f"Command: truncated varint ({what}) at byte {pos}")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result & _U64, pos
        shift += 7
        if shift >= 70:
            raise WireError(f"Command: varint ({what}) longer than 10 bytes at byte {pos - 10}")


def _int32(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v >= 1 << 31 else v


def _tag(buf: bytes, pos: int, end: int, where: str) -> tuple[int, int, int]:
    """(field number, wire type, position after the tag); ``where``: "" at the top level, else the
    enclosing field's name."""
    at = pos
    sp = f"{where} " if where else ""
    tag, pos = _varint(buf, pos, end, f"{sp}tag")
    if tag > 0xFFFFFFFF:
        raise WireError(f"Command: {sp}tag at byte {at} does not fit 32 bits")
    field, wtype = tag >> 3, tag & 7
    if field == 0:
        raise WireError(f"Command: {sp}field number 0 at byte {at}")
    if wtype in (6, 7):
        raise WireError(f"Command: {sp}field {field} has invalid wire type {wtype} at byte {at}")
    return field, wtype, pos


def _skip(buf: bytes, pos: int, end: int, field: int, wtype: int, where: str, depth: int = 0) -> int:
    """Skips one value of wire type ``wtype`` (a group up to its matching end); ``where``: "" at
    the top level, else the enclosing field's name."""
    what = f"{where} field {field}" if where else f"field {field}"
    if wtype == VARINT:
        return _varint(buf, pos, end, what)[1]
    if wtype == I64 or wtype == I32:
        n = 8 if wtype == I64 else 4
        if end - pos < n:
            raise WireError(f"Command: truncated {n}-byte value ({what}) at byte {pos}")
        return pos + n
    if wtype == LEN:
        n, pos = _varint(buf, pos, end, f"{what} length")
        if n > end - pos:
            raise WireError(f"Command: {what} length {n} runs past the end ({end - pos} bytes left)")
        return pos + n
    if wtype == SGROUP:
        if depth >= _MAX_DEPTH:
            raise WireError(f"Command: groups nested deeper than {_MAX_DEPTH} ({what})")
        while True:
            if pos >= end:
                raise WireError(f"Command: group {what} not closed before the end")
            f, w, pos = _tag(buf, pos, end, f"group {what}")
            if w == EGROUP:
                if f != field:
                    raise WireError(f"Command: group {what} closed by end-group {f}")
                return pos
            pos = _skip(buf, pos, end, f, w, where, depth + 1)
    raise WireError(f"Command: unexpected end-group ({what}) at byte {pos}")


def _vector2(buf: bytes, pos: int, end: int, xy: tuple, name: str) -> tuple:
    """A Vector2 in ``buf[pos:end]`` parsed onto ``xy`` (protobuf merges repeated occurrences)."""
    x, y = xy
    while pos < end:
        f, w, pos = _tag(buf, pos, end, name)
        if f in (1, 2) and w == I64:
            if end - pos < 8:
                raise WireError(f"Command: truncated double {name}.{'xy'[f - 1]} at byte {pos}")
            v = struct.unpack_from("<d", buf, pos)[0]
            pos += 8
            if f == 1:
                x = v
            else:
                y = v
        else:
            pos = _skip(buf, pos, end, f, w, name)
    return (x, y)


def decode_command(payload: bytes) -> Command:
    """The ``Command`` in ``payload`` (a ``bytes``-like protobuf encoding); ``WireError`` when it is
    truncated or malformed."""
    try:
        buf = memoryview(payload).tobytes()
    except TypeError:
        raise WireError(f"Command: payload must be bytes, got {type(payload).__name__}") from None
    end = len(buf)
    pos = 0
    stamp = deadline = 0
    frame_id = ""
    fb_stamp = None
    mode = hold = invalid = 0
    velocity = (0.0, 0.0)
    error = None
    while pos < end:
        f, w, pos = _tag(buf, pos, end, "")
        if w == VARINT and f in (1, 3, 4, 5, 6, 9):
            v, pos = _varint(buf, pos, end, f"field {f}")
            if f == 1:
                stamp = v
            elif f == 3:
                fb_stamp = v
            elif f == 4:
                mode = _int32(v)
            elif f == 5:
                hold = _int32(v)
            elif f == 6:
                invalid = _int32(v)
            else:
                deadline = v
        elif w == LEN and f in (2, 7, 8):
            n, pos = _varint(buf, pos, end, f"field {f} length")
            if n > end - pos:
                raise WireError(f"Command: field {f} length {n} runs past the end ({end - pos} bytes left)")
            if f == 2:
                try:
                    frame_id = buf[pos:pos + n].decode("utf-8")
                except UnicodeDecodeError as e:
                    raise WireError(f"Command: frame_id is not UTF-8 ({e.reason} at byte {pos + e.start})") from None
            elif f == 7:
                velocity = _vector2(buf, pos, pos + n, velocity, "velocity_base_xy")
            else:
                error = _vector2(buf, pos, pos + n, error or (0.0, 0.0), "error_base_xy")
            pos += n
        else:
            pos = _skip(buf, pos, end, f, w, "")
    return Command(stamp_ns=stamp, deadline_ns=deadline, frame_id=frame_id, feedback_stamp_ns=fb_stamp,
                   mode=enum_name(MODES, mode), hold_reason=enum_name(HOLD_REASONS, hold),
                   invalid_feedback_reason=enum_name(INVALID_REASONS, invalid), velocity=velocity, error=error)
