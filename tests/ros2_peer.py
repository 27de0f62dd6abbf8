"""An independent ROS 2 peer over Zenoh, speaking rmw_zenoh_cpp's wire format, for the tests.

The end-to-end tests use it to check that pourit's daemon looks like a ROS 2 node to ROS 2 tools
(``ros2 node list``, ``ros2 topic list -t``) and that ROS 2 subscribers accept its samples (and
that it accepts theirs). It is written from rmw_zenoh's documentation and sources, not from
pourit's Rust code, so that the two implementations check each other:

* ``docs/design.md`` of https://github.com/ros2/rmw_zenoh (the version with the sections "Topic
  and Service name mapping to Zenoh key expressions" and "Graph Cache" giving the liveliness
  token formats and examples; the attachment layout is in "Publishers");
* ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`` (``TopicInfo``: the data key;
  ``Entity::Entity``: the token; ``mangle_name``; ``qos_to_keyexpr``/``keyexpr_to_qos``;
  ``Entity::make(keyexpr)``: parsing and validation of tokens);
* ``rmw_zenoh_cpp/src/detail/attachment_helpers.cpp`` (``AttachmentData::serialize_to_zbytes``:
  zenoh-ext serialisation of int64 sequence number, int64 source timestamp, std::array<uint8_t, 16>
  GID, i.e. 8 + 8 + 1 (the length 16 as a LEB128 varint, 0x10) + 16 = 33 bytes);
* ``rmw_zenoh_cpp/src/detail/rmw_publisher_data.cpp`` (``PublisherData::publish``: CDR payload,
  put on the topic key with the attachment, sequence numbers from 1, source time = system clock
  ns; reliability / congestion control from the QoS; the ``MP`` token);
* ``rmw_zenoh_cpp/src/detail/rmw_subscription_data.cpp`` (``SubscriptionData::init``: a
  subscriber on the exact topic key, no wildcard for the type hash; a sample without an
  attachment is dropped with "Unable to obtain attachment"; the ``MS`` token);
* ``rmw_zenoh_cpp/src/detail/qos.cpp`` (rmw_zenoh's default QoS, against which the QoS part of a
  token is written as a difference).

Serialisation is rosbags' (``Typestore.serialize_cdr``: CDR little endian, XCDR1 encapsulation
header ``00 01 00 00``), the type hashes are rosbags' ``hash_rihs01`` (REP-2016), the transport is
zenoh-python. Typical use::

    with Ros2Peer(listen=["tcp/127.0.0.1:7447"]) as peer:
        pub = peer.publisher("/camera/image_raw", "sensor_msgs/msg/Image")
        sub = peer.subscribe("/pourit/feedback", "pourit_msgs/msg/Feedback")
        pub.publish({"header": {"frame_id": "camera_optical_frame"}, "height": 1, ...})
        msg = sub.get(timeout=5).msg
        print(peer.graph().node_names(), peer.graph().topic_names_and_types())
"""

from __future__ import annotations

import hashlib
import itertools
import json
import queue as queue_mod
import struct
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable

import numpy as np

# ---------------------------------------------------------------------------------------------
# Wire rules (pure functions; no Zenoh session needed).

#: liveliness_utils.cpp: ``ADMIN_SPACE[] = "@ros2_lv"``; design.md: a Zenoh hermetic namespace
#: (``*``/``**`` never match it, so queries must name it).
ADMIN_SPACE = "@ros2_lv"
#: liveliness_utils.cpp: NODE_STR, PUB_STR, SUB_STR, SRV_STR, CLI_STR.
NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
ENTITY_KINDS = (NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT)
#: liveliness_utils.cpp: SLASH_REPLACEMENT, QOS_DELIMITER, QOS_COMPONENT_DELIMITER.
SLASH_REPLACEMENT = "%"
QOS_DELIMITER = ":"
QOS_COMPONENT_DELIMITER = ","
#: design.md ("Publishers"): 8 + 8 + 1 + 16 bytes; attachment_helpers.cpp serialises
#: std::array<uint8_t, RMW_GID_STORAGE_SIZE> (16 in Jazzy) with zenoh-ext's Serializer, which
#: writes a sequence's length as a LEB128 varint before its elements: 16 -> 0x10.
GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
#: The XCDR1 encapsulation header of little-endian plain CDR (CDR_LE), which rmw_zenoh's
#: fastcdr serialiser writes first (cdr.cpp: eprosima::fastcdr::Cdr(DEFAULT_ENDIAN, DDS_CDR), i.e.
#: little endian on the usual hosts) and rosbags' serialize_cdr too.
CDR_LE_HEADER = b"\x00\x01\x00\x00"


def mangle_name(name: str) -> str:
    """liveliness_utils.cpp ``mangle_name``: every ``/`` becomes ``%`` (so ``/`` -> ``%``,
    ``/chatter`` -> ``%chatter``, ``/robot1/chatter`` -> ``%robot1%chatter``)."""
    return name.replace("/", SLASH_REPLACEMENT)


