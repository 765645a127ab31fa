"""A minimal TF buffer: the newest transform of each ``parent -> child`` edge, composed along the tree.

``/tf`` and ``/tf_static`` carry ``TransformStamped`` edges: the pose of ``child`` in ``parent``.
:class:`TfTree` keeps the newest one per child (a TF tree gives each frame one parent), static or
not, and :meth:`TfTree.lookup` composes the chain from a target frame down to a source frame, e.g.
``map -> odom -> base_link``, in 3-D (translation + unit quaternion), then reads it in the plane.

Stamp of a composed pose: the stamp of the *source-most* dynamic edge (``odom -> base_link``, the
odometry), with the other edges taken as their newest value (``map -> odom`` held between two
localisation updates; static edges have no age).  This is the "newest pose of the robot corrected by
the newest localisation" a controller wants, not tf2's "latest common time" interpolation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robots.ros2.msgs import Transform

__all__ = ["MAX_DEPTH", "PlanarPose", "TfTree", "compose", "quat_mul", "rotate"]

MAX_DEPTH = 16  # [-] edges walked at most from source to target (a loop in hostile data ends here)
MAX_FRAMES = 1000  # [-] frames remembered at most (hostile data cannot grow the buffer without bound)

Quat = tuple[float, float, float, float]  # (x, y, z, w)
Vec = tuple[float, float, float]  # [m]


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a b`` of two quaternions ``(x, y, z, w)``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _unit(q: Quat) -> Quat:
    n = math.sqrt(sum(c * c for c in q))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"bad quaternion {q}")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rotate(q: Quat, v: Vec) -> Vec:
    """``v`` rotated by the unit quaternion ``q``."""
    x, y, z, _ = quat_mul(quat_mul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def compose(outer: tuple[Vec, Quat], inner: tuple[Vec, Quat]) -> tuple[Vec, Quat]:
    """``outer * inner``: the pose ``inner`` (in frame B) expressed in frame A, ``outer`` being B in A."""
    (ta, qa), (tb, qb) = outer, inner
    r = rotate(qa, tb)
    return (ta[0] + r[0], ta[1] + r[1], ta[2] + r[2]), _unit(quat_mul(qa, qb))


@dataclass(frozen=True)
class PlanarPose:
    """A composed pose read in the plane."""

    t: float  # [s] stamp (see the module docstring)
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad] in (-pi, pi]


@dataclass
class _Edge:
    parent: str
    translation: Vec
    rotation: Quat
    t: float
    static: bool


class TfTree:
    """The newest edge per child frame, from ``/tf`` and ``/tf_static``."""

    def __init__(self) -> None:
        self._edges: dict[str, _Edge] = {}

    def update(self, transforms: list[Transform], static: bool) -> int:
        """Take the transforms of one TFMessage; return how many were refused (non-finite, stale).

        An older stamp than the edge already held is refused (out of order), unless the edge changes
        parent or kind.  A frame that is its own parent is refused.
        """
        refused = 0
        for tr in transforms:
            vals = (tr.t, *tr.translation, *tr.rotation)
            if not all(math.isfinite(a) for a in vals) or tr.parent == tr.child or not tr.child:
                refused += 1
                continue
            try:
                rot = _unit(tr.rotation)
            except ValueError:
                refused += 1
                continue
            old = self._edges.get(tr.child)
            if old is not None and not old.static and not static and old.parent == tr.parent and tr.t < old.t:
                refused += 1
                continue
            if old is None and len(self._edges) >= MAX_FRAMES:
                refused += 1
                continue
            self._edges[tr.child] = _Edge(tr.parent, tr.translation, rot, tr.t, static)
        return refused

    def lookup(self, target: str, source: str) -> PlanarPose | None:
        """Pose of frame ``source`` in frame ``target`` (None when the chain is not complete)."""
        chain: list[_Edge] = []
        frame = source
        while frame != target:
            edge = self._edges.get(frame)
            if edge is None or len(chain) >= MAX_DEPTH:
                return None
            chain.append(edge)
            frame = edge.parent
        if not chain:
            return None
        pose: tuple[Vec, Quat] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        for edge in reversed(chain):  # target-most edge first
            pose = compose(pose, (edge.translation, edge.rotation))
        dynamic = [e.t for e in chain if not e.static]
        t = dynamic[0] if dynamic else max(e.t for e in chain)
        (x, y, _), (qx, qy, qz, qw) = pose
        theta = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return PlanarPose(t=t, x=x, y=y, theta=math.pi if theta == -math.pi else theta)

    def stamp(self, child: str) -> float | None:
        """Stamp [s] of the edge whose child is ``child`` (None when unknown)."""
        edge = self._edges.get(child)
        return None if edge is None else edge.t
