"""Law evaluation for :class:`tracker.core.TrackerCore`: one call per group of carts sharing a law.

:class:`LawRunner` is given the slot table's ``law_id`` column (through the table), the goal factory's
list of laws and the core's ``finish``; a failing group fails its goals (``NUMERIC_ERROR`` for
non-finite inputs, ``LAW_CONDITION`` only for the carts whose sample fails the law's condition).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from control import laws
from tracker.slots import SlotTable
from wire.states import GoalState, Reason

__all__ = ["LawRunner"]


class LawRunner:
    """Law calls for the carts of a slot table.

    Parameters
    ----------
    slots : tracker.slots.SlotTable
        Its ``law_id`` column selects each cart's law.
    law_by_id : list of control.laws.Law
        ``[law_id] -> law`` (:attr:`tracker.goals.GoalFactory.law_by_id`, grown in place).
    finish : callable
        ``finish(i, now, events, state, reason, detail, smooth=False)`` ends slot ``i``'s goal.
    """

    def __init__(self, slots: SlotTable, law_by_id: list[Any], finish: Callable[..., None]):
        self.slots = slots
        self.law_by_id = law_by_id
        self._finish = finish

    def evaluate(self, idx, ex, ey, eth, vr, wr, v_new, w_new, now, events) -> None:
        """One law call per group of carts sharing a law; a failing group fails its goals.

        Parameters
        ----------
        idx : ndarray of int, shape (M,)
            Slots evaluated.
        ex, ey, eth : ndarray, shape (M,)
            Tracking errors [m, m, rad] in the cart frame.
        vr, wr : ndarray, shape (M,)
            Reference speeds [m/s, rad/s].
        v_new, w_new : ndarray, shape (n,)
            Commands [m/s, rad/s] of every slot, written at ``idx``.
        now : float
            [s] UNIX time of the tick.
        events : list of Event
            Goal failures are appended.
        """
        lid = self.slots.law_id[idx]
        for law_id in np.unique(lid):
            m = lid == law_id
            law = self.law_by_id[int(law_id)]
            args = (ex[m], ey[m], eth[m], vr[m], wr[m])
            finite = np.logical_and.reduce([np.isfinite(a) for a in args])
            sel = idx[m]
            if not np.all(finite):
                for i in sel[~finite]:
                    self._finish(int(i), now, events, GoalState.FAILED, Reason.NUMERIC_ERROR.value,
                                 "non-finite tracking error (pose or reference)")
                args = tuple(a[finite] for a in args)
                sel = sel[finite]
            if sel.size == 0:
                continue
            self._run_law(law, sel, args, v_new, w_new, now, events)

    def _run_law(self, law, sel, args, v_new, w_new, now, events) -> None:
        """``law(*args)`` for the carts ``sel``; a failed condition fails only the carts it fails for."""
        try:
            v, w = law(*args)
        except laws.LawConditionError as exc:  # e.g. a gain-scheduled linear law meeting v_r = 0
            if sel.size > 1:  # which carts? the others keep their command
                for j in range(sel.size):
                    self._run_law(law, sel[j:j + 1], tuple(a[j:j + 1] for a in args), v_new, w_new, now,
                                  events)
                return
            self._finish(int(sel[0]), now, events, GoalState.FAILED, Reason.LAW_CONDITION.value, str(exc),
                         smooth=True)
            return
        except laws.LawError as exc:  # LawInputError: non-finite or overflowing inputs
            for i in sel:
                self._finish(int(i), now, events, GoalState.FAILED, Reason.NUMERIC_ERROR.value, str(exc))
            return
        v_new[sel] = v
        w_new[sel] = w