def demangle_name(name: str) -> str:
    """liveliness_utils.cpp ``demangle_name``: every ``%`` becomes ``/``."""
    return name.replace(SLASH_REPLACEMENT, "/")


def strip_slashes(name: str) -> str:
    """liveliness_utils.cpp ``strip_slashes`` (used by ``TopicInfo``): one leading and one
    trailing ``/`` removed."""
    if name.startswith("/"):
        name = name[1:]
    if name.endswith("/"):
        name = name[:-1]
    return name


def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_``: the type name as declared in DDS, which
    rmw_zenoh puts in keys and tokens (design.md: "as declared in DDS (e.g.:
    ``std_msgs::msg::dds_::String_``)"; type_support_common.cpp builds it from the rosidl
    namespace and name)."""
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"not a ROS 2 interface name pkg/msg/Name: {ros_type!r}")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_name(dds_type: str) -> str:
    """The inverse of :func:`dds_type_name` (``ros2 topic list -t`` shows this form)."""
    parts = dds_type.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or len(parts[3]) < 2:
        raise ValueError(f"not a DDS type name pkg::msg::dds_::Name_: {dds_type!r}")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def topic_keyexpr(domain_id: int, topic: str, dds_type: str, type_hash: str) -> str:
    """liveliness_utils.cpp ``TopicInfo::TopicInfo`` / design.md: the data key
    ``<domain_id>/<fully qualified name without its leading slash>/<DDS type>/<RIHS01 hash>``."""
    return f"{domain_id}/{strip_slashes(topic)}/{dds_type}/{type_hash}"


def fully_qualified(namespace: str, name: str) -> str:
    """A topic name resolved against a node namespace as rcl does for plain relative names
    (``chatter`` in ``/robot1`` -> ``/robot1/chatter``; absolute names are kept)."""
    if name.startswith("/"):
        return name
    ns = namespace.rstrip("/")
    return f"{ns}/{name}"


# QoS enums: the numeric values of rmw/types.h (rmw_qos_*_policy_e), which the token writes.
RELIABILITY = {"system_default": 0, "reliable": 1, "best_effort": 2, "unknown": 3, "best_available": 4}
DURABILITY = {"system_default": 0, "transient_local": 1, "volatile": 2, "unknown": 3, "best_available": 4}
HISTORY = {"system_default": 0, "keep_last": 1, "keep_all": 2, "unknown": 3}
LIVELINESS = {"system_default": 0, "automatic": 1, "manual_by_topic": 3, "unknown": 4, "best_available": 5}
#: rmw/time.h RMW_DURATION_INFINITE = {9223372036, 854775807}.
DURATION_INFINITE = (9223372036, 854775807)


@dataclass(frozen=True)
class QoS:
    """An rmw QoS profile (enum fields as rmw's numbers; durations as (sec, nsec)).

    The defaults are rmw_zenoh's default QoS (qos.cpp: KEEP_LAST, depth 42, RELIABLE, VOLATILE,
    infinite deadline / lifespan / lease, AUTOMATIC liveliness): a profile equal to them writes
    the shortest token ``::,:,:,:,,``.
    """

    reliability: int = RELIABILITY["reliable"]
    durability: int = DURABILITY["volatile"]
    history: int = HISTORY["keep_last"]
    depth: int = 42
    deadline: tuple[int, int] = DURATION_INFINITE
    lifespan: tuple[int, int] = DURATION_INFINITE
    liveliness: int = LIVELINESS["automatic"]
    liveliness_lease_duration: tuple[int, int] = DURATION_INFINITE

    @classmethod
    def make(cls, reliability="reliable", durability="volatile", history="keep_last", depth=10) -> "QoS":
        """rclcpp's usual ``QoS(10)`` (reliable, volatile, keep last 10) or variations by name."""
        return cls(reliability=RELIABILITY[reliability], durability=DURABILITY[durability],
                   history=HISTORY[history], depth=depth)


#: rmw_zenoh's defaults (qos.cpp ``QoS::QoS``).
RMW_ZENOH_DEFAULT_QOS = QoS()
#: rclcpp's default for publishers/subscriptions created with depth 10 (``rclcpp::QoS(10)``).
QOS_DEFAULT = QoS.make(depth=10)
#: /tf_static's profile (tf2_ros' StaticBroadcasterQoS: reliable, transient local, keep last 1).
QOS_TF_STATIC = QoS.make(durability="transient_local", depth=1)


def qos_to_keyexpr(qos: QoS) -> str:
    """liveliness_utils.cpp ``qos_to_keyexpr``: each field written only when it differs from
    rmw_zenoh's default; ``<rel>:<dur>:<hist>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>``."""
    d = RMW_ZENOH_DEFAULT_QOS

    def opt(value, default):
        return "" if value == default else str(value)

    return (
        opt(qos.reliability, d.reliability) + QOS_DELIMITER
        + opt(qos.durability, d.durability) + QOS_DELIMITER
        + opt(qos.history, d.history) + QOS_COMPONENT_DELIMITER + opt(qos.depth, d.depth) + QOS_DELIMITER
        + opt(qos.deadline[0], d.deadline[0]) + QOS_COMPONENT_DELIMITER + opt(qos.deadline[1], d.deadline[1]) + QOS_DELIMITER
        + opt(qos.lifespan[0], d.lifespan[0]) + QOS_COMPONENT_DELIMITER + opt(qos.lifespan[1], d.lifespan[1]) + QOS_DELIMITER
        + opt(qos.liveliness, d.liveliness) + QOS_COMPONENT_DELIMITER
        + opt(qos.liveliness_lease_duration[0], d.liveliness_lease_duration[0]) + QOS_COMPONENT_DELIMITER
        + opt(qos.liveliness_lease_duration[1], d.liveliness_lease_duration[1])
    )


