"""The ROS 2 messages of the adapter: CDR through ``rosbags``, DDS type names and RIHS01 type hashes.

Nothing here writes CDR by hand: every byte comes from ``rosbags.typesys`` (the Kilted type store),
which the tests hold byte-identical to ``rclpy.serialization.serialize_message``.  The payloads are
the ones ROS 2 puts on the wire: the 4-byte encapsulation header (``00 01 00 00``, little-endian CDR)
then the message.

Planar reading of a 3-D pose: heading ``theta = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))`` (the yaw of
the ZYX Euler angles, exact for a robot on the ground plane); a zero or non-finite quaternion is an
error, a non-unit one is normalised.

The RIHS01 hashes (REP 2016) of the types used are vendored in ``type_hashes.json``; the tests check
them against the JSON files the ROS wheels ship (``<venv>/share/<pkg>/msg/<Type>.json``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

__all__ = [
    "ODOMETRY",
    "TF_MESSAGE",
    "TWIST",
    "TWIST_STAMPED",
    "Odom",
    "Transform",
    "decode_odometry",
    "decode_tf",
    "dds_type_name",
    "encode_cmd_vel",
    "encode_odometry",
    "encode_tf",
    "stamp_of",
    "time_of",
    "type_hash",
    "typestore",
    "yaw_of",
]

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
#: the ROS types of the adapter, in the order of ``type_hashes.json``
TYPES = (TWIST, TWIST_STAMPED, ODOMETRY, TF_MESSAGE)
HASHES_FILE = Path(__file__).with_name("type_hashes.json")
NS_PER_S = 1_000_000_000
MAX_TRANSFORMS = 1000  # [-] transforms in one TFMessage taken at most (a hostile sequence length)


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The ``rosbags`` type store of ROS 2 Kilted (imported on first use: ``rosbags`` is optional)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_KILTED)


def dds_type_name(ros_type: str) -> str:
    """DDS name of a ROS type: ``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_``."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@lru_cache(maxsize=1)
def _hashes() -> dict[str, str]:
    return json.loads(HASHES_FILE.read_text())["hashes"]


def type_hash(ros_type: str) -> str:
    """The vendored RIHS01 hash of ``ros_type`` (``RIHS01_<64 hex>``); KeyError for another type."""
    return _hashes()[ros_type]


def stamp_of(t: float) -> tuple[int, int]:
    """``(sec, nanosec)`` of a UNIX time ``t`` [s] (``builtin_interfaces/Time``)."""
    ns = round(t * NS_PER_S)
    return ns // NS_PER_S, ns % NS_PER_S


def time_of(sec: int, nanosec: int) -> float:
    """UNIX time [s] of a ``builtin_interfaces/Time``."""
    return sec + nanosec * 1e-9


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Heading [rad] in (-pi, pi] of a quaternion; ValueError when it is zero or not finite."""
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    if not math.isfinite(n2) or n2 < 1e-12:
        raise ValueError(f"bad quaternion ({qx}, {qy}, {qz}, {qw})")
    # atan2 is scale invariant in both arguments when each is divided by |q|^2
    theta = math.atan2(2.0 * (qw * qz + qx * qy), n2 - 2.0 * (qy * qy + qz * qz))
    return math.pi if theta == -math.pi else theta


def _header(t: float, frame_id: str) -> Any:
    T = typestore().types
    sec, nsec = stamp_of(t)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                    frame_id=frame_id)


def _vec3(x: float, y: float, z: float) -> Any:
    return typestore().types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def encode_cmd_vel(v: float, omega: float, *, stamped: bool, t: float = 0.0, frame_id: str = "base_link"
                   ) -> bytes:
    """CDR of a ``cmd_vel`` message: ``linear.x = v`` [m/s], ``angular.z = omega`` [rad/s].

    ``stamped`` selects ``geometry_msgs/TwistStamped`` (header stamp ``t`` [s UNIX], ``frame_id``)
    over ``geometry_msgs/Twist``.  ValueError when ``v`` or ``omega`` is not finite.
    """
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ValueError(f"non-finite command v={v!r} omega={omega!r}")
    ts = typestore()
    T = ts.types
    twist = T[TWIST](linear=_vec3(v, 0.0, 0.0), angular=_vec3(0.0, 0.0, omega))
    if stamped:
        msg = T[TWIST_STAMPED](header=_header(t, frame_id), twist=twist)
        return bytes(ts.serialize_cdr(msg, TWIST_STAMPED))
    return bytes(ts.serialize_cdr(twist, TWIST))


def decode_cmd_vel(data: bytes, *, stamped: bool) -> tuple[float, float, float | None]:
    """``(v [m/s], omega [rad/s], stamp [s] or None)`` of a ``cmd_vel`` payload (the tests' robot side)."""
    ts = typestore()
    if stamped:
        m = ts.deserialize_cdr(data, TWIST_STAMPED)
        return m.twist.linear.x, m.twist.angular.z, time_of(m.header.stamp.sec, m.header.stamp.nanosec)
    m = ts.deserialize_cdr(data, TWIST)
    return m.linear.x, m.angular.z, None


@dataclass(frozen=True)
class Odom:
    """A ``nav_msgs/Odometry`` read in the plane."""

    t: float  # [s] UNIX header stamp
    frame_id: str  # parent frame (odom)
    child_frame_id: str  # robot frame (base_link)
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad] in (-pi, pi]
    v: float  # [m/s] twist.linear.x (in the child frame)
    omega: float  # [rad/s] twist.angular.z

    def finite(self) -> bool:
        """True when every number is finite."""
        return all(math.isfinite(a) for a in (self.t, self.x, self.y, self.theta, self.v, self.omega))


