"""The independent ROS 2 peer (tests/ros2_peer.py) on its own: no pourit binary needed.

* the wire rules against the example strings of rmw_zenoh's docs/design.md, against zenoh-ext's
  own serialiser (the attachment) and, when its wheel is unpacked locally, against the pure
  functions of the independent ``zenoh-ros2-sdk`` package;
* two peers on loopback (one listening on a free TCP port, one connecting; multicast scouting
  off) exchanging sensor_msgs/Image, geometry_msgs/TwistStamped and pourit_msgs/Feedback, dropping
  samples without (or with a malformed) attachment, seeing each other in the graph.
"""

from __future__ import annotations

import os
import socket
import struct
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

import ros2_peer as rp  # noqa: E402
from ros2_peer import QoS, Ros2Peer  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data/sample/session.mcap"

# ---------------------------------------------------------------------------------------------
# Examples copied verbatim from rmw_zenoh's docs/design.md (ros2/rmw_zenoh, rolling, sections
# "Topic and Service name mapping to Zenoh key expressions" and "Graph Cache", produced there with
# the demo_nodes_cpp package).

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
ADD_TWO_INTS_HASH = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
DESIGN_KEY_CHATTER = "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DESIGN_KEY_ROBOT1_CHATTER = "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DESIGN_KEY_ADD_TWO_INTS = "2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
DESIGN_LV_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DESIGN_LV_LISTENER_SUB = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,"
DESIGN_LV_TALKER_PUB = "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
DESIGN_LV_SERVER = "@ros2_lv/2/f9980ee0495eaafb3e38f0d19e2eae12/0/10/SS/%/%/add_two_ints_server/%add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a/::,10:,:,:,,"
DESIGN_LV_CLIENT = "@ros2_lv/2/e1dc8d1b45ae8717fce78689cc655685/0/10/SC/%/%/add_two_ints_client/%add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a/::,10:,:,:,,"


def feedback_msg_text() -> str:
    """pourit_msgs/msg/Feedback: the repository's definition, else the copy handed over with the brief."""
    for p in (REPO / "ros2/pourit_msgs/msg/Feedback.msg", Path(os.environ.get("POURIT_FEEDBACK_MSG", "/tmp/Feedback.msg"))):
        if p.exists():
            return p.read_text()
    pytest.skip("pourit_msgs/msg/Feedback.msg not found (ros2/pourit_msgs/msg/ or POURIT_FEEDBACK_MSG)")


# ---------------------------------------------------------------------------------------------
# Pure wire rules.


def test_data_keys_equal_design_md_examples():
    ts = rp.new_typestore()
    assert ts.hash_rihs01("std_msgs/msg/String") == STRING_HASH  # rosbags' REP-2016 hash = rosidl's
    dds = rp.dds_type_name("std_msgs/msg/String")
    assert dds == "std_msgs::msg::dds_::String_" and rp.ros_type_name(dds) == "std_msgs/msg/String"
    assert rp.topic_keyexpr(0, "/chatter", dds, STRING_HASH) == DESIGN_KEY_CHATTER
    assert rp.topic_keyexpr(0, rp.fully_qualified("/robot1", "chatter"), dds, STRING_HASH) == DESIGN_KEY_ROBOT1_CHATTER
    srv = rp.dds_type_name("example_interfaces/srv/AddTwoInts")
    assert rp.topic_keyexpr(2, "/add_two_ints", srv, ADD_TWO_INTS_HASH) == DESIGN_KEY_ADD_TWO_INTS