def keyexpr_to_qos(text: str) -> QoS:
    """liveliness_utils.cpp ``keyexpr_to_qos``: 6 ``:``-parts, history 2, deadline 2, lifespan 2
    and liveliness 3 ``,``-parts; empty = the default. Raises ValueError when malformed."""
    d = RMW_ZENOH_DEFAULT_QOS
    parts = text.split(QOS_DELIMITER)
    if len(parts) < 6:
        raise ValueError(f"QoS keyexpr with {len(parts)} parts: {text!r}")
    hist, dl, ls, lv = (p.split(QOS_COMPONENT_DELIMITER) for p in parts[2:6])
    if len(hist) < 2 or len(dl) < 2 or len(ls) < 2 or len(lv) < 3:
        raise ValueError(f"malformed QoS keyexpr {text!r}")

    def num(s: str, default: int) -> int:
        if s == "":
            return default
        if not s.isdigit():
            raise ValueError(f"non-numeric QoS component {s!r} in {text!r}")
        return int(s)

    def enum(s: str, default: int, allowed: dict) -> int:
        v = num(s, default)
        if v not in allowed.values():
            raise ValueError(f"unknown QoS value {s!r} in {text!r}")
        return v

    return QoS(
        reliability=enum(parts[0], d.reliability, RELIABILITY),
        durability=enum(parts[1], d.durability, DURABILITY),
        history=enum(hist[0], d.history, HISTORY),
        depth=num(hist[1], d.depth),
        deadline=(num(dl[0], d.deadline[0]), num(dl[1], d.deadline[1])),
        lifespan=(num(ls[0], d.lifespan[0]), num(ls[1], d.lifespan[1])),
        liveliness=enum(lv[0], d.liveliness, LIVELINESS),
        liveliness_lease_duration=(num(lv[1], d.liveliness_lease_duration[0]), num(lv[2], d.liveliness_lease_duration[1])),
    )


def node_liveliness_keyexpr(domain_id: int, zid: str, node_id: int, namespace: str, node_name: str, enclave: str = "/") -> str:
    """liveliness_utils.cpp ``Entity::Entity`` for a node / design.md:
    ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<mangled enclave>/<mangled namespace>/<node>``
    (for a node the entity id is the node id; rmw_node_data.cpp)."""
    return "/".join([ADMIN_SPACE, str(domain_id), zid, str(node_id), str(node_id), NODE,
                     mangle_name(enclave), mangle_name(namespace), mangle_name(node_name)])


def endpoint_liveliness_keyexpr(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str, namespace: str,
                                node_name: str, topic: str, dds_type: str, type_hash: str, qos: QoS,
                                enclave: str = "/") -> str:
    """liveliness_utils.cpp ``Entity::Entity`` with a TopicInfo / design.md:
    ``.../<eid>/<MP|MS|SS|SC>/<enclave>/<namespace>/<node>/<mangled topic>/<DDS type>/<hash>/<qos>``
    (every part mangled except the QoS)."""
    if kind not in ENTITY_KINDS or kind == NODE:
        raise ValueError(f"not an endpoint kind: {kind!r}")
    return "/".join([ADMIN_SPACE, str(domain_id), zid, str(node_id), str(entity_id), kind,
                     mangle_name(enclave), mangle_name(namespace), mangle_name(node_name),
                     mangle_name(topic), mangle_name(dds_type), mangle_name(type_hash), qos_to_keyexpr(qos)])


def gid_from_keyexpr(liveliness_keyexpr: str) -> bytes:
    """A 16-byte entity GID derived from its liveliness key.

    rmw_zenoh hashes the token with XXH3-128 (liveliness_utils.cpp ``Entity::Entity``); the GID is
    opaque to the other side (subscribers only report it in ``rmw_message_info_t``), so this peer
    uses BLAKE2b-128 of the same string: stable and unique per entity, not rmw_zenoh's value.
    """
    return hashlib.blake2b(liveliness_keyexpr.encode(), digest_size=GID_SIZE).digest()


@dataclass(frozen=True)
class Attachment:
    """The attachment rmw_zenoh puts on every sample (attachment_helpers.cpp ``AttachmentData``)."""

    sequence_number: int
    source_timestamp: int
    gid: bytes

    def to_bytes(self) -> bytes:
        return encode_attachment(self.sequence_number, self.source_timestamp, self.gid)


