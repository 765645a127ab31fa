"""control.laws: each law against the paper, the (27) mapping, the Riccati gain, the conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.catalogue import DEFAULT_GAINS, LAW_NAMES, make_law
from control.kinematics import error_dynamics, linearised_error_matrices
from control.laws import (
    LawConditionError,
    LawInputError,
    LawKind,
    eq25,
    eq25_gain,
    eq26,
    eq28,
    lq_gain,
)

pytestmark = pytest.mark.unit

angle = st.floats(-math.pi + 1e-9, math.pi)
pos = st.floats(-3.0, 3.0)
vel = st.floats(-2.0, 2.0)
gain = st.floats(0.05, 5.0)


def _tilde(law_out, v_r, omega_r):
    v, w = law_out
    return np.array([v - v_r, w - omega_r])


# ---------------------------------------------------------------------------------- eq25 / lq
@pytest.mark.parametrize("v_r", [1.0, -1.0, 0.2, -3.5, 10.0])
def test_eq25_equals_riccati_gain_with_q_r_identity(v_r):
    K = lq_gain(v_r, 0.0, 0.0, np.eye(3), np.eye(2))
    np.testing.assert_allclose(K, eq25_gain(v_r), atol=1e-9)
    # the closed form of (25): v~ = x, th~' = sign(v_r) y - sqrt(1 + 2|v_r|) th~
    closed_form = [[1, 0, 0], [0, math.copysign(1, v_r), -math.sqrt(1 + 2 * abs(v_r))]]
    np.testing.assert_allclose(K, closed_form, atol=1e-9)


@given(pos, pos, angle, st.floats(0.1, 3.0) | st.floats(-3.0, -0.1))
@settings(deadline=None, derandomize=True)
def test_eq25_law_equals_lq_law(x, y, th, v_r):
    a = make_law({"name": "eq25"})(x, y, th, v_r, 0.0)
    b = make_law({"name": "lq"})(x, y, th, v_r, 0.0)
    c = make_law({"name": "lq", "gains": {"v_r": v_r, "omega_r": 0.0}})(x, y, th, v_r, 0.0)
    np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_allclose(a, c, atol=1e-9)
    np.testing.assert_allclose(a, eq25(x, y, th, v_r), atol=1e-12)


@given(vel, vel, st.floats(-1.0, 1.0))
@settings(max_examples=60, deadline=None, derandomize=True)
def test_lq_gain_stabilises_and_solves_riccati(v_r, omega_r, d):
    if abs(v_r) < 0.05 and abs(omega_r) < 0.05:
        return
    Q, R = np.diag([1.0, 2.0, 0.5]), np.diag([1.0, 3.0])
    K = lq_gain(v_r, omega_r, d, Q, R)
    A0, B0 = linearised_error_matrices(v_r, omega_r, d)
    assert np.max(np.linalg.eigvals(A0 + B0 @ K).real) < 0
    # K = -R^-1 B' P with P solving A'P + PA - P B R^-1 B' P + Q = 0: check optimality through
    # the Lyapunov equation of the closed loop, (A+BK)'P + P(A+BK) + Q + K'RK = 0
    import scipy.linalg

    Acl = A0 + B0 @ K
    P = scipy.linalg.solve_continuous_lyapunov(Acl.T, -(Q + K.T @ R @ K))
    np.testing.assert_allclose(K, -np.linalg.solve(R, B0.T @ P), atol=1e-7)


def test_lq_conditions_are_named():
    with pytest.raises(LawConditionError, match="v_r and omega_r not both zero"):
        lq_gain(0.0, 0.0, 0.3, np.eye(3), np.eye(2))
    with pytest.raises(LawConditionError, match="R positive definite"):
        make_law({"name": "lq", "gains": {"R": [[1, 0], [0, 0]]}})
    with pytest.raises(LawConditionError, match="Q positive semi-definite"):
        make_law({"name": "lq", "gains": {"Q": [-1, 1, 1]}})
    with pytest.raises(LawConditionError, match="Q symmetric"):
        make_law({"name": "lq", "gains": {"Q": [[1, 1, 0], [0, 1, 0], [0, 0, 1]]}})
    with pytest.raises(LawConditionError, match="3x3"):
        make_law({"name": "lq", "gains": {"Q": [[1, 0], [0, 1]]}})
    with pytest.raises(LawConditionError, match="detectable"):
        make_law({"name": "lq", "gains": {"Q": [0, 0, 0], "v_r": 1.0, "omega_r": 0.0}})
    with pytest.raises(LawConditionError, match="together"):
        make_law({"name": "lq", "gains": {"v_r": 1.0}})
    with pytest.raises(LawConditionError, match="not both zero"):
        make_law({"name": "lq", "gains": {"v_r": 0.0, "omega_r": 0.0}})
    # gain scheduling meets a reference at rest: a named condition, not a NaN
    law = make_law({"name": "lq"})
    with pytest.raises(LawConditionError, match="not both zero"):
        law(0.1, 0.1, 0.1, 0.0, 0.0)


def test_lq_schedules_per_cart_and_caches():
    law = make_law({"name": "lq", "gains": {"Q": [1, 1, 1], "R": [1, 1]}}, d=0.2)
    v_r = np.array([1.0, -0.5, 1.0, 0.0])
    omega_r = np.array([0.0, 0.3, 0.0, 0.7])
    e = np.array([0.1, -0.2, 0.3, 0.05]), np.array([0.2, 0.1, -0.1, 0.0]), np.array([0.3, -0.2, 0.1, 1.0])
    v, w = law(*e, v_r, omega_r)
    for i in range(4):
        K = lq_gain(v_r[i], omega_r[i], 0.2, np.eye(3), np.eye(2))
        U = K @ np.array([e[0][i], e[1][i], e[2][i]])
        assert v[i] == pytest.approx(v_r[i] + U[0], abs=1e-12)
        assert w[i] == pytest.approx(omega_r[i] + U[1], abs=1e-12)


def test_eq25_conditions():
    with pytest.raises(LawConditionError, match=r"d = 0"):
        make_law({"name": "eq25"}, d=0.1)
    with pytest.raises(LawConditionError, match=r"v_r != 0"):
        make_law({"name": "eq25", "gains": {"v_r": 0.0}})
    law = make_law({"name": "eq25"})
    with pytest.raises(LawConditionError, match=r"v_r != 0"):
        law(0.1, 0.1, 0.1, 0.0, 0.0)
    with pytest.raises(LawConditionError, match=r"theta_r_dot = 0"):
        law(0.1, 0.1, 0.1, 1.0, 0.5)


# ---------------------------------------------------------------------------------- eq26 / eq28
@given(pos, pos, angle, vel, vel, gain, gain, gain)
@settings(deadline=None, derandomize=True)
def test_eq26_with_choice_27_equals_eq28(x, y, th, v_r, omega_r, g1, g2, g3):
    k2 = 1.0 / g2
    k3 = g3 * k2  # g3 = k3 / k2
    k5 = g1 / k3  # g1 = k3 k5
    a = eq26(x, y, th, v_r, omega_r, 1.0, k2, k3, 0.0, k5, 0.0, 0.0)
    b = eq28(x, y, th, v_r, omega_r, g1, g2, g3)
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
    law26 = make_law({"name": "eq26", "gains": {"k1": 1, "k2": k2, "k3": k3, "k4": 0, "k5": k5, "k6": 0}})
    law28 = make_law({"name": "eq28", "gains": {"g1": g1, "g2": g2, "g3": g3}})
    args = (x, y, th, v_r, omega_r)
    np.testing.assert_allclose(law26(*args), law28(*args), rtol=1e-10, atol=1e-10)


def test_default_eq26_is_default_eq28():
    g = DEFAULT_GAINS["eq26"]
    assert g["k3"] * g["k5"] == pytest.approx(DEFAULT_GAINS["eq28"]["g1"])
    assert 1 / g["k2"] == pytest.approx(DEFAULT_GAINS["eq28"]["g2"])
    assert g["k3"] / g["k2"] == pytest.approx(DEFAULT_GAINS["eq28"]["g3"])


@given(pos, pos, angle, vel, vel, gain, gain, gain)
@settings(deadline=None, derandomize=True)
def test_eq28_lyapunov_derivative_is_non_positive(x, y, th, v_r, omega_r, g1, g2, g3):
    """V = x^2 + y^2 + th^2/g2 has V' = -2 (g1 x^2 + (g3/g2) th^2) <= 0 along (17) under (28)."""
    U = _tilde(eq28(x, y, th, v_r, omega_r, g1, g2, g3), v_r, omega_r)
    Xd = error_dynamics(0.0, [x, y, th], U, {"v_r": v_r, "omega_r": omega_r, "d": 0.0})
    Vdot = 2 * x * Xd[0] + 2 * y * Xd[1] + 2 * th * Xd[2] / g2
    expected = -2 * (g1 * x * x + g3 / g2 * th * th)
    assert Vdot == pytest.approx(expected, abs=1e-9 * (1 + abs(expected)))
    assert Vdot <= 1e-12


