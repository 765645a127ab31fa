"""The goal checker and the progress checker (pure, vectorised, arrays of shape (N,), no state).

:class:`GoalChecker` says how far each cart is from its goal and whether it has reached it;
:class:`ProgressChecker` keeps the best goal error of each cart and says which carts made no
progress for too long.  The core (:mod:`tracker.core`) owns the per-cart arrays and writes back
what they return.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from control.kinematics import wrap_angle

__all__ = ["GoalChecker", "Progress", "ProgressChecker"]

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]


@dataclass(frozen=True)
class GoalChecker:
    """Goal errors and the success test.

    A cart has reached its goal when its position error, plus the distance it travels in one more
    tick at its current speed, is within the position tolerance, its heading error within the
    heading tolerance and (outside the path phase) it is slow enough to stop inside the position
    tolerance at ``a_max``: |v| <= sqrt(a_max * tol_xy).
    """

    half_axle: float  # [m] R: weight of the heading error in the goal error g
    a_max: float  # [m/s^2] deceleration available to stop
    rate: float  # [Hz] control rate (one tick of motion before a zero command takes effect)

    def errors(self, x: Array, y: Array, theta: Array, goal_x: Array, goal_y: Array, goal_theta: Array,
               point: Mask, e_x: Array, e_y: Array) -> tuple[Array, Array]:
        """Position error [m] and |heading error| [rad] to the goal.

        For point goals (``point``) the position error is |(e_x, e_y)|, the error of the controlled
        point N [m], and the heading is not controlled (error 0).
        """
        pos_err = np.hypot(goal_x - x, goal_y - y)
        head_err = np.abs(wrap_angle(theta - goal_theta))
        if np.any(point):
            pos_err = np.where(point, np.hypot(e_x, e_y), pos_err)
            head_err = np.where(point, 0.0, head_err)
        return pos_err, head_err

    def goal_error(self, pos_err: Array, head_err: Array) -> Array:
        """g = pos_err + R * head_err [m], the quantity whose decrease is progress."""
        return pos_err + self.half_axle * head_err

    def reached(self, pos_err: Array, head_err: Array, v: Array, tol_xy: Array, tol_th: Array,
                tracking: Mask) -> Mask:
        """Which carts are within tolerance ([m], [rad]) at speed ``v`` [m/s] (``tracking``: path phase,
        where the speed does not matter since the reference ends at rest)."""
        v_abs = np.abs(v)
        slow = v_abs <= np.sqrt(self.a_max * tol_xy)
        return (pos_err + v_abs / self.rate <= tol_xy) & (head_err <= tol_th) & (slow | tracking)


class Progress(NamedTuple):
    """What :meth:`ProgressChecker.check` returns (arrays of shape (N,))."""

    best_g: Array  # [m] best goal error so far
    progress_at: Array  # [s] UNIX time of the last progress
    stuck: Mask  # no progress for longer than the timeout


@dataclass(frozen=True)
class ProgressChecker:
    """The no-progress rule (see :class:`tracker.params.TrackerParams`)."""

    progress_eps: float  # [m] a decrease of the best goal error by more than this is progress
    max_tracking_error: float  # [m] following a path with a smaller tracking error is progress
    no_progress_timeout: float  # [s]

    def check(self, now: float, g: Array, best_g: Array, progress_at: Array, following: Mask,
              e_pos: Array) -> Progress:
        """Update the best goal error and the time of the last progress at UNIX time ``now`` [s].

        Parameters
        ----------
        g : ndarray, shape (N,)
            [m] goal error now.
        best_g, progress_at : ndarray, shape (N,)
            [m], [s] the values of the last tick (not modified).
        following : ndarray of bool, shape (N,)
            Carts in the path phase whose reference is still running.
        e_pos : ndarray, shape (N,)
            [m] position tracking error |(e_x, e_y)|.
        """
        improved = g < best_g - self.progress_eps
        best = np.where(improved, g, best_g)
        prog = improved | (following & (e_pos < self.max_tracking_error))
        at = np.where(prog, now, progress_at)
        return Progress(best, at, (now - at) > self.no_progress_timeout)