def test_liveliness_tokens_equal_design_md_examples():
    dds = "std_msgs::msg::dds_::String_"
    srv = "example_interfaces::srv::dds_::AddTwoInts_"
    assert rp.node_liveliness_keyexpr(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener") == DESIGN_LV_LISTENER_NODE
    assert rp.endpoint_liveliness_keyexpr(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, rp.SUBSCRIPTION, "/", "listener",
                                          "/chatter", dds, STRING_HASH, QoS.make(depth=10)) == DESIGN_LV_LISTENER_SUB
    assert rp.endpoint_liveliness_keyexpr(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, rp.PUBLISHER, "/", "talker",
                                          "/chatter", dds, STRING_HASH, QoS.make(depth=7)) == DESIGN_LV_TALKER_PUB
    assert rp.endpoint_liveliness_keyexpr(2, "f9980ee0495eaafb3e38f0d19e2eae12", 0, 10, rp.SERVICE, "/", "add_two_ints_server",
                                          "/add_two_ints", srv, ADD_TWO_INTS_HASH, QoS.make(depth=10)) == DESIGN_LV_SERVER
    assert rp.endpoint_liveliness_keyexpr(2, "e1dc8d1b45ae8717fce78689cc655685", 0, 10, rp.CLIENT, "/", "add_two_ints_client",
                                          "/add_two_ints", srv, ADD_TWO_INTS_HASH, QoS.make(depth=10)) == DESIGN_LV_CLIENT

    g = rp.Graph.from_keyexprs([DESIGN_LV_LISTENER_NODE, DESIGN_LV_LISTENER_SUB, DESIGN_LV_TALKER_PUB, DESIGN_LV_SERVER, DESIGN_LV_CLIENT])
    assert g.node_names() == ["/listener"] and not g.invalid
    assert g.topic_names_and_types() == {"/chatter": ["std_msgs/msg/String"]}
    (pub,) = g.publishers
    assert (pub.domain_id, pub.zid, pub.node_id, pub.entity_id, pub.node_name, pub.namespace, pub.enclave) == (
        2, "8b20917502ee955ac4476e0266340d5c", "0", "10", "talker", "/", "/")
    assert (pub.topic, pub.type, pub.type_hash, pub.qos.depth, pub.qos) == ("/chatter", "std_msgs/msg/String", STRING_HASH, 7, QoS.make(depth=7))
    assert [s.topic for s in g.services] == ["/add_two_ints"] and [c.type for c in g.clients] == ["example_interfaces/srv/AddTwoInts"]


def test_mangling_and_namespaces():
    assert rp.mangle_name("/") == "%" and rp.mangle_name("/robot1/arm") == "%robot1%arm"
    assert rp.demangle_name("%robot1%arm") == "/robot1/arm"
    key = rp.node_liveliness_keyexpr(0, "1234", 3, "/robot1/arm", "pourit", enclave="/")
    assert key == "@ros2_lv/0/1234/3/3/NN/%/%robot1%arm/pourit"
    e = rp.parse_liveliness_keyexpr(key)
    assert (e.namespace, e.node_name, e.node_fqn) == ("/robot1/arm", "pourit", "/robot1/arm/pourit")


@pytest.mark.parametrize("bad", [
    "@ros2_lv/0/z/0/0/NN/%/%",                       # 8 parts
    "@ros2_lv/0/z/0/0/XX/%/%/n",                     # unknown entity kind
    "@ros2_lv/0/z/0/1/MP/%/%/n/%t/pkg::msg::dds_::T_/RIHS01_00",  # endpoint without QoS
    "@ros2_lv/0/z/0/1/MP/%/%/n/%t/pkg::msg::dds_::T_/RIHS01_00/::,10:,:,:",  # QoS with 5 parts
    "@ros2_lv/0/z/0/1/MP/%/%/n/%t/pkg::msg::dds_::T_/RIHS01_00/9::,10:,:,:,,",  # unknown reliability
])
def test_invalid_tokens_are_rejected(bad):
    with pytest.raises(ValueError):
        rp.parse_liveliness_keyexpr(bad)
    assert rp.Graph.from_keyexprs([bad]).invalid


def test_qos_keyexpr_round_trip():
    assert rp.qos_to_keyexpr(rp.RMW_ZENOH_DEFAULT_QOS) == "::,:,:,:,,"
    assert rp.qos_to_keyexpr(rp.QOS_TF_STATIC) == ":1:,1:,:,:,,"
    best_effort = QoS.make(reliability="best_effort", history="keep_all", depth=5)
    assert rp.qos_to_keyexpr(best_effort) == "2::2,5:,:,:,,"
    for q in (rp.RMW_ZENOH_DEFAULT_QOS, rp.QOS_DEFAULT, rp.QOS_TF_STATIC, best_effort,
              QoS(deadline=(1, 500), lifespan=(0, 7), liveliness_lease_duration=(3, 0))):
        assert rp.keyexpr_to_qos(rp.qos_to_keyexpr(q)) == q


def test_attachment_layout_is_zenoh_ext_serialisation():
    gid = bytes(range(0xE0, 0xF0))
    att = rp.encode_attachment(42, 1_234_567_890_123, gid)
    assert len(att) == 33 and att[16] == 0x10 and att[17:] == gid
    assert struct.unpack_from("<qq", att) == (42, 1_234_567_890_123)
    # rmw_zenoh writes it with zenoh-ext's Serializer (int64, int64, std::array<uint8_t, 16>);
    # zenoh-python's zenoh.ext.z_serialize of (Int64, Int64, list of 16 UInt8) is the same format.
    from zenoh.ext import Int64, UInt8, z_serialize

    assert z_serialize((Int64(42), Int64(1_234_567_890_123), [UInt8(b) for b in gid])).to_bytes() == att
    assert rp.decode_attachment(att) == rp.Attachment(42, 1_234_567_890_123, gid)
    for bad in (None, b"", att[:-1], att + b"\0", att[:16] + b"\x0f" + gid):
        with pytest.raises(ValueError):
            rp.decode_attachment(bad)


def _load_zenoh_ros2_sdk():
    """zenoh-ros2-sdk's pure modules, without its package __init__ (which opens sessions and
    clones message repositories): the installed package (python/train's test extra), or the
    folder ZENOH_ROS2_SDK_DIR holding `zenoh_ros2_sdk/`."""
    import importlib.util

    if "ZENOH_ROS2_SDK_DIR" in os.environ:
        root = Path(os.environ["ZENOH_ROS2_SDK_DIR"]) / "zenoh_ros2_sdk"
    else:
        spec = importlib.util.find_spec("zenoh_ros2_sdk") if "zenoh_ros2_sdk" not in sys.modules else None
        locations = list(spec.submodule_search_locations or []) if spec else list(getattr(sys.modules.get("zenoh_ros2_sdk"), "__path__", []))
        root = Path(locations[0]) if locations else Path("zenoh_ros2_sdk-not-installed")
    if not (root / "keyexpr.py").exists():
        pytest.skip(f"zenoh_ros2_sdk sources not found at {root} (pip install zenoh-ros2-sdk: python/train[test])")
    if "zenoh_ros2_sdk" not in sys.modules:
        pkg = types.ModuleType("zenoh_ros2_sdk")
        pkg.__path__ = [str(root)]
        sys.modules["zenoh_ros2_sdk"] = pkg
    try:
        import zenoh_ros2_sdk.attachment as att
        import zenoh_ros2_sdk.entity as ent
        import zenoh_ros2_sdk.keyexpr as kx
        import zenoh_ros2_sdk.utils as utils
    except ImportError as e:
        pytest.skip(f"zenoh_ros2_sdk does not import offline: {e}")
    return kx, att, ent, utils


def test_cross_check_with_zenoh_ros2_sdk():
    kx, att, ent, utils = _load_zenoh_ros2_sdk()
    ts = rp.new_typestore()
    for ros_type in ("std_msgs/msg/String", "sensor_msgs/msg/Image", "geometry_msgs/msg/TwistStamped", "tf2_msgs/msg/TFMessage"):
        assert utils.ros2_to_dds_type(ros_type) == rp.dds_type_name(ros_type)
        assert utils.dds_to_ros_type(rp.dds_type_name(ros_type)) == ros_type
        h = ts.hash_rihs01(ros_type)
        for topic in ("/camera/image_raw", "/robot1/chatter"):
            assert kx.topic_keyexpr(0, topic, rp.dds_type_name(ros_type), h) == rp.topic_keyexpr(0, topic, rp.dds_type_name(ros_type), h)
    zid = "8b20917502ee955ac4476e0266340d5c"
    node = ent.NodeEntity(domain_id=2, session_id=zid, node_id=0, node_name="talker", namespace="/")
    assert kx.node_liveliness_keyexpr(node) == rp.node_liveliness_keyexpr(2, zid, 0, "/", "talker")
    ep = ent.EndpointEntity(node=node, entity_id=10, kind=ent.EntityKind.PUBLISHER, name="/chatter",
                            dds_type_name="std_msgs::msg::dds_::String_", type_hash=STRING_HASH, qos="::,7:,:,:,,")
    assert kx.endpoint_liveliness_keyexpr(ep) == DESIGN_LV_TALKER_PUB
    a = att.Attachment(sequence_id=5, timestamp_ns=99, gid=bytes(range(16)))
    assert a.to_bytes() == rp.encode_attachment(5, 99, bytes(range(16)))
    # The SDK's RIHS01 for a custom .msg (its own implementation of REP-2016) against rosbags'.
    assert utils.get_type_hash("std_msgs/msg/String", "string data") == STRING_HASH


def test_dicts_become_messages():
    ts = rp.new_typestore()
    m = rp.to_msg(ts, "geometry_msgs/msg/TwistStamped", {"header": {"frame_id": "base", "stamp": {"sec": 3}}, "twist": {"linear": {"x": 0.5}}})
    assert m.header.stamp.sec == 3 and m.header.stamp.nanosec == 0 and m.twist.linear.x == 0.5 and m.twist.angular.z == 0.0
    info = rp.to_msg(ts, "sensor_msgs/msg/CameraInfo", {"k": [1, 0, 2, 0, 1, 3, 0, 0, 1]})
    assert info.k.dtype == np.float64 and info.d.size == 0 and info.p.shape == (12,)
    cdr = bytes(ts.serialize_cdr(m, "geometry_msgs/msg/TwistStamped"))
    assert cdr[:4] == rp.CDR_LE_HEADER
    with pytest.raises(KeyError):
        rp.to_msg(ts, "geometry_msgs/msg/Twist", {"linera": {}})


# ---------------------------------------------------------------------------------------------
# Two peers on loopback.


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def peers():
    port = free_port()
    a = Ros2Peer(node_name="peer_a", listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    b = Ros2Peer(node_name="peer_b", namespace="/robot1", connect=[f"tcp/127.0.0.1:{port}"], listen=[])
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_image_and_twist_exchange(peers):
    a, b = peers
    img_sub = b.subscribe("/camera/image_raw", "sensor_msgs/msg/Image")
    tw_sub = b.subscribe("cmd_vel", "geometry_msgs/msg/TwistStamped")  # relative: /robot1/cmd_vel
    assert tw_sub.topic == "/robot1/cmd_vel"
    img_pub = a.publisher("/camera/image_raw", "sensor_msgs/msg/Image")
    tw_pub = a.publisher("/robot1/cmd_vel", "geometry_msgs/msg/TwistStamped")
    a.wait_for_subscribers(img_pub, timeout=10)
    a.wait_for_subscribers(tw_pub, timeout=10)

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for h, w in ((48, 64), (480, 480), (3, 5))]
    for i, px in enumerate(frames):
        img_pub.publish({"header": {"stamp": {"sec": 10 + i, "nanosec": 5}, "frame_id": "camera_optical_frame"},
                         "height": px.shape[0], "width": px.shape[1], "encoding": "rgb8", "step": 3 * px.shape[1],
                         "data": px.reshape(-1)}, source_time_ns=1_000 + i)
    tw_pub.publish({"header": {"frame_id": "base"}, "twist": {"linear": {"x": 0.25, "y": -0.5}}})

    got = [img_sub.get(timeout=10) for _ in frames]
    for i, (r, px) in enumerate(zip(got, frames)):
        assert r.keyexpr == img_pub.keyexpr == f"0/camera/image_raw/sensor_msgs::msg::dds_::Image_/{b.type_hash('sensor_msgs/msg/Image')}"
        assert r.payload[:4] == rp.CDR_LE_HEADER
        assert (r.attachment.sequence_number, r.attachment.source_timestamp, r.attachment.gid) == (i + 1, 1_000 + i, img_pub.gid)
        m = r.msg
        assert (m.height, m.width, m.encoding, m.step, m.header.stamp.sec, m.header.frame_id) == (
            px.shape[0], px.shape[1], "rgb8", 3 * px.shape[1], 10 + i, "camera_optical_frame")
        assert np.array_equal(m.data.reshape(px.shape), px)
    t = tw_sub.get(timeout=10)
    assert t.keyexpr.startswith("0/robot1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_")
    assert (t.msg.twist.linear.x, t.msg.twist.linear.y, t.msg.header.frame_id) == (0.25, -0.5, "base")
    assert t.attachment.sequence_number == 1 and abs(t.attachment.source_timestamp - time.time_ns()) < 60e9
    assert img_sub.dropped == 0 and tw_sub.dropped == 0


def test_samples_without_valid_attachment_are_dropped_and_counted(peers):
    a, b = peers
    sub = b.subscribe("/chatter", "std_msgs/msg/String")
    pub = a.publisher("/chatter", "std_msgs/msg/String")
    a.wait_for_subscribers(pub, timeout=10)
    cdr = pub.serialize({"data": "no attachment"})
    a.session.put(pub.keyexpr, cdr)                     # a plain Zenoh put: no attachment
    pub.publish_raw(cdr, attachment=None)               # the same through the publisher
    pub.publish_raw(cdr, attachment=b"\x01" * 17)       # malformed: 17 bytes
    pub.publish_raw(cdr, attachment=rp.encode_attachment(1, 2, bytes(16))[:16] + b"\x08" + bytes(8))  # GID length 8
    pub.publish({"data": "valid"})
    r = sub.get(timeout=10)   # same session and key: delivered in order, so the drops came first
    assert r.msg.data == "valid" and r.attachment.sequence_number == 1
    assert (sub.dropped_no_attachment, sub.dropped_bad_attachment, sub.received) == (2, 2, 1)
    assert sub.queue.empty()


def test_wrong_type_hash_receives_nothing(peers):
    a, b = peers
    wrong = b.subscribe("/chatter", "std_msgs/msg/String", type_hash="RIHS01_" + "0" * 64)
    right = b.subscribe("/chatter", "std_msgs/msg/String")
    pub = a.publisher("/chatter", "std_msgs/msg/String")
    a.wait_for_subscribers(pub, timeout=10)
    pub.publish({"data": "x"})
    assert right.get(timeout=10).msg.data == "x"
    time.sleep(0.2)
    assert wrong.received == 0 and wrong.dropped == 0


def test_graph_lists_the_other_peer(peers):
    a, b = peers
    ts = a.typestore
    pub = a.publisher("/camera/image_raw", "sensor_msgs/msg/Image")
    sub = a.subscribe("/pourit/feedback", "geometry_msgs/msg/TwistStamped", qos=QoS.make(reliability="best_effort", depth=5))
    bsub = b.subscribe("chatter", "std_msgs/msg/String")
    g = b.wait_for_graph(lambda g: g.publishers_of("/camera/image_raw") and g.subscriptions_of("/pourit/feedback")
                         and g.subscriptions_of("/robot1/chatter"), timeout=10)
    assert g.node_names() == ["/peer_a", "/robot1/peer_b"] and not g.invalid
    assert g.topic_names_and_types() == {"/camera/image_raw": ["sensor_msgs/msg/Image"],
                                         "/pourit/feedback": ["geometry_msgs/msg/TwistStamped"],
                                         "/robot1/chatter": ["std_msgs/msg/String"]}
    (p,) = g.publishers_of("/camera/image_raw")
    assert (p.node_fqn, p.zid, p.type, p.dds_type, p.type_hash, p.qos) == (
        "/peer_a", a.zid, "sensor_msgs/msg/Image", "sensor_msgs::msg::dds_::Image_", ts.hash_rihs01("sensor_msgs/msg/Image"), rp.QOS_DEFAULT)
    assert p.keyexpr == pub.liveliness_keyexpr
    (s,) = g.subscriptions_of("/pourit/feedback")
    assert (s.node_fqn, s.type_hash, s.qos.reliability, s.qos.depth) == ("/peer_a", ts.hash_rihs01("geometry_msgs/msg/TwistStamped"), 2, 5)
    assert s.keyexpr == sub.liveliness_keyexpr
    (c,) = g.subscriptions_of("/robot1/chatter")
    assert (c.node_fqn, c.namespace, c.zid) == ("/robot1/peer_b", "/robot1", b.zid) and c.keyexpr == bsub.liveliness_keyexpr
    # the node's own token: entity id = node id (design.md's "<node_id>/<node_id>/NN")
    (na,) = [n for n in g.nodes if n.zid == a.zid]
    assert na.keyexpr == a.liveliness_keyexpr == f"@ros2_lv/0/{a.zid}/0/0/NN/%/%/peer_a"
    assert a.graph().of_node("/peer_a").publishers[0].topic == "/camera/image_raw"

    # closing undeclares every token: the other side's graph forgets the peer
    pub.close()
    b.wait_for_graph(lambda g: not g.publishers_of("/camera/image_raw"), timeout=10)
    a.close()
    g = b.wait_for_graph(lambda g: g.node_names() == ["/robot1/peer_b"], timeout=10)
    assert not g.subscriptions_of("/pourit/feedback")


def test_other_domain_is_invisible():
    port = free_port()
    with Ros2Peer(node_name="d0", listen=[f"tcp/127.0.0.1:{port}"], connect=[]) as a, \
            Ros2Peer(domain_id=7, node_name="d7", connect=[f"tcp/127.0.0.1:{port}"], listen=[]) as b:
        pub = b.publisher("/chatter", "std_msgs/msg/String")
        assert pub.keyexpr.startswith("7/chatter/")
        sub = a.subscribe("/chatter", "std_msgs/msg/String")
        deadline = time.monotonic() + 10
        while not any(e.domain_id == 7 for e in a.graph(0.5, all_domains=True).publishers):  # connected
            assert time.monotonic() < deadline, "peer d7 never appeared under @ros2_lv/**"
        assert b.graph().node_names() == ["/d7"] and a.graph().node_names() == ["/d0"]
        assert not a.graph().publishers_of("/chatter")
        pub.publish({"data": "x"})
        time.sleep(0.3)
        assert sub.received == 0 and sub.dropped == 0


def test_custom_feedback_type(peers):
    a, b = peers
    text = feedback_msg_text()
    h = a.register_msg("pourit_msgs/msg/Feedback", text)
    assert b.register_msg("pourit_msgs/msg/Feedback", text) == h and h.startswith("RIHS01_") and len(h) == 7 + 64
    sub = b.subscribe("/pourit/feedback", "pourit_msgs/msg/Feedback")
    pub = a.publisher("/pourit/feedback", "pourit_msgs/msg/Feedback")
    assert pub.keyexpr == f"0/pourit/feedback/pourit_msgs::msg::dds_::Feedback_/{h}"
    a.wait_for_subscribers(pub, timeout=10)
    ts = a.typestore
    fb = ts.types["pourit_msgs/msg/Feedback"]
    assert fb.REASON_NO_STREAM == 3 and fb.LANDING_PARABOLA == 2 and fb.TRACK_LOST == 3
    pub.publish({"header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "base"}, "valid": True,
                 "invalid_reason": fb.REASON_NONE, "liquid_probability": 0.75, "mask_pixels": 1234,
                 "landing_point": {"x": 0.4, "y": 0.05, "z": 0.81}, "landing_model": fb.LANDING_PARABOLA,
                 "distance": float("nan"), "inside_mouth": -1, "source_pose_skew_ns": -5_000_000,
                 "track_state": fb.TRACK_PREDICTED, "track_since_observation_ns": 33_000_000, "track_gated": True})
    m = sub.get(timeout=10).msg
    assert (m.valid, m.mask_pixels, m.landing_model, m.inside_mouth, m.source_pose_skew_ns, m.track_gated) == (True, 1234, 2, -1, -5_000_000, True)
    assert m.liquid_probability == pytest.approx(0.75) and m.landing_point.y == 0.05 and np.isnan(m.distance)
    g = b.graph()
    assert g.topic_names_and_types()["/pourit/feedback"] == ["pourit_msgs/msg/Feedback"]
    assert {e.type_hash for e in g.publishers_of("/pourit/feedback")} == {h}
    # the independent SDK's REP-2016 implementation agrees on the hash, when it is available
    try:
        _, _, _, utils = _load_zenoh_ros2_sdk()
    except pytest.skip.Exception:
        return
    deps = {"std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
            "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
            "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
            "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n"}
    try:
        sdk_hash = utils.get_type_hash("pourit_msgs/msg/Feedback", text, deps)
    except Exception as e:  # noqa: BLE001 - the SDK's parser is not under test
        pytest.skip(f"zenoh_ros2_sdk cannot hash Feedback offline: {e}")
    assert sdk_hash == h


def test_transient_local_reaches_a_late_subscriber(peers):
    a, b = peers
    pub = a.publisher("/tf_static", "tf2_msgs/msg/TFMessage", qos=rp.QOS_TF_STATIC)
    pub.publish({"transforms": [{"header": {"frame_id": "base"}, "child_frame_id": "camera_optical_frame",
                                 "transform": {"rotation": {"w": 1.0}}}]})
    time.sleep(0.2)
    sub = b.subscribe("/tf_static", "tf2_msgs/msg/TFMessage", qos=rp.QOS_TF_STATIC)
    m = sub.get(timeout=10).msg
    assert m.transforms[0].child_frame_id == "camera_optical_frame" and m.transforms[0].transform.rotation.w == 1.0


def test_publish_session_over_the_peer(peers):
    if not SAMPLE.exists():
        pytest.skip(f"{SAMPLE} missing")
    import ros2_bag

    a, b = peers
    subs = {t: b.subscribe(t, ty) for t, ty in ros2_bag.DEFAULT_TOPICS.values() if t != "/tf_static"}
    tf = b.subscribe("/tf_static", "tf2_msgs/msg/TFMessage", qos=rp.QOS_TF_STATIC)
    expected = {}
    for _, topic, _, _ in ros2_bag.session_messages(SAMPLE):
        expected[topic] = expected.get(topic, 0) + 1
        if sum(expected.values()) == 15:
            break
    counts = ros2_bag.publish_session(a, SAMPLE, rate=None, limit=15, wait_for_subscribers=1)
    assert counts == expected
    for topic, n in expected.items():
        sub = tf if topic == "/tf_static" else subs[topic]
        got = [sub.get(timeout=10) for _ in range(n)]
        assert [r.attachment.sequence_number for r in got] == list(range(1, n + 1))
        assert all(r.msg.__msgtype__ == dict(ros2_bag.DEFAULT_TOPICS.values())[topic] for r in got)
    img = subs["/camera/image_raw"]
    assert img.dropped == 0 and img.received == expected["/camera/image_raw"]


def test_client_mode_through_a_listening_peer():
    port = free_port()
    with Ros2Peer(node_name="host", listen=[f"tcp/127.0.0.1:{port}"], connect=[]) as host, \
            Ros2Peer(node_name="client", mode="client", connect=[f"tcp/127.0.0.1:{port}"]) as client:
        sub = host.subscribe("/chatter", "std_msgs/msg/String")
        pub = client.publisher("/chatter", "std_msgs/msg/String")
        client.wait_for_subscribers(pub, timeout=10)
        assert host.wait_for_graph(lambda g: "/client" in g.node_names(), timeout=10).publishers_of("/chatter")[0].zid == client.zid
        pub.publish({"data": "from a client"})
        assert sub.get(timeout=10).msg.data == "from a client"
