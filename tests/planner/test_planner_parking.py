"""The Fig. 6 parking reference: periodic, from rest, bounded, shrinking smoothly."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import InvalidInput
from planner.limits import Limits
from planner.reference.codec import from_json as reference_from_json
from planner.reference.parking import ParkingReference

pytestmark = pytest.mark.unit


def _check_bounds(ref, t, limits):
    s = ref.sample(t)
    assert np.abs(s.v).max() <= limits.v_max + 1e-9
    assert np.abs(s.a).max() <= limits.a_max + 1e-9
    dt = np.diff(t)
    assert np.all(np.abs(np.diff(s.v)) <= limits.a_max * dt + 1e-9)  # v_r continuous
    # a_r continuous too (v_r differentiable): increments shrink with dt
    assert np.abs(np.diff(s.a)).max() < 0.01
    return s


def test_starts_at_rest_at_the_goal_and_oscillates_along_the_heading():
    goal = (1.0, -2.0, 0.7)
    ref = ParkingReference(goal, amplitude=0.3, period=8.0)
    assert ref.duration == math.inf and ref.kind == "park"
    s0 = ref.sample(0.0)
    assert (s0.x, s0.y, s0.theta, s0.v, s0.a) == (1.0, -2.0, 0.7, 0.0, 0.0)
    t = np.arange(0.0, 120.0, 0.005)
    s = _check_bounds(ref, t, ref.limits)
    assert np.all(s.theta == 0.7) and np.all(s.omega == 0.0) and np.all(s.alpha == 0.0)
    # displacement stays on the goal's heading line, reaches the amplitude after the ramp
    along = (s.x - 1.0) * math.cos(0.7) + (s.y + 2.0) * math.sin(0.7)
    across = -(s.x - 1.0) * math.sin(0.7) + (s.y + 2.0) * math.cos(0.7)
    assert np.abs(across).max() < 1e-12
    assert np.abs(along).max() == pytest.approx(0.3, rel=1e-3)
    # periodic after the ramp-in
    late = t > 60
    again = ref.sample(t[late] + 8.0)
    assert np.allclose(again.x, s.x[late], atol=1e-9)


def test_shrinks_smoothly_and_keeps_bounds():
    limits = Limits(v_max=0.4, a_max=0.3)
    ref = ParkingReference((0, 0, 0), amplitude=0.25, period=7.0, shrink=True, limits=limits)
    t = np.arange(0.0, 200.0, 0.01)
    amps = []
    for tk in t[::5]:  # the tracker's ticks
        amps.append(ref.update(float(tk), pose_error=0.3 * math.exp(-tk / 30.0)))
    assert amps[-1] < 0.05 and amps[-1] >= ref.min_amplitude
    assert all(b <= a for a, b in zip(amps, amps[1:], strict=False))
    _check_bounds(ref, t, limits)
    # no shrinking without shrink=True
    fixed = ParkingReference((0, 0, 0), amplitude=0.25, period=7.0, limits=limits)
    fixed.update(50.0, 0.0)
    assert fixed.amplitude_at(150.0) == pytest.approx(0.25)


def test_json_roundtrip_is_exact_including_past_shrinks():
    ref = ParkingReference((2, 3, -1.0), amplitude=0.2, period=6.0, shrink=True)
    for tk in np.arange(0, 80, 0.5):
        ref.update(float(tk), 0.05)
    doc = json.loads(json.dumps(ref.to_json(dt=0.1)))
    assert doc["kind"] == "park" and len(doc["samples"]["t"]) > 10
    again = reference_from_json(doc)
    t = np.linspace(0, 200, 3001)
    for a, b in zip(ref.sample(t), again.sample(t), strict=True):
        assert np.array_equal(a, b)


def test_limits_are_enforced():
    with pytest.raises(InvalidInput, match="too fast"):
        ParkingReference((0, 0, 0), amplitude=1.0, period=1.0)
    with pytest.raises(InvalidInput):
        ParkingReference((0, 0, 0), amplitude=-1.0, period=5.0)
    auto = ParkingReference.within_limits((0, 0, 0), Limits(), amplitude=0.3)
    s = auto.sample(np.arange(0, 100, 0.01))
    assert np.abs(s.v).max() <= Limits().v_max and np.abs(s.a).max() <= Limits().a_max


@settings(max_examples=40, deadline=None)
@given(
    amplitude=st.floats(0.02, 1.0),
    slow=st.floats(1.0, 3.0),
    errors=st.lists(st.floats(0.0, 2.0), min_size=1, max_size=40),
    tick=st.floats(0.05, 3.0),
    v_max=st.floats(0.1, 2.0),
    a_max=st.floats(0.1, 2.0),
)
def test_bounds_hold_for_any_error_sequence(amplitude, slow, errors, tick, v_max, a_max):
    limits = Limits(v_max=v_max, a_max=a_max)
    fast = ParkingReference.within_limits((0, 0, 0), limits, amplitude=amplitude)
    ref = ParkingReference((0, 0, 0), amplitude, fast.period * slow, shrink=True, limits=limits)
    ramp_end = ref.transition_time(0.0, amplitude)
    for k, e in enumerate(errors):
        ref.update(ramp_end + k * tick, e)
    t = np.linspace(0.0, ramp_end + len(errors) * tick + 4 * ref.period, 6000)
    s = ref.sample(t)
    assert np.abs(s.v).max() <= v_max * (1 + 1e-9)
    assert np.abs(s.a).max() <= a_max * (1 + 1e-9)
    amp = np.array([ref.amplitude_at(x) for x in t[::50] if x >= ramp_end])
    assert amp.size and amp.min() >= ref.min_amplitude - 1e-12 and amp.max() <= amplitude + 1e-12
    assert np.all(np.diff(amp) <= 1e-12)  # only ever lowered


def _peaks(ref, t):
    """(max |v_r| [m/s], max |a_r| [m/s^2], max |j_r| [m/s^3]) of ``ref`` on the times ``t`` (j by
    differences of a)."""
    s = ref.sample(t)
    return float(np.abs(s.v).max()), float(np.abs(s.a).max()), float(np.abs(np.diff(s.a) / np.diff(t)).max())


def test_a_shrink_is_as_short_as_its_bounds_allow_at_the_amplitudes_it_passes():
    """A transition's bounds are met with the amplitude it has at each instant: the same change costs less
    time at a small amplitude, and each change keeps |v_r|, |a_r| and |j_r| within the limits (one three
    times shorter breaks one of them: the checks can fail)."""
    limits = Limits()
    ref = ParkingReference.within_limits((0, 0, 0), limits, amplitude=0.3)
    assert ref.transition_time(0.1, 0.05) < 0.7 * ref.transition_time(0.3, 0.25)
    t = np.arange(0.0, 40.0, 0.002)
    for a_from, a_to in ((0.0, 0.3), (0.3, 0.05), (0.3, 0.2), (0.12, 0.03)):
        T = ref.transition_time(a_from, a_to)

        def with_change(duration, a_from=a_from, a_to=a_to):
            tr = [(0.0, ref.transition_time(0.0, a_from), 0.0, a_from)] if a_from else []
            t1 = tr[0][1] + 1.0 if tr else 0.0
            return ParkingReference((0, 0, 0), 0.3, ref.period, limits=limits,
                                    _transitions=[*tr, (t1, duration, a_from, a_to)])

        v, a, j = _peaks(with_change(T), t)
        assert v <= limits.v_max * (1 + 1e-9) and a <= limits.a_max * (1 + 1e-9), (a_from, a_to, v, a)
        assert j <= limits.j_max * 1.01, (a_from, a_to, j)
        v, a, j = _peaks(with_change(T / 3.0), t)
        assert v > limits.v_max or a > limits.a_max or j > limits.j_max, (a_from, a_to, v, a, j)
