"""The wire format of ``rmw_zenoh_cpp`` (ROS 2's Zenoh RMW), written from its design document.

Source: ``docs/design.md`` of ros2/rmw_zenoh ("Topic and Service name mapping to Zenoh key
expressions", "Graph Cache", "Publishers") and its ``qos_to_keyexpr``.  **Not verified against a
live rmw_zenoh node**: no rmw_zenoh build is installable on the machines this was written on; the
tests check these functions against the document's own examples.

Topic key (one per topic and type)::

    <domain_id>/<fully qualified name without the leading slash>/<DDS type name>/<RIHS01 hash>
    0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c74...

Attachment of every published sample (33 bytes)::

    int64 LE  sequence number (per publisher, from 1)
    int64 LE  source timestamp [ns since the UNIX epoch]
    uint8     GID length (16)
    16 bytes  publisher GID

Liveliness tokens (``@ros2_lv`` is a hermetic namespace: ``*``/``**`` never match it)::

    @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>
    @ros2_lv/<domain>/<zid>/<nid>/<eid>/<MP|MS|SS|SC>/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>

each name *mangled* (every ``/`` replaced by ``%``; the root namespace and the default enclave ``/``
become ``%``).  ``<qos>`` lists reliability, durability, ``history,depth``, ``deadline s,ns``,
``lifespan s,ns``, ``liveliness,lease s,lease ns`` separated by ``:``, each left empty when it equals
rmw_zenoh's default (reliable, volatile, keep-last 42, infinite durations, automatic liveliness).

rmw_zenoh derives a GID from an XXH3-128 hash of the entity's token; refcart uses the first 16 bytes
of its SHA-256 instead (the GID only has to be unique: a subscriber reports it, never checks it).
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

__all__ = [
    "ADMIN_SPACE",
    "ATTACHMENT",
    "DEFAULT_QOS",
    "GID_SIZE",
    "Attachment",
    "EntityKind",
    "Qos",
    "decode_attachment",
    "encode_attachment",
    "entity_token",
    "gid_of",
    "mangle",
    "node_token",
    "qos_keyexpr",
    "topic_key",
]

ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16  # [bytes]
ATTACHMENT = struct.Struct("<qqB16s")  # seq, timestamp [ns], gid length, gid

# rmw/types.h enums
RELIABLE = 1
BEST_EFFORT = 2
TRANSIENT_LOCAL = 1
VOLATILE = 2
KEEP_LAST = 1
KEEP_ALL = 2
AUTOMATIC = 1
#: RMW_DURATION_INFINITE as (sec, nsec)
INFINITE = (9223372036, 854775807)


class EntityKind:
    """The entity codes of the liveliness tokens."""

    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE = "SS"
    CLIENT = "SC"


@dataclass(frozen=True)
class Qos:
    """An RMW QoS profile (enum values of ``rmw/types.h``; durations as (sec, nsec))."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42  # [-]
    deadline: tuple[int, int] = INFINITE
    lifespan: tuple[int, int] = INFINITE
    liveliness: int = AUTOMATIC
    lease: tuple[int, int] = INFINITE


#: rmw_zenoh's default profile (``qos.cpp``): every field of it is left out of a token
DEFAULT_QOS = Qos()


def qos_keyexpr(qos: Qos) -> str:
    """The ``<qos>`` chunk of a token (see the module docstring)."""
    d = DEFAULT_QOS

    def f(value: int, default: int) -> str:
        return "" if value == default else str(value)

    return ":".join([
        f(qos.reliability, d.reliability),
        f(qos.durability, d.durability),
        f"{f(qos.history, d.history)},{f(qos.depth, d.depth)}",
        f"{f(qos.deadline[0], d.deadline[0])},{f(qos.deadline[1], d.deadline[1])}",
        f"{f(qos.lifespan[0], d.lifespan[0])},{f(qos.lifespan[1], d.lifespan[1])}",
        f"{f(qos.liveliness, d.liveliness)},{f(qos.lease[0], d.lease[0])},{f(qos.lease[1], d.lease[1])}",
    ])


def mangle(name: str) -> str:
    """A ROS name as one key chunk: every ``/`` replaced by ``%`` (so ``"/"`` -> ``"%"``)."""
    return name.replace("/", "%") if name else "%"


def topic_key(domain: int, fq_name: str, dds_type: str, type_hash: str) -> str:
    """Data key of a topic, e.g. ``0/robot7/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_...``."""
    if not fq_name.startswith("/"):
        raise ValueError(f"{fq_name!r} is not a fully qualified ROS name")
    return f"{int(domain)}/{fq_name.strip('/')}/{dds_type}/{type_hash}"


def node_token(domain: int, zid: str, nid: int, namespace: str, node: str, enclave: str = "/") -> str:
    """Liveliness token of a node."""
    return (f"{ADMIN_SPACE}/{int(domain)}/{zid}/{nid}/{nid}/{EntityKind.NODE}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{mangle(node)}")


def entity_token(domain: int, zid: str, nid: int, eid: int, kind: str, namespace: str, node: str,
                 fq_topic: str, dds_type: str, type_hash: str, qos: Qos, enclave: str = "/") -> str:
    """Liveliness token of a publisher (``MP``), subscription (``MS``), service or client."""
    return (f"{ADMIN_SPACE}/{int(domain)}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/{mangle(namespace)}/"
            f"{mangle(node)}/{mangle(fq_topic)}/{mangle(dds_type)}/{mangle(type_hash)}/{qos_keyexpr(qos)}")


def gid_of(token: str) -> bytes:
    """A 16-byte GID of an entity, derived from its token (see the module docstring)."""
    return hashlib.sha256(token.encode()).digest()[:GID_SIZE]


@dataclass(frozen=True)
class Attachment:
    """The attachment of one sample."""

    seq: int  # [-] per publisher, from 1
    timestamp_ns: int  # [ns] since the UNIX epoch
    gid: bytes  # 16 bytes


def encode_attachment(seq: int, timestamp_ns: int, gid: bytes) -> bytes:
    """The 33 bytes of a sample's attachment."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(gid)}")
    return ATTACHMENT.pack(int(seq), int(timestamp_ns), GID_SIZE, bytes(gid))


def decode_attachment(data: bytes) -> Attachment:
    """Read an attachment; ValueError when it is not the documented 33 bytes."""
    if len(data) != ATTACHMENT.size:
        raise ValueError(f"attachment of {len(data)} bytes, expected {ATTACHMENT.size}")
    seq, ts, n, gid = ATTACHMENT.unpack(data)
    if n != GID_SIZE:
        raise ValueError(f"GID length {n}, expected {GID_SIZE}")
    return Attachment(seq, ts, gid)