@given(
    pos, pos, angle, vel, vel, gain, gain, gain, st.floats(0.0, 2.0), st.floats(-2.0, 2.0), st.floats(-1, 1)
)
@settings(deadline=None, max_examples=150, derandomize=True)
def test_eq26_lyapunov_derivative(x, y, th, v_r, omega_r, k1, k2, k3, k4, k6, d):
    """V = (x^2 + k1 (y + d th)^2 + k2 th^2)/2 has V' = -k3 (k5 x^2 + 2 k4 x th + th^2) along (17)."""
    k5 = k4 * k4 + 0.5
    U = _tilde(eq26(x, y, th, v_r, omega_r, k1, k2, k3, k4, k5, k6, d), v_r, omega_r)
    Xd = error_dynamics(0.0, [x, y, th], U, {"v_r": v_r, "omega_r": omega_r, "d": d})
    z = y + d * th
    Vdot = x * Xd[0] + k1 * z * (Xd[1] + d * Xd[2]) + k2 * th * Xd[2]
    expected = -k3 * (k5 * x * x + 2 * k4 * x * th + th * th)
    assert Vdot == pytest.approx(expected, abs=1e-8 * (1 + abs(expected) + abs(x * Xd[0])))
    assert expected <= 0


def test_eq26_conditions_are_named():
    with pytest.raises(LawConditionError, match=r"k4\^2 < k5"):
        make_law({"name": "eq26", "gains": {"k4": 1.0, "k5": 1.0}})
    with pytest.raises(LawConditionError, match="k4 >= 0"):
        make_law({"name": "eq26", "gains": {"k4": -0.1}})
    for k in ("k1", "k2", "k3", "k5"):
        with pytest.raises(LawConditionError, match=f"{k} > 0"):
            make_law({"name": "eq26", "gains": {k: 0.0}})
    law = make_law({"name": "eq26", "gains": {"k6": -3.0}}, d=0.4)  # any real k6, any d
    assert law.d == 0.4 and law.kind is LawKind.TRACKING


