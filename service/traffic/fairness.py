"""Fair waits: a goal that has waited long gains priority in its region, so none starves.

First come, first served lets a stream of new goals take every gap a waiting goal's path needs: each new
goal fits now, while the waiting one needs the way clear for longer.  Once a goal has waited
:data:`FAIR_AFTER`, a goal of another cart whose reservation would meet its planned path is made to wait
behind it instead of being admitted ahead (:func:`behind`); the waiting goals are retried in order of
waiting age (:meth:`~service.traffic.admission.Traffic.waiting_goals`), so the oldest is admitted first
when its way clears, and the goals behind it follow.

Two exceptions keep priority from making things worse: a cart the aged goal waits for may always move
(its leaving may be what clears the way), as may a cart already standing on the aged goal's path; and
an aged goal waiting for a standing cart that has no goal of its own (which waiting never frees) gains no
priority (a cycle of waits is a deadlock: :mod:`service.traffic.deadlock`).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from traffic.reservations import Reservation, ReservationKind
from traffic.schedule import TrafficSchedule

#: [s] a goal waiting this long gets priority over newer goals whose reservation meets its path
FAIR_AFTER = 10.0
#: [m] arc step of a waiting goal's path samples
PATH_STEP = 0.05


def path_points(w: Any) -> np.ndarray:
    """(n, 2) [m] points of the way a waiting goal needs: its planned path, or its goal pose (a park or
    point goal, or one not planned yet)."""
    ref = None if w.plan is None else w.plan.reference
    if ref is None:
        return np.array([w.goal.pose[:2]], dtype=float)
    return np.asarray(ref.path_poses(PATH_STEP), dtype=float)[:, :2]


def _near(points: np.ndarray, xy: np.ndarray, reach: float) -> bool:
    """Whether a point of ``points`` lies within ``reach`` [m] of one of ``xy`` (bounding boxes first)."""
    if not (points.size and xy.size):
        return False
    lo, hi = points.min(axis=0) - reach, points.max(axis=0) + reach
    xy = xy[np.all((xy >= lo) & (xy <= hi), axis=1)]
    if not xy.size:
        return False
    d = np.hypot(points[:, None, 0] - xy[None, :, 0], points[:, None, 1] - xy[None, :, 1])
    return bool(d.min() <= reach)


def _can_go(w: Any, schedule: TrafficSchedule, waiting_robots: set[str]) -> bool:
    """Whether waiting can free ``w``'s way: each cart it waits for moves, or waits itself."""
    for b in w.blocking:
        r = schedule.get(b)
        if r is not None and r.kind == ReservationKind.IDLE and b not in waiting_robots:
            return False
    return True


def behind(goal: Any, res: Reservation | None, waiting: Iterable[Any], schedule: TrafficSchedule,
           now: float) -> Any | None:
    """The longest-waiting goal, waiting :data:`FAIR_AFTER` or more, that ``goal``'s reservation ``res``
    would meet on its way (see the module docstring), or None: ``goal`` may be admitted.

    Parameters
    ----------
    goal : CheckedGoal
        The goal being admitted.
    res : Reservation or None
        Its reservation as scheduled (None: nothing to check).
    waiting : iterable of Waiting
        The waiting goals.
    schedule : TrafficSchedule
        The reservations (the carts the aged goals wait for).
    now : float
        [s UNIX]
    """
    if res is None:
        return None
    ws = sorted(waiting, key=lambda w: w.since)
    robots = {w.goal.robot for w in ws}
    start = np.asarray(res.tracks[0].head[:1], dtype=float) if res.tracks else np.zeros((0, 2))  # its cart
    base = schedule.settings.base_radius
    for w in ws:
        if now - w.since < FAIR_AFTER:
            break
        if w.goal.robot == goal.robot or goal.robot in w.blocking or not _can_go(w, schedule, robots):
            continue
        pts = path_points(w)
        if _near(pts, start, 2.0 * base):
            continue  # its cart stands on the aged goal's way already: leaving can only help
        for tr in res.tracks:
            xy = np.concatenate([tr.segs.reshape(-1, 2), tr.tail]) if tr.segs.size else tr.tail
            if _near(pts, np.asarray(xy, dtype=float), base + max(tr.radius, tr.tail_radius)):
                return w
    return None


def detail(w: Any, now: float) -> str:
    """Why a goal waits behind ``w``."""
    return (f"behind goal {w.goal_id} of {w.goal.robot}, waiting for {now - w.since:.0f} s on the same way "
            "(waits are served in order of age)")
