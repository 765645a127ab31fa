"""Re-timing what is left of a reference from the cart's state (pure, no I/O).

After a hold (:mod:`tracker.hold`) the cart stands (or creeps) near the point where the reference
clock paused, while the reference there may be at speed.  :func:`retime_remaining` returns a
:class:`RetimedReference`: the same path from the point nearest the cart (:func:`project`), with a
new clock sigma(tau) (the original reference time as a function of the new one) that starts at the
cart's speed and reaches the planned timing with a jerk-limited profile computed by Ruckig (1-DoF,
velocity interface: sigma from (t*, sigma_dot_0, 0) to sigma_dot = 1, sigma_ddot = 0), then follows
the plan's own timing (shifted).  With x_r(tau) = x(sigma(tau)):

    v_r' = sigma_dot v_r,  omega_r' = sigma_dot omega_r,
    a_r' = sigma_ddot v_r + sigma_dot^2 a_r,  alpha_r' = sigma_ddot omega_r + sigma_dot^2 alpha_r,

so the reference is continuous, starts at the cart's speed and adds no stop; |sigma_ddot| <=
a_max / v_peak keeps the added acceleration within a_max.  Works for every reference kind with
``sample(t)`` and ``duration`` (planned Reeds-Shepp or curvature-continuous trajectories); the command
itself stays rate-limited from the last one (:mod:`control.limiter`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from control.kinematics import RefSample

__all__ = ["PROJECTION_DT", "PROJECTION_WINDOW", "RetimedReference", "WARP_JERK_RATIO", "WHOLE_PAST",
           "project", "retime_remaining", "warp_profile"]

#: [s] the nearest path point is searched at reference times within this of the paused time
PROJECTION_WINDOW = (-1.0, 3.0)
#: [s] the window of a search over everything of the reference up to (and a little after) the paused time
WHOLE_PAST = (-math.inf, PROJECTION_WINDOW[1])
#: [s] spacing of the reference samples of that search
PROJECTION_DT = 0.005
#: [1/s] jerk bound of the clock ramp, as a multiple of its acceleration bound (reaches it in 1/3 s)
WARP_JERK_RATIO = 3.0
#: [s] spacing of the samples that find the peak speed of the remainder
PEAK_DT = 0.02


def warp_profile(rate0: float, sigma_ddot_max: float) -> Any:
    """Ruckig's jerk-limited ramp of the clock rate from ``rate0`` [-] to 1 (sigma_ddot 0 at both ends).

    Returns
    -------
    planner.timing.segment.JerkProfile
        sigma(tau) - sigma(0) [s] over the ramp (``p`` from 0).

    Raises
    ------
    planner.timing.segment.TimingError
        Ruckig failed or missed the final rate.
    """
    from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Trajectory

    from planner.timing.segment import FINAL_STATE_TOL, JerkProfile, TimingError, TimingStatus

    rate0 = float(min(max(rate0, 0.0), 1.0))
    inp = InputParameter(1)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [rate0], [0.0]
    inp.target_velocity, inp.target_acceleration = [1.0], [0.0]
    inp.max_velocity = [1.0]
    inp.max_acceleration = [float(sigma_ddot_max)]
    inp.max_jerk = [float(WARP_JERK_RATIO * sigma_ddot_max)]
    traj = Trajectory(1)
    try:
        result = Ruckig(1).calculate(inp, traj)
    except RuckigError as exc:
        raise TimingError(TimingStatus.RUCKIG_ERROR, f"Ruckig rejected the clock ramp: {exc}") from exc
    if result not in (Result.Working, Result.Finished):
        raise TimingError(TimingStatus.RUCKIG_ERROR, f"Ruckig failed on the clock ramp: {result}")
    prof = traj.profiles[0][0]
    dt = np.asarray(prof.t, dtype=float)
    out = JerkProfile(t=np.concatenate([[0.0], np.cumsum(dt)]), j=np.asarray(prof.j, dtype=float),
                      p=np.asarray(prof.p, dtype=float)[:-1], v=np.asarray(prof.v, dtype=float)[:-1],
                      a=np.asarray(prof.a, dtype=float)[:-1])
    _, r_end, a_end = (float(z[0]) for z in out.evaluate(np.array([out.duration])))
    tol = 1e3 * FINAL_STATE_TOL * max(1.0, out.duration)
    if abs(r_end - 1.0) > tol or abs(a_end) > tol:
        raise TimingError(TimingStatus.FINAL_STATE_MISSED, f"clock ramp ends at rate {r_end!r}, {a_end!r}")
    return out


class RetimedReference:
    """``base`` from its time ``t_start`` [s] on, with the clock ramp ``ramp`` (see the module).

    Parameters
    ----------
    base : reference
        Anything with ``sample(t) -> RefSample``, ``duration`` [s] (and optionally ``length``,
        ``arc_length``, ``limits``).
    t_start : float
        [s] base time of the new reference's t = 0 (the path point nearest the cart).
    ramp : planner.timing.segment.JerkProfile
        sigma(tau) - t_start over the ramp, its rate going to 1.
    """

    kind = "retimed"

    def __init__(self, base: Any, t_start: float, ramp: Any):
        self.base = base
        self.t_start = float(t_start)
        self.ramp = ramp
        self.limits = getattr(base, "limits", None)
        t_ramp, s_ramp = ramp.duration, float(ramp.evaluate(np.array([ramp.duration]))[0][0])
        left = float(base.duration) - self.t_start
        if s_ramp >= left:  # the base ends during the ramp: the first tau with sigma = its end
            tau = np.linspace(0.0, t_ramp, 2001)
            self.duration = float(tau[min(np.searchsorted(ramp.evaluate(tau)[0], left), tau.size - 1)])
        else:
            self.duration = t_ramp + (left - s_ramp)
        self._t_ramp, self._s_ramp = t_ramp, s_ramp
        arc = getattr(base, "arc_length", None)
        self._arc0 = float(arc(self.t_start)) if arc is not None else 0.0
        self.length = float(getattr(base, "length", 0.0)) - self._arc0

    def clock(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sigma [s], sigma_dot [-], sigma_ddot [1/s]) at new times ``t`` [s] (array)."""
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        s, sd, sdd = self.ramp.evaluate(tt)
        after = tt > self._t_ramp
        sigma = np.where(after, self._s_ramp + (tt - self._t_ramp), s) + self.t_start
        return (np.minimum(sigma, float(self.base.duration)), np.where(after, 1.0, sd),
                np.where(after, 0.0, sdd))

    def sample(self, t) -> RefSample:
        """Reference state at new time(s) ``t`` [s] (clipped to [0, duration])."""
        sigma, sd, sdd = self.clock(t)
        b = self.base.sample(sigma)
        v, w, a, al = (np.atleast_1d(np.asarray(z, dtype=float)) for z in (b.v, b.omega, b.a, b.alpha))
        out = [np.atleast_1d(np.asarray(z, dtype=float)) for z in (b.x, b.y, b.theta)]
        out += [sd * v, sd * w, sdd * v + sd * sd * a, sdd * w + sd * sd * al]
        if np.ndim(t) == 0:
            return RefSample(*(float(z[0]) for z in out))
        return RefSample(*out)

    def arc_length(self, t) -> np.ndarray | float:
        """Path length travelled by new time(s) ``t`` [s] [m]."""
        sigma, _, _ = self.clock(t)
        out = np.asarray(self.base.arc_length(sigma), dtype=float) - self._arc0
        return float(out.reshape(-1)[0]) if np.ndim(t) == 0 else out

    @property
    def goal(self) -> Any:
        return getattr(self.base, "goal", None)