def test_eq28_conditions_are_named():
    for g in ("g1", "g2", "g3"):
        with pytest.raises(LawConditionError, match=f"{g} > 0"):
            make_law({"name": "eq28", "gains": {g: -1.0}})
    with pytest.raises(LawConditionError, match="d = 0"):
        make_law({"name": "eq28"}, d=0.3)


# ---------------------------------------------------------------------------------- eq13 / eq14
def test_point_law_conditions_are_named():
    with pytest.raises(LawConditionError, match=r"d != 0"):
        make_law({"name": "eq14"}, d=0.0)
    with pytest.raises(LawConditionError, match=r"k2 > 0"):
        make_law({"name": "eq14", "gains": {"k2": -1.0}}, d=0.5)
    with pytest.raises(LawConditionError, match=r"k1 > 0"):
        make_law({"name": "eq14", "gains": {"k1": 0.0}}, d=0.5)
    with pytest.raises(LawConditionError, match=r"d = 0"):
        make_law({"name": "eq13"}, d=0.5)
    with pytest.raises(LawConditionError, match=r"k2 != 0"):
        make_law({"name": "eq13", "gains": {"k2": 0.0}})
    make_law({"name": "eq13", "gains": {"k2": -2.0}})  # k2 of either sign


@given(pos, pos, gain, gain, st.floats(0.05, 1.0) | st.floats(-1.0, -0.05))
@settings(deadline=None, derandomize=True)
def test_eq14_lyapunov_rate(x, y, k1, k2, d):
    """d/dt ||X||^2 = -2 (k1 x^2 + k2 |d| y^2) <= -2 min(k1, k2 |d|) ||X||^2 along (11)-(12)."""
    from control.kinematics import point_error_dynamics

    law = make_law({"name": "eq14", "gains": {"k1": k1, "k2": k2}}, d=d)
    assert law.kind is LawKind.POINT
    v, w = law(x, y)
    Xd = point_error_dynamics(0.0, [x, y], [v, w], {"d": d})
    Vdot = 2 * (x * Xd[0] + y * Xd[1])
    assert Vdot == pytest.approx(-2 * (k1 * x * x + k2 * abs(d) * y * y), abs=1e-9)
    assert Vdot <= -2 * min(k1, k2 * abs(d)) * (x * x + y * y) + 1e-9


