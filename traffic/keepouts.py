"""Keepouts: the discs the planner keeps a new cart's mid-axle point M out of, from the conflict test's radii.

The planner (a map with circle obstacles, :func:`planner.maps.obstacles.obstacle_map`) and the conflict test
(:mod:`traffic.reservations`: capsules per time slice) must agree, else a goal the planner routes around a
standing cart is refused by the conflict test for ever.  Both take their radii from the functions here:

- :func:`mover_clearance` ``r_move``: how far beyond a static capsule's radius the *planned path* of M must
  stay for the conflict test to clear every slice capsule of the reference.  A slice capsule has radius
  ``base + stray`` around the chord, and the chord lies within ``min(v_max h, A h^2 / 8) <= 2 stray`` of
  the path (:mod:`traffic.geometry`), so ``r_move = base + 2 stray + KEEPOUT_SLACK``;
- :func:`static_keepouts`: the circles (centres every :data:`KEEPOUT_SPACING` at most along the capsule's
  segment, clearance ``hypot(R, h)`` for the exclusion radius ``R = radius + r_move`` and half spacing h:
  a point within R of the segment is within ``hypot(R, h)`` of a centre) *and* the static radius the
  conflict test must then use.  When a start or goal pose lies within :data:`POSE_SLACK` of a circle,
  the planning map could not keep that pose valid (its check is conservative by up to three cells) and
  would drop the circle, letting the path run into a cart the conflict test never clears: so the
  exclusion radius is reduced, for both, to leave the pose ``POSE_SLACK`` outside every circle.  A pose
  that does not already overlap the reservation (``d > radius + base``) keeps the reduced radius above
  ``radius - POSE_SLACK``: two reference carts' centres stay more than ``2 base - POSE_SLACK`` (0.62 m at
  the defaults) apart, beyond footprints plus one tracking margin (0.6 m).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.limits import DEFAULT_A_MAX, DEFAULT_OMEGA_MAX, DEFAULT_V_MAX
from traffic.geometry import point_segment_distance, stray_bound

#: [m] extra clearance of a keepout beyond what the conflict test needs (rounding of sampled positions).
KEEPOUT_SLACK = 1e-4
#: [m] largest spacing of the keepout circles along a capsule's segment.
KEEPOUT_SPACING = 0.1
#: [m] a start or goal pose is kept this far outside every keepout circle (the planning map drops a circle
#: within three cells of a pose it must keep valid: 0.06 m at the default 0.02 m resolution).
POSE_SLACK = 0.08


@dataclass(frozen=True)
class Keepout:
    """A disc the new cart's mid-axle point M must keep out of: centre (x, y) [m], ``clearance`` [m]."""

    x: float
    y: float
    clearance: float  # [m] least distance of M from (x, y)
    robot: str

    def obstacle_circle(self, footprint) -> tuple[float, float, float]:
        """The map circle (x, y, r) [m] that keeps a :class:`planner.maps.footprint.Footprint` far enough.

        The map keeps each covering circle (offset o, radius r_c) at r_c + margin + r from the obstacle
        centre, so M is at least r_c + margin + r - max|o| away: r = clearance - r_c - margin + max|o|.
        """
        offsets, r_c = footprint.circles()
        r = self.clearance - r_c - footprint.margin + float(np.abs(offsets).max())
        return (self.x, self.y, max(r, 1e-3))


def mover_clearance(base_radius: float, dt: float, limits=None) -> float:
    """[m] ``r_move``: the planned path of M keeps this far beyond a static capsule's radius.

    Parameters
    ----------
    base_radius : float
        [m] the moving cart's footprint circumradius + tracking margin.
    dt : float
        [s] the schedule's slice.
    limits : planner.limits.Limits, optional
        The reference's bounds (v_max [m/s], a_max [m/s^2], omega_max [rad/s]); the defaults when None.
    """
    v = getattr(limits, "v_max", DEFAULT_V_MAX)
    a = getattr(limits, "a_max", DEFAULT_A_MAX)
    w = getattr(limits, "omega_max", DEFAULT_OMEGA_MAX)
    return base_radius + 2.0 * stray_bound(dt, v, a, w) + KEEPOUT_SLACK


