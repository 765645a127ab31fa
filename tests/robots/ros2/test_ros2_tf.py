"""The TF buffer: map -> odom -> base_link composed in 3-D and read in the plane, hostile edges refused."""

from __future__ import annotations

import math

import pytest

from control.kinematics import wrap_angle
from robots.ros2.msgs import Transform
from robots.ros2.tf import TfTree, compose, quat_mul, rotate

pytestmark = pytest.mark.unit


def planar(t: float, parent: str, child: str, x: float, y: float, theta: float) -> Transform:
    return Transform(t, parent, child, (x, y, 0.0), (0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)))


def se2(a, b):
    """``a * b`` for planar poses (x, y, theta): the closed form to compare with."""
    x, y, th = a
    return (x + b[0] * math.cos(th) - b[1] * math.sin(th), y + b[0] * math.sin(th) + b[1] * math.cos(th),
            float(wrap_angle(th + b[2])))


def test_chain_composes_like_se2():
    tree = TfTree()
    m_o, o_b = (2.0, -1.0, 2.5), (0.7, 0.4, 1.9)
    assert tree.update([planar(10.0, "map", "odom", *m_o)], static=False) == 0
    assert tree.lookup("map", "base_link") is None  # chain not complete yet
    tree.update([planar(10.2, "odom", "base_link", *o_b)], static=False)
    p = tree.lookup("map", "base_link")
    want = se2(m_o, o_b)
    assert (p.x, p.y) == pytest.approx(want[:2], abs=1e-12)
    assert p.theta == pytest.approx(want[2], abs=1e-12)
    assert p.t == 10.2  # the odometry edge's stamp
    # a static edge in between (odom -> base_footprint static, base_footprint -> base_link)
    tree.update([planar(0.0, "odom", "base_footprint", 0.1, 0.0, 0.0)], static=True)
    tree.update([planar(11.0, "base_footprint", "base_link", *o_b)], static=False)
    p2 = tree.lookup("map", "base_link")
    assert (p2.x, p2.y) == pytest.approx(se2(m_o, se2((0.1, 0.0, 0.0), o_b))[:2], abs=1e-12)
    assert p2.t == 11.0


def test_tilted_parent_composes_in_3d():
    # a roll of pi about x flips y and the heading: a planar composition would get it wrong
    q_roll = (1.0, 0.0, 0.0, 0.0)
    outer = ((0.0, 0.0, 0.0), q_roll)
    inner = ((1.0, 2.0, 0.0), (0.0, 0.0, math.sin(0.25), math.cos(0.25)))
    (x, y, z), q = compose(outer, inner)
    assert (x, y, z) == pytest.approx((1.0, -2.0, 0.0), abs=1e-12)
    assert rotate(q_roll, (0.0, 1.0, 0.0)) == pytest.approx((0.0, -1.0, 0.0), abs=1e-12)
    assert quat_mul((0.0, 0.0, 0.0, 1.0), q) == q


def test_hostile_edges_are_refused():
    tree = TfTree()
    tree.update([planar(5.0, "odom", "base_link", 1.0, 0.0, 0.0)], static=False)
    bad = [planar(4.0, "odom", "base_link", 9.0, 9.0, 0.0),  # older than the edge held
           Transform(6.0, "odom", "base_link", (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
           Transform(6.0, "odom", "base_link", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)),
           planar(6.0, "base_link", "base_link", 0.0, 0.0, 0.0)]
    assert tree.update(bad, static=False) == len(bad)
    tree.update([planar(0.0, "map", "odom", 0.0, 0.0, 0.0)], static=True)
    assert tree.lookup("map", "base_link").x == 1.0  # unchanged
    # a loop never hangs the lookup
    loop = TfTree()
    loop.update([planar(1.0, "a", "b", 0, 0, 0), planar(1.0, "b", "a", 0, 0, 0)], static=False)
    assert loop.lookup("map", "a") is None
