"""Speed caps along a path: a bound on |v_r| that changes from one leg of a through-pose path to the next.

A goal through vias has ``len(vias) + 1`` legs: leg 0 from the start to via 0, leg k from via k - 1 to via
k, the last one to the goal.  ``leg_v_max[k]`` [m/s] caps |v_r| on leg k (None: only ``limits.v_max``), as
a VDA 5050 edge's ``maxSpeed`` caps the vehicle on that edge.  A leg ends at its via, in the middle of the
straight the via is passed on (:mod:`planner.via`), so the cap changes there: the timing slows down before a
via whose next leg is slower and speeds up after it.

:class:`SpeedCaps` is the cap as a piecewise-constant function of the arc length along the path; the timing
takes it per piece (:meth:`SpeedCaps.per_span`), the least cap over each piece's span, so a piece that
straddles a change (the straight through a via) keeps the lower one over its whole length.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.errors import InvalidInput
from planner.limits import MIN_V_MAX, Limits

#: [m] a span that only touches a change of cap (within this) keeps the cap of its own side.
TOUCH = 1e-9


@dataclass(frozen=True)
class SpeedCaps:
    """|v_r| <= ``values[k]`` [m/s] for arc lengths s in [``cuts[k - 1]``, ``cuts[k]``) [m]
    (``cuts[-1]`` = -inf, ``cuts[len(values) - 1]`` = +inf)."""

    cuts: tuple[float, ...]  # [m] arc lengths where the cap changes, increasing, len(values) - 1 of them
    values: tuple[float, ...]  # [m/s] the cap of each stretch, each > 0

    def per_span(self, ends: np.ndarray) -> np.ndarray:
        """[m/s] the least cap over each span [ends[i], ends[i + 1]] [m], shape (len(ends) - 1,)."""
        ends = np.asarray(ends, dtype=float)
        values = np.asarray(self.values, dtype=float)
        cuts = np.asarray(self.cuts, dtype=float)
        first = np.searchsorted(cuts, ends[:-1] + TOUCH, side="right")  # stretch of each span's start
        last = np.searchsorted(cuts, ends[1:] - TOUCH, side="right")  # ... and of its end
        out = np.empty(first.shape)
        for i, (a, b) in enumerate(zip(first.tolist(), last.tolist(), strict=True)):
            out[i] = float(np.min(values[a:max(b, a) + 1]))
        return out

    def over(self, s0: float, s1: float) -> float:
        """[m/s] the least cap over [s0, s1] [m]."""
        return float(self.per_span(np.array([s0, s1]))[0])


def span_caps(cuts: Sequence[float], caps: Sequence[float], lengths: Sequence[float]) -> np.ndarray:
    """[m/s] the cap of each of consecutive spans of ``lengths`` [m] along a path whose caps ``caps`` [m/s]
    change at ``cuts`` [m] (:meth:`SpeedCaps.per_span`), shape (len(lengths),); caps that do not match the
    cuts (one more cap than cuts; a cut dropped) give every span the least of them."""
    if len(cuts) != len(caps) - 1:
        return np.full(len(lengths), float(min(caps)))
    ends = np.concatenate([[0.0], np.cumsum(np.asarray(lengths, dtype=float))])
    return SpeedCaps(tuple(float(c) for c in cuts), tuple(float(v) for v in caps)).per_span(ends)


def leg_caps(leg_v_max: Sequence[float | None] | None, legs: int, limits: Limits) -> tuple[float, ...] | None:
    """The caps [m/s] of the ``legs`` legs of a path from the request's ``leg_v_max`` (None: no cap), each
    at most ``limits.v_max``; None when none is below it (the limits alone bound the path).

    Raises
    ------
    InvalidInput
        ``leg_v_max`` does not have one entry per leg (field ``leg_v_max``), or an entry is not a finite
        number of at least :data:`planner.limits.MIN_V_MAX` (field ``leg_v_max.<k>``).
    """
    if leg_v_max is None:
        return None
    if isinstance(leg_v_max, str | bytes) or not isinstance(leg_v_max, Sequence):
        raise InvalidInput("leg_v_max must be a list of speeds [m/s] (or null), one per leg",
                           field="leg_v_max")
    if len(leg_v_max) != legs:
        raise InvalidInput(f"leg_v_max has {len(leg_v_max)} entries: the path has {legs} legs (one more than "
                           "its vias)", field="leg_v_max")
    caps = []
    for k, v in enumerate(leg_v_max):
        if v is None:
            caps.append(limits.v_max)
            continue
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < MIN_V_MAX:
            raise InvalidInput(f"leg_v_max.{k} must be a finite speed of at least {MIN_V_MAX:g} m/s "
                               f"(or null), got {v!r}", field=f"leg_v_max.{k}")
        caps.append(min(float(v), limits.v_max))
    return tuple(caps) if min(caps) < limits.v_max else None
