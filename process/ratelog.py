"""A warning log that a flood cannot turn into a flood of log lines."""

from __future__ import annotations

import logging
import threading
import time

#: Default period of :class:`RateLimitedLog`: at most one line per reason and period [s].
LOG_PERIOD = 10.0


class RateLimitedLog:
    """At most one ``warning`` per reason every ``period`` s; the next line says how many were skipped.

    Parameters
    ----------
    logger : logging.Logger
    period : float
        [s] between two lines of one reason.
    max_reasons : int
        [-] reasons remembered (a hostile reason string cannot grow the table; past it, one shared slot).
    """

    def __init__(self, logger: logging.Logger, period: float = LOG_PERIOD, max_reasons: int = 64) -> None:
        self.logger = logger
        self.period = period
        self.max_reasons = max_reasons
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._skipped: dict[str, int] = {}

    def warning(self, reason: str, msg: str, *args: object) -> bool:
        """Log ``msg % args`` under ``reason`` unless one was logged less than ``period`` s ago.

        Returns whether a line was written.
        """
        now = time.monotonic()
        with self._lock:
            if reason not in self._last and len(self._last) >= self.max_reasons:
                reason = "(other)"
            if now - self._last.get(reason, -float("inf")) < self.period:
                self._skipped[reason] = self._skipped.get(reason, 0) + 1
                return False
            self._last[reason] = now
            skipped = self._skipped.pop(reason, 0)
        if skipped:
            msg += " (%d more like it since the last line)"
            args = (*args, skipped)
        self.logger.warning(msg, *args)
        return True
