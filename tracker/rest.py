"""Parked carts: the at-rest margin a cart keeps after its goal ended within tolerance, enforced.

:class:`Parked` is a collaborator of :class:`tracker.core.TrackerCore`, given the slot table.  When a
path or park goal succeeds (the cart within ``tol_xy`` of the goal's (x, y), stopped) the slot is
*parked* there (:meth:`Parked.park`): the traffic schedule then reserves the cart's footprint widened by
the at-rest margin :func:`control.loop.rest_margin` (``tol_xy`` + :data:`control.loop.STAND_STILL_BOUND`)
about that point, not by the moving tracking margin, so carts park side by side.

The tracker enforces that margin as it enforces the moving one (:meth:`Parked.check`, every tick): a
parked cart whose newest pose lies further than its margin from where it parked (pushed, or its pose
jumped: an idle cart's jump is taken as a relocalisation, so it is seen here) is *held* ``DRIFT``: zero
commands every tick (phase ``HOLD`` with no end) and the hold reported in its telemetry (``held``
``{"reason": "DRIFT", ...}``, state ``idle``, no goal) at the busy telemetry rate, until the slot takes a
new goal.  The parking point is dropped at once: the cart is no longer where it reserved, and the service
reserves it where it really is (:meth:`service.traffic.admission.Traffic.note_telemetry`).

Point goals are not parked: their tolerance bounds the controlled point N, not the footprint's centre M.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from control.loop import rest_margin
from tracker.slots import ACTIVE_LUT, Phase, SlotTable
from wire.states import HOLD_REASONS, Mode, Reason

__all__ = ["DRIFT", "Parked"]

log = logging.getLogger("refcart.tracker")

#: value of the ``held`` column of a drifted parked cart (1 + index in wire.states.HOLD_REASONS)
DRIFT = 1 + HOLD_REASONS.index(Reason.DRIFT)


class Parked:
    """Parking points and ``DRIFT`` holds of the slots of a slot table (see the module docstring).

    Parameters
    ----------
    slots : tracker.slots.SlotTable
        Read: poses, phase; written: ``rest_*``, ``held``, ``held_since``, ``held_total``, ``phase``,
        ``hold_until`` and the command of a drifted cart.
    """

    def __init__(self, slots: SlotTable):
        self.slots = slots
        self.drifts = 0  # [-] parked carts held because they left their at-rest margin

    def park(self, i: int, goal, tol_xy: float, now: float) -> None:
        """Slot ``i``'s ``goal`` succeeded within ``tol_xy`` [m] at ``now`` [s]: park it at the goal's (x, y),
        unless it is a point goal (its tolerance is N's)."""
        s = self.slots
        if goal is None or goal.mode == Mode.POINT or not math.isfinite(tol_xy):
            self.clear(i)
            return
        s.rest_x[i], s.rest_y[i] = float(goal.goal[0]), float(goal.goal[1])
        s.rest_r[i] = rest_margin(tol_xy)
        s.rest_t[i] = now

    def clear(self, i: int) -> None:
        """Slot ``i`` is no longer parked (a new goal, a goal that did not succeed)."""
        s = self.slots
        s.rest_x[i] = s.rest_y[i] = s.rest_r[i] = math.nan
        s.rest_t[i] = math.inf
        if s.held[i] == DRIFT:
            s.held[i] = 0

    def check(self, now: float, n: int) -> np.ndarray:
        """Hold ``DRIFT`` the parked carts of slots ``[0, n)`` whose newest pose left their margin at ``now``
        [s]; returns their slots.  Only poses stamped after the cart parked count: the success was decided
        on a pose predicted to its tick, and a pose stamped before it may lie behind that."""
        s = self.slots
        rx = s.rest_x[:n]
        parked = np.isfinite(rx) & ~ACTIVE_LUT[s.phase[:n]]
        if not parked.any():
            return np.zeros(0, dtype=np.intp)
        with np.errstate(invalid="ignore"):
            off = np.hypot(s.px[:n] - rx, s.py[:n] - s.rest_y[:n])
        out = np.flatnonzero(parked & (s.pt[:n] > s.rest_t[:n]) & (off > s.rest_r[:n]))
        for i in out.tolist():
            log.warning("%s: parked cart %.3f m from where it parked (at-rest margin %.3f m): held %s",
                        s.robots[i], float(off[i]), float(s.rest_r[i]), Reason.DRIFT.value)
            s.rest_x[i] = s.rest_y[i] = s.rest_r[i] = math.nan
            s.rest_t[i] = math.inf
            s.held[i] = DRIFT
            s.held_since[i] = now
            s.held_total[i] = 0.0
            s.phase[i] = Phase.HOLD
            s.hold_until[i] = math.inf  # zero commands until a new goal
            s.cmd_v[i] = s.cmd_w[i] = 0.0
            self.drifts += 1
        return out

    def hold_info(self, i: int, now: float) -> dict | None:
        """``{"reason": "DRIFT", "since" [s], "duration" [s], "total" [s]}`` of a drifted slot ``i``, or
        None."""
        s = self.slots
        if int(s.held[i]) != DRIFT or s.phase[i] != Phase.HOLD:
            return None
        d = float(max(now - s.held_since[i], 0.0))
        return {"reason": Reason.DRIFT.value, "since": float(s.held_since[i]), "duration": d, "total": d}
