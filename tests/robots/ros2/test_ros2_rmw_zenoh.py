"""rmw_zenoh's wire format as written in its design document (ros2/rmw_zenoh ``docs/design.md``): the
document's own examples are reproduced exactly, and the transport puts them on a real Zenoh session.

Not a test against a live rmw_zenoh node (none is installable here): against the document.
"""

from __future__ import annotations

import struct
import threading
import time

import pytest

from harness import wait_until
from robots.ros2 import msgs
from robots.ros2 import rmw_zenoh as rz
from robots.ros2.transport import BridgeTransport, RmwZenohTransport, resolve

pytestmark = pytest.mark.process

#: the examples of docs/design.md ("Topic and Service name mapping", "Graph Cache")
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DOC_CHATTER = "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
DOC_CHATTER_NS = "0/robot1/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
DOC_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DOC_LISTENER_SUB = ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
                    "std_msgs::msg::dds_::String_/" + STRING_HASH + "/::,10:,:,:,,")
DOC_TALKER_PUB = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                  "std_msgs::msg::dds_::String_/" + STRING_HASH + "/::,7:,:,:,,")
STRING = "std_msgs/msg/String"


def test_the_documents_string_hash_is_the_real_one():
    assert msgs.typestore().hash_rihs01(STRING) == STRING_HASH  # the doc's hash is Kilted's String


def test_topic_keys_are_the_documents():
    dds = msgs.dds_type_name(STRING)
    assert dds == "std_msgs::msg::dds_::String_"
    assert rz.topic_key(0, "/chatter", dds, STRING_HASH) == DOC_CHATTER
    assert rz.topic_key(0, "/robot1/chatter", dds, STRING_HASH) == DOC_CHATTER_NS
    assert rz.topic_key(0, "/robot1/chatter", dds, STRING_HASH) != DOC_CHATTER  # positive control
    with pytest.raises(ValueError):
        rz.topic_key(0, "chatter", dds, STRING_HASH)  # relative names are resolved first
    # the adapter's own keys, with the real hashes
    key = rz.topic_key(0, "/robot7/cmd_vel", msgs.dds_type_name(msgs.TWIST), msgs.type_hash(msgs.TWIST))
    assert key == ("0/robot7/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
                   "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a")


def test_liveliness_tokens_are_the_documents():
    dds = msgs.dds_type_name(STRING)
    assert rz.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener") == DOC_LISTENER_NODE
    sub = rz.entity_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, rz.EntityKind.SUBSCRIPTION, "/",
                          "listener", "/chatter", dds, STRING_HASH, rz.Qos(depth=10))
    assert sub == DOC_LISTENER_SUB
    pub = rz.entity_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, rz.EntityKind.PUBLISHER, "/",
                          "talker", "/chatter", dds, STRING_HASH, rz.Qos(depth=7))
    assert pub == DOC_TALKER_PUB
    # namespaces and topics are mangled, every non-default QoS field is written
    tok = rz.entity_token(0, "ab", 1, 2, "MS", "/robot7", "n", "/robot7/tf_static", "T", "H",
                          rz.Qos(reliability=rz.BEST_EFFORT, durability=rz.TRANSIENT_LOCAL, depth=1))
    assert tok == "@ros2_lv/0/ab/1/2/MS/%/%robot7/n/%robot7%tf_static/T/H/2:1:,1:,:,:,,"
    assert rz.qos_keyexpr(rz.DEFAULT_QOS) == ":" * 2 + ",:,:,:,,"


def test_attachment_layout_is_the_documents():
    gid = bytes(range(16))
    att = rz.encode_attachment(7, 1_797_320_000_123_456_789, gid)
    assert len(att) == 8 + 8 + 1 + 16
    assert att[:8] == (7).to_bytes(8, "little")  # int64 LE sequence number
    assert att[8:16] == (1_797_320_000_123_456_789).to_bytes(8, "little")  # int64 LE ns since the epoch
    assert att[16] == 16 and att[17:] == gid  # GID length, then the GID
    assert rz.decode_attachment(att) == rz.Attachment(7, 1_797_320_000_123_456_789, gid)
    for bad in (att[:-1], att[:16] + b"\x08" + gid):
        with pytest.raises(ValueError):
            rz.decode_attachment(bad)
    with pytest.raises(ValueError):
        rz.encode_attachment(1, 0, b"short")
    assert struct.unpack("<q", rz.encode_attachment(-1, 0, gid)[:8]) == (-1,)


