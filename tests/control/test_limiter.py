"""control.limiter: every bound holds at once, the curvature is kept, NaN is never made finite."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control import kinematics as kin
from control.limiter import CommandLimits, clip_twist, limit, rate_limit
from tracker.params import TrackerParams

pytestmark = pytest.mark.unit

LIM = CommandLimits(v_max=1.0, omega_max=2.0, a_max=1.5, alpha_max=6.0, wheel_radius=0.05, half_axle=0.2,
                    max_wheel_speed=25.0)
DT = 0.02  # [s]
TOL = 1e-12  # [-] relative slack on the bounds (rounding)
big = st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=False)


def admissible(v: float, w: float) -> tuple[float, float]:
    """A command within the magnitude bounds (the previous command of a running tracker)."""
    v, w = clip_twist([v], [w], LIM.v_max, LIM.omega_max)
    return tuple(float(a[0]) for a in kin.saturate_wheels(v, w, LIM.wheel_radius, LIM.half_axle,
                                                          LIM.max_wheel_speed))


@settings(max_examples=300, deadline=None)
@given(big, big, big, big)
def test_every_bound_holds_at_once(v, w, v0, w0):
    v_prev, w_prev = admissible(v0, w0)
    lv, lw = limit([v], [w], [v_prev], [w_prev], DT, LIM)
    lv, lw = float(lv[0]), float(lw[0])
    assert abs(lv) <= LIM.v_max * (1 + TOL) and abs(lw) <= LIM.omega_max * (1 + TOL)
    q_r, q_l = kin.wheels_from_twist(lv, lw, LIM.wheel_radius, LIM.half_axle)
    assert max(abs(float(q_r)), abs(float(q_l))) <= LIM.max_wheel_speed * (1 + 1e-9)
    assert abs(lv - v_prev) <= LIM.a_max * DT * (1 + 1e-9) + TOL
    assert abs(lw - w_prev) <= LIM.alpha_max * DT * (1 + 1e-9) + TOL


@settings(max_examples=200, deadline=None)
@given(big, big)
def test_magnitude_steps_keep_the_curvature(v, w):
    cv, cw = clip_twist([v], [w], LIM.v_max, LIM.omega_max)
    sv, sw = kin.saturate_wheels(cv, cw, LIM.wheel_radius, LIM.half_axle, LIM.max_wheel_speed)
    for a, b in ((cv, cw), (sv, sw)):
        # one factor s in (0, 1] on both: (a, b) = s (v, w), i.e. the cross product vanishes
        assert abs(float(a[0]) * w - float(b[0]) * v) <= 1e-9 * (abs(v) + abs(w)) * (abs(v) + abs(w) + 1)
        assert np.sign(a[0]) == np.sign(v) or a[0] == 0.0


def test_commands_within_every_bound_pass_unchanged_and_a_big_one_is_cut():
    v = np.array([0.3, -0.2, 0.0])
    w = np.array([0.1, 0.4, -0.05])
    lv, lw = limit(v, w, v - 0.01, w + 0.05, DT, LIM)  # steps below a_max dt and alpha_max dt
    assert np.array_equal(lv, v) and np.array_equal(lw, w)
    lv, lw = limit([10.0], [0.0], [0.0], [0.0], DT, LIM)  # positive control: the bounds do act
    assert lv[0] == pytest.approx(LIM.a_max * DT) and lw[0] == 0.0


def test_rate_limit_steps_along_the_segment():
    v, w = rate_limit([1.0], [4.0], [0.0], [0.0], DT, LIM.a_max, LIM.alpha_max)
    k = min(LIM.a_max * DT / 1.0, LIM.alpha_max * DT / 4.0)  # the tighter of the two
    assert v[0] == pytest.approx(k * 1.0) and w[0] == pytest.approx(k * 4.0)


def test_nan_is_never_made_finite():
    lv, lw = limit([math.nan, 0.5], [0.0, math.inf], [0.0, 0.0], [0.0, 0.0], DT, LIM)
    assert math.isnan(lv[0]) and not math.isfinite(lw[1])


def test_limits_of_the_tracker_params():
    p = TrackerParams(tracker_id="t", v_max=0.4, max_wheel_speed=9.0)
    lim = CommandLimits.of(p)
    assert (lim.v_max, lim.max_wheel_speed, lim.half_axle) == (0.4, 9.0, p.half_axle)
