"""The command limiter: bound a batch of commands (pure, vectorised, arrays of shape (N,)).

In this order (see :func:`limit`):

1. |v| <= v_max and |omega| <= omega_max by one common factor per cart (keeps the curvature);
2. the wheel-speed saturation :func:`control.kinematics.saturate_wheels` (one factor on both
   wheels: keeps the curvature);
3. |v_dot| <= a_max and |omega_dot| <= alpha_max as one step from the previous command toward the
   bounded one.

The result is a convex combination of the previous command and an admissible one, so every bound
holds at once when the previous command was admissible.  A NaN or Inf input gives a NaN/Inf output
(never a finite command made up from it): the caller zeroes it and fails the goal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.kinematics import saturate_wheels

__all__ = ["CommandLimits", "clip_twist", "limit", "rate_limit"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CommandLimits:
    """Bounds on the commands of one cart type."""

    v_max: float  # [m/s] |v|
    omega_max: float  # [rad/s] |omega|
    a_max: float  # [m/s^2] |v_dot|
    alpha_max: float  # [rad/s^2] |omega_dot|
    wheel_radius: float  # [m] r
    half_axle: float  # [m] R
    max_wheel_speed: float | None  # [rad/s] |q_dot| of each wheel; None: unlimited

    @classmethod
    def of(cls, params: Any) -> CommandLimits:
        """The limits of a :class:`tracker.params.TrackerParams` (any object with these fields)."""
        return cls(params.v_max, params.omega_max, params.a_max, params.alpha_max, params.wheel_radius,
                   params.half_axle, params.max_wheel_speed)


def clip_twist(v: ArrayLike, omega: ArrayLike, v_max: float, omega_max: float) -> tuple[Array, Array]:
    """Scale each (v [m/s], omega [rad/s]) by one factor in (0, 1] so that |v| <= v_max, |omega| <= omega_max.

    Returns
    -------
    v, omega : ndarray, shape (N,)
        The scaled twist (the curvature omega / v is kept); NaN stays NaN.
    """
    v, omega = np.asarray(v, dtype=float), np.asarray(omega, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # 0, inf, NaN: handled below
        s = np.minimum(1.0, np.minimum(v_max / np.abs(v), omega_max / np.abs(omega)))
        s = np.where(np.isfinite(s), s, 1.0)
        return v * s, omega * s


def rate_limit(v: ArrayLike, omega: ArrayLike, v_prev: ArrayLike, omega_prev: ArrayLike, dt: float,
               a_max: float, alpha_max: float) -> tuple[Array, Array]:
    """One step of at most (a_max dt, alpha_max dt) from the previous command toward (v, omega).

    The step is along the segment from (v_prev, omega_prev) to (v, omega): one factor k in [0, 1]
    for both components.

    Returns
    -------
    v, omega : ndarray, shape (N,)
        [m/s, rad/s]; NaN in, NaN out.
    """
    v_prev, omega_prev = np.asarray(v_prev, dtype=float), np.asarray(omega_prev, dtype=float)
    dv, dw = np.asarray(v, dtype=float) - v_prev, np.asarray(omega, dtype=float) - omega_prev
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # no change, NaN: handled below
        k = np.minimum(1.0, np.minimum(a_max * dt / np.abs(dv), alpha_max * dt / np.abs(dw)))
    k = np.where(np.isnan(k), 1.0, k)
    return v_prev + k * dv, omega_prev + k * dw


def limit(v: ArrayLike, omega: ArrayLike, v_prev: ArrayLike, omega_prev: ArrayLike, dt: float,
          lim: CommandLimits) -> tuple[Array, Array]:
    """Bound the commands (v [m/s], omega [rad/s]) given the previous ones, ``dt`` [s] ago.

    Parameters
    ----------
    v, omega : array_like, shape (N,)
        Commands computed by the laws.
    v_prev, omega_prev : array_like, shape (N,)
        The last commands sent.
    dt : float
        [s] control period.
    lim : CommandLimits

    Returns
    -------
    v, omega : ndarray, shape (N,)
        Within every bound of ``lim`` when the previous command was; non-finite where an input was.
    """
    v, omega = clip_twist(v, omega, lim.v_max, lim.omega_max)
    v, omega = saturate_wheels(v, omega, lim.wheel_radius, lim.half_axle, lim.max_wheel_speed)
    return rate_limit(v, omega, v_prev, omega_prev, dt, lim.a_max, lim.alpha_max)