def test_resolve_names():
    assert resolve("/robot7", "cmd_vel") == "/robot7/cmd_vel"
    assert resolve("/", "cmd_vel") == "/cmd_vel"
    assert resolve("/robot7", "/tf") == "/tf"


class Catch:
    """Samples (payload, attachment, key) and liveliness keys seen by a session."""

    def __init__(self, session, key: str) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[bytes, bytes | None, str]] = []
        self.tokens: set[str] = set()
        self.sub = session.declare_subscriber(key, self.on)
        self.lv = session.liveliness().declare_subscriber("@ros2_lv/**", self.on_token, history=True)

    def on(self, s) -> None:
        with self.lock:
            att = s.attachment.to_bytes() if s.attachment is not None else None
            self.samples.append((s.payload.to_bytes(), att, str(s.key_expr)))

    def on_token(self, s) -> None:
        with self.lock:
            self.tokens.add(str(s.key_expr))

    def close(self) -> None:
        self.sub.undeclare()
        self.lv.undeclare()


def test_rmw_zenoh_transport_on_a_real_session(zenoh_hub):
    session = zenoh_hub.client()
    key = rz.topic_key(3, "/robot7/cmd_vel", msgs.dds_type_name(msgs.TWIST), msgs.type_hash(msgs.TWIST))
    catch = Catch(zenoh_hub.session, "3/**")
    tr = RmwZenohTransport(session, domain=3)
    try:
        put = tr.publisher("/robot7", "/robot7/cmd_vel", msgs.TWIST)
        tr.subscribe("/robot7", "/robot7/odom", msgs.ODOMETRY, lambda b: None)
        zid = str(session.zid())
        assert zid and all(c in "0123456789abcdef" for c in zid)
        node = rz.node_token(3, zid, 0, "/robot7", "refcart_adapter")
        wait_until(lambda: node in catch.tokens, 10, message=lambda: f"{node} in {catch.tokens}")
        # the tokens are declared one by one and may arrive in any order
        wait_until(lambda: {"/MP/", "/MS/"} <= {m for t in catch.tokens for m in ("/MP/", "/MS/") if m in t},
                   10, message=lambda: f"publisher and subscriber tokens in {catch.tokens}")
        pub_tok = next(t for t in catch.tokens if "/MP/" in t)
        sub_tok = next(t for t in catch.tokens if "/MS/" in t)
        assert pub_tok == (f"@ros2_lv/3/{zid}/0/1/MP/%/%robot7/refcart_adapter/%robot7%cmd_vel/"
                           f"geometry_msgs::msg::dds_::Twist_/{msgs.type_hash(msgs.TWIST)}/::,10:,:,:,,")
        assert sub_tok.split("/")[5:] == ["MS", "%", "%robot7", "refcart_adapter", "%robot7%odom",
                                          "nav_msgs::msg::dds_::Odometry_", msgs.type_hash(msgs.ODOMETRY),
                                          "::,10:,:,:,,"]
        cdr = msgs.encode_cmd_vel(0.2, -0.1, stamped=False)
        t_before = time.time_ns()

        def sent_two() -> bool:
            put(cdr)
            return len(catch.samples) >= 2

        wait_until(sent_two, 10, 0.05, "two samples on the rmw_zenoh key")
        (p1, a1, k1), (p2, a2, _) = catch.samples[:2]
        assert k1 == key and p1 == cdr
        at1, at2 = rz.decode_attachment(a1), rz.decode_attachment(a2)
        assert at2.seq == at1.seq + 1 and at1.seq >= 1
        assert t_before <= at1.timestamp_ns <= at2.timestamp_ns <= time.time_ns()
        assert at1.gid == at2.gid == rz.gid_of(pub_tok)
    finally:
        catch.close()
        tr.close()
        session.close()


def test_bridge_transport_keys(zenoh_hub):
    tr = BridgeTransport(zenoh_hub.session)
    assert tr.key("/robot7/cmd_vel", msgs.TWIST) == "robot7/cmd_vel"  # no leading slash, no type
    assert tr.key("/tf", msgs.TF_MESSAGE) == "tf"
    tr.close()
