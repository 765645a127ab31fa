"""Reference carts of the offline simulator: constant velocities, the parking oscillation, a target point.

A reference is duck-typed (:class:`Reference`): ``.duration`` [s] and ``.sample(t)`` returning a
:class:`control.kinematics.RefSample`; the planner's references qualify too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from control.kinematics import RefSample, integrate_exact, wrap_angle

__all__ = ["ConstantReference", "ParkReference", "PointTarget", "Reference"]


class Reference(Protocol):
    """What the simulator needs of a reference cart."""

    duration: float

    def sample(self, t: Any) -> Any: ...


@dataclass(frozen=True)
class ConstantReference:
    """Reference cart with constant velocities: a line (omega = 0) or a circle.

    Parameters
    ----------
    pose : (x, y, theta)
        Mid-axle pose at t = 0 [m, m, rad].
    v : float
        Translational velocity [m/s].
    omega : float
        Angular velocity [rad/s].
    """

    pose: tuple[float, float, float]
    v: float
    omega: float = 0.0
    duration: float = math.inf

    def sample(self, t: ArrayLike) -> RefSample:
        """Exact reference state at time(s) ``t`` [s] (float or array)."""
        t = np.asarray(t, dtype=float)
        x0, y0, th0 = self.pose
        zero = np.zeros_like(t)
        x, y, th = integrate_exact(x0 + zero, y0 + zero, th0 + zero, self.v, self.omega, t)
        return RefSample(
            x,
            y,
            th,
            self.v + zero,
            self.omega + zero,
            zero,
            zero,
        )


@dataclass(frozen=True)
class ParkReference:
    """Periodic reference of the parking manoeuvre (Fig. 6).

    The mid-axle point moves as ``goal + A sin(2 pi t / P) (cos theta_g, sin theta_g)`` with
    ``theta_r = theta_g``: ``v_r = A (2 pi / P) cos(2 pi t / P)``, ``omega_r = 0``.

    Parameters
    ----------
    goal : (x, y, theta)
        Pose to park at [m, m, rad].
    amplitude : float
        A [m], > 0.
    period : float
        P [s], > 0.
    """

    goal: tuple[float, float, float]
    amplitude: float
    period: float
    duration: float = math.inf

    def sample(self, t: ArrayLike) -> RefSample:
        """Reference state at time(s) ``t`` [s] (float or array)."""
        t = np.asarray(t, dtype=float)
        gx, gy, gth = self.goal
        w = 2.0 * math.pi / self.period
        s, c = np.sin(w * t), np.cos(w * t)
        zero = np.zeros_like(t)
        return RefSample(
            gx + self.amplitude * s * math.cos(gth),
            gy + self.amplitude * s * math.sin(gth),
            wrap_angle(gth + zero),
            self.amplitude * w * c,
            zero,
            -self.amplitude * w * w * s,
            zero,
        )


@dataclass(frozen=True)
class PointTarget:
    """Target point O of a point-stabilisation law (13), (14) [m]."""

    x: float
    y: float
