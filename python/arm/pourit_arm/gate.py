"""The command gate: which ``pourit.v1.Command`` may act on the arm, and what the arm does now
(docs/arm.md, "The contract").

Pure and clock-free: time comes in as integer nanoseconds on the arm's clock (``now_ns``); no
threads, no I/O. ``CommandGate.offer`` decides on one command, ``CommandGate.daemon`` takes the
daemon's liveliness, ``CommandGate.poll`` gives the order for an instant:

- ``offer(cmd, now_ns) -> Decision``: accepted, or rejected with the first reason that applies:
  ``malformed`` (mode not TRACK/HOLD, a non-finite velocity), ``no_deadline`` (deadline_ns == 0
  or before stamp_ns), ``lifetime_too_long`` (deadline_ns - stamp_ns > max_lifetime_ms),
  ``daemon_lost`` (the daemon's liveliness token is known withdrawn), ``expired`` (the local
  deadline <= now_ns), ``older`` (stamp_ns < the stamp of the last accepted command; equal
  stamps are accepted). Accepting makes the command the current one.
- the local deadline: ``deadline_ns`` when ``clock = "synced"``; ``deadline_ns + baseline`` when
  ``clock = "arrival"``, with ``baseline = min(baseline + rise, now_ns - stamp_ns)`` updated
  by every command that passed the first three checks (before the daemon_lost and expiry
  checks), ``rise = (now_ns - t_last) * drift_ppm // 1_000_000`` (integer arithmetic, 0 when
  now_ns < t_last), ``t_last`` the previous update's now_ns; the first such command sets it.
- ``poll(now_ns) -> Order``: ``Stop("daemon_lost")``, ``Stop("no_command")``,
  ``Stop("expired")`` (now_ns >= local deadline), ``Stop("hold", hold_reason)``, else
  ``Move(vx, vy, until_ns=local deadline)``, in that order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

__all__ = ["GateConfig", "CommandGate", "Decision", "Move", "Stop", "Order", "Current", "REASONS", "STOP_REASONS",
           "GateConfigError"]

#: rejection reasons, in the order they are checked
REASONS = ("malformed", "no_deadline", "lifetime_too_long", "daemon_lost", "expired", "older")
#: why an order is Stop
STOP_REASONS = ("daemon_lost", "no_command", "expired", "hold")
CLOCKS = ("synced", "arrival")
MODES = ("TRACK", "HOLD")
NS_PER_MS = 1_000_000


class GateConfigError(ValueError):
    """A bad gate setting; the message names it."""


@dataclass(frozen=True)
class GateConfig:
    """``clock``: "synced" (the arm's clock and the stamps' agree: chrony/PTP) or "arrival" (no
    sync: the gate estimates offset + fastest transit from arrivals); ``max_lifetime_ms``: a
    command whose deadline_ns - stamp_ns exceeds this is refused; ``drift_ppm``: arrival mode,
    how fast (parts per million of elapsed arm time) the baseline may rise to follow a drifting
    clock."""

    clock: str = "synced"
    max_lifetime_ms: int = 1000
    drift_ppm: int = 200

    def __post_init__(self):
        if self.clock not in CLOCKS:
            raise GateConfigError(f"gate config `clock`: must be one of {list(CLOCKS)}, got {self.clock!r}")
        for name, low in (("max_lifetime_ms", 1), ("drift_ppm", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise GateConfigError(f"gate config `{name}`: must be an integer >= {low}, got {v!r}")

    @staticmethod
    def from_dict(d: dict) -> "GateConfig":
        unknown = set(d) - {"clock", "max_lifetime_ms", "drift_ppm"}
        if unknown:
            raise GateConfigError(f"gate config: unknown key(s) {sorted(unknown)}")
        return GateConfig(**d)


class CommandLike(Protocol):
    stamp_ns: int
    deadline_ns: int
    mode: str
    hold_reason: str
    velocity: tuple


@dataclass(frozen=True)
class Decision:
    """``accepted``, or the rejection ``reason`` (one of ``REASONS``); ``local_deadline_ns``: the
    command's deadline on the arm's clock, when the checks got that far (expired, older,
    accepted), else None."""

    accepted: bool
    reason: str | None = None
    local_deadline_ns: int | None = None

    @property
    def name(self) -> str:
        return "accepted" if self.accepted else self.reason


@dataclass(frozen=True)
class Move:
    """Move the container at (vx, vy) m/s in the base frame, at the latest until ``until_ns`` (the
    arm's clock): past it the order is Stop("expired")."""

    vx: float
    vy: float
    until_ns: int

    label = "move"

    def as_dict(self) -> dict:
        return {"order": "move", "velocity": [self.vx, self.vy], "until_ns": self.until_ns}


@dataclass(frozen=True)
class Stop:
    """Stop: ``reason`` one of ``STOP_REASONS``; ``hold_reason`` the HOLD's reason for "hold"."""

    reason: str
    hold_reason: str | None = None

    @property
    def label(self) -> str:
        return f"stop:{self.reason}"

    def as_dict(self) -> dict:
        d = {"order": "stop", "reason": self.reason}
        if self.hold_reason is not None:
            d["hold_reason"] = self.hold_reason
        return d


Order = Move | Stop


@dataclass(frozen=True)
class Current:
    """The command acting now: its mode, velocity, hold reason, stamp and local deadline."""

    mode: str
    velocity: tuple
    hold_reason: str
    stamp_ns: int
    local_deadline_ns: int


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass
class _Counters:
    accepted: int = 0
    rejected: dict = field(default_factory=lambda: {r: 0 for r in REASONS})
    orders: dict = field(default_factory=dict)  # order label -> times it began
    transitions: int = 0
    daemon: dict = field(default_factory=lambda: {"alive": 0, "lost": 0})


class CommandGate:
    """The arm side of the lifetime contract. Not thread-safe: one lock around it (ArmClient)."""

    def __init__(self, config: GateConfig | None = None):
        self.config = config or GateConfig()
        self._lifetime_ns = self.config.max_lifetime_ms * NS_PER_MS
        self.current: Current | None = None
        self.newest_stamp_ns: int | None = None  # the stamp of the last accepted command
        self.daemon_state = "unknown"  # "unknown" (treated as alive) | "alive" | "lost"
        self.baseline_ns: int | None = None  # arrival mode: offset + fastest transit (ns)
        self._baseline_t: int | None = None
        self.last_order: Order | None = None
        self._c = _Counters()

    # -- inputs
    def offer(self, cmd: CommandLike, now_ns: int) -> Decision:
        """Decides on ``cmd`` arriving at ``now_ns`` (the arm's clock); an accepted command becomes
        the current one."""
        _check_now(now_ns, "offer")
        d = self._decide(cmd, now_ns)
        if d.accepted:
            self._c.accepted += 1
            vx, vy = cmd.velocity
            self.current = Current(cmd.mode, (float(vx), float(vy)), cmd.hold_reason, cmd.stamp_ns, d.local_deadline_ns)
            self.newest_stamp_ns = cmd.stamp_ns
        else:
            self._c.rejected[d.reason] += 1
        return d

    def _decide(self, cmd: CommandLike, now_ns: int) -> Decision:
        try:
            vx, vy = cmd.velocity
            finite = math.isfinite(vx) and math.isfinite(vy)
        except (TypeError, ValueError):
            finite = False
        stamp, deadline = getattr(cmd, "stamp_ns", None), getattr(cmd, "deadline_ns", None)
        if getattr(cmd, "mode", None) not in MODES or not finite or not (_is_int(stamp) and _is_int(deadline)):
            return Decision(False, "malformed")
        if deadline == 0 or deadline < stamp:
            return Decision(False, "no_deadline")
        if deadline - stamp > self._lifetime_ns:
            return Decision(False, "lifetime_too_long")
        if self.config.clock == "arrival":
            self._update_baseline(now_ns - stamp, now_ns)
        if self.daemon_state == "lost":
            return Decision(False, "daemon_lost")
        local = self._local(deadline)
        if local <= now_ns:
            return Decision(False, "expired", local)
        if self.newest_stamp_ns is not None and stamp < self.newest_stamp_ns:
            return Decision(False, "older", local)
        return Decision(True, None, local)

    def _update_baseline(self, sample_ns: int, now_ns: int):
        if self.baseline_ns is None:
            self.baseline_ns = sample_ns
        else:
            elapsed = max(0, now_ns - self._baseline_t)
            self.baseline_ns = min(self.baseline_ns + elapsed * self.config.drift_ppm // 1_000_000, sample_ns)
        self._baseline_t = now_ns

    def _local(self, deadline_ns: int) -> int:
        return deadline_ns if self.config.clock == "synced" else deadline_ns + self.baseline_ns

    def daemon(self, alive: bool, now_ns: int) -> None:
        """The daemon's liveliness token appeared (``alive``) or was withdrawn; withdrawn clears the
        current command."""
        _check_now(now_ns, "daemon")
        self.daemon_state = "alive" if alive else "lost"
        self._c.daemon["alive" if alive else "lost"] += 1
        if not alive:
            self.current = None

    # -- output
    def order(self, now_ns: int) -> Order:
        """The order for ``now_ns``, without recording it (``poll`` records)."""
        _check_now(now_ns, "order")
        if self.daemon_state == "lost":
            return Stop("daemon_lost")
        c = self.current
        if c is None:
            return Stop("no_command")
        if now_ns >= c.local_deadline_ns:
            return Stop("expired")
        if c.mode == "HOLD":
            return Stop("hold", c.hold_reason)
        return Move(c.velocity[0], c.velocity[1], c.local_deadline_ns)

    def poll(self, now_ns: int) -> Order:
        """The order for ``now_ns``; counts a transition when its kind (move, stop:<reason>)
        differs from the last poll's."""
        o = self.order(now_ns)
        if self.last_order is None or o.label != self.last_order.label:
            self._c.transitions += 1
            self._c.orders[o.label] = self._c.orders.get(o.label, 0) + 1
        self.last_order = o
        return o

    @property
    def counters(self) -> dict:
        """{"accepted": n, "rejected": {reason: n}, "orders": {label: times it began},
        "transitions": n, "daemon": {"alive": n, "lost": n}} (a copy)."""
        c = self._c
        return {"accepted": c.accepted, "rejected": dict(c.rejected), "orders": dict(c.orders),
                "transitions": c.transitions, "daemon": dict(c.daemon)}


def _check_now(now_ns, where: str):
    if not _is_int(now_ns):
        raise TypeError(f"CommandGate.{where}: now_ns must be an integer (ns), got {now_ns!r}")
