"""Law evaluation of :class:`tracker.core.TrackerCore`: one call per group of carts sharing a law.

:class:`LawsMixin` works on the core's slot table and goal factory; a failing group fails its goals
(``NUMERIC_ERROR`` for non-finite inputs, ``LAW_CONDITION`` only for the carts whose sample fails the
law's condition).
"""

from __future__ import annotations

import numpy as np

from control import laws
from wire.states import GoalState, Reason

__all__ = ["LawsMixin"]


class LawsMixin:
    """Law calls of :class:`tracker.core.TrackerCore` (arrays of shape (M,))."""

    def _eval_laws(self, idx, ex, ey, eth, vr, wr, v_new, w_new, now, events) -> None:
        """One law call per group of carts sharing a law; a failing group fails its goals."""
        lid = self.slots.law_id[idx]
        for law_id in np.unique(lid):
            m = lid == law_id
            law = self.goal_factory.law_by_id[int(law_id)]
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
