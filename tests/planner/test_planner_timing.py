"""Ruckig timing of single segments, checked."""

import numpy as np
import pytest

from planner.geometry import Segment
from planner.limits import Limits
from planner.timing.segment import JerkProfile, segment_limits, time_segment

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("length", [1e-6, 1e-3, 0.05, 0.7, 3.0, 40.0])
@pytest.mark.parametrize("kappa", [0.0, 2.0, -0.5])
def test_rest_to_rest_profile(length, kappa):
    lim = Limits(v_max=0.8, a_max=0.6, j_max=1.5, omega_max=0.7, alpha_max=0.9)
    seg = Segment(kappa, -1, length)
    prof = time_segment(seg, lim)
    v_lim, a_lim, j_lim = segment_limits(seg, lim)
    tau = np.linspace(0, prof.duration, 2001)
    s, v, a = prof.evaluate(tau)
    assert s[0] == 0 and abs(s[-1] - length) < 1e-8
    assert abs(v[0]) < 1e-12 and abs(v[-1]) < 1e-8 and abs(a[-1]) < 1e-8
    assert np.all(np.diff(s) >= -1e-12)  # never goes back
    assert np.abs(v).max() <= v_lim + 1e-9 and np.abs(a).max() <= a_lim + 1e-9
    assert np.abs(prof.j).max() <= j_lim + 1e-9
    if kappa:
        assert np.abs(kappa * v).max() <= lim.omega_max + 1e-9
        assert np.abs(kappa * a).max() <= lim.alpha_max + 1e-9


def test_curvature_limits_enter():
    lim = Limits(v_max=1.0, a_max=1.0, j_max=2.0, omega_max=0.5, alpha_max=0.25)
    assert segment_limits(Segment(0.0, 1, 1.0), lim) == (1.0, 1.0, 2.0)
    assert segment_limits(Segment(2.0, 1, 1.0), lim) == (0.25, 0.125, 2.0)


def test_long_segment_reaches_cruise_speed():
    lim = Limits()
    prof = time_segment(Segment(0.0, 1, 20.0), lim)
    _, v, _ = prof.evaluate(np.linspace(0, prof.duration, 1001))
    assert v.max() == pytest.approx(lim.v_max, abs=1e-9)
    # time-optimal: at least the cruise time, not much more than cruise + ramps
    assert (
        20.0 / lim.v_max
        < prof.duration
        < 20.0 / lim.v_max + 2 * (lim.v_max / lim.a_max + lim.a_max / lim.j_max)
    )


def test_profile_roundtrip():
    prof = time_segment(Segment(0.0, 1, 1.234), Limits())
    again = JerkProfile.from_dict(prof.to_dict())
    tau = np.linspace(-1, prof.duration + 1, 333)
    for x, y in zip(prof.evaluate(tau), again.evaluate(tau), strict=True):
        assert np.array_equal(x, y)
    with pytest.raises(ValueError):
        JerkProfile.from_dict({**prof.to_dict(), "j": [1.0]})


def test_ruckig_rejections_become_timing_errors():
    from planner.timing.segment import TimingError, TimingStatus

    for bad in (float("nan"), 1e20):
        with pytest.raises(TimingError) as err:
            time_segment(Segment(0.0, 1, bad), Limits())
        assert err.value.status == TimingStatus.RUCKIG_ERROR
        assert "\n" not in str(err.value)
