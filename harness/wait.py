"""Polling with a deadline: the one way the tests wait for something (never a fixed sleep)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

DEFAULT_INTERVAL = 0.05  # [s] between two evaluations of the predicate


class WaitTimeout(AssertionError):
    """``wait_until`` ran out of time (an ``AssertionError``, so a test fails rather than errors)."""


def wait_until(predicate: Callable[[], T], timeout: float, interval: float = DEFAULT_INTERVAL,
               message: str | Callable[[], str] = "condition") -> T:
    """Evaluate ``predicate`` until it returns a truthy value, and return that value.

    Parameters
    ----------
    predicate : callable
        No argument; a truthy result ends the wait.  Exceptions propagate (a predicate may raise to
        fail early, e.g. when the process it waits for has exited).
    timeout : float
        [s] deadline, measured on the monotonic clock from the call.  The predicate is evaluated once
        more at or after the deadline before giving up.
    interval : float
        [s] pause between two evaluations (shortened so as not to overshoot the deadline).
    message : str or callable
        What is waited for, in the failure message; a callable is evaluated only on time-out, so it
        can show the latest state (``lambda: f"... seen {states()}"``).

    Returns
    -------
    Any
        The first truthy value of ``predicate()``.

    Raises
    ------
    WaitTimeout
        After ``timeout`` without a truthy value.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            text = message() if callable(message) else message
            raise WaitTimeout(f"timed out after {timeout:g} s waiting for {text}")
        time.sleep(min(interval, remaining))