def decode_odometry(data: bytes) -> Odom:
    """Read an Odometry payload; ValueError (or a rosbags error) on a malformed one.

    A non-finite pose, twist or stamp comes back as is: the caller drops it (:meth:`Odom.finite`).
    """
    m = typestore().deserialize_cdr(data, ODOMETRY)
    p, q = m.pose.pose.position, m.pose.pose.orientation
    try:
        theta = yaw_of(q.x, q.y, q.z, q.w)
    except ValueError:
        theta = math.nan
    return Odom(t=time_of(m.header.stamp.sec, m.header.stamp.nanosec), frame_id=m.header.frame_id,
                child_frame_id=m.child_frame_id, x=float(p.x), y=float(p.y), theta=theta,
                v=float(m.twist.twist.linear.x), omega=float(m.twist.twist.angular.z))


def _quat(theta: float) -> Any:
    return typestore().types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(theta / 2),
                                                             w=math.cos(theta / 2))


def encode_odometry(t: float, x: float, y: float, theta: float, v: float = 0.0, omega: float = 0.0,
                    frame_id: str = "odom", child_frame_id: str = "base_link") -> bytes:
    """CDR of a planar Odometry (zero covariances); NaN is encoded as given (for the tests)."""
    import numpy as np

    ts = typestore()
    T = ts.types
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=_quat(theta))
    twist = T[TWIST](linear=_vec3(v, 0.0, 0.0), angular=_vec3(0.0, 0.0, omega))
    msg = T[ODOMETRY](header=_header(t, frame_id), child_frame_id=child_frame_id,
                      pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                      twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
    return bytes(ts.serialize_cdr(msg, ODOMETRY))


@dataclass(frozen=True)
class Transform:
    """One ``geometry_msgs/TransformStamped``: the pose of ``child`` in ``parent``."""

    t: float  # [s] UNIX header stamp
    parent: str
    child: str
    translation: tuple[float, float, float]  # [m]
    rotation: tuple[float, float, float, float]  # quaternion (x, y, z, w)


def decode_tf(data: bytes) -> list[Transform]:
    """The transforms of a ``tf2_msgs/TFMessage`` payload (at most :data:`MAX_TRANSFORMS`)."""
    m = typestore().deserialize_cdr(data, TF_MESSAGE)
    out = []
    for tr in m.transforms[:MAX_TRANSFORMS]:
        a, q = tr.transform.translation, tr.transform.rotation
        out.append(Transform(t=time_of(tr.header.stamp.sec, tr.header.stamp.nanosec),
                             parent=tr.header.frame_id.lstrip("/"), child=tr.child_frame_id.lstrip("/"),
                             translation=(float(a.x), float(a.y), float(a.z)),
                             rotation=(float(q.x), float(q.y), float(q.z), float(q.w))))
    return out


def encode_tf(transforms: list[tuple[float, str, str, float, float, float]]) -> bytes:
    """CDR of a planar TFMessage from ``(t [s], parent, child, x [m], y [m], theta [rad])`` tuples."""
    ts = typestore()
    T = ts.types
    items = [T["geometry_msgs/msg/TransformStamped"](
        header=_header(t, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=_vec3(x, y, 0.0), rotation=_quat(theta)))
        for t, parent, child, x, y, theta in transforms]
    return bytes(ts.serialize_cdr(T[TF_MESSAGE](transforms=items), TF_MESSAGE))