def encode_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """design.md "Publishers": int64 LE sequence number, int64 LE source timestamp (ns since the
    epoch), 1 byte GID length (16), the 16 GID bytes."""
    gid = bytes(gid)
    if len(gid) != GID_SIZE:
        raise ValueError(f"GID must be {GID_SIZE} bytes, got {len(gid)}")
    return struct.pack("<qqB", sequence_number, source_timestamp_ns, GID_SIZE) + gid


def decode_attachment(data: bytes | None) -> Attachment:
    """The inverse of :func:`encode_attachment`; ValueError unless exactly the 33-byte layout
    (rmw_zenoh's zenoh-ext Deserializer of int64, int64, std::array<uint8_t, 16> fails on less and
    on another array length)."""
    if data is None:
        raise ValueError("no attachment")
    data = bytes(data)
    if len(data) != ATTACHMENT_SIZE:
        raise ValueError(f"attachment of {len(data)} bytes, expected {ATTACHMENT_SIZE}")
    seq, ts, n = struct.unpack_from("<qqB", data)
    if n != GID_SIZE:
        raise ValueError(f"attachment GID length {n}, expected {GID_SIZE}")
    return Attachment(seq, ts, data[17:])


@dataclass(frozen=True)
class GraphEntity:
    """One parsed liveliness token (liveliness_utils.cpp ``Entity::make(keyexpr)``)."""

    keyexpr: str
    domain_id: int
    zid: str
    node_id: str
    entity_id: str
    kind: str
    enclave: str
    namespace: str
    node_name: str
    topic: str | None = None
    dds_type: str | None = None
    type_hash: str | None = None
    qos: QoS | None = None

    @property
    def node_fqn(self) -> str:
        """``ros2 node list``'s form: namespace + ``/`` + name (``/name`` in the root namespace)."""
        return fully_qualified(self.namespace, self.node_name)

    @property
    def type(self) -> str | None:
        """The ROS type name (``sensor_msgs/msg/Image``), as ``ros2 topic list -t`` shows it."""
        return ros_type_name(self.dds_type) if self.dds_type else None


def parse_liveliness_keyexpr(keyexpr: str) -> GraphEntity:
    """liveliness_utils.cpp ``Entity::make(const std::string &)``: at least 9 ``/``-parts, none
    empty, admin space ``@ros2_lv``, a known entity kind; endpoints need all 13 parts and a valid
    QoS. Raises ValueError otherwise (rmw_zenoh logs and ignores such tokens)."""
    parts = str(keyexpr).split("/")
    if len(parts) < 9:
        raise ValueError(f"liveliness token with {len(parts)}/9 parts: {keyexpr}")
    if any(p == "" for p in parts):
        raise ValueError(f"liveliness token with empty parts: {keyexpr}")
    if parts[0] != ADMIN_SPACE:
        raise ValueError(f"liveliness token outside {ADMIN_SPACE}: {keyexpr}")
    kind = parts[5]
    if kind not in ENTITY_KINDS:
        raise ValueError(f"liveliness token with invalid entity {kind!r}: {keyexpr}")
    common = dict(keyexpr=str(keyexpr), domain_id=int(parts[1]), zid=parts[2], node_id=parts[3], entity_id=parts[4],
                  kind=kind, enclave=demangle_name(parts[6]), namespace=demangle_name(parts[7]),
                  node_name=demangle_name(parts[8]))
    if kind == NODE:
        return GraphEntity(**common)
    if len(parts) < 13:
        raise ValueError(f"endpoint liveliness token without topic, type, hash and QoS: {keyexpr}")
    return GraphEntity(**common, topic=demangle_name(parts[9]), dds_type=demangle_name(parts[10]),
                       type_hash=demangle_name(parts[11]), qos=keyexpr_to_qos(parts[12]))


@dataclass
class Graph:
    """What ``ros2 node list`` / ``ros2 topic list -t`` / ``ros2 topic info -v`` would show."""

    nodes: list[GraphEntity] = field(default_factory=list)
    publishers: list[GraphEntity] = field(default_factory=list)
    subscriptions: list[GraphEntity] = field(default_factory=list)
    services: list[GraphEntity] = field(default_factory=list)
    clients: list[GraphEntity] = field(default_factory=list)
    #: Tokens under @ros2_lv that rmw_zenoh would reject (keyexpr, reason).
    invalid: list[tuple[str, str]] = field(default_factory=list)

    @classmethod
    def from_keyexprs(cls, keys: Iterable[str]) -> "Graph":
        g = cls()
        by_kind = {NODE: g.nodes, PUBLISHER: g.publishers, SUBSCRIPTION: g.subscriptions, SERVICE: g.services, CLIENT: g.clients}
        for k in sorted(set(map(str, keys))):
            try:
                e = parse_liveliness_keyexpr(k)
            except ValueError as err:
                g.invalid.append((k, str(err)))
                continue
            by_kind[e.kind].append(e)
        return g

    def node_names(self) -> list[str]:
        return sorted({n.node_fqn for n in self.nodes})

    def topic_names_and_types(self) -> dict[str, list[str]]:
        out: dict[str, set[str]] = {}
        for e in self.publishers + self.subscriptions:
            out.setdefault(e.topic, set()).add(e.type)
        return {t: sorted(v) for t, v in sorted(out.items())}

    def publishers_of(self, topic: str) -> list[GraphEntity]:
        return [e for e in self.publishers if e.topic == topic]

    def subscriptions_of(self, topic: str) -> list[GraphEntity]:
        return [e for e in self.subscriptions if e.topic == topic]

    def of_node(self, node_fqn: str) -> "Graph":
        keep = lambda es: [e for e in es if e.node_fqn == node_fqn]  # noqa: E731
        return Graph(keep(self.nodes), keep(self.publishers), keep(self.subscriptions), keep(self.services), keep(self.clients))

    def excluding_zid(self, zid: str) -> "Graph":
        keep = lambda es: [e for e in es if e.zid != zid]  # noqa: E731
        return Graph(keep(self.nodes), keep(self.publishers), keep(self.subscriptions), keep(self.services), keep(self.clients), list(self.invalid))


