"""Latency under a load, judged against the same machine's latency without that load.

A requirement such as "/healthz p99 under 50 ms while ten plans run" is stated for a quiet machine. On a
loaded one every request is slower, load or no load, and an absolute bound then fails for a reason the test
does not test. So a latency test measures a *baseline* with the same probe, on the same process, right
before it applies its load, and asserts

    p99 under load <= max(spec, SLOWDOWN * p99 of the baseline)

On a quiet machine the bound is the spec itself; on a loaded one it grows with what the machine gives
anyone. What the tests guard against still fails it by far: an event loop held by a plan or a map build
answers in the load's own time (hundreds of ms to seconds), not in a few times the baseline.

- :class:`Prober`: GET a path every ``period`` s in a thread, latencies [s] (inf for a failure);
- :func:`baseline`: the latencies of a :class:`Prober` run for a while with no load;
- :func:`p99`, :func:`bound`: the figures the assertions compare.
"""

from __future__ import annotations

import math
import threading
import time

import httpx
import numpy as np

__all__ = ["SLOWDOWN", "Prober", "baseline", "bound", "p99"]

SLOWDOWN = 3.0  # [-] how much slower than the machine's own baseline p99 a loaded p99 may be
BASELINE_SECONDS = 2.0  # [s] length of a baseline measurement
PROBE_PERIOD = 0.01  # [s] between two requests of a probe


class Prober(threading.Thread):
    """GET ``path`` on ``base`` every ``period`` s until :meth:`stop`, recording each latency [s].

    A failed request (an HTTP error or a status other than 200) records ``inf`` and its reason in
    :attr:`errors`, so that a p99 over a probe that saw failures is never flattering.
    """

    def __init__(self, base: str, path: str = "/healthz", headers: dict[str, str] | None = None,
                 period: float = PROBE_PERIOD) -> None:
        super().__init__(daemon=True)
        self.base, self.path, self.headers, self.period = base, path, dict(headers or {}), period
        self.latencies: list[float] = []  # [s]
        self.errors: list[str] = []
        self._halt = threading.Event()

    def run(self) -> None:
        with httpx.Client(base_url=self.base, headers=self.headers, timeout=5.0) as c:
            for _ in range(20):  # warm the connection path: the first requests set it up
                c.get(self.path)
            while not self._halt.is_set():
                t0 = time.perf_counter()
                try:
                    code = c.get(self.path).status_code
                    ok = code == 200
                    if not ok:
                        self.errors.append(f"status {code}")
                except httpx.HTTPError as exc:
                    ok = False
                    self.errors.append(repr(exc))
                self.latencies.append(time.perf_counter() - t0 if ok else math.inf)
                self._halt.wait(self.period)

    def stop(self) -> np.ndarray:
        """Stop the probe and return its latencies, shape (n,) [s]."""
        self._halt.set()
        self.join(10)
        return np.array(self.latencies, dtype=float)


def baseline(base: str, path: str = "/healthz", headers: dict[str, str] | None = None,
             seconds: float = BASELINE_SECONDS) -> np.ndarray:
    """Latencies [s], shape (n,), of a :class:`Prober` run for ``seconds`` before any load."""
    prober = Prober(base, path, headers)
    prober.start()
    halt = threading.Event()
    halt.wait(seconds)  # a measurement's length, not a wait for a condition
    lat = prober.stop()
    if prober.errors:
        raise AssertionError(f"the baseline probe failed: {prober.errors[:3]}")
    return lat


def p99(latencies: np.ndarray) -> float:
    """The 99th percentile [s] of ``latencies``, shape (n,), n >= 1."""
    return float(np.percentile(np.asarray(latencies, dtype=float), 99))


def bound(spec: float, base: np.ndarray | float) -> float:
    """The p99 bound [s] under load: ``spec`` [s], or :data:`SLOWDOWN` times the baseline's p99 if more.

    ``base`` is either the baseline's latencies, shape (n,) [s], or its p99 [s] already taken.
    """
    b = float(base) if np.ndim(base) == 0 else p99(np.asarray(base))
    return max(float(spec), SLOWDOWN * b)
