"""The adapter's CDR (through rosbags) is byte-identical to real ROS 2's (``rclpy.serialization`` in the ROS
venv, Fast DDS), both ways, and its vendored RIHS01 hashes are the wheels'.

Byte-identical up to the alignment padding: Fast CDR does not clear the padding bytes before an 8-byte
aligned field (they hold stale bytes of its reused buffer, e.g. ``link`` of an earlier ``base_link``)
where rosbags writes zeros; CDR readers skip padding.  :func:`assert_same_cdr` checks exactly that:
same length, every byte equal except bytes rosbags wrote as 0 and that a full decode ignored (decoding
rclpy's bytes and encoding them again gives ours, to the byte).  Messages without padding (Twist)
are compared byte for byte.

TFMessage: ``tf2_msgs`` has no PyPI wheel, so rclpy cannot serialize one here.  Its parts are checked
instead: its element ``TransformStamped`` byte-identical, and a sequence of stamped messages with
frame ids of every length mod 4 (``nav_msgs/Path``: the same ``sequence<struct with header>``
framing and alignment) byte-identical; its hash is computed by the ROS tool itself from its definition.
"""

from __future__ import annotations

import math

import pytest

from robots.ros2 import msgs

pytestmark = pytest.mark.process

T0 = 1797320000.123456789  # [s] a stamp with nanoseconds


def rosbags_build(ros_type: str, fields: dict):
    """A rosbags message of ``ros_type`` from nested fields (defaults: 0, "", zeros, empty)."""
    import numpy as np
    from rosbags.typesys.base import Nodetype

    ts = msgs.typestore()

    def value(desc, given):
        kind, arg = desc
        if kind == Nodetype.NAME:
            return build(arg, given or {})
        if kind == Nodetype.BASE:
            if given is not None:
                return given
            return "" if arg[0] == "string" else (False if arg[0] == "bool" else 0)
        if kind == Nodetype.ARRAY:
            (sub, n) = arg
            return np.asarray(given if given is not None else [0.0] * n, dtype=np.float64)
        if kind == Nodetype.SEQUENCE:
            sub = arg[0]
            return [value(sub, g) for g in (given or [])]
        raise AssertionError(desc)

    def build(t: str, f: dict):
        _, defs = ts.fielddefs[t]
        return ts.types[t](**{name: value(desc, f.get(name)) for name, desc in defs})

    return build(ros_type, fields)


def header(t: float, frame: str) -> dict:
    sec, nsec = msgs.stamp_of(t)
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}


