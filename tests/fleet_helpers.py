"""DEPRECATED compatibility shim: the harness is now ``tests/support`` (``import support``).

Kept only until tests/tracker/ switch; then delete this file.  Mapping:
``ProcGroup(group, hub)`` -> ``support.Procs(group, hub)`` (same ``refcart``/``run``/``close``);
``wait_until(pred, timeout, interval, what=...)`` -> ``support.wait_until(pred, timeout, interval,
message=...)``; ``ROOT``, ``ARTIFACTS``, ``free_port``, ``free_endpoint``, ``ZenohHub``, ``Recorder``,
``Sample``, ``Proc`` -> the same names in ``support``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from support import ARTIFACTS, ROOT, Proc, Recorder, Sample, ZenohHub, free_endpoint, free_port
from support import Procs as ProcGroup
from support import wait_until as _wait_until

T = TypeVar("T")


def wait_until(pred: Callable[[], T], timeout: float, interval: float = 0.02, what: str = "condition") -> T:
    """``support.wait_until`` under its old keyword ``what``."""
    return _wait_until(pred, timeout, interval, what)


__all__ = ["ARTIFACTS", "ROOT", "Proc", "ProcGroup", "Recorder", "Sample", "ZenohHub", "free_endpoint",
           "free_port", "wait_until"]
