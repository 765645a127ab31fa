"""tracker.checkers: goal errors, the success test and the no-progress rule on hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tracker.checkers import GoalChecker, ProgressChecker

pytestmark = pytest.mark.unit

GOAL = GoalChecker(half_axle=0.2, a_max=1.5, rate=50.0)
PROG = ProgressChecker(progress_eps=0.002, max_tracking_error=1.0, no_progress_timeout=30.0)
TOL_XY, TOL_TH = 0.01, math.radians(1.0)  # [m], [rad]


def arr(*a):
    return np.array(a, dtype=float)


def test_errors_of_pose_and_point_goals():
    point = np.array([False, True])
    pos, head = GOAL.errors(arr(0.0, 0.0), arr(0.0, 0.0), arr(0.0, 0.0), arr(3.0, 3.0), arr(4.0, 4.0),
                            arr(math.pi, math.pi), point, arr(0.0, 0.06), arr(0.0, 0.08))
    assert pos.tolist() == [5.0, pytest.approx(0.1)]  # the point goal uses the error of N
    assert head[0] == pytest.approx(math.pi) and head[1] == 0.0  # heading not controlled
    assert GOAL.goal_error(pos, head)[0] == pytest.approx(5.0 + 0.2 * math.pi)


def test_heading_error_is_wrapped():
    pos, head = GOAL.errors(arr(0.0), arr(0.0), arr(3.1), arr(0.0), arr(0.0), arr(-3.1), np.array([False]),
                            arr(0.0), arr(0.0))
    assert head[0] == pytest.approx(2 * math.pi - 6.2)


def test_reached_needs_position_heading_and_a_speed_that_can_stop():
    ones = np.ones(5)
    pos = arr(0.005, 0.02, 0.005, 0.005, 0.005)
    head = arr(0.0, 0.0, 0.1, 0.0, 0.0)
    v = arr(0.0, 0.0, 0.0, 0.2, 0.2)  # sqrt(1.5 * 0.01) = 0.122 m/s: 0.2 is too fast to stop ...
    tracking = np.array([False, False, False, False, True])  # ... except on a path (it ends at rest)
    got = GOAL.reached(pos, head, v, TOL_XY * ones, TOL_TH * ones, tracking)
    assert got.tolist() == [True, False, False, False, True]
    # one more tick of motion counts: 0.005 m + 0.3 m/s / 50 Hz = 0.011 m > 1 cm
    assert not GOAL.reached(arr(0.005), arr(0.0), arr(0.3), arr(TOL_XY), arr(TOL_TH), np.array([True]))[0]


def test_progress_restarts_the_timer_only_on_real_improvement():
    best, at = arr(1.0, 1.0, 1.0), arr(0.0, 0.0, 0.0)
    g = arr(0.99, 0.999, 0.999)  # improved by 10 mm, by 1 mm (< eps), by 1 mm but following a path
    following = np.array([False, False, True])
    out = PROG.check(10.0, g, best, at, following, e_pos=arr(0.0, 0.0, 0.5))
    assert out.best_g.tolist() == [0.99, 1.0, 1.0]
    assert out.progress_at.tolist() == [10.0, 0.0, 10.0]
    assert out.stuck.tolist() == [False, False, False]
    assert best.tolist() == [1.0, 1.0, 1.0] and at.tolist() == [0.0, 0.0, 0.0]  # inputs untouched
    late = PROG.check(30.5, g, best, at, following, e_pos=arr(0.0, 0.0, 1.5))  # tracking error too big
    assert late.stuck.tolist() == [False, True, True]
