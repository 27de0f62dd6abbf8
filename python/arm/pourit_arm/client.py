"""The Zenoh adapter of the arm (the only module that imports zenoh): ``ArmClient`` feeds a
``CommandGate`` from the daemon's ``command`` key and its ``alive`` liveliness token and tells the
arm what to do.

- one Zenoh session; a subscriber on ``<prefix>/<robot_id>/command`` whose callback decodes each
  sample and offers it to the gate at once (latest value: no queue); an undecodable sample is
  counted, never raised into Zenoh;
- a liveliness subscriber on ``<prefix>/<robot_id>/alive`` (with history: a token already there is
  reported at start) feeding ``CommandGate.daemon``;
- ``order()``: the gate polled with the client's clock (``time.time_ns()`` for "synced",
  ``time.monotonic_ns()`` for "arrival");
- a poll thread (``poll_hz``, default 200 Hz) so that a deadline passing with no sample is
  reported within a few ms; ``on_order(change)`` is called when the order changes (a new kind,
  velocity or deadline), ``on_command(event)`` for every received command, ``on_daemon(event)``
  for every liveliness change. Callbacks run on Zenoh's or the poll thread, one at a time, in
  order; they may call ``order()`` and ``stats()`` but not ``close()``;
- re-subscription: while the daemon's token has been missing for ``resubscribe_s`` (default 1 s;
  0: never), the client declares both subscribers anew (then undeclares the old ones), and again
  every ``resubscribe_s`` until the token is back. A router that stalled and resumed can lose a
  reconnected client's declarations (seen with zenohd 1.10.2 in tests/test_link_faults.py: the arm
  reconnected but never received its daemon's token or commands again); declaring them again
  restores them, and costs nothing when the daemon is really gone.

Thread-safe: one lock around the gate.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass

import zenoh

from .gate import CommandGate, Decision, GateConfig, Order
from .wire import Command, WireError, decode_command

log = logging.getLogger("pourit_arm")

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"  # the daemon's default listen endpoint (docs/daemon.md)


@dataclass(frozen=True)
class CommandEvent:
    """One received command sample: arrival times (wall and monotonic ns, and ``now_ns`` on the
    gate's clock), the decoded command (None when undecodable: ``error``) and the gate's decision
    (None when undecodable)."""

    wall_ns: int
    monotonic_ns: int
    now_ns: int
    command: Command | None
    decision: Decision | None
    error: str | None = None


@dataclass(frozen=True)
class OrderChange:
    """The order changed at ``now_ns`` (the gate's clock) from ``previous`` (None at the first poll)."""

    wall_ns: int
    monotonic_ns: int
    now_ns: int
    order: Order
    previous: Order | None


@dataclass(frozen=True)
class DaemonEvent:
    wall_ns: int
    monotonic_ns: int
    now_ns: int
    alive: bool


def zenoh_config(config_file: str | None = None, mode: str | None = None, connect=(), listen=(),
                 multicast_scouting: bool | None = None) -> "zenoh.Config":
    """Zenoh's JSON5 file (its mode, endpoints and credentials unless overridden), or, without one,
    a peer that connects to the daemon's default endpoint, listens on nothing and has multicast
    scouting off (closed by default, like the daemon and pourit-cli's tools)."""
    if mode not in (None, "peer", "client"):
        raise ValueError(f"zenoh mode must be 'peer' or 'client', got {mode!r}")
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    connect, listen = list(connect), list(listen)
    if not config_file:
        if not connect and not listen:
            connect = [DEFAULT_CONNECT]
        conf.insert_json5("mode", json.dumps(mode or "peer"))
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    else:
        if mode:
            conf.insert_json5("mode", json.dumps(mode))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if multicast_scouting is not None:
            conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


class ArmClient:
    """The arm's view of one robot's daemon. ``clock``: "synced" or "arrival" (docs/arm.md);
    ``max_lifetime_ms``, ``drift_ppm``: the gate's; ``poll_hz``: the poll thread's rate."""

    def __init__(self, robot_id: str, prefix: str = "pourit/v1", *, config_file: str | None = None,
                 mode: str | None = None, connect=(), listen=(), multicast_scouting: bool | None = None,
                 clock: str = "synced", max_lifetime_ms: int = 1000, drift_ppm: int = 200, poll_hz: float = 200.0,
                 resubscribe_s: float = 1.0, on_order=None, on_command=None, on_daemon=None):
        if not robot_id or "/" in robot_id or any(c in robot_id for c in "*$?#"):
            raise ValueError(f"robot_id must be one key chunk (no '/', '*', '$', '?', '#'), got {robot_id!r}")
        if not (isinstance(poll_hz, (int, float)) and 0 < poll_hz <= 10_000):
            raise ValueError(f"poll_hz must be in (0, 10000], got {poll_hz!r}")
        if not (isinstance(resubscribe_s, (int, float)) and 0 <= resubscribe_s < float("inf")):
            raise ValueError(f"resubscribe_s must be >= 0 (0: never), got {resubscribe_s!r}")
        self.robot_id, self.prefix = robot_id, prefix.rstrip("/")
        self.command_key = f"{self.prefix}/{robot_id}/command"
        self.alive_key = f"{self.prefix}/{robot_id}/alive"
        self.gate = CommandGate(GateConfig(clock=clock, max_lifetime_ms=max_lifetime_ms, drift_ppm=drift_ppm))
        self.clock = clock
        self._clock = time.time_ns if clock == "synced" else time.monotonic_ns
        self._period = 1.0 / poll_hz
        self.on_order, self.on_command, self.on_daemon = on_order, on_command, on_daemon
        self._lock = threading.Lock()  # the gate and the counters
        self._notify = threading.Lock()  # one callback at a time, in the order of the changes
        self._counts = {"received": 0, "undecodable": 0, "callback_errors": 0, "resubscribed": 0}
        self._resubscribe_s = float(resubscribe_s)
        self._daemon_alive = False
        self._missing_since = time.monotonic()  # the token missing since (monotonic s); reset by a resubscription
        self._last: Order | None = None
        self._stop = threading.Event()
        self._closed = False
        with self._notify:
            self._poll()  # the first order, Stop("no_command"), before any sample can arrive
        self.session = zenoh.open(zenoh_config(config_file, mode, connect, listen, multicast_scouting))
        try:
            self._sub, self._alive = self._declare()
        except Exception:
            self.session.close()
            raise
        self._thread = threading.Thread(target=self._run, name=f"pourit-arm-poll-{robot_id}", daemon=True)
        self._thread.start()

    # -- the arm's side
    def order(self, now_ns: int | None = None) -> Order:
        """What the arm does now (``now_ns``: the gate's clock; default the client's clock)."""
        with self._notify:
            return self._poll(now_ns)

    def stats(self) -> dict:
        """{"received", "undecodable", "callback_errors", "gate": the gate's counters}."""
        with self._lock:
            return {**self._counts, "gate": self.gate.counters}

    def close(self):
        """Stops the poll thread and closes the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        for s in (self._sub, self._alive):
            try:
                s.undeclare()
            except Exception:  # the session may already be closing
                pass
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- internals
    def _declare(self):
        sub = self.session.declare_subscriber(self.command_key, self._on_sample)
        try:
            alive = self.session.liveliness().declare_subscriber(self.alive_key, self._on_alive, history=True)
        except Exception:
            sub.undeclare()
            raise
        return sub, alive

    def _maybe_resubscribe(self):
        """Declares the subscribers anew while the daemon's token has been missing too long."""
        if self._resubscribe_s <= 0 or self._daemon_alive or time.monotonic() - self._missing_since < self._resubscribe_s:
            return
        self._missing_since = time.monotonic()
        old = (self._sub, self._alive)
        try:
            self._sub, self._alive = self._declare()
        except Exception:
            log.exception("pourit_arm: declaring the subscribers again failed")
            return
        for s in old:
            try:
                s.undeclare()
            except Exception:
                pass
        with self._lock:
            self._counts["resubscribed"] += 1
        log.warning("pourit_arm: no liveliness token of %s for %.1f s: subscribed again", self.alive_key, self._resubscribe_s)

    def _times(self, now_ns=None):
        wall, mono = time.time_ns(), time.monotonic_ns()
        if now_ns is None:
            now_ns = wall if self.clock == "synced" else mono
        return wall, mono, now_ns

    def _poll(self, now_ns=None) -> Order:
        """Polls the gate and reports a change; the caller holds ``_notify``."""
        wall, mono, now = self._times(now_ns)
        with self._lock:
            o = self.gate.poll(now)
            prev, self._last = self._last, o
        if o != prev and self.on_order is not None:
            self._call(self.on_order, OrderChange(wall, mono, now, o, prev))
        return o

    def _call(self, fn, arg):
        try:
            fn(arg)
        except Exception:
            with self._lock:
                self._counts["callback_errors"] += 1
            log.exception("pourit_arm: a callback raised")

    def _on_sample(self, sample):
        try:
            with self._notify:
                wall, mono, now = self._times()
                try:
                    cmd, err = decode_command(sample.payload.to_bytes()), None
                except WireError as e:
                    cmd, err = None, str(e)
                with self._lock:
                    self._counts["received"] += 1
                    if cmd is None:
                        self._counts["undecodable"] += 1
                        d = None
                    else:
                        d = self.gate.offer(cmd, now)
                if self.on_command is not None:
                    self._call(self.on_command, CommandEvent(wall, mono, now, cmd, d, err))
                self._poll(now)
        except Exception:  # never into Zenoh
            log.exception("pourit_arm: command sample handling failed")

    def _on_alive(self, sample):
        try:
            with self._notify:
                wall, mono, now = self._times()
                alive = sample.kind == zenoh.SampleKind.PUT
                if self._daemon_alive and not alive:
                    self._missing_since = time.monotonic()
                self._daemon_alive = alive
                with self._lock:
                    self.gate.daemon(alive, now)
                if self.on_daemon is not None:
                    self._call(self.on_daemon, DaemonEvent(wall, mono, now, alive))
                self._poll(now)
        except Exception:
            log.exception("pourit_arm: liveliness sample handling failed")

    def _run(self):
        while not self._stop.wait(self._period):
            try:
                with self._notify:
                    self._poll()
                self._maybe_resubscribe()
            except Exception:
                log.exception("pourit_arm: poll failed")
