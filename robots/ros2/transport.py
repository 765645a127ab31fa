"""How ROS 2 topics reach Zenoh: behind ``zenoh-bridge-ros2dds`` (``bridge``) or natively (``rmw_zenoh``).

Both give the adapter the same two things on a Zenoh session: a publisher of CDR payloads for a ROS
topic and a subscription delivering the CDR payloads of a ROS topic.

- :class:`BridgeTransport`: the bridge maps the ROS topic ``/<ns>/<topic>`` to the Zenoh key
  ``<ns>/<topic>`` (no leading slash) with the raw CDR (encapsulation header included) as payload.
  The bridge creates the ROS side of a route when it discovers the ROS entity: a ``cmd_vel``
  subscriber on the robot, an ``odom`` publisher.  Transient-local topics (``/tf_static``) are served
  from the bridge's cache, reached with an advanced subscriber that detects late publishers.
- :class:`RmwZenohTransport`: the keys, attachment and liveliness tokens of :mod:`robots.ros2.rmw_zenoh`
  (one node token per namespace, one ``MP``/``MS`` token per publisher/subscription).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from robots.ros2 import rmw_zenoh as rz
from robots.ros2.msgs import dds_type_name, type_hash

__all__ = ["BridgeTransport", "RmwZenohTransport", "Transport", "make_transport", "resolve"]

log = logging.getLogger("refcart.ros2")

#: depth of the adapter's ROS-side entities (``cmd_vel``, ``odom``): a diff_drive_controller's
RELIABLE_DEPTH = 10  # [-]
CMD_VEL_QOS = rz.Qos(depth=RELIABLE_DEPTH)
SENSOR_QOS = rz.Qos(depth=RELIABLE_DEPTH)
TF_STATIC_QOS = rz.Qos(durability=rz.TRANSIENT_LOCAL, depth=1)
NODE_NAME = "refcart_adapter"


def resolve(namespace: str, topic: str) -> str:
    """ROS name resolution: a relative ``topic`` goes under ``namespace``; an absolute one stays."""
    if topic.startswith("/"):
        return topic
    ns = namespace.rstrip("/")
    return f"{ns}/{topic}"


class Transport:
    """Publish and subscribe CDR payloads of ROS topics on a Zenoh session."""

    name = "?"

    def __init__(self, session: Any) -> None:
        self.session = session
        self._objs: list[Any] = []

    def publisher(self, namespace: str, fq_topic: str, ros_type: str) -> Callable[[bytes], None]:
        """A ``put(cdr)`` function for ``fq_topic`` (a fully qualified name) of type ``ros_type``."""
        raise NotImplementedError

    def subscribe(self, namespace: str, fq_topic: str, ros_type: str, callback: Callable[[bytes], None],
                  transient_local: bool = False) -> None:
        """Call ``callback(cdr)`` for every sample of ``fq_topic`` (from a Zenoh thread)."""
        raise NotImplementedError

    def key(self, fq_topic: str, ros_type: str) -> str:
        """Zenoh key of a topic."""
        raise NotImplementedError

    def close(self) -> None:
        """Undeclare everything this transport declared."""
        for obj in reversed(self._objs):
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closed already
                pass
        self._objs.clear()


def _payload_callback(callback: Callable[[bytes], None]) -> Callable[[Any], None]:
    def on_sample(sample: Any) -> None:
        callback(sample.payload.to_bytes())  # the callback catches its own errors

    return on_sample


class BridgeTransport(Transport):
    """ROS topics behind ``zenoh-bridge-ros2dds``: key = the topic name without its leading slash."""

    name = "bridge"

    def key(self, fq_topic: str, ros_type: str) -> str:
        return fq_topic.strip("/")

    def publisher(self, namespace: str, fq_topic: str, ros_type: str) -> Callable[[bytes], None]:
        pub = _command_publisher(self.session, self.key(fq_topic, ros_type))
        self._objs.append(pub)
        return pub.put

    def subscribe(self, namespace: str, fq_topic: str, ros_type: str, callback: Callable[[bytes], None],
                  transient_local: bool = False) -> None:
        key = self.key(fq_topic, ros_type)
        if transient_local:
            self._objs.append(_advanced_subscriber(self.session, key, _payload_callback(callback)))
        else:
            self._objs.append(self.session.declare_subscriber(key, _payload_callback(callback)))


def _command_publisher(session: Any, key: str) -> Any:
    """The Zenoh publisher of ``cmd_vel``: reliable (as the robot's subscription), never blocking, express."""
    import zenoh

    return session.declare_publisher(key, reliability=zenoh.Reliability.RELIABLE,
                                     congestion_control=zenoh.CongestionControl.DROP,
                                     priority=zenoh.Priority.REAL_TIME, express=True)


def _advanced_subscriber(session: Any, key: str, handler: Callable[[Any], None]) -> Any:
    """A subscriber that also fetches the cached samples of transient-local publishers."""
    import zenoh.ext as zext

    return zext.declare_advanced_subscriber(
        session, key, handler, history=zext.HistoryConfig(detect_late_publishers=True),
        subscriber_detection=True)


class RmwZenohTransport(Transport):
    """ROS topics of ``rmw_zenoh_cpp`` nodes in ROS domain ``domain`` (see :mod:`robots.ros2.rmw_zenoh`)."""

    name = "rmw_zenoh"

    def __init__(self, session: Any, domain: int = 0) -> None:
        super().__init__(session)
        self.domain = int(domain)
        self.zid = str(session.zid())
        self._nodes: dict[str, int] = {}  # namespace -> node id
        self._next_id = 0

    def key(self, fq_topic: str, ros_type: str) -> str:
        return rz.topic_key(self.domain, fq_topic, dds_type_name(ros_type), type_hash(ros_type))

    def _new_id(self) -> int:
        i = self._next_id
        self._next_id += 1
        return i

    def _node(self, namespace: str) -> int:
        """The node id of the adapter's node in ``namespace`` (its token declared on first use)."""
        if namespace not in self._nodes:
            nid = self._nodes[namespace] = self._new_id()
            token = rz.node_token(self.domain, self.zid, nid, namespace, NODE_NAME)
            self._objs.append(self.session.liveliness().declare_token(token))
        return self._nodes[namespace]

    def _entity_token(self, kind: str, namespace: str, fq_topic: str, ros_type: str, qos: rz.Qos) -> str:
        nid = self._node(namespace)
        token = rz.entity_token(self.domain, self.zid, nid, self._new_id(), kind, namespace, NODE_NAME,
                                fq_topic, dds_type_name(ros_type), type_hash(ros_type), qos)
        self._objs.append(self.session.liveliness().declare_token(token))
        return token

    def publisher(self, namespace: str, fq_topic: str, ros_type: str) -> Callable[[bytes], None]:
        token = self._entity_token(rz.EntityKind.PUBLISHER, namespace, fq_topic, ros_type, CMD_VEL_QOS)
        gid = rz.gid_of(token)
        pub = _command_publisher(self.session, self.key(fq_topic, ros_type))
        self._objs.append(pub)
        seq = [0]

        def put(cdr: bytes) -> None:
            seq[0] += 1
            pub.put(cdr, attachment=rz.encode_attachment(seq[0], time.time_ns(), gid))

        return put

    def subscribe(self, namespace: str, fq_topic: str, ros_type: str, callback: Callable[[bytes], None],
                  transient_local: bool = False) -> None:
        qos = TF_STATIC_QOS if transient_local else SENSOR_QOS
        self._entity_token(rz.EntityKind.SUBSCRIPTION, namespace, fq_topic, ros_type, qos)
        key = self.key(fq_topic, ros_type)
        if transient_local:
            self._objs.append(_advanced_subscriber(self.session, key, _payload_callback(callback)))
        else:
            self._objs.append(self.session.declare_subscriber(key, _payload_callback(callback)))


def make_transport(name: str, session: Any, domain: int = 0) -> Transport:
    """``bridge`` or ``rmw_zenoh`` on ``session``."""
    if name == "bridge":
        return BridgeTransport(session)
    if name == "rmw_zenoh":
        return RmwZenohTransport(session, domain)
    raise ValueError(f"unknown transport {name!r} (bridge or rmw_zenoh)")