def stamped_pose(k: int) -> dict:
    return {"header": header(T0 + k, "f" * (k + 1)),
            "pose": {"position": {"x": 1.5 * k, "y": -0.25, "z": 0.125},
                     "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(0.1 * k), "w": math.cos(0.1 * k)}}}


#: (name, ROS type, fields): every message type the adapter puts on or takes from the wire
CASES = [
    ("twist", msgs.TWIST, {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                           "angular": {"x": 0.0, "y": 0.0, "z": -0.25}}),
    ("twist_stamped", msgs.TWIST_STAMPED, {"header": header(T0, "base_link"),
                                           "twist": {"linear": {"x": -0.3}, "angular": {"z": 1.2}}}),
    ("odometry", msgs.ODOMETRY, {
        "header": header(T0, "odom"), "child_frame_id": "base_link",
        "pose": {"pose": {"position": {"x": 1.25, "y": -2.5, "z": 0.0},
                          "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(0.35), "w": math.cos(0.35)}},
                 "covariance": [0.01 * i for i in range(36)]},
        "twist": {"twist": {"linear": {"x": 0.4}, "angular": {"z": -0.7}}, "covariance": [1e-3] * 36}}),
    ("transform_stamped", "geometry_msgs/msg/TransformStamped", {
        "header": header(T0, "map"), "child_frame_id": "odom",
        "transform": {"translation": {"x": 3.0, "y": 4.0, "z": 0.0},
                      "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(-0.6), "w": math.cos(-0.6)}}}),
    ("path_sequence", "nav_msgs/msg/Path", {"header": header(T0, "map"),
                                            "poses": [stamped_pose(k) for k in range(5)]}),
]


def assert_same_cdr(ours: bytes, theirs: bytes, ros_type: str) -> None:
    """``ours`` (rosbags) equals ``theirs`` (rclpy) except in padding (see the module docstring)."""
    ts = msgs.typestore()
    assert len(ours) == len(theirs)
    assert bytes(ts.serialize_cdr(ts.deserialize_cdr(theirs, ros_type), ros_type)) == ours
    diff = [i for i in range(len(ours)) if ours[i] != theirs[i]]
    assert all(ours[i] == 0 for i in diff), diff
    assert len(diff) <= 7 * 8, diff  # a few alignment gaps of at most 7 bytes each


@pytest.fixture(scope="module")
def rclpy_bytes(ros_run) -> dict[str, bytes]:
    """rclpy's serialization of every case (one ROS process)."""
    out = ros_run("serialize", [{"type": t, "fields": f} for _, t, f in CASES])
    return {name: bytes.fromhex(h) for (name, _, _), h in zip(CASES, out, strict=True)}


@pytest.mark.parametrize("name,ros_type,fields", CASES, ids=[c[0] for c in CASES])
def test_rosbags_cdr_is_byte_identical_to_rclpy(rclpy_bytes, name, ros_type, fields):
    ts = msgs.typestore()
    ours = bytes(ts.serialize_cdr(rosbags_build(ros_type, fields), ros_type))
    assert ours[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
    if name == "twist":
        assert ours == rclpy_bytes[name]  # no padding at all: every byte
    assert_same_cdr(ours, rclpy_bytes[name], ros_type)
    # positive control: one field changed fails the comparison
    changed = dict(fields, header=header(T0 + 1e-6, "base")) if "header" in fields else {"linear": {"x": 0.6}}
    with pytest.raises(AssertionError):
        other = bytes(ts.serialize_cdr(rosbags_build(ros_type, changed), ros_type))
        assert_same_cdr(other, rclpy_bytes[name], ros_type)


def test_the_adapters_encoders_are_what_rclpy_sends(rclpy_bytes):
    """encode_cmd_vel (both types) and encode_odometry produce rclpy's exact bytes."""
    assert msgs.encode_cmd_vel(0.5, -0.25, stamped=False) == rclpy_bytes["twist"]
    stamped = msgs.encode_cmd_vel(-0.3, 1.2, stamped=True, t=T0, frame_id="base_link")
    assert_same_cdr(stamped, rclpy_bytes["twist_stamped"], msgs.TWIST_STAMPED)


def test_rclpy_messages_decode_to_their_values(ros_run):
    theta = 2.9
    fields = {"header": header(T0, "odom"), "child_frame_id": "base_link",
              "pose": {"pose": {"position": {"x": 1.25, "y": -2.5},
                                "orientation": {"z": math.sin(theta / 2), "w": math.cos(theta / 2)}}},
              "twist": {"twist": {"linear": {"x": 0.4}, "angular": {"z": -0.7}}}}
    odom_hex, tw_hex = ros_run("serialize", [{"type": msgs.ODOMETRY, "fields": fields},
                                             {"type": msgs.TWIST_STAMPED, "fields": CASES[1][2]}])
    od = msgs.decode_odometry(bytes.fromhex(odom_hex))
    assert (od.frame_id, od.child_frame_id) == ("odom", "base_link")
    assert od.t == pytest.approx(T0, abs=1e-9)
    assert (od.x, od.y, od.v, od.omega) == (1.25, -2.5, 0.4, -0.7)
    assert od.theta == pytest.approx(theta, abs=1e-12)
    ours = msgs.encode_odometry(T0, 1.25, -2.5, theta, 0.4, -0.7)
    assert_same_cdr(ours, bytes.fromhex(odom_hex), msgs.ODOMETRY)
    v, w, stamp = msgs.decode_cmd_vel(bytes.fromhex(tw_hex), stamped=True)
    assert (v, w) == (-0.3, 1.2) and stamp == pytest.approx(T0, abs=1e-9)


def test_tf_message_round_trip_and_element_layout():
    data = msgs.encode_tf([(T0, "map", "odom", 1.0, 2.0, 0.5),
                           (T0 + 0.02, "odom", "base_link", 0.3, -0.1, -3.0)])
    trs = msgs.decode_tf(data)
    assert [(t.parent, t.child) for t in trs] == [("map", "odom"), ("odom", "base_link")]
    assert trs[1].t == pytest.approx(T0 + 0.02, abs=1e-9)
    assert trs[0].translation == (1.0, 2.0, 0.0)
    assert msgs.yaw_of(*trs[1].rotation) == pytest.approx(-3.0, abs=1e-12)
    assert int.from_bytes(data[4:8], "little") == 2  # sequence length right after the encapsulation


def test_vendored_hashes_are_the_wheels(ros_run):
    wheels = ros_run("hashes", list(msgs.TYPES))
    assert set(wheels) == set(msgs.TYPES)
    for t in msgs.TYPES:
        assert msgs.type_hash(t) == wheels[t], t
        assert wheels[t].startswith("RIHS01_") and len(wheels[t]) == 7 + 64


def test_vendored_hashes_are_rosbags_rihs01():
    ts = msgs.typestore()
    for t in msgs.TYPES:
        assert msgs.type_hash(t) == ts.hash_rihs01(t), t
    assert len(set(map(msgs.type_hash, msgs.TYPES))) == len(msgs.TYPES)  # four distinct hashes


def test_yaw_of_quaternions():
    for theta in (0.0, 0.3, -2.0, math.pi, 3.1):
        q = (0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2))
        assert msgs.yaw_of(*q) == pytest.approx(theta if theta != -math.pi else math.pi, abs=1e-12)
        assert msgs.yaw_of(*(2.5 * c for c in q)) == pytest.approx(msgs.yaw_of(*q), abs=1e-12)  # not unit
    assert msgs.yaw_of(0.0, 0.0, math.sin(-math.pi / 2), math.cos(-math.pi / 2)) == math.pi  # -pi -> pi
    for bad in ((0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0)):
        with pytest.raises(ValueError):
            msgs.yaw_of(*bad)
    assert msgs.dds_type_name(msgs.TWIST) == "geometry_msgs::msg::dds_::Twist_"
    assert msgs.stamp_of(1.5) == (1, 500_000_000) and msgs.stamp_of(-0.25) == (-1, 750_000_000)
    assert msgs.time_of(*msgs.stamp_of(T0)) == pytest.approx(T0, abs=1e-6)
