"""offline.simulate: accuracy against a tight integrator, ZOH, saturation, stops, closed-loop properties."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from control.cart import DEFAULT_CART, UNLIMITED_CART, CartParams
from control.catalogue import make_law
from control.kinematics import (
    RefSample,
    integrate_exact,
    point_error,
    saturate_wheels,
    tracking_error,
    wheels_from_twist,
    wrap_angle,
)
from offline.references import ConstantReference, ParkReference, PointTarget
from offline.simulate import COLUMNS, SimulationError, StopCondition, simulate

pytestmark = pytest.mark.unit

#: required agreement of the RK4 run (control at every stage, dt = 0.01) with DOP853 at 1e-10
RK4_TOL = 1e-6


@dataclass(frozen=True)
class SineReference:
    """Reference cart along y = A sin(w x) at unit x-speed: v_r and omega_r vary, v_r >= 1."""

    A: float = 0.8
    w: float = 0.5
    duration: float = math.inf

    def sample(self, t):
        t = np.asarray(t, dtype=float)
        A, w = self.A, self.w
        dy = A * w * np.cos(w * t)
        ddy = -A * w * w * np.sin(w * t)
        dddy = -A * w**3 * np.cos(w * t)
        q = 1.0 + dy * dy
        v = np.sqrt(q)
        omega = ddy / q
        a = dy * ddy / v
        alpha = (dddy * q - 2.0 * ddy * dy * ddy) / (q * q)
        return RefSample(t, A * np.sin(w * t), np.arctan2(dy, 1.0), v, omega, a, alpha)


def _tight(law, reference, pose0, T, t_eval, d=0.0, point=False):
    def f(t, s):
        if point:
            e = point_error(s[0], s[1], s[2], reference.x, reference.y, d)
            v, w = law(*e)
        else:
            r = reference.sample(t)
            e = tracking_error(s[0], s[1], s[2], r.x, r.y, r.theta, d)
            v, w = law(*e, r.v, r.omega)
        return [float(v) * math.cos(s[2]), float(v) * math.sin(s[2]), float(w)]

    return solve_ivp(f, (0.0, T), pose0, method="DOP853", rtol=1e-10, atol=1e-10, t_eval=t_eval)


CASES = {
    "eq28-circle": ({"name": "eq28"}, 0.0, ConstantReference((0.0, 0.0, 0.0), 1.0, 0.3), [0.0, -1.0, 2.5]),
    "eq28-sine": (
        {"name": "eq28", "gains": {"g1": 2.0, "g2": 3.0, "g3": 1.0}},
        0.0,
        SineReference(),
        [-1, 1, -2],
    ),
    "eq26-d": (
        {"name": "eq26", "gains": {"k1": 2.0, "k4": 0.3, "k6": 0.5}},
        0.3,
        SineReference(),
        [0.5, -1, 1],
    ),
    "lq-circle": ({"name": "lq"}, 0.2, ConstantReference((0.0, 0.0, 0.5), -0.8, 0.4), [0.3, 0.4, 0.2]),
    "eq25-line": ({"name": "eq25"}, 0.0, ConstantReference((0.0, 0.0, 0.0), 1.0, 0.0), [0.0, -1.0, 1.0]),
    "eq14-point": (
        {"name": "eq14", "gains": {"k1": 1.0, "k2": 2.0}},
        0.3,
        PointTarget(0.0, 0.0),
        [-1, 1.5, 0],
    ),
    "eq13-point": (
        {"name": "eq13", "gains": {"k1": 1.0, "k2": 0.5}},
        0.0,
        PointTarget(0.0, 0.0),
        [-1, 1.5, 0],
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_rk4_run_matches_tight_integration(case):
    spec, d, ref, pose0 = CASES[case]
    law = make_law(spec, d=d)
    T = 15.0
    dt = 0.01
    res = simulate(pose0, law, ref, duration=T, dt=dt)
    point = isinstance(ref, PointTarget)
    sol = _tight(law, ref, pose0, T, res.t, d=d, point=point)
    assert sol.success
    err = max(
        np.max(np.abs(sol.y[0] - res["x"][:, 0])),
        np.max(np.abs(sol.y[1] - res["y"][:, 0])),
        np.max(np.abs(wrap_angle(sol.y[2] - res["theta"][:, 0]))),
    )
    print(f"{case}: max |RK4 - DOP853| = {err:.3g}")
    assert err < RK4_TOL


def test_result_columns_and_recorded_errors_are_consistent():
    ref = ConstantReference((0.0, 0.0, 0.0), 1.0, 0.3)
    law = make_law({"name": "eq28"})
    res = simulate([0.0, -1.0, 2.5], law, ref, duration=2.0, dt=0.01)
    assert COLUMNS[:14] == tuple("t,x,y,theta,x_r,y_r,theta_r,v_r,omega_r,v,omega,e_x,e_y,e_theta".split(","))
    tab = res.table()
    assert tab.shape == (201, len(COLUMNS))
    np.testing.assert_allclose(res.t, np.arange(201) * 0.01, atol=1e-12)
    r = ref.sample(res.t)
    np.testing.assert_allclose(res["x_r"][:, 0], r.x, atol=1e-12)
    e = tracking_error(res["x"][:, 0], res["y"][:, 0], res["theta"][:, 0], r.x, r.y, r.theta)
    for name, col in zip(("e_x", "e_y", "e_theta"), e, strict=True):
        np.testing.assert_allclose(res[name][:, 0], col, atol=1e-12)
    v, w = law(*e, r.v, r.omega)
    np.testing.assert_allclose(res["v"][:, 0], v, atol=1e-12)
    np.testing.assert_allclose(res["omega"][:, 0], w, atol=1e-12)
    assert np.all(np.abs(res["theta"]) <= math.pi)


def test_zero_order_hold_is_an_exactly_integrated_sampled_loop():
    ref = SineReference()
    law = make_law({"name": "eq28"})
    pose0 = [0.2, -0.8, 1.5]
    res = simulate(pose0, law, ref, duration=5.0, dt=0.01, control_period=0.1)
    # the command is held for 10 rows at a time
    v = res["v"][:, 0].reshape(-1)[:500].reshape(50, 10)
    assert np.all(v == v[:, :1])
    assert len(np.unique(v[:, 0])) == 50
    # the same loop by hand: sample, hold, move exactly
    x, y, th = pose0
    for k in range(50):
        r = ref.sample(0.1 * k)
        vk, wk = law(*tracking_error(x, y, th, r.x, r.y, r.theta), r.v, r.omega)
        assert float(vk) == pytest.approx(res["v"][10 * k, 0], abs=1e-12)
        for _ in range(10):
            x, y, th = integrate_exact(x, y, th, vk, wk, 0.01)
    assert float(x) == pytest.approx(res["x"][500, 0], abs=1e-9)
    assert float(th) == pytest.approx(res["theta"][500, 0], abs=1e-9)


def test_zero_order_hold_converges_to_continuous_loop():
    ref = ConstantReference((0.0, 0.0, 0.0), 1.0, 0.2)
    law = make_law({"name": "eq28"})
    cont = simulate([0.0, -1.0, 2.0], law, ref, duration=10.0, dt=0.005)
    gaps = []
    for period in (0.1, 0.02, 0.005):
        zoh = simulate([0.0, -1.0, 2.0], law, ref, duration=10.0, dt=0.005, control_period=period)
        gaps.append(np.max(np.hypot(zoh["x"] - cont["x"], zoh["y"] - cont["y"])))
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 1e-2


def test_wheel_saturation_in_the_loop_keeps_curvature():
    wmax = 12.0
    r = 0.05
    R = 0.2
    cart = CartParams(wheel_radius=r, half_axle=R, max_wheel_speed=wmax)
    ref = ConstantReference((0.0, 0.0, 0.0), 0.4, 0.0)
    law = make_law({"name": "eq28", "gains": {"g1": 3.0, "g2": 3.0, "g3": 3.0}})
    res = simulate([-2.0, 2.0, -2.5], law, ref, cart, duration=30.0, dt=0.01)
    peak = np.maximum(np.abs(res["wheel_right"]), np.abs(res["wheel_left"]))[:, 0]
    assert np.all(peak <= wmax * (1 + 1e-12))
    assert np.sum(peak >= wmax * (1 - 1e-9)) > 20  # the limit was active
    q1, q2 = wheels_from_twist(res["v"][:, 0], res["omega"][:, 0], r, R)
    np.testing.assert_allclose(q1, res["wheel_right"][:, 0], atol=1e-12)
    # every applied command is the law's command scaled by one factor (curvature kept)
    v_law, w_law = law(res["e_x"][:, 0], res["e_y"][:, 0], res["e_theta"][:, 0], 0.4, 0.0)
    vs, ws = saturate_wheels(v_law, w_law, r, R, wmax)
    np.testing.assert_allclose(res["v"][:, 0], vs, atol=1e-12)
    np.testing.assert_allclose(res["omega"][:, 0], ws, atol=1e-12)
    # and the saturated loop still converges
    assert np.hypot(res["e_x"][-1, 0], res["e_y"][-1, 0]) < 0.01 * np.hypot(
        res["e_x"][0, 0], res["e_y"][0, 0]
    )


def test_default_cart_is_the_default_wheels_without_a_limit():
    assert UNLIMITED_CART.max_wheel_speed is None and DEFAULT_CART.max_wheel_speed is not None
    assert (UNLIMITED_CART.wheel_radius, UNLIMITED_CART.half_axle) == (DEFAULT_CART.wheel_radius,
                                                                      DEFAULT_CART.half_axle)
    ref = ConstantReference((0.0, 0.0, 0.0), 2.0, 0.0)  # 2 m/s = 40 rad/s at r = 0.05 m
    law = make_law({"name": "eq28"})
    free = simulate([-1.0, 0.5, 0.0], law, ref, duration=2.0, dt=0.01)
    limited = simulate([-1.0, 0.5, 0.0], law, ref, DEFAULT_CART, duration=2.0, dt=0.01)
    peak_free, peak_lim = (np.max(np.abs([r["wheel_right"], r["wheel_left"]])) for r in (free, limited))
    assert peak_free > 1.5 * DEFAULT_CART.max_wheel_speed  # the default run is not limited ...
    assert peak_lim <= DEFAULT_CART.max_wheel_speed * (1 + 1e-12)  # ... the DEFAULT_CART run is


def test_park_with_tolerance_stops_the_cart():
    goal = (1.0, 2.0, 0.5)
    ref = ParkReference(goal, amplitude=0.6, period=8.0)
    stop = StopCondition(goal, 0.03, 0.05)
    law = make_law({"name": "eq28", "gains": {"g1": 1.0, "g2": 4.0, "g3": 1.0}})
    pose0 = [1.0 - 0.8 * math.sin(0.5), 2.0 + 0.8 * math.cos(0.5), 0.5]  # 0.8 m to the left of the goal
    res = simulate(pose0, law, ref, duration=60.0, dt=0.01, stop=stop)
    ts = res.stop_time[0]
    assert np.isfinite(ts) and ts < 60.0
    k = int(round(ts / 0.01))
    after = slice(k, None)
    assert np.all(res["stopped"][after] == 1) and np.all(res["stopped"][:k] == 0)
    assert np.all(res["v"][after] == 0) and np.all(res["omega"][after] == 0)
    assert np.all(res["x"][after] == res["x"][k])
    assert math.hypot(res["x"][-1, 0] - 1.0, res["y"][-1, 0] - 2.0) <= 0.03
    assert abs(wrap_angle(res["theta"][-1, 0] - 0.5)) <= 0.05
    # the reference really went back and forth (the cart manoeuvred)
    assert np.min(res["v"][:k]) < -0.1 and np.max(res["v"][:k]) > 0.1
    # without the tolerance the cart keeps following the moving reference
    free = simulate(pose0, law, ref, duration=40.0, dt=0.02)
    assert np.all(free["stopped"] == 0) and np.max(np.abs(free["v"][-250:])) > 0.1


def test_simulate_rejects_bad_arguments_and_names_runtime_failures():
    ref = ConstantReference((0.0, 0.0, 0.0), 1.0, 0.0)
    law = make_law({"name": "eq28"})
    with pytest.raises(SimulationError, match="integer multiple"):
        simulate([0, 0, 0], law, ref, duration=1.0, dt=0.01, control_period=0.015)
    with pytest.raises(SimulationError, match="point target"):
        simulate([0, 0, 0], make_law({"name": "eq14"}, d=0.2), ref, duration=1.0, dt=0.1)
    with pytest.raises(SimulationError, match="not a point target"):
        simulate([0, 0, 0], law, PointTarget(0, 0), duration=1.0, dt=0.1)
    with pytest.raises(SimulationError, match="duration"):
        simulate([0, 0, 0], law, ref, duration=-1.0, dt=0.1)
    with pytest.raises(SimulationError, match="pose0"):
        simulate([0, math.nan, 0], law, ref, duration=1.0, dt=0.1)
    # the scheduled (25) meets the parking reference at rest (v_r = 0 at t = P/4 = 2 s)
    park = ParkReference((0.0, 0.0, 0.0), 0.5, 8.0)
    with pytest.raises(SimulationError, match=r"at t = 2 s: eq25: condition v_r != 0"):
        simulate([0.0, 0.1, 0.0], make_law({"name": "eq25"}), park, duration=5.0, dt=0.01)


# ---------------------------------------------------------------------------------- closed-loop properties
def _random_initial_errors(rng, n, ref, radius=2.0):
    """Cart poses whose error to the reference at t = 0 has |position| <= radius and any theta~."""
    r0 = ref.sample(0.0)
    rho = radius * np.sqrt(rng.uniform(size=n))
    phi = rng.uniform(-math.pi, math.pi, size=n)
    th_err = rng.uniform(-math.pi, math.pi, size=n)
    return np.array([r0.x + rho * np.cos(phi), r0.y + rho * np.sin(phi), wrap_angle(r0.theta + th_err)])


def test_monte_carlo_eq28_1000_random_starts_all_converge():
    rng = np.random.default_rng(20260101)
    ref = SineReference()
    g1 = 1.0
    g2 = 1.0
    g3 = 1.5
    law = make_law({"name": "eq28", "gains": {"g1": g1, "g2": g2, "g3": g3}})
    pose0 = _random_initial_errors(rng, 1000, ref)
    res = simulate(pose0, law, ref, duration=40.0, dt=0.02)
    e_pos = np.hypot(res["e_x"][-1], res["e_y"][-1])
    e_th = np.abs(res["e_theta"][-1])
    V = res["e_x"] ** 2 + res["e_y"] ** 2 + res["e_theta"] ** 2 / g2
    rise = np.max(np.diff(V, axis=0) / (1.0 + V[:-1]))
    print(
        f"Monte Carlo eq28, 1000 starts: max final |pos err| = {e_pos.max():.3g} m, "
        f"max |theta err| = {e_th.max():.3g} rad, max relative V increase per step = {rise:.3g}"
    )
    assert np.max(np.hypot(res["e_x"][0], res["e_y"][0])) <= 2.0 + 1e-12
    assert np.max(np.abs(res["e_theta"][0])) > 3.0  # the starts do cover large orientation errors
    assert np.all(e_pos < 1e-3) and np.all(e_th < 1e-3)
    assert rise < 1e-7  # V = x^2 + y^2 + th^2/g2 never increases (up to the integrator's error)


@given(
    st.floats(-2, 2),  # x0 [m]
    st.floats(-2, 2),  # y0 [m]
    st.floats(-math.pi, math.pi),  # th0 [rad]
    st.floats(0.3, 3),  # g1
    st.floats(0.3, 3),  # g2
    st.floats(0.3, 3),  # g3
)
@settings(max_examples=15, deadline=None, derandomize=True)
def test_eq28_lyapunov_never_increases_along_simulated_loops(x0, y0, th0, g1, g2, g3):
    ref = ConstantReference((0.0, 0.0, 0.0), 0.7, -0.25)
    law = make_law({"name": "eq28", "gains": {"g1": g1, "g2": g2, "g3": g3}})
    res = simulate([x0, y0, th0], law, ref, duration=6.0, dt=0.01)
    V = (res["e_x"] ** 2 + res["e_y"] ** 2 + res["e_theta"] ** 2 / g2)[:, 0]
    assert np.all(np.diff(V) <= 1e-9 * (1 + V[:-1]))


@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(-math.pi, math.pi), st.sampled_from([0.3, -0.5, 1.0]))
@settings(max_examples=15, deadline=None, derandomize=True)
def test_eq14_decays_at_least_at_rate_min_k1_k2_d(x0, y0, th0, d):
    k1 = 1.0
    k2 = 2.0
    law = make_law({"name": "eq14", "gains": {"k1": k1, "k2": k2}}, d=d)
    res = simulate([x0, y0, th0], law, PointTarget(0.0, 0.0), duration=8.0, dt=0.01)
    norm = np.hypot(res["e_x"][:, 0], res["e_y"][:, 0])
    rate = min(k1, k2 * abs(d))
    bound = norm[0] * np.exp(-rate * res.t)
    assert np.all(norm <= bound * (1 + 1e-6) + 1e-12)
    # and theta converges to some limit (y -> 0 exponentially, omega = sign(d) k2 y)
    assert np.max(np.abs(np.diff(np.unwrap(res["theta"][-100:, 0])))) < 1e-3 * max(1.0, norm[0])


def test_eq13_position_converges_while_theta_keeps_turning():
    law = make_law({"name": "eq13", "gains": {"k1": 1.0, "k2": 0.5}})
    res = simulate([-1.0, 1.5, 0.0], law, PointTarget(0.0, 0.0), duration=80.0, dt=0.02)
    rho = np.hypot(res["e_x"][:, 0], res["e_y"][:, 0])
    assert np.all(np.diff(rho**2) <= 1e-9)  # V = x^2 + y^2 has V' = -2 k1 x^2 <= 0
    assert rho[-1] < 0.15 * rho[0]
    theta = np.unwrap(res["theta"][:, 0])
    n = len(theta)
    # late in the run the position barely moves but theta still turns by a large angle
    assert abs(theta[-1] - theta[n // 2]) > 1.0
    # the mid-axle point wraps around the origin: its polar angle sweeps more than a full turn
    phi = np.unwrap(np.arctan2(res["y"][:, 0], res["x"][:, 0]))
    assert np.ptp(phi) > 2 * math.pi
