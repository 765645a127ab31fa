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


@dataclass(frozen=True)
class Limits:
    """Bounds on the reference cart's motion.

    On an arc of curvature kappa the rotational bounds enter through the curvature:
    ``|v_r| <= omega_max/|kappa|`` and ``|a_r| <= alpha_max/|kappa|``.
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
