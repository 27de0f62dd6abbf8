"""A Foxglove WebSocket protocol (foxglove.websocket.v1) client, written from the published
protocol description, not from pourit's server: it connects with the subprotocol, reads
``serverInfo`` and ``advertise``, subscribes to every advertised channel (also to those advertised
later), and keeps each message-data frame (``0x01 | subscription u32 LE | log time u64 LE |
payload``). ``decode`` turns a payload into a message with the channel's advertised schema:
protobuf from the base64 FileDescriptorSet, JSON as text. Used by tests/test_viewer.py and
scripts/bench-viewer.py.
"""
from __future__ import annotations

import asyncio
import base64
import json
import struct
import threading
import time
from collections import defaultdict

SUBPROTOCOL = "foxglove.websocket.v1"


def message_class(schema_name: str, schema_b64: str):
    """The protobuf message class of ``schema_name`` from a base64 FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    # Files may come in any order: add those whose dependencies are in, until none are left.
    while pending:
        added = [f for f in pending if all(_has_file(pool, d) for d in f.dependency)]
        if not added:
            raise ValueError(f"{schema_name}: unresolvable dependencies in the FileDescriptorSet")
        for f in added:
            pool.Add(f)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def _has_file(pool, name: str) -> bool:
    try:
        pool.FindFileByName(name)
        return True
    except KeyError:
        return False


class FoxgloveClient:
    """Runs in a thread of its own. ``read=False`` subscribes and then stops reading (a stalled
    viewer: the TCP window fills and the server has to drop)."""

    def __init__(self, url: str, read: bool = True, subscribe: bool = True, topics: set[str] | None = None):
        self.url, self.read, self.subscribe, self.topics = url, read, subscribe, topics
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}
        self.statuses: list[dict] = []
        self.messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
        self.close_code: int | None = None
        self.error: str | None = None
        self.connected = threading.Event()
        self.closed = threading.Event()
        self._stop = threading.Event()
        self._subs: dict[int, int] = {}
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._send_queue: list[str | bytes] = []

    def start(self, timeout: float = 10.0) -> "FoxgloveClient":
        self._thread.start()
        if not self.connected.wait(timeout):
            raise TimeoutError(f"no serverInfo from {self.url} within {timeout} s: {self.error}")
        return self

    def stop(self, timeout: float = 10.0):
        self._stop.set()
        self._thread.join(timeout)

    def send_raw(self, frame: str | bytes):
        """Queues a frame as is (for garbage tests)."""
        with self._lock:
            self._send_queue.append(frame)

    def count(self, topic: str) -> int:
        with self._lock:
            return len(self.messages.get(topic, []))

    def decode(self, topic: str, schema_name: str | None = None) -> list:
        chans = [c for c in self.channels.values() if c["topic"] == topic and (schema_name is None or c["schemaName"] == schema_name)]
        assert len(chans) == 1, f"{topic}: {len(chans)} channels"
        c = chans[0]
        with self._lock:
            payloads = [p for _, p in self.messages.get(topic, [])]
        if c["encoding"] == "json":
            return [json.loads(p) for p in payloads]
        assert c["encoding"] == "protobuf" and c["schemaEncoding"] == "protobuf", c
        cls = message_class(c["schemaName"], c["schema"])
        return [cls.FromString(p) for p in payloads]

    async def _run(self):
        from websockets.asyncio.client import connect

        try:
            async with connect(self.url, subprotocols=[SUBPROTOCOL], max_size=None, max_queue=(None if self.read else 1),
                               open_timeout=10, ping_interval=None) as ws:
                assert ws.subprotocol == SUBPROTOCOL, ws.subprotocol
                await self._loop(ws)
        except Exception as e:  # noqa: BLE001 - kept for the test to inspect
            self.error = f"{type(e).__name__}: {e}"
            code = getattr(getattr(e, "rcvd", None), "code", None)
            if code is not None:
                self.close_code = code
        finally:
            self.closed.set()
            self.connected.set()

    async def _loop(self, ws):
        next_sub = 1
        stalled = False
        while not self._stop.is_set():
            with self._lock:
                outgoing, self._send_queue = self._send_queue, []
            for f in outgoing:
                await ws.send(f)
            if stalled:
                await asyncio.sleep(0.05)
                continue
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=0.05)
            except asyncio.TimeoutError:
                continue
            if isinstance(msg, bytes):
                op = msg[0]
                assert op == 0x01, f"unexpected binary opcode {op}"
                sub, log_time = struct.unpack_from("<IQ", msg, 1)
                channel = self._subs[sub]
                with self._lock:
                    self.messages[self.channels[channel]["topic"]].append((log_time, msg[13:]))
                continue
            m = json.loads(msg)
            if m["op"] == "serverInfo":
                self.server_info = m
                self.connected.set()
            elif m["op"] == "advertise":
                new = []
                for c in m["channels"]:
                    self.channels[c["id"]] = c
                    if self.subscribe and (self.topics is None or c["topic"] in self.topics):
                        self._subs[next_sub] = c["id"]
                        new.append({"id": next_sub, "channelId": c["id"]})
                        next_sub += 1
                if new:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    if not self.read:
                        stalled = True
            elif m["op"] == "unadvertise":
                for cid in m["channelIds"]:
                    self.channels.pop(cid, None)
            elif m["op"] == "status":
                self.statuses.append(m)
        await ws.close()


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise TimeoutError(what)
