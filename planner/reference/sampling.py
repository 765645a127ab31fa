"""Sampling of a reference cart, shared by every kind of reference (planned trajectory, parking).

The planned kinds (:mod:`planner.reference.trajectory`, :mod:`planner.reference.cc`) clip the times with
:func:`clipped_times`, stand at their start when they have no path (:func:`rest_sample`) and at their goal
from their duration on (:func:`ended_at_goal`).

A reference has ``.sample(t) -> RefSample`` (:class:`control.kinematics.RefSample`) and its JSON carries
a ``samples`` block: the state at :func:`sample_times` written by :func:`samples_dict`.  The dispatch
from JSON to the right kind is :func:`planner.reference.codec.from_json`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from control.kinematics import RefSample, wrap_angle
from planner.errors import InvalidInput

__all__ = [
    "DEFAULT_DT",
    "MAX_SAMPLES",
    "RefSample",
    "as_sample",
    "clipped_times",
    "ended_at_goal",
    "rest_sample",
    "sample_times",
    "samples_dict",
]

#: Default sample period of ``to_json`` [s].
DEFAULT_DT = 0.01
#: Most samples ``to_json`` writes.
MAX_SAMPLES = 1_000_000
#: The last sample time is snapped to the duration when it falls this close to it [s].
END_SNAP = 1e-12


def as_sample(t_in: Any, arrays: list[np.ndarray]) -> RefSample:
    """A :class:`RefSample` of floats for a scalar ``t_in``, of the arrays (shaped like ``t_in``) otherwise.

    Parameters
    ----------
    t_in : float or array_like
        The times the caller was asked for [s].
    arrays : list of 7 ndarray
        ``x, y, theta, v, omega, a, alpha`` evaluated at ``np.atleast_1d(t_in)``.
    """
    if np.ndim(t_in) == 0:
        return RefSample(*(float(a.reshape(-1)[0]) for a in arrays))
    return RefSample(*arrays)


def clipped_times(t: Any, duration: float) -> np.ndarray:
    """The times ``t`` [s] clipped to [0, ``duration``], shape (N,); :class:`InvalidInput` if one is not
    finite."""
    tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, duration)
    if not np.all(np.isfinite(tt)):
        raise InvalidInput("sample times must be finite", field="t")
    return tt


def rest_sample(t_in: Any, tt: np.ndarray, pose: Any) -> RefSample:
    """The reference standing at ``pose`` (x [m], y [m], theta [rad]) at the times ``tt`` (shape (N,))."""
    z = np.zeros_like(tt)
    return as_sample(t_in, [z + pose[0], z + pose[1], z + wrap_angle(pose[2]), z, z, z, z])


def ended_at_goal(
    t_in: Any,
    tt: np.ndarray,
    duration: float,
    goal: Any,
    state: tuple[np.ndarray, ...],
) -> RefSample:
    """A planned reference's sample, at rest on ``goal`` from ``duration`` [s] on.

    Parameters
    ----------
    t_in : float or array_like
        The times the caller was asked for [s].
    tt : ndarray, shape (N,)
        Those times clipped to [0, duration] [s].
    duration : float
        The reference's duration [s].
    goal : sequence of 3 float
        Final pose (x [m], y [m], theta [rad]).
    state : tuple of 7 ndarray, shape (N,) each
        ``x, y, theta`` (theta wrapped), ``v, omega, a, alpha`` along the path at ``tt``.
    """
    x, y, th, v, omega, a, alpha = state
    end = tt >= duration
    if np.any(end):
        x = np.where(end, goal[0], x)
        y = np.where(end, goal[1], y)
        th = np.where(end, goal[2], th)
        v, a, omega, alpha = (np.where(end, 0.0, z) for z in (v, a, omega, alpha))
    return as_sample(t_in, [x, y, np.asarray(th), v, omega, a, alpha])


def sample_times(duration: float, dt: float) -> np.ndarray:
    """0, dt, 2 dt, ... and the duration itself [s], shape (n,).

    Raises
    ------
    InvalidInput
        ``dt`` not finite and > 0, or more than :data:`MAX_SAMPLES` samples.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise InvalidInput(f"dt must be finite and > 0, got {dt!r}", field="dt")
    if duration / dt > MAX_SAMPLES:
        raise InvalidInput(
            f"dt {dt:g} s is too small for a {duration:g} s reference (> {MAX_SAMPLES} samples)", field="dt"
        )
    n = int(math.floor(duration / dt + 1e-9))
    t = np.arange(n + 1) * dt
    if duration - t[-1] > END_SNAP:
        t = np.append(t, duration)
    else:
        t[-1] = duration
    return t


def samples_dict(ref: Any, t: np.ndarray) -> dict[str, list[float]]:
    """The JSON ``samples`` block of ``ref`` at the times ``t`` [s]: ``t`` and a list per RefSample field."""
    s = ref.sample(t)
    return {"t": t.tolist(), **{k: np.asarray(getattr(s, k)).tolist() for k in RefSample._fields}}
