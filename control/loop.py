"""The tracker's closed loop as every other part assumes it: control rate, command bounds, default laws.

The tracker (:class:`tracker.params.TrackerParams`) takes its defaults from :data:`DEFAULT_LOOP`, and the
traffic schedule simulates the same loop to reserve what a park or point goal can sweep
(:mod:`traffic.envelope`): one home for the numbers both must agree on.  Light on purpose (standard
library only), so that the tracker's command-line parser stays fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["DEFAULT_LOOP", "DEFAULT_POINT_LAW", "DEFAULT_TRACKING_LAW", "STAND_STILL_BOUND", "LoopParams",
           "rest_margin"]

#: The default law of path and park goals and of point goals ({"name", "gains"}, control.catalogue).
DEFAULT_TRACKING_LAW: dict[str, Any] = {"name": "eq28", "gains": {"g1": 1.0, "g2": 20.0, "g3": 2.0}}
DEFAULT_POINT_LAW: dict[str, Any] = {"name": "eq14", "gains": {"k1": 1.0, "k2": 5.0}}

#: [m] the tracker's stand-still bound: how far a cart it stopped within the tolerance of a path or park
#: goal may still move from there (braking from the speed the goal checker lets through, one tick at it,
#: pose noise) before the tracker holds it and reports it drifted (``DRIFT``, :mod:`tracker.rest`).  The
#: traffic schedule reserves a parked cart's footprint widened by :func:`rest_margin` only, not by the
#: moving tracking margin.
STAND_STILL_BOUND = 0.01


def rest_margin(tol_xy: float) -> float:
    """[m] the at-rest margin of a cart parked by a goal of position tolerance ``tol_xy`` [m]: the tolerance
    plus :data:`STAND_STILL_BOUND`.  The tracker keeps a parked cart within it of its goal's (x, y), else
    holds and reports it; the traffic schedule reserves the footprint widened by it about that point."""
    return float(tol_xy) + STAND_STILL_BOUND


@dataclass(frozen=True)
class LoopParams:
    """Rate, command bounds and default laws of a tracker's closed loop."""

    rate: float = 50.0  # [Hz] control rate
    v_max: float = 1.0  # [m/s] |v| bound
    omega_max: float = 2.0  # [rad/s] |omega| bound
    a_max: float = 1.5  # [m/s^2] |v_dot| bound
    alpha_max: float = 6.0  # [rad/s^2] |omega_dot| bound
    tracking_law: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_TRACKING_LAW))
    point_law: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_POINT_LAW))

    def __post_init__(self) -> None:
        for name in ("rate", "v_max", "omega_max", "a_max", "alpha_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")


#: the loop every refcart tracker runs unless told otherwise
DEFAULT_LOOP = LoopParams()
