"""A cheap lower bound on how long a reference along a path lasts, before it is timed.

Timing (:mod:`planner.timing.segment`, :mod:`planner.timing.piece`) and its verification sample the
motion in time, so their cost grows with the duration: a path timed with tiny limits would take a
planning worker's memory and time.  :func:`duration_lower_bound` answers from the path's lengths and
turns alone, so a planner can refuse a reference too long to send before it is timed
(:class:`planner.errors.ReferenceTooLong`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from planner.errors import ReferenceTooLong
from planner.geometry import Segment
from planner.limits import Limits

#: [-] the bound is taken at this share: the curvature-continuous path is the Reeds-Shepp path with its
#: corners cut by clothoids, a little shorter and turning a little less than the segments measured here
ESTIMATE_SHARE = 0.8
#: [-] rest-to-rest time under a jerk bound alone: the bang-bang jerk profile covers j T^3 / 32
JERK_REST_TO_REST = 32.0


def _run_time(length: float, limits: Limits) -> float:
    """[s] least time to cover ``length`` [m] from rest to rest: each of the speed, acceleration and jerk
    bounds alone needs at least ``L/v``, ``2 sqrt(L/a)``, ``cbrt(32 L/j)``."""
    if length <= 0.0:
        return 0.0
    return max(length / limits.v_max, 2.0 * math.sqrt(length / limits.a_max),
               (JERK_REST_TO_REST * length / limits.j_max) ** (1.0 / 3.0))


def duration_lower_bound(segments: Sequence[Segment], limits: Limits) -> float:
    """[s] a lower bound on the duration of any reference along ``segments`` within ``limits``.

    The reference rests at least at every change of direction (a cusp) and at the goal, so each run
    between rests takes at least :func:`_run_time`; it turns by at least the segments' total turn
    ``sum |kappa| L`` at no more than ``omega_max``.  Both are scaled by :data:`ESTIMATE_SHARE`.
    """
    runs: list[float] = []
    direction = 0
    turn = 0.0  # [rad]
    for seg in segments:
        if seg.direction != direction or not runs:
            runs.append(0.0)
            direction = seg.direction
        runs[-1] += float(seg.length)
        turn += abs(float(seg.kappa)) * float(seg.length)
    travel = sum(_run_time(r, limits) for r in runs)
    return ESTIMATE_SHARE * max(travel, turn / limits.omega_max)


def check_duration(duration: float, max_duration: float, segments: Sequence[Segment],
                   estimated: bool = False) -> None:
    """Raise ReferenceTooLong when a reference of ``duration`` [s] along ``segments`` exceeds
    ``max_duration`` [s] (``estimated``: ``duration`` is the lower bound found before timing)."""
    if duration > max_duration:
        length = sum(float(s.length) for s in segments)
        what = "at least " if estimated else ""
        raise ReferenceTooLong(
            f"the reference would last {what}{duration:.1f} s along its {length:.2f} m "
            f"path at these limits, over the cap of {max_duration:g} s: raise the limits or split the goal",
            field="limits",
        )