def _centres(seg: np.ndarray, spacing: float) -> tuple[np.ndarray, float]:
    """Circle centres (n + 1, 2) [m] evenly along the segment, and the half step h [m]."""
    a, b = seg[0], seg[1]
    length = float(np.hypot(*(b - a)))
    n = max(1, math.ceil(length / spacing))
    u = np.linspace(0.0, 1.0, n + 1)
    return a[None, :] + u[:, None] * (b - a)[None, :], 0.5 * length / n


def static_radius(seg, radius: float, r_move: float, poses: Sequence = ()) -> float:
    """[m] the static capsule radius both the keepouts and the conflict test use (module docstring).

    ``radius`` itself, or less when a pose of ``poses`` (x [m], y [m], ...) would lie within
    :data:`POSE_SLACK` of a keepout circle; never below zero.
    """
    seg = np.asarray(seg, dtype=float).reshape(2, 2)
    _, h = _centres(seg, KEEPOUT_SPACING)
    rad = float(radius)
    for p in poses:
        d = float(point_segment_distance(np.array([float(p[0]), float(p[1])]), seg[0], seg[1]))
        room = d - POSE_SLACK
        if math.hypot(rad + r_move, h) > room:
            rad = min(rad, math.sqrt(max(room * room - h * h, 0.0)) - r_move)
    return max(rad, 0.0)


def may_reduce(segs: np.ndarray, radii: np.ndarray, r_move: float, poses: Sequence = ()) -> np.ndarray:
    """reducible[i] (q,): :func:`static_radius` may give capsule i (``segs`` (q, 2, 2) [m], ``radii`` (q,)
    [m]) less than its radius for ``poses``; where False it gives the radius itself.

    A cheap test of every capsule at once: the radius is reduced only for a pose nearer its segment than
    ``hypot(radius + r_move, h) + POSE_SLACK <= radius + r_move + KEEPOUT_SPACING / 2 + POSE_SLACK``; a
    capsule counts as reducible up to KEEPOUT_SPACING / 2 beyond that (rounding)."""
    segs = np.asarray(segs, dtype=float).reshape(-1, 2, 2)
    out = np.zeros(segs.shape[0], dtype=bool)
    reach = np.asarray(radii, dtype=float) + r_move + KEEPOUT_SPACING + POSE_SLACK
    for p in poses:
        xy = np.array([float(p[0]), float(p[1])])
        out |= point_segment_distance(xy, segs[:, 0], segs[:, 1]) <= reach
    return out


def static_keepouts(
    robot: str, seg, radius: float, r_move: float, poses: Sequence = ()
) -> tuple[list[Keepout], float]:
    """The keepouts of a static capsule and the radius [m] the conflict test must give it.

    Parameters
    ----------
    robot : str
    seg : array_like, shape (2, 2)
        [m] the capsule's segment (a == b: a disc).
    radius : float
        [m] its reserved radius.
    r_move : float
        [m] :func:`mover_clearance` of the planning cart.
    poses : sequence of poses
        The planning cart's start and goal, kept valid for the planning map (:func:`static_radius`).

    Returns
    -------
    keepouts : list of Keepout
        Centres along the segment, each of clearance ``hypot(static + r_move, h)``.
    static : float
        [m] the (possibly reduced) capsule radius for the conflict test.
    """
    seg = np.asarray(seg, dtype=float).reshape(2, 2)
    rad = static_radius(seg, radius, r_move, poses)
    centres, h = _centres(seg, KEEPOUT_SPACING)
    clearance = math.hypot(rad + r_move, h)
    return [Keepout(float(x), float(y), clearance, robot) for x, y in centres], rad