# ---------------------------------------------------------------------------------- facade
def test_make_law_spec_errors_are_named():
    with pytest.raises(LawConditionError, match="name is one of"):
        make_law({"name": "eq99"})
    with pytest.raises(LawConditionError, match=r"unknown gain \['g4'\]"):
        make_law({"name": "eq28", "gains": {"g4": 1.0}})
    with pytest.raises(LawConditionError, match="g1 is a number"):
        make_law({"name": "eq28", "gains": {"g1": "1"}})
    with pytest.raises(LawConditionError, match="g1 is a number"):
        make_law({"name": "eq28", "gains": {"g1": True}})
    with pytest.raises(LawConditionError, match="g1 finite"):
        make_law({"name": "eq28", "gains": {"g1": math.inf}})
    with pytest.raises(LawConditionError, match="unknown key"):
        make_law({"name": "eq28", "gain": {}})


@pytest.mark.parametrize("name", LAW_NAMES)
def test_every_law_is_vectorised_and_finite(name):
    d = 0.3 if name in ("eq14",) else 0.0
    law = make_law({"name": name}, d=d)
    rng = np.random.default_rng(7)
    n = 50
    X = rng.uniform(-2, 2, size=(2, n))
    th = rng.uniform(-math.pi, math.pi, size=n)
    th[:3] = [0.0, 1e-12, math.pi]
    v_r = rng.uniform(0.2, 1.5, size=n)
    omega_r = np.zeros(n) if name == "eq25" else rng.uniform(-0.5, 0.5, size=n)
    v, w = law(X[0], X[1], th, v_r, omega_r)
    assert v.shape == w.shape == (n,)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(w))
    for i in (0, 1, 17):
        vi, wi = law(X[0, i], X[1, i], th[i], v_r[i], omega_r[i])
        assert float(vi) == pytest.approx(v[i], abs=1e-12) and float(wi) == pytest.approx(w[i], abs=1e-12)


def test_law_rejects_non_finite_inputs():
    law = make_law({"name": "eq28"})
    with pytest.raises(LawInputError, match="e_theta"):
        law(0.0, 0.0, math.nan, 1.0, 0.0)
    with pytest.raises(LawInputError, match="v_r"):
        law(0.0, 0.0, 0.0, math.inf, 0.0)


def test_eq28_at_zero_error_follows_the_reference():
    law = make_law({"name": "eq28"})
    v, w = law(0.0, 0.0, 0.0, 0.8, -0.3)
    assert (float(v), float(w)) == (0.8, -0.3)