# ---------------------------------------------------------------------------------------------
# Messages: rosbags' Jazzy type store, dicts to messages.

_NUMPY = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
          "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
          "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


def new_typestore():
    """A fresh rosbags type store with ROS 2 Jazzy's message definitions."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def register_msg(typestore, type_name: str, msg_text: str) -> None:
    """Adds a ``.msg`` definition (rosbags ``get_types_from_msg`` + ``register``) so that e.g.
    ``pourit_msgs/msg/Feedback`` serialises and hashes like the interfaces rosidl generates."""
    from rosbags.typesys import get_types_from_msg

    typestore.register(get_types_from_msg(msg_text, type_name))


def _default_base(basetype: str):
    if basetype == "string" or basetype == "wstring":
        return ""
    if basetype == "bool":
        return False
    if basetype.startswith("float"):
        return 0.0
    return 0


def _convert(typestore, desc, value):
    nodetype, detail = desc
    kind = getattr(nodetype, "name", str(nodetype))
    if kind == "BASE":
        basetype = detail[0]
        if value is None:
            return _default_base(basetype)
        if basetype in ("string", "wstring"):
            return str(value)
        if basetype == "bool":
            return bool(value)
        if basetype.startswith("float"):
            return float(value)
        return int(value)
    if kind == "NAME":
        return to_msg(typestore, detail, value)
    if kind in ("ARRAY", "SEQUENCE"):
        sub, length = detail
        subkind = getattr(sub[0], "name", str(sub[0]))
        if subkind == "BASE" and sub[1][0] in _NUMPY:
            dtype = _NUMPY[sub[1][0]]
            if value is None:
                return np.zeros(length if kind == "ARRAY" else 0, dtype=dtype)
            if isinstance(value, (bytes, bytearray, memoryview)):
                return np.frombuffer(bytes(value), dtype=dtype).copy()
            return np.asarray(value, dtype=dtype).reshape(-1)
        if value is None:
            value = [None] * (length if kind == "ARRAY" else 0)
        return [_convert(typestore, sub, v) for v in value]
    raise TypeError(f"unsupported field kind {kind}")


def to_msg(typestore, type_name: str, value: Any = None):
    """A rosbags message of ``type_name`` from a message object (returned as is), a dict (missing
    fields get ROS defaults, nested dicts for nested messages, lists / bytes / numpy arrays for
    arrays) or None (all defaults)."""
    if value is not None and getattr(value, "__msgtype__", None) == type_name:
        return value
    if value is not None and not isinstance(value, dict):
        raise TypeError(f"{type_name}: expected a dict or a message, got {type(value).__name__}")
    value = dict(value or {})
    _, fields = typestore.fielddefs[type_name]
    cls = typestore.types[type_name]
    kwargs = {}
    for name, desc in fields:
        kwargs[name] = _convert(typestore, desc, value.pop(name, None))
    if value:
        raise KeyError(f"{type_name} has no field(s) {sorted(value)}")
    return cls(**kwargs)


# ---------------------------------------------------------------------------------------------
# The peer.


@dataclass
class Received:
    """One accepted sample: the decoded message, its attachment, key and arrival time."""

    msg: Any
    attachment: Attachment
    keyexpr: str
    payload: bytes
    recv_time_ns: int
    #: The sample's Zenoh timestamp (ns since the epoch; None when the publisher set none):
    #: what rmw_zenoh hands rclpy as ``received_timestamp``.
    zenoh_time_ns: int | None = None


def _close_once(entity, *declared) -> None:
    """Marks ``entity`` (a Publisher or Subscription: ``_lock``, ``closed``) closed, once, then
    undeclares its Zenoh objects outside the lock (a callback in Zenoh's thread may hold it)."""
    with entity._lock:
        if entity.closed:
            return
        entity.closed = True
    for d in declared:
        d.undeclare()


class Publisher:
    """A ROS 2 publisher (rmw_publisher_data.cpp): a Zenoh publisher on the topic key and an
    ``MP`` liveliness token. ``publish`` serialises with rosbags and attaches the 33 bytes."""

    def __init__(self, peer: "Ros2Peer", topic: str, type_name: str, qos: QoS, entity_id: int, congestion_control: str):
        import zenoh

        self.peer, self.topic, self.type_name, self.qos, self.entity_id = peer, topic, type_name, qos, entity_id
        self.dds_type = dds_type_name(type_name)
        self.type_hash = peer.typestore.hash_rihs01(type_name)
        self.keyexpr = topic_keyexpr(peer.domain_id, topic, self.dds_type, self.type_hash)
        self.liveliness_keyexpr = endpoint_liveliness_keyexpr(
            peer.domain_id, peer.zid, peer.node_id, entity_id, PUBLISHER, peer.namespace, peer.node_name,
            topic, self.dds_type, self.type_hash, qos, peer.enclave)
        self.gid = gid_from_keyexpr(self.liveliness_keyexpr)
        self._seq = itertools.count(1)  # rmw_publisher_data.cpp: sequence_number_(1), then ++
        self._lock = threading.Lock()
        reliable = qos.reliability == RELIABILITY["reliable"]
        cc = {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}[congestion_control]
        # TRANSIENT_LOCAL: rmw_zenoh uses an AdvancedPublisher with a cache of `depth` samples
        # (rmw_publisher_data.cpp); zenoh-python's zenoh.ext offers the same.
        if qos.durability == DURABILITY["transient_local"]:
            import zenoh.ext as zext

            self._pub = zext.declare_advanced_publisher(
                peer.session, self.keyexpr, cache=zext.CacheConfig(max_samples=max(qos.depth, 1)),
                publisher_detection=True, congestion_control=cc,
                reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT)
        else:
            self._pub = peer.session.declare_publisher(
                self.keyexpr, congestion_control=cc,
                reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT)
        self._token = peer.session.liveliness().declare_token(self.liveliness_keyexpr)
        self.published = 0
        self.closed = False

    def serialize(self, msg_or_dict) -> bytes:
        msg = to_msg(self.peer.typestore, self.type_name, msg_or_dict)
        return bytes(self.peer.typestore.serialize_cdr(msg, self.type_name))

    def publish(self, msg_or_dict=None, source_time_ns: int | None = None) -> Attachment:
        """Serialises and puts one message; returns the attachment sent."""
        return self.publish_raw(self.serialize(msg_or_dict), source_time_ns)

    def publish_raw(self, cdr: bytes, source_time_ns: int | None = None, attachment: bytes | None | bool = True) -> Attachment | None:
        """Puts CDR bytes as they are. ``attachment=True``: the rmw_zenoh attachment (the next
        sequence number, ``source_time_ns`` or now); bytes: those; None/False: no attachment (a
        sample rmw_zenoh subscribers drop; for negative tests)."""
        with self._lock:
            if self.closed:
                raise RuntimeError("publisher closed")
            att = None
            if attachment is True:
                ts = time.time_ns() if source_time_ns is None else int(source_time_ns)
                att = Attachment(next(self._seq), ts, self.gid)
                self._pub.put(cdr, attachment=att.to_bytes())
            elif attachment:
                self._pub.put(cdr, attachment=bytes(attachment))
            else:
                self._pub.put(cdr)
            self.published += 1
            return att

    def close(self) -> None:
        _close_once(self, self._token, self._pub)


class Subscription:
    """A ROS 2 subscription (rmw_subscription_data.cpp): a Zenoh subscriber on the exact topic
    key and an ``MS`` token. Samples without a valid attachment are dropped and counted, like
    rmw_zenoh's ``on_sample`` ("Unable to obtain attachment"); accepted samples are deserialised
    with rosbags and given to ``callback`` (in Zenoh's thread) or put on ``queue``."""

    def __init__(self, peer: "Ros2Peer", topic: str, type_name: str, qos: QoS, entity_id: int,
                 callback: Callable[[Received], None] | None, queue: queue_mod.Queue | None, type_hash: str | None):
        self.peer, self.topic, self.type_name, self.qos, self.entity_id = peer, topic, type_name, qos, entity_id
        self.dds_type = dds_type_name(type_name)
        self.type_hash = type_hash or peer.typestore.hash_rihs01(type_name)
        self.keyexpr = topic_keyexpr(peer.domain_id, topic, self.dds_type, self.type_hash)
        self.liveliness_keyexpr = endpoint_liveliness_keyexpr(
            peer.domain_id, peer.zid, peer.node_id, entity_id, SUBSCRIPTION, peer.namespace, peer.node_name,
            topic, self.dds_type, self.type_hash, qos, peer.enclave)
        self.gid = gid_from_keyexpr(self.liveliness_keyexpr)
        self.callback = callback
        self.queue: queue_mod.Queue = queue if queue is not None else queue_mod.Queue()
        self.received = 0
        self.dropped_no_attachment = 0
        self.dropped_bad_attachment = 0
        self.dropped_undecodable = 0
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self.closed = False
        if qos.durability == DURABILITY["transient_local"]:
            import zenoh.ext as zext

            # rmw_subscription_data.cpp: TRANSIENT_LOCAL -> AdvancedSubscriber with history
            # (detect late publishers, max_samples = depth).
            self._sub = zext.declare_advanced_subscriber(
                peer.session, self.keyexpr, self._on_sample,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=max(qos.depth, 1)),
                subscriber_detection=True)
        else:
            self._sub = peer.session.declare_subscriber(self.keyexpr, self._on_sample)
        self._token = peer.session.liveliness().declare_token(self.liveliness_keyexpr)

    @property
    def dropped(self) -> int:
        return self.dropped_no_attachment + self.dropped_bad_attachment + self.dropped_undecodable

    def _on_sample(self, sample) -> None:
        raw_att = sample.attachment
        with self._lock:
            if raw_att is None:
                self.dropped_no_attachment += 1
                return
            try:
                att = decode_attachment(raw_att.to_bytes())
            except ValueError as e:
                self.dropped_bad_attachment += 1
                self.errors.append(str(e))
                return
        payload = sample.payload.to_bytes()
        try:
            msg = self.peer.typestore.deserialize_cdr(payload, self.type_name)
        except Exception as e:  # noqa: BLE001 - any rosbags failure is an undecodable sample
            with self._lock:
                self.dropped_undecodable += 1
                self.errors.append(f"{type(e).__name__}: {e}")
            return
        ts = sample.timestamp
        zenoh_ns = None
        if ts is not None:
            zenoh_ns = int(ts.get_time().timestamp() * 1e9) if hasattr(ts, "get_time") else None
        rec = Received(msg, att, str(sample.key_expr), payload, time.time_ns(), zenoh_ns)
        with self._lock:
            self.received += 1
        if self.callback is not None:
            self.callback(rec)
        else:
            self.queue.put(rec)

    def get(self, timeout: float | None = 5.0) -> Received:
        """The next accepted sample (queue mode); raises queue.Empty after ``timeout``."""
        return self.queue.get(timeout=timeout)

    def drain(self) -> list[Received]:
        out = []
        while True:
            try:
                out.append(self.queue.get_nowait())
            except queue_mod.Empty:
                return out

    def close(self) -> None:
        _close_once(self, self._token, self._sub)


