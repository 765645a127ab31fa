"""How old a stamped message may be when a receiver acts on it: the one rule for command stamps.

A command's stamp ``t`` [s UNIX] is the tracker's wall clock when it computed the command
(:class:`wire.payloads.Cmd`).  A receiver times a command out from that stamp, not from its delivery: a
sender frozen between computing and sending (a tracker resumed from SIGSTOP, a router that held the
sample) must not make a cart move longer than ``max_age`` after the command was made.  It needs the
clocks of sender and receiver to agree (one host, or hosts synchronised by NTP/chrony well within
:data:`MAX_CLOCK_SKEW`, as docs/deploy.md and docs/traffic.md require), so a stamp that far ahead of the
receiver's clock is refused too: a clock that wrong would defeat the age test.

:func:`classify` (one stamp) and :func:`classify_many` (an array of stamps, a command batch) return
:class:`Freshness`; a receiver drops and counts what is not ``FRESH``.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

__all__ = ["DEFAULT_CMD_TIMEOUT", "MAX_CLOCK_SKEW", "Freshness", "classify", "classify_many"]

#: [s] a cart (simulated or ROS) stops, one zero command, when its newest command is older than this
DEFAULT_CMD_TIMEOUT = 0.5
#: [s] a stamp at most this far ahead of the receiver's clock is accepted (the clocks' agreement the
#: fleet already needs, docs/deploy.md "Fencing": within ``settle``, 0.1 s)
MAX_CLOCK_SKEW = 0.1


class Freshness(IntEnum):
    """What a receiver makes of a stamp."""

    FRESH = 0  # act on it
    STALE = 1  # older than the allowed age: drop
    FUTURE = 2  # further ahead of the receiver's clock than MAX_CLOCK_SKEW: drop


def classify(t: float, now: float, max_age: float, skew: float = MAX_CLOCK_SKEW) -> Freshness:
    """Freshness of a stamp ``t`` [s UNIX] at the receiver's ``now`` [s UNIX].

    Parameters
    ----------
    t, now : float
        [s UNIX] the stamp, and the receiver's wall clock.
    max_age : float
        [s] a stamp older than this is STALE (a command: the receiver's command timeout).
    skew : float
        [s] a stamp more than this ahead of ``now`` is FUTURE.

    Returns
    -------
    Freshness
        A non-finite stamp is STALE.
    """
    age = now - t
    if not math.isfinite(age) or age > max_age:
        return Freshness.STALE
    if -age > skew:
        return Freshness.FUTURE
    return Freshness.FRESH


def classify_many(t: np.ndarray, now: float, max_age: float, skew: float = MAX_CLOCK_SKEW) -> np.ndarray:
    """:func:`classify` of every stamp of ``t`` (shape (N,), [s UNIX]).

    Returns
    -------
    ndarray, shape (N,), int8
        :class:`Freshness` values.
    """
    age = now - np.asarray(t, dtype=float)
    out = np.full(age.shape, int(Freshness.FRESH), dtype=np.int8)
    out[age < -skew] = int(Freshness.FUTURE)
    out[~(age <= max_age)] = int(Freshness.STALE)  # NaN ages too
    return out
