"""The standing reference: the reference cart stops where the cart is and stands there.

A goal is re-timed to it in place when its cart must wait where it stands (the service does this when a
held cart's reservation meets the goal's): from the cart's pose and speed, a jerk-limited stop along its
current curvature, then a hold there until the goal is rescheduled.
"""

from __future__ import annotations

import math

import numpy as np

from control.kinematics import wrap_angle
from planner.geometry import Segment, end_poses
from planner.limits import Limits
from planner.reference.held import hold_profile
from planner.reference.trajectory import ReferenceTrajectory
from planner.timing.segment import JerkProfile

#: [m/s] below this speed a standing reference holds at once (no stop run)
STAND_V_EPS = 1e-3
#: [1/m] largest curvature of a standing reference's stop run
STAND_KAPPA_MAX = 10.0


def stop_profile(v0: float, a_max: float, j_max: float) -> JerkProfile:
    """Arc length s(tau) of a jerk-limited stop from speed ``v0`` > 0 [m/s] at zero acceleration: jerk
    -j, (deceleration -a), +j; a triangular profile when ``v0`` < a^2 / j (exact, ends at rest)."""
    a = min(a_max, math.sqrt(v0 * j_max))
    t1 = a / j_max
    t2 = max(v0 - a * a / j_max, 0.0) / a
    phases = [(t1, -j_max)] + ([(t2, 0.0)] if t2 > 0.0 else []) + [(t1, j_max)]
    t, p, v, acc = [0.0], [0.0], [float(v0)], [0.0]
    for d, j in phases:
        p.append(p[-1] + d * (v[-1] + d * (0.5 * acc[-1] + d * j / 6.0)))
        v.append(v[-1] + d * (acc[-1] + 0.5 * d * j))
        acc.append(acc[-1] + d * j)
        t.append(t[-1] + d)
    n = len(phases)
    return JerkProfile(t=np.array(t), j=np.array([j for _, j in phases]), p=np.array(p[:n]),
                       v=np.array(v[:n]), a=np.array(acc[:n]))


def stand_decel(v0: float, omega0: float, limits: Limits) -> float:
    """[m/s^2] the deceleration of a standing reference's stop run: a_max, less on an arc whose angular
    acceleration bound alpha_max / |kappa| is lower."""
    if abs(v0) <= STAND_V_EPS:
        return float(limits.a_max)
    kappa = min(abs(omega0 / v0), STAND_KAPPA_MAX)
    return float(limits.a_max if kappa == 0.0 else min(limits.a_max, limits.alpha_max / kappa))


def standing_reference(pose, v0: float, omega0: float, hold: float, limits: Limits | None = None):
    """A reference that stops the cart where it stands and holds it there for ``hold`` [s].

    Parameters
    ----------
    pose : (x [m], y [m], theta [rad])
        The cart's pose (the reference's start).
    v0, omega0 : float
        [m/s], [rad/s] the cart's speed and turn rate: the stop run keeps their curvature omega0 / v0
        (bounded by :data:`STAND_KAPPA_MAX`) and direction, decelerating within ``limits``.
    hold : float
        [s] the hold at the stop point (> 0).
    limits : Limits, optional
        Default the planner's.

    Returns
    -------
    ReferenceTrajectory
        A stop run (none below :data:`STAND_V_EPS`) then a zero-length hold segment; its ``goal`` is the
        stop pose.
    """
    lim = limits or Limits()
    if not (hold > 0.0 and all(math.isfinite(float(q)) for q in (*pose, v0, omega0))):
        raise ValueError("a standing reference needs a finite pose and speed and a positive hold")
    speed = abs(float(v0))
    direction = -1 if v0 < 0.0 else 1
    segments: list[Segment] = []
    profiles: list[JerkProfile] = []
    if speed > STAND_V_EPS:
        kappa = float(np.clip(omega0 / v0, -STAND_KAPPA_MAX, STAND_KAPPA_MAX))
        prof = stop_profile(speed, stand_decel(v0, omega0, lim), lim.j_max)
        length = float(prof.evaluate(np.array([prof.duration]))[0][0])
        if length > 0.0:
            segments.append(Segment(kappa, direction, length))
            profiles.append(prof)
    segments.append(Segment(0.0, direction, 0.0))
    profiles.append(hold_profile(hold))
    start = (float(pose[0]), float(pose[1]), float(pose[2]))
    end = end_poses(start, segments)[-1]
    goal = (float(end[0]), float(end[1]), float(wrap_angle(float(end[2]))))
    return ReferenceTrajectory(start, goal, segments, profiles, lim, 1.0 / STAND_KAPPA_MAX)
