"""Sampling of a reference cart, shared by every kind of reference (planned trajectory, parking).

A reference has ``.sample(t) -> RefSample`` (:class:`control.kinematics.RefSample`) and its JSON carries
a ``samples`` block: the state at :func:`sample_times` written by :func:`samples_dict`.  The dispatch
from JSON to the right kind is :func:`planner.reference.codec.from_json`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from control.kinematics import RefSample
from planner.errors import InvalidInput

__all__ = ["DEFAULT_DT", "MAX_SAMPLES", "RefSample", "as_sample", "sample_times", "samples_dict"]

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
