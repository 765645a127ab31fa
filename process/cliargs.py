"""Argument types shared by the command lines (``refcart tracker``, ``send``, ``sim``, ``up``, ``ros2``).

Each is an ``argparse`` ``type=``: it returns the parsed value or raises
``argparse.ArgumentTypeError`` with a message naming what was expected, so a bad flag is one clear
line and exit status 2, never a traceback.  :func:`add_process_logging` and :func:`setup_logging` are the
logging flags and set-up of the long-running processes (tracker, sim, ROS 2 adapter).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable

__all__ = ["finite", "positive", "nonneg", "floats", "int_range", "add_process_logging", "setup_logging",
           "LOG_LEVELS", "LOG_FORMAT"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


def finite(text: str) -> float:
    """A finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive(text: str) -> float:
    """A finite number > 0."""
    v = finite(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def nonneg(text: str) -> float:
    """A finite number >= 0."""
    v = finite(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v


def floats(n: int, what: str) -> Callable[[str], tuple[float, ...]]:
    """``n`` comma-separated finite numbers (``"x,y,theta"``); ``what`` names the flag in the message."""

    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(p) for p in text.split(","))
        except ValueError:
            vals = ()
        if len(vals) != n or not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(
                f"{what} must be {n} comma-separated finite numbers, got {text!r}")
        return vals

    return parse


def int_range(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An integer in ``lo..hi`` (no upper bound when ``hi`` is None)."""
    expected = "a positive integer" if lo == 1 and hi is None else (
        f"an integer >= {lo}" if hi is None else f"an integer in {lo}..{hi}")

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return v

    return parse


def add_process_logging(p: argparse.ArgumentParser, stats: bool = True) -> None:
    """``--log-level`` and (with ``stats``) ``--stats-log-period`` [s] of a long-running process."""
    if stats:
        p.add_argument("--stats-log-period", type=positive, default=10.0,
                       help="[s] stats line on stderr (10)")
    p.add_argument("--log-level", default="INFO", choices=list(LOG_LEVELS))


def setup_logging(args: argparse.Namespace, name: str) -> logging.Logger:
    """Log to stderr at ``args.log_level`` in the one format of the processes; the logger ``name``."""
    logging.basicConfig(level=args.log_level, format=LOG_FORMAT, stream=sys.stderr)
    return logging.getLogger(name)
