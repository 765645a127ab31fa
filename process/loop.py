"""A fixed-rate loop with absolute monotonic deadlines and honest tick statistics.

Deadlines are ``start + k * period`` on ``time.monotonic()``.  After a tick that ends past the next
deadline, the missed deadlines are counted as overruns and the loop waits for the next *future*
deadline: it never runs several ticks back to back to catch up.

Per tick two figures are recorded in a sliding window:

- tick time [s]: duration of the tick's work (``step`` call);
- jitter [s]: wake-up lateness, the time between the deadline and the start of the tick.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["FixedRateLoop", "TickStatsSnapshot", "DEFAULT_STATS_WINDOW"]

DEFAULT_STATS_WINDOW = 1000  # [ticks] sliding window of the percentiles


@dataclass(frozen=True)
class TickStatsSnapshot:
    """Statistics over the last ``window`` ticks (times in seconds)."""

    rate: float  # [Hz]
    ticks: int  # [-] since start
    overruns: int  # [-] missed deadlines since start
    window: int  # [-]
    tick_p50: float  # [s]
    tick_p99: float  # [s]
    tick_max: float  # [s]
    jitter_p50: float  # [s]
    jitter_p99: float  # [s]
    jitter_max: float  # [s]


class FixedRateLoop:
    """Run ``step(k, t_deadline)`` at ``rate`` Hz until :meth:`stop` is called.

    Parameters
    ----------
    rate : float
        Loop rate [Hz], > 0.
    window : int
        Number of ticks kept for the percentiles.
    clock, sleep : callables
        ``time.monotonic`` and ``time.sleep`` by default (injectable for tests of the schedule).
    """

    def __init__(self, rate: float, window: int = DEFAULT_STATS_WINDOW,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] | None = None):
        if not (rate > 0 and math.isfinite(rate)):
            raise ValueError(f"rate must be a positive finite number [Hz], got {rate!r}")
        self.rate = float(rate)
        self.period = 1.0 / self.rate  # [s]
        self._clock = clock
        self._stop = threading.Event()
        self._sleep = sleep or self._stop.wait
        self._tick = np.zeros(int(window))
        self._jit = np.zeros(int(window))
        self.ticks = 0
        self.overruns = 0

    def stop(self) -> None:
        """Ask the loop to return after the current tick (thread-safe, wakes a sleeping loop)."""
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def run(self, step: Callable[[int, float], None], max_ticks: int | None = None) -> None:
        """Run ticks until :meth:`stop` (or ``max_ticks`` ticks).

        ``step(k, deadline)`` receives the tick index ``k`` (deadline index, so skipped
        deadlines show as gaps) and its monotonic deadline [s].
        """
        start = self._clock()
        k = 0
        n = 0
        while not self._stop.is_set():
            deadline = start + k * self.period
            now = self._clock()
            if now < deadline:
                self._sleep(deadline - now)
                if self._stop.is_set():
                    break
                now = self._clock()
            t_begin = now
            step(k, deadline)
            t_end = self._clock()
            i = self.ticks % self._tick.size
            self._tick[i] = t_end - t_begin
            self._jit[i] = max(0.0, t_begin - deadline)
            self.ticks += 1
            n += 1
            if max_ticks is not None and n >= max_ticks:
                break
            # next future deadline; count the ones that passed (never burst)
            k_next = k + 1
            late = math.floor((t_end - start) / self.period) + 1
            if late > k_next:
                self.overruns += late - k_next
                k_next = late
            k = k_next

    def snapshot(self) -> TickStatsSnapshot:
        """Percentiles over the last window of ticks."""
        n = min(self.ticks, self._tick.size)
        if n == 0:
            return TickStatsSnapshot(self.rate, 0, self.overruns, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        tick = self._tick[:n]
        jit = self._jit[:n]
        tp = np.percentile(tick, [50, 99])
        jp = np.percentile(jit, [50, 99])
        return TickStatsSnapshot(self.rate, self.ticks, self.overruns, n, float(tp[0]), float(tp[1]),
                                 float(tick.max()), float(jp[0]), float(jp[1]), float(jit.max()))