def project(ref: Any, t_paused: float, x: float, y: float,
            window: tuple[float, float] = PROJECTION_WINDOW) -> float:
    """Reference time [s] of the point of ``ref`` nearest (x, y) [m], searched at reference times within
    ``window`` [s] of ``t_paused`` (clipped to the reference)."""
    lo = max(0.0, t_paused + window[0])
    hi = min(float(ref.duration), t_paused + window[1])
    if hi <= lo:
        return float(min(max(t_paused, 0.0), ref.duration))
    ts = np.linspace(lo, hi, max(2, int((hi - lo) / PROJECTION_DT) + 1))
    smp = ref.sample(ts)
    d2 = (np.asarray(smp.x) - x) ** 2 + (np.asarray(smp.y) - y) ** 2
    return float(ts[int(np.argmin(d2))])


def retime_remaining(ref: Any, t_paused: float, x: float, y: float, v0: float, a_max: float,
                     window: tuple[float, float] = PROJECTION_WINDOW) -> RetimedReference | None:
    """What is left of ``ref`` after the path point nearest the cart, re-timed from speed ``v0``.

    Parameters
    ----------
    ref : reference
        The goal's reference (``sample``, finite ``duration``); None is returned for others.
    t_paused : float
        [s] reference time at which the clock was paused.
    x, y : float
        [m] the cart's position M.
    v0 : float
        [m/s] the cart's signed speed (the last command's; 0 after a stop).
    a_max : float
        [m/s^2] bound on the acceleration the new clock adds (sigma_ddot v_peak <= a_max).
    window : (float, float), optional
        [s] reference times around ``t_paused`` searched for the nearest path point (:func:`project`);
        a goal continued from elsewhere, whose cart may stand anywhere behind its reference time, searches
        its whole past (:data:`WHOLE_PAST`).

    Returns
    -------
    RetimedReference or None
        Starts (t = 0) at the path point nearest the cart at the rate |v0| / |v_r| (clipped to
        [0, 1]) and ends at ``ref``'s end.
    """
    duration = float(getattr(ref, "duration", math.inf))
    if not (math.isfinite(duration) and math.isfinite(t_paused)):
        return None
    t_star = project(ref, t_paused, x, y, window)
    if t_star >= duration:
        return RetimedReference(ref, duration, warp_profile(1.0, 1.0))
    ts = np.arange(t_star, duration + PEAK_DT, PEAK_DT)
    v_peak = float(np.max(np.abs(np.asarray(ref.sample(np.minimum(ts, duration)).v, dtype=float))))
    v_here = float(np.abs(ref.sample(t_star).v))
    rate0 = 0.0 if v_here <= 1e-9 or v0 * float(ref.sample(t_star).v) <= 0.0 else abs(v0) / v_here
    return RetimedReference(ref, t_star, warp_profile(rate0, a_max / max(v_peak, 1e-3)))
