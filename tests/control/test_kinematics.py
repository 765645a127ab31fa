"""control.kinematics: wrapping, guarded sinc/cosc, errors, wheel map, saturation, exact motion, (17)-(22)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from control.kinematics import (
    cart_dynamics,
    controlled_point,
    cosc,
    error_dynamics,
    integrate_exact,
    linearised_error_matrices,
    point_error,
    point_error_dynamics,
    saturate_wheels,
    sinc,
    tracking_error,
    twist_from_wheels,
    wheels_from_twist,
    wrap_angle,
)

pytestmark = pytest.mark.unit

finite = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi)


# ---------------------------------------------------------------------------------- wrap_angle
def test_wrap_angle_at_plus_minus_pi():
    out = wrap_angle([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, -0.0])
    np.testing.assert_array_equal(out, [math.pi, math.pi, math.pi, math.pi, 0.0, 0.0])
    # just inside the interval stays put; just outside wraps to the other end
    eps = 1e-12
    assert wrap_angle(math.pi - eps) == pytest.approx(math.pi - eps, abs=1e-15)
    assert wrap_angle(-math.pi + eps) == pytest.approx(-math.pi + eps, abs=1e-15)
    assert wrap_angle(math.pi + 1e-9) == pytest.approx(-math.pi + 1e-9, abs=1e-15)
    for a in (np.nextafter(math.pi, 4.0), np.nextafter(-math.pi, -4.0), np.nextafter(-math.pi, 0.0)):
        w = float(wrap_angle(a))
        assert -math.pi < w <= math.pi


@given(st.floats(-1e6, 1e6, allow_nan=False))
@settings(deadline=None, derandomize=True)
def test_wrap_angle_range_and_congruence(a):
    w = float(wrap_angle(a))
    assert -math.pi < w <= math.pi
    k = (a - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9 * max(1.0, abs(a))


# ---------------------------------------------------------------------------------- sinc / cosc
@pytest.mark.parametrize("x", [0.0, 1e-12, -1e-12, 1e-300, 5e-5, -9.9e-5, 1e-4, 1e-3])
def test_sinc_cosc_finite_and_accurate_near_zero(x):
    s, c = float(sinc(x)), float(cosc(x))
    assert math.isfinite(s) and math.isfinite(c)
    # series to far beyond double precision at these arguments
    s_ref = 1 - x**2 / 6 + x**4 / 120 - x**6 / 5040
    c_ref = -x / 2 + x**3 / 24 - x**5 / 720
    assert s == pytest.approx(s_ref, rel=1e-15, abs=0)
    assert c == pytest.approx(c_ref, rel=1e-14, abs=1e-320)


def test_sinc_cosc_values_at_zero_and_1e_12():
    assert sinc(0.0) == 1.0
    assert cosc(0.0) == 0.0
    assert sinc(1e-12) == 1.0
    assert cosc(1e-12) == pytest.approx(-5e-13, rel=1e-12)


@given(st.floats(-100.0, 100.0, allow_nan=False).filter(lambda x: abs(x) > 1e-3))
@settings(deadline=None, derandomize=True)
def test_sinc_cosc_match_definitions_away_from_zero(x):
    assert float(sinc(x)) == pytest.approx(math.sin(x) / x, rel=1e-12, abs=1e-15)
    assert float(cosc(x)) == pytest.approx((math.cos(x) - 1) / x, rel=1e-9, abs=1e-15)


# ---------------------------------------------------------------------------------- errors
def test_tracking_error_simple_cases():
    # reference 1 m ahead on the x axis, same heading: N->N_r = (1, 0) in F_M
    np.testing.assert_allclose(tracking_error(0, 0, 0, 1, 0, 0), (1, 0, 0), atol=1e-15)
    # cart facing +y: a reference at +x is to the cart's right (e_y < 0)
    ex, ey, et = tracking_error(0, 0, math.pi / 2, 1, 0, 0)
    np.testing.assert_allclose((ex, ey, et), (0, -1, math.pi / 2), atol=1e-15)
    # d shifts both points along their headings
    ex, ey, et = tracking_error(0, 0, 0, 0, 0, math.pi / 2, d=0.5)
    np.testing.assert_allclose((ex, ey, et), (-0.5, 0.5, -math.pi / 2), atol=1e-15)
    # e_theta is wrapped
    assert tracking_error(0, 0, 3.0, 0, 0, -3.0)[2] == pytest.approx(6.0 - 2 * math.pi)


@given(finite, finite, angle, finite, finite, st.floats(-1.0, 1.0))
@settings(deadline=None, derandomize=True)
def test_point_error_is_n_to_o_in_cart_frame(x, y, th, xo, yo, d):
    ex, ey = point_error(x, y, th, xo, yo, d)
    nx, ny = controlled_point(x, y, th, d)
    # rotating back into F0 gives O - N
    c, s = math.cos(th), math.sin(th)
    assert c * ex - s * ey == pytest.approx(xo - nx, abs=1e-9)
    assert s * ex + c * ey == pytest.approx(yo - ny, abs=1e-9)


# ---------------------------------------------------------------------------------- wheels
@given(finite, finite, st.floats(0.01, 1.0), st.floats(0.05, 2.0))
@settings(deadline=None, derandomize=True)
def test_wheel_map_round_trip_and_right_wheel(v, omega, r, R):
    q1, q2 = wheels_from_twist(v, omega, r, R)
    v2, w2 = twist_from_wheels(q1, q2, r, R)
    assert float(v2) == pytest.approx(v, abs=1e-9)
    assert float(w2) == pytest.approx(omega, abs=1e-9)
    D = np.array([[r / 2, r / 2], [r / (2 * R), -r / (2 * R)]])
    np.testing.assert_allclose(D @ [float(q1), float(q2)], [v, omega], atol=1e-9)


def test_right_wheel_is_faster_when_turning_left():
    q1, q2 = wheels_from_twist(0.0, 1.0, 0.05, 0.2)
    assert q1 > 0 > q2


@given(finite, finite, st.floats(0.5, 30.0))
@settings(deadline=None, derandomize=True)
def test_saturation_bounds_wheels_and_keeps_curvature(v, omega, wmax):
    r = 0.05
    R = 0.2
    vs, ws = saturate_wheels(v, omega, r, R, wmax)
    q1, q2 = wheels_from_twist(vs, ws, r, R)
    assert max(abs(float(q1)), abs(float(q2))) <= wmax * (1 + 1e-12)
    # same factor on both components: (vs, ws) is parallel to (v, omega), same direction
    assert float(vs) * omega - float(ws) * v == pytest.approx(0.0, abs=1e-9 * (1 + v * v + omega * omega))
    assert float(vs) * v + float(ws) * omega >= 0.0
    q1o, q2o = wheels_from_twist(v, omega, r, R)
    if max(abs(float(q1o)), abs(float(q2o))) <= wmax:
        assert (float(vs), float(ws)) == (v, omega)


def test_saturation_none_and_bad_limit():
    assert saturate_wheels(3.0, 2.0, 0.05, 0.2, None) == (3.0, 2.0)
    with pytest.raises(ValueError, match="max_wheel_speed"):
        saturate_wheels(1.0, 0.0, 0.05, 0.2, 0.0)


# ---------------------------------------------------------------------------------- exact motion
@given(finite, finite, angle, st.floats(-3, 3), st.floats(-5, 5), st.floats(0.001, 2.0))
@settings(max_examples=40, deadline=None, derandomize=True)
def test_integrate_exact_matches_tight_integration(x, y, th, v, omega, dt):
    sol = solve_ivp(lambda t, s: cart_dynamics(t, s, [v, omega]), (0, dt), [x, y, th], rtol=1e-12, atol=1e-12)
    x1, y1, th1 = integrate_exact(x, y, th, v, omega, dt)
    assert float(x1) == pytest.approx(sol.y[0, -1], abs=1e-8)
    assert float(y1) == pytest.approx(sol.y[1, -1], abs=1e-8)
    assert abs(float(wrap_angle(th1 - sol.y[2, -1]))) < 1e-8


def test_integrate_exact_circle_closes():
    # a full turn at omega = 1 rad/s returns to the start
    x, y, th = integrate_exact(1.0, 2.0, 0.3, 0.7, 1.0, 2 * math.pi)
    np.testing.assert_allclose([x, y, th], [1.0, 2.0, 0.3], atol=1e-12)


# ---------------------------------------------------------------------------------- (17)-(22)
def _world_step(pose, u, h):
    return np.array(integrate_exact(*pose, *u, h))


@given(
    st.floats(-2, 2),  # x [m] cart pose
    st.floats(-2, 2),  # y [m]
    st.floats(-3.0, 3.0),  # th [rad]
    st.floats(-2, 2),  # xr [m] reference pose
    st.floats(-2, 2),  # yr [m]
    st.floats(-3.0, 3.0),  # thr [rad]
    st.floats(-2, 2),  # v [m/s] cart twist
    st.floats(-2, 2),  # w [rad/s]
    st.floats(-2, 2),  # vr [m/s] reference twist
    st.floats(-2, 2),  # wr [rad/s]
    st.floats(-1, 1),  # d [m]
)
@settings(max_examples=150, deadline=None, derandomize=True)
def test_error_dynamics_match_finite_differences_of_world_motion(x, y, th, xr, yr, thr, v, w, vr, wr, d):
    h = 1e-5
    X0 = np.array(tracking_error(x, y, th, xr, yr, thr, d))
    if abs(X0[2]) > math.pi - 1e-3:  # the wrapped angle jumps there
        return

    def X_at(dt):
        return np.array(
            tracking_error(*_world_step((x, y, th), (v, w), dt), *_world_step((xr, yr, thr), (vr, wr), dt), d)
        )

    Xp, Xm = X_at(h), X_at(-h)
    fd = (Xp - Xm) / (2 * h)
    Xdot = error_dynamics(0.0, X0, [v - vr, w - wr], {"v_r": vr, "omega_r": wr, "d": d})
    np.testing.assert_allclose(Xdot, fd, atol=2e-6)


def test_error_dynamics_vectorised_shapes():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(3, 7))
    U = rng.normal(size=(2, 7))
    vr = rng.normal(size=7)
    out = error_dynamics(0.0, X, U, {"v_r": vr, "omega_r": 0.4, "d": 0.2})
    assert out.shape == (3, 7)
    for i in range(7):
        one = error_dynamics(0.0, X[:, i], U[:, i], {"v_r": vr[i], "omega_r": 0.4, "d": 0.2})
        np.testing.assert_allclose(out[:, i], one, atol=1e-14)


@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(-1, 1))
@settings(deadline=None, derandomize=True)
def test_linearisation_is_the_jacobian_at_zero(vr, wr, d):
    A0, B0 = linearised_error_matrices(vr, wr, d)
    p = {"v_r": vr, "omega_r": wr, "d": d}
    eps = 1e-6

    def f(X, U):
        return error_dynamics(0, X, U, p)

    J = np.column_stack([(f(eps * e, [0, 0]) - f(-eps * e, [0, 0])) / (2 * eps) for e in np.eye(3)])
    np.testing.assert_allclose(J, A0, atol=1e-8)
    Ju = np.column_stack(
        [(f(np.zeros(3), eps * e) - f(np.zeros(3), -eps * e)) / (2 * eps) for e in np.eye(2)]
    )
    np.testing.assert_allclose(Ju, B0, atol=1e-8)


@given(finite, finite, angle, st.floats(-2, 2), st.floats(-2, 2), st.floats(-1, 1))
@settings(max_examples=50, deadline=None, derandomize=True)
def test_point_error_dynamics_match_finite_differences(x, y, th, v, w, d):
    h = 1e-5
    X0 = np.array(point_error(x, y, th, 0.3, -0.2, d))
    Xp = np.array(point_error(*_world_step((x, y, th), (v, w), h), 0.3, -0.2, d))
    Xm = np.array(point_error(*_world_step((x, y, th), (v, w), -h), 0.3, -0.2, d))
    np.testing.assert_allclose(point_error_dynamics(0, X0, [v, w], {"d": d}), (Xp - Xm) / (2 * h), atol=1e-5)
