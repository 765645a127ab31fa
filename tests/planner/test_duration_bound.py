"""The limits' floors and the duration cap of a reference, checked before it is timed (pure, in process).

- a limit below its floor (planner.limits.FLOORS) is an InvalidInput naming it, never a ZeroDivisionError
  deep in the timing (the hostile 1e-300, 5e-324 among them); at the floor it plans;
- :func:`planner.timing.bound.duration_lower_bound` never exceeds the duration of the timed reference
  (random queries, both timings);
- ``plan(max_duration=...)`` refuses a reference too long with ReferenceTooLong and the numbers: from the
  estimate before timing ("at least", nothing allocated), or from the exact duration before it is verified
  or sampled; under the cap it returns the very reference planned without one.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from planner.api import plan
from planner.errors import ErrorCode, InvalidInput, ReferenceTooLong
from planner.limits import FLOORS, Limits
from planner.timing.bound import duration_lower_bound

pytestmark = pytest.mark.unit

START = (0.0, 0.0, 0.0)  # [m, m, rad]


@pytest.mark.parametrize(("name", "value"), [("v_max", 1e-300), ("v_max", 5e-324), ("omega_max", 1e-9),
                                             *((n, f / 2) for n, f in FLOORS.items())])
def test_a_limit_below_its_floor_is_invalid_input_naming_it(name, value):
    with pytest.raises(InvalidInput) as e:
        plan(START, (2.0, 1.0, 0.5), limits={name: value})
    assert e.value.field == name and f"{FLOORS[name]:g}" in str(e.value)
    assert plan(START, (2.0, 1.0, 0.5), limits={name: FLOORS[name]}).duration > 0  # positive control


def _segments(ref):
    return list(getattr(ref, "rs_segments", None) or ref.segments)


@pytest.mark.parametrize("timing", ["cc", "rs_exact"])
def test_the_lower_bound_never_exceeds_the_timed_duration(timing):
    rng = np.random.default_rng(7)
    ratios = []
    for _ in range(40):
        goal = tuple(rng.uniform([-6, -6, -math.pi], [6, 6, math.pi]))
        lim = Limits(v_max=rng.uniform(0.05, 1.0), a_max=rng.uniform(0.05, 1.5), j_max=rng.uniform(0.05, 5.0),
                     omega_max=rng.uniform(0.05, 2.0), alpha_max=rng.uniform(0.05, 6.0))
        ref = plan(START, goal, limits=lim, timing=timing, seed=1)
        bound = duration_lower_bound(_segments(ref), lim)
        assert 0.0 < bound <= ref.duration, (goal, lim, bound, ref.duration)
        ratios.append(bound / ref.duration)
    assert min(ratios) > 0.1, min(ratios)  # and it is an estimate worth having


def test_a_reference_over_the_cap_is_refused_from_the_estimate_before_it_is_timed():
    lim = dict(FLOORS)  # 200 m at 1 cm/s: over 20,000 s, verified every 10 ms that would be 2e6 samples
    tracemalloc.start()
    try:
        with pytest.raises(ReferenceTooLong) as e:
            plan(START, (200.0, 0.0, 0.0), limits=lim, max_duration=3600.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert e.value.code is ErrorCode.REFERENCE_TOO_LONG and e.value.field == "limits"
    msg = str(e.value)
    assert "at least 16000.0 s" in msg and "200.00 m" in msg and "cap of 3600 s" in msg, msg
    assert peak < 5 * 1024 * 1024, peak  # [bytes] nothing timed or sampled


def test_a_reference_over_the_cap_by_its_exact_duration_is_refused_and_under_it_is_unchanged():
    for timing in ("cc", "rs_exact"):
        ref = plan(START, (20.0, 0.0, 0.0), timing=timing)  # the default limits: the estimate is lower
        bound = duration_lower_bound(_segments(ref), ref.limits)
        cap = 0.5 * (bound + ref.duration)  # above the estimate, below the duration
        with pytest.raises(ReferenceTooLong) as e:
            plan(START, (20.0, 0.0, 0.0), timing=timing, max_duration=cap)
        assert "at least" not in str(e.value) and f"{ref.duration:.1f} s" in str(e.value), str(e.value)
        same = plan(START, (20.0, 0.0, 0.0), timing=timing, max_duration=ref.duration + 1.0)
        assert same.duration == ref.duration  # positive control: under the cap, the same reference


def test_max_duration_must_be_a_positive_finite_number():
    for bad in (0.0, -1.0, math.inf, math.nan, True):
        with pytest.raises(InvalidInput) as e:
            plan(START, (2.0, 0.0, 0.0), max_duration=bad)
        assert e.value.field == "max_duration"
