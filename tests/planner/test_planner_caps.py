"""Speed caps per leg of a through-pose path (:mod:`planner.caps`): each leg's cap bounds |v_r| on that leg
only, the timing slows before a slower leg and speeds up after it, and bad caps are refused naming them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from harness import ROOT
from planner.api import plan
from planner.caps import SpeedCaps, leg_caps
from planner.errors import InvalidInput
from planner.limits import MIN_V_MAX, Limits
from planner.smoothing.certified import verify

pytestmark = pytest.mark.unit

LIMITS = Limits(v_max=1.0, a_max=0.5, j_max=1.0, omega_max=1.2, alpha_max=1.5)
SLOW = 0.3  # [m/s] the middle leg's cap
#: Two vias on one straight line: the whole path is one straight, the legs x < 2, 2 < x < 4 and x > 4.
LINE = [[2.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
OBSTACLES = json.loads((ROOT / "examples/maps/obstacles-16x12.json").read_text())
WEAVE = [[3.0, 9.0, 0.0], [6.5, 2.0, -math.pi / 2], [10.5, 9.0, 0.0]]
RTOL = 1e-3  # [-] a sampled speed may exceed its cap by this share (the verification's tolerance)


def _dense(ref, n: int = 20001):
    t = np.linspace(0.0, float(ref.duration), n)
    smp = ref.sample(t)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (np.abs(smp.v[1:]) + np.abs(smp.v[:-1])) * np.diff(t))])
    return t, smp, s  # s [m]: arc length travelled


def test_speed_caps_per_span_take_the_least_cap_a_span_meets():
    caps = SpeedCaps((2.0, 4.0), (1.0, 0.3, 0.8))
    ends = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    assert caps.per_span(ends).tolist() == [1.0, 1.0, 0.3, 0.3, 0.8]  # spans ending / starting at a cut
    assert caps.over(1.5, 2.5) == 0.3 and caps.over(3.5, 6.0) == 0.3 and caps.over(4.0, 9.0) == 0.8
    assert caps.over(0.0, 9.0) == 0.3


def test_leg_caps_fill_none_clip_to_v_max_and_drop_when_none_binds():
    assert leg_caps([None, 0.3, 2.0], 3, LIMITS) == (1.0, 0.3, 1.0)
    assert leg_caps([None, None], 2, LIMITS) is None  # nothing below v_max: the limits alone
    assert leg_caps([5.0], 1, LIMITS) is None
    assert leg_caps(None, 3, LIMITS) is None


@pytest.mark.parametrize(("caps", "field"), [
    ([0.3, 0.3], "leg_v_max"),  # two caps for three legs
    ([0.3, 0.3, 0.3, 0.3], "leg_v_max"),
    ("0.3", "leg_v_max"),
    ([None, 0.5 * MIN_V_MAX, None], "leg_v_max.1"),
    ([None, math.nan, None], "leg_v_max.1"),
    ([None, True, None], "leg_v_max.1"),
    ([None, "0.3", None], "leg_v_max.1"),
])
def test_bad_caps_are_refused_naming_them(caps, field: str):
    with pytest.raises(InvalidInput) as err:
        plan((0.0, 0.0, 0.0), (6.0, 0.0, 0.0), limits=LIMITS, via=LINE, leg_v_max=caps)
    assert err.value.field == field


def test_a_slow_middle_leg_on_a_straight_is_slow_there_only():
    capped = plan((0.0, 0.0, 0.0), (6.0, 0.0, 0.0), limits=LIMITS, via=LINE, leg_v_max=[None, SLOW, None])
    verify(capped, LIMITS)
    _, smp, _ = _dense(capped)
    v, x = np.abs(smp.v), smp.x
    middle = (x > 2.0) & (x < 4.0)
    assert float(v[middle].max()) <= SLOW * (1.0 + RTOL)  # the cap holds over the whole middle leg
    assert float(v[x < 2.0].max()) > 2.0 * SLOW and float(v[x > 4.0].max()) > 2.0 * SLOW  # ...and only there
    assert capped.info["leg_v_max"] == [1.0, SLOW, 1.0]
    # positive controls: the same path uncapped is faster in the middle; capped all along at SLOW (the
    # least edge cap for the whole goal, as before) it is slower in all
    free = plan((0.0, 0.0, 0.0), (6.0, 0.0, 0.0), limits=LIMITS, via=LINE)
    _, fs, _ = _dense(free)
    assert float(np.abs(fs.v)[(fs.x > 2.0) & (fs.x < 4.0)].max()) > 2.0 * SLOW
    slow = plan((0.0, 0.0, 0.0), (6.0, 0.0, 0.0), limits=LIMITS, via=LINE, leg_v_max=[SLOW] * 3)
    assert free.duration < capped.duration < slow.duration - 3.0, (free.duration, capped.duration,
                                                                     slow.duration)


def test_caps_on_a_map_bound_each_leg_between_its_vias():
    caps = [None, 0.25, None, 0.4]
    ref = plan((1.0, 1.0, 0.0), (15.0, 11.0, 0.0), map=OBSTACLES, limits=LIMITS, via=WEAVE, leg_v_max=caps,
               time_budget=3.0)
    verify(ref, LIMITS)
    _, smp, s = _dense(ref)
    at = [0.0, *(float(p["s"]) for p in ref.info["via"]), float(s[-1])]  # where each leg begins and ends
    v = np.abs(smp.v)
    for k, cap in enumerate(caps):
        leg = (s > at[k] + 1e-3) & (s < at[k + 1] - 1e-3)
        top = float(v[leg].max())
        if cap is None:
            assert top > 0.5, (k, top)  # an uncapped leg is not held to its neighbours' caps
        else:
            assert top <= cap * (1.0 + RTOL), (k, top, cap)
    assert not ref.cusps  # still no rest: the vias are passed moving
    assert all(p["v"] > 0.0 for p in ref.info["via"])


def test_exact_timing_keeps_the_lower_cap_on_a_straight_through_a_via():
    """rs_exact rests at every change of curvature: a straight through a via is one segment, timed from
    rest to rest, so it keeps the lower cap of its two legs rather than stop at the via."""
    ref = plan((0.0, 0.0, 0.0), (6.0, 0.0, 0.0), limits=LIMITS, via=LINE, leg_v_max=[None, SLOW, None],
               timing="rs_exact")
    _, smp, _ = _dense(ref)
    assert float(np.abs(smp.v).max()) <= SLOW * (1.0 + RTOL)
    assert float(np.abs(smp.v)[(smp.x > 1.0) & (smp.x < 5.0)].min()) > 0.5 * SLOW  # never a stop at a via


def test_one_cap_without_vias_is_the_speed_limit():
    ref = plan((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), limits=LIMITS, leg_v_max=[SLOW])
    _, smp, _ = _dense(ref)
    assert SLOW * 0.9 < float(np.abs(smp.v).max()) <= SLOW * (1.0 + RTOL)


def test_verify_sees_a_speed_over_a_piece_cap():
    ref = plan((0.0, 0.0, 0.0), (6.0, 0.0, 0.0), limits=LIMITS, via=LINE)
    verify(ref, LIMITS, np.full(len(ref.pieces), 1.0))  # within its pieces' caps
    with pytest.raises(ValueError, match="speed cap"):
        verify(ref, LIMITS, np.full(len(ref.pieces), SLOW))
