"""The tracker's fixed-rate loop (:class:`process.loop.FixedRateLoop`): absolute deadlines, counted
overruns, no catch-up burst."""

from __future__ import annotations

import numpy as np
import pytest

from process.loop import FixedRateLoop

pytestmark = pytest.mark.unit


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def test_loop_uses_absolute_deadlines_counts_overruns_and_never_bursts():
    clock = FakeClock()
    loop = FixedRateLoop(100.0, clock=clock, sleep=clock.sleep)
    starts, ks = [], []

    def step(k, deadline):
        starts.append(clock.t)
        ks.append(k)
        assert clock.t >= deadline - 1e-12
        clock.t += 0.001 if k != 3 else 0.0255  # tick 3 overruns by more than two periods

    loop.run(step, max_ticks=8)
    assert ks == [0, 1, 2, 3, 6, 7, 8, 9]
    assert loop.overruns == 2
    assert min(np.diff(starts)) >= 0.01 - 1e-9  # no back-to-back catch-up ticks
    assert starts[4] == pytest.approx(0.06)  # the next deadline on the original grid
    snap = loop.snapshot()
    assert snap.ticks == 8 and snap.tick_max == pytest.approx(0.0255)
