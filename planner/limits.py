"""Kinematic limits of the reference cart."""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, fields
from typing import Any

from planner.errors import InvalidInput

#: Documented defaults (a small indoor cart).
DEFAULT_V_MAX = 0.5  # [m/s] translational speed
DEFAULT_A_MAX = 0.5  # [m/s^2] translational acceleration
DEFAULT_J_MAX = 1.0  # [m/s^3] translational jerk
DEFAULT_OMEGA_MAX = 1.0  # [rad/s] rotational speed
DEFAULT_ALPHA_MAX = 1.0  # [rad/s^2] rotational acceleration

#: Physical floors of the limits.  Below them a reference is not a motion (a cart at 1 cm/s takes
#: 100 s per metre) and the timing's numbers degenerate (the clothoid sharpness ~ alpha_max / v^2
#: overflows, the verification samples grow as 1/limit): a smaller limit is refused, naming it.
MIN_V_MAX = 0.01  # [m/s]
MIN_A_MAX = 0.01  # [m/s^2]
MIN_J_MAX = 0.01  # [m/s^3]
MIN_OMEGA_MAX = 0.01  # [rad/s]
MIN_ALPHA_MAX = 0.01  # [rad/s^2]
#: the floor of each limit, by field name
FLOORS = {"v_max": MIN_V_MAX, "a_max": MIN_A_MAX, "j_max": MIN_J_MAX, "omega_max": MIN_OMEGA_MAX,
          "alpha_max": MIN_ALPHA_MAX}


@dataclass(frozen=True)
class Limits:
    """Bounds on the reference cart's motion.

    On an arc of curvature kappa the rotational bounds enter through the curvature:
    ``|v_r| <= omega_max/|kappa|`` and ``|a_r| <= alpha_max/|kappa|``.  Each limit is finite and at
    least its floor (:data:`FLOORS`).
    """

    v_max: float = DEFAULT_V_MAX  # [m/s]
    a_max: float = DEFAULT_A_MAX  # [m/s^2]
    j_max: float = DEFAULT_J_MAX  # [m/s^3]
    omega_max: float = DEFAULT_OMEGA_MAX  # [rad/s]
    alpha_max: float = DEFAULT_ALPHA_MAX  # [rad/s^2]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise InvalidInput(f"limits.{f.name} must be a number, got {value!r}", field=f.name)
            if not math.isfinite(value) or value <= 0.0:
                raise InvalidInput(f"limits.{f.name} must be finite and > 0, got {value!r}", field=f.name)
            if value < FLOORS[f.name]:
                raise InvalidInput(f"limits.{f.name} must be at least {FLOORS[f.name]:g}, got {value!r}",
                                   field=f.name)
            object.__setattr__(self, f.name, float(value))

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> Limits:
        """Build limits from a dict; missing keys take the defaults, unknown keys are an error."""
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise InvalidInput(f"limits must be a JSON object, got {type(d).__name__}", field="limits")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InvalidInput(
                f"unknown limits key(s) {', '.join(unknown)} (expected {', '.join(sorted(known))})",
                field=unknown[0],
            )
        return cls(**d)

    def to_dict(self) -> dict[str, float]:
        """Plain dict of the five limits."""
        return asdict(self)
