"""Reports for telemetry: the state and progress of a slot's goal, read from the slot table only.

:class:`Reports` is a collaborator of :class:`tracker.core.TrackerCore`, which delegates its
``telemetry_state`` and ``progress`` to it.
"""

from __future__ import annotations

import math

import numpy as np

from tracker.slots import ACTIVE_PHASES, Phase, SlotTable

__all__ = ["Reports"]

_ACTIVE_SET = frozenset(int(p) for p in ACTIVE_PHASES)


class Reports:
    """Telemetry views of one slot of ``slots`` (read only).

    Parameters
    ----------
    slots : tracker.slots.SlotTable
    """

    def __init__(self, slots: SlotTable):
        self.slots = slots

    def telemetry_state(self, i: int) -> tuple[str, str | None]:
        """(state, goal_id) of slot ``i`` for telemetry."""
        ph = int(self.slots.phase[i])
        goal = self.slots.goals[i]
        if ph in _ACTIVE_SET and goal is not None:
            return ("parking" if ph == Phase.PARK else "executing"), goal.goal_id
        return "idle", None

    def progress(self, i: int, now: float) -> dict | None:
        """Progress of slot ``i``'s goal: fraction [-], distance_left [m], time_left [s] or None.

        A path re-timed after a hold counts its fraction on the length of the original path.
        """
        s = self.slots
        goal = s.goals[i]
        ph = int(s.phase[i])
        if goal is None or ph not in _ACTIVE_SET:
            return None
        if ph == Phase.TRACK:
            t = min(max(now - s.ref_t0[i], 0.0), goal.duration)
            dist = float(np.interp(t, goal.s_t, goal.s_s)) if goal.s_t is not None else 0.0
            frac = t / goal.duration if goal.duration > 0 else 1.0
            left = float(max(goal.length - dist, 0.0))
            if goal.length0 > 0:
                frac = 1.0 - left / goal.length0
            return {"fraction": float(min(max(frac, 0.0), 1.0)), "distance_left": left,
                    "time_left": float(max(goal.duration - t, 0.0))}
        if ph == Phase.POINT:
            dist = math.hypot(s.err_x[i], s.err_y[i])
        else:
            dist = math.hypot(goal.goal[0] - s.px[i], goal.goal[1] - s.py[i])
        g0 = float(s.g0[i]) if math.isfinite(s.g0[i]) else 0.0
        frac = 1.0 - dist / g0 if g0 > 0 else 0.0
        if not math.isfinite(dist):
            return None
        return {"fraction": float(min(max(frac, 0.0), 1.0)), "distance_left": float(dist), "time_left": None}