class Ros2Peer:
    """One ROS 2 context with one node over a zenoh-python session.

    ``connect`` / ``listen``: Zenoh endpoints (``tcp/127.0.0.1:7447``); ``mode`` ``peer`` (rmw_zenoh's
    session default) or ``client``. Multicast scouting is off (rmw_zenoh's default too, design.md's
    table); ``config`` adds raw ``{json5 path: value}`` settings. The node's ``NN`` token is declared
    at once; ``close()`` (or leaving the ``with`` block) undeclares everything and closes the session.
    """

    def __init__(self, domain_id: int = 0, namespace: str = "/", node_name: str = "pourit_test_peer",
                 connect: Iterable[str] | None = None, listen: Iterable[str] | None = None, mode: str = "peer",
                 enclave: str = "/", multicast_scouting: bool = False, config: dict[str, Any] | None = None,
                 typestore=None):
        import zenoh

        if not namespace.startswith("/"):
            raise ValueError(f"namespace must be absolute: {namespace!r}")
        if mode not in ("peer", "client"):
            raise ValueError(f"mode must be peer or client: {mode!r}")
        self.domain_id, self.namespace, self.node_name, self.enclave = int(domain_id), namespace, node_name, enclave
        self.typestore = typestore if typestore is not None else new_typestore()
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
        # Zenoh's AdvancedPublisher (TRANSIENT_LOCAL publishers, as rmw_zenoh declares them) needs
        # timestamped samples: without this its declaration fails.
        conf.insert_json5("timestamping/enabled", "true")
        if connect is not None:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen is not None:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        for k, v in (config or {}).items():
            conf.insert_json5(k, json.dumps(v))
        self.session = zenoh.open(conf)
        # liveliness_utils.cpp: the token's <zid> is zenoh::Id::to_string() (lower-case hex).
        self.zid = str(self.session.zid())
        # rmw_context_impl_s.cpp get_next_entity_id(): node and entity ids from one per-context
        # counter starting at 0.
        self._ids = itertools.count(0)
        self.node_id = next(self._ids)
        self.liveliness_keyexpr = node_liveliness_keyexpr(self.domain_id, self.zid, self.node_id, namespace, node_name, enclave)
        self._token = self.session.liveliness().declare_token(self.liveliness_keyexpr)
        self.publishers: list[Publisher] = []
        self.subscriptions: list[Subscription] = []
        self.closed = False

    # -- types --------------------------------------------------------------------------------

    def register_msg(self, type_name: str, msg_text: str) -> str:
        """Registers a ``.msg`` definition; returns its RIHS01 hash."""
        register_msg(self.typestore, type_name, msg_text)
        return self.typestore.hash_rihs01(type_name)

    def type_hash(self, type_name: str) -> str:
        return self.typestore.hash_rihs01(type_name)

    def keyexpr(self, topic: str, type_name: str) -> str:
        """The data key of ``topic`` (resolved in this node's namespace) and ``type_name``."""
        return topic_keyexpr(self.domain_id, fully_qualified(self.namespace, topic), dds_type_name(type_name), self.type_hash(type_name))

    # -- entities -----------------------------------------------------------------------------

    def publisher(self, topic: str, type_name: str, qos: QoS = QOS_DEFAULT, congestion_control: str = "block") -> Publisher:
        """A publisher on ``topic``. ``congestion_control``: rmw_zenoh uses ``drop`` unless the
        QoS is reliable + keep-all (rmw_publisher_data.cpp); this test peer blocks by default so
        that a test never loses a frame to a busy machine; pass ``"drop"`` for rmw_zenoh's."""
        self._check_open()
        p = Publisher(self, fully_qualified(self.namespace, topic), type_name, qos, next(self._ids), congestion_control)
        self.publishers.append(p)
        return p

    def subscribe(self, topic: str, type_name: str, callback: Callable[[Received], None] | None = None,
                  queue: queue_mod.Queue | None = None, qos: QoS = QOS_DEFAULT, type_hash: str | None = None) -> Subscription:
        """A subscription on ``topic``; without ``callback`` the samples go to ``queue`` (a new
        one unless given; ``sub.get(timeout)``). ``type_hash`` overrides the hash in the key (to
        check that a mismatched hash receives nothing)."""
        self._check_open()
        s = Subscription(self, fully_qualified(self.namespace, topic), type_name, qos, next(self._ids), callback, queue, type_hash)
        self.subscriptions.append(s)
        return s

    # -- graph --------------------------------------------------------------------------------

    def liveliness_keys(self, timeout: float = 1.0, all_domains: bool = False) -> list[str]:
        """Every live token under ``@ros2_lv/<domain>/**`` (or ``@ros2_lv/**``), this peer's included
        (rmw_zenoh's context init does the same ``liveliness_get`` on ``@ros2_lv/<domain>/**``,
        liveliness_utils.cpp ``subscription_token``)."""
        self._check_open()
        sel = f"{ADMIN_SPACE}/**" if all_domains else f"{ADMIN_SPACE}/{self.domain_id}/**"
        keys = []
        for reply in self.session.liveliness().get(sel, timeout=timeout):
            if reply.ok is not None:
                keys.append(str(reply.ok.key_expr))
        return keys

    def graph(self, timeout: float = 1.0, all_domains: bool = False) -> Graph:
        """The ROS graph from the liveliness tokens (nodes, publishers, subscriptions, ...)."""
        return Graph.from_keyexprs(self.liveliness_keys(timeout, all_domains))

    def wait_for_graph(self, predicate: Callable[[Graph], bool], timeout: float = 10.0, query_timeout: float = 0.5) -> Graph:
        """Polls the graph until ``predicate(graph)``; returns it, or raises TimeoutError with the
        last graph seen."""
        deadline = time.monotonic() + timeout
        while True:
            g = self.graph(query_timeout)
            if predicate(g):
                return g
            if time.monotonic() > deadline:
                raise TimeoutError(f"graph condition not met in {timeout} s; last graph: nodes={g.node_names()} topics={g.topic_names_and_types()}")
            time.sleep(0.05)

    def wait_for_subscribers(self, publisher: Publisher, count: int = 1, timeout: float = 10.0) -> Graph:
        """Waits until ``count`` remote subscriptions with the publisher's type hash are live."""
        return self.wait_for_graph(
            lambda g: sum(1 for s in g.subscriptions_of(publisher.topic)
                          if s.type_hash == publisher.type_hash and s.zid != self.zid) >= count, timeout)

    def wait_for_publishers(self, subscription: Subscription, count: int = 1, timeout: float = 10.0) -> Graph:
        return self.wait_for_graph(
            lambda g: sum(1 for p in g.publishers_of(subscription.topic)
                          if p.type_hash == subscription.type_hash and p.zid != self.zid) >= count, timeout)

    # -- lifetime -----------------------------------------------------------------------------

    def _check_open(self):
        if self.closed:
            raise RuntimeError("Ros2Peer closed")

    def close(self) -> None:
        """Undeclares the publishers, subscriptions and node token, then closes the session."""
        if self.closed:
            return
        self.closed = True
        for e in self.publishers + self.subscriptions:
            e.close()
        self._token.undeclare()
        self.session.close()

    def __enter__(self) -> "Ros2Peer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = [
    "ADMIN_SPACE", "ATTACHMENT_SIZE", "CDR_LE_HEADER", "Attachment", "Graph", "GraphEntity", "Publisher", "QoS",
    "QOS_DEFAULT", "QOS_TF_STATIC", "RMW_ZENOH_DEFAULT_QOS", "Received", "Ros2Peer", "Subscription", "dds_type_name",
    "decode_attachment", "demangle_name", "encode_attachment", "endpoint_liveliness_keyexpr", "fully_qualified",
    "gid_from_keyexpr", "keyexpr_to_qos", "mangle_name", "new_typestore", "node_liveliness_keyexpr",
    "parse_liveliness_keyexpr", "qos_to_keyexpr", "register_msg", "ros_type_name", "strip_slashes", "to_msg",
    "topic_keyexpr",
]
