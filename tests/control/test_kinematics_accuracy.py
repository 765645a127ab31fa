"""control.kinematics against a 60-digit reference: sinc, cosc and the arc step near 0, wrap_angle at +-pi.

The reference is the Taylor series of sin and cos summed in :mod:`decimal` at 60 significant digits
from the exact value of each double argument, so it is exact to far below double precision.
"""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
import pytest

from control.kinematics import SINC_TAYLOR_TOL, arc_step, cosc, integrate_exact, sinc, wrap_angle

pytestmark = pytest.mark.unit

EPS = float(np.finfo(float).eps)
#: sinc and cosc must be within this many eps (relative) of the exact value
FUNC_TOL = 2.0 * EPS
#: arc step: position error relative to |sigma| (a few roundings of cos, sin and the products)
ARC_TOL = 4.0 * EPS
DIGITS = 60


def _series(x: Decimal, first: Decimal, k0: int) -> Decimal:
    """sum_k t_k, t_0 = first, t_{k+1} = -t_k x^2 / ((2k + k0 + 1)(2k + k0 + 2)): k0 = 0 cos, 1 sin."""
    x2, term, total, k = x * x, first, Decimal(0), 0
    while term != 0 and abs(term) > abs(total) * Decimal(10) ** -(DIGITS - 2):
        total += term
        term = -term * x2 / ((2 * k + k0 + 1) * (2 * k + k0 + 2))
        k += 1
    return total


def ref_sinc(x: float) -> float:
    with localcontext() as ctx:
        ctx.prec = DIGITS
        return float(_series(Decimal(x), Decimal(1), 1))  # 1 - x^2/3! + x^4/5! ...


def ref_cosc(x: float) -> float:
    with localcontext() as ctx:
        ctx.prec = DIGITS
        return float(_series(Decimal(x), -Decimal(x) / 2, 2))  # -x/2! + x^3/4! - ...


def _dsin(x: Decimal) -> Decimal:
    return _series(x, x, 1)


def _dcos(x: Decimal) -> Decimal:
    return _series(x, Decimal(1), 0)


def ref_arc(theta: float, sigma: float, phi: float) -> tuple[float, float]:
    """Displacement of M over an arc: ``sigma (sin(th + phi) - sin th, cos th - cos(th + phi)) / phi``."""
    with localcontext() as ctx:
        ctx.prec = DIGITS
        t, s, p = Decimal(theta), Decimal(sigma), Decimal(phi)
        if p == 0:
            return float(s * _dcos(t)), float(s * _dsin(t))
        return float(s * (_dsin(t + p) - _dsin(t)) / p), float(s * (_dcos(t) - _dcos(t + p)) / p)


def _rel(got: float, want: float) -> float:
    return abs(got - want) / abs(want)


ARGS = np.concatenate(
    [
        np.logspace(-12, -1, 400),
        SINC_TAYLOR_TOL * np.linspace(0.9, 1.1, 81),
        [np.nextafter(SINC_TAYLOR_TOL, 0.0), SINC_TAYLOR_TOL, np.nextafter(SINC_TAYLOR_TOL, 1.0)],
    ]
)
ARGS = np.concatenate([ARGS, -ARGS])


# ---------------------------------------------------------------------------------- the reference itself
def test_reference_matches_libm_where_libm_is_exact_enough():
    # positive control of the reference: at x = 1 the double formulas are good to a few eps
    assert ref_sinc(1.0) == pytest.approx(math.sin(1.0), rel=4 * EPS)
    assert ref_cosc(1.0) == pytest.approx(math.cos(1.0) - 1.0, rel=4 * EPS)
    want = (math.sin(1.3) - math.sin(0.3), math.cos(0.3) - math.cos(1.3))
    assert ref_arc(0.3, 1.0, 1.0) == pytest.approx(want, rel=8 * EPS)


# ---------------------------------------------------------------------------------- sinc / cosc
def test_sinc_and_cosc_are_exact_to_two_eps_over_1e_12_to_1e_1():
    s = sinc(ARGS)
    c = cosc(ARGS)
    err_s = max(_rel(float(g), ref_sinc(x)) for g, x in zip(s, ARGS, strict=True))
    err_c = max(_rel(float(g), ref_cosc(x)) for g, x in zip(c, ARGS, strict=True))
    assert err_s <= FUNC_TOL, err_s / EPS
    assert err_c <= FUNC_TOL, err_c / EPS


def test_the_cancelling_cosc_formula_fails_the_same_check():
    # positive control: (cos x - 1) / x, the planner's former form above the guard, is off by ~1e-8
    x = 1.0017e-4
    naive = (math.cos(x) - 1.0) / x
    assert _rel(naive, ref_cosc(x)) > 1e6 * FUNC_TOL
    assert _rel(float(cosc(x)), ref_cosc(x)) <= FUNC_TOL


def test_sinc_cosc_at_zero_and_continuous_across_the_guard():
    assert sinc(0.0) == 1.0 and cosc(0.0) == 0.0
    assert sinc(-0.0) == 1.0 and cosc(-0.0) == 0.0
    for x in (1e-300, 5e-324):  # no underflow to NaN, no division by zero
        assert sinc(x) == 1.0 and math.isfinite(float(cosc(x))) and abs(float(cosc(x))) <= x
    below, at = np.nextafter(SINC_TAYLOR_TOL, 0.0), SINC_TAYLOR_TOL
    # the series branch and the closed form agree where they meet, to the exact change of the function
    assert abs(float(sinc(at) - sinc(below)) - (ref_sinc(at) - ref_sinc(below))) <= EPS
    jump_c = float(cosc(at) - cosc(below)) - (ref_cosc(at) - ref_cosc(below))
    assert abs(jump_c) <= 2 * EPS * abs(ref_cosc(at)), jump_c
    # and both are odd/even as they should be
    np.testing.assert_array_equal(sinc(-ARGS), sinc(ARGS))
    np.testing.assert_array_equal(cosc(-ARGS), -cosc(ARGS))


# ---------------------------------------------------------------------------------- arc step
def test_arc_step_is_exact_for_every_turn_including_tiny_ones():
    rng = np.random.default_rng(1)
    n = 300
    theta = rng.uniform(-math.pi, math.pi, n)
    sigma = rng.uniform(-2.0, 2.0, n)
    phi = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-12.0, 0.5, n)
    phi[:3] = 0.0  # straight segments
    x, y, th = arc_step(0.0, 0.0, theta, sigma, phi)
    worst = 0.0
    for i in range(n):
        dx, dy = ref_arc(theta[i], sigma[i], phi[i])
        worst = max(worst, math.hypot(x[i] - dx, y[i] - dy) / abs(sigma[i]))
    assert worst <= ARC_TOL, worst / EPS
    np.testing.assert_array_equal(th, theta + phi)  # heading not wrapped


def test_arc_step_turns_on_the_spot_and_keeps_the_heading_unwrapped():
    x, y, th = arc_step(1.0, -2.0, 3.0, 0.0, 2.5)
    assert (float(x), float(y), float(th)) == (1.0, -2.0, 5.5)
    # a half turn of radius 1 from the origin heading +x ends at (0, 2) heading pi
    x, y, th = arc_step(0.0, 0.0, 0.0, math.pi, math.pi)
    assert float(x) == pytest.approx(0.0, abs=1e-15) and float(y) == pytest.approx(2.0, rel=1e-15)
    # backwards along the same circle
    x, y, th = arc_step(0.0, 0.0, 0.0, -math.pi / 2, -math.pi / 2)
    assert float(x) == pytest.approx(-1.0, rel=1e-15) and float(y) == pytest.approx(1.0, rel=1e-15)


def test_integrate_exact_is_the_arc_step_with_the_heading_wrapped():
    x, y, th = integrate_exact(0.5, 0.5, 3.0, 0.4, 1.5, 0.7)
    xa, ya, tha = arc_step(0.5, 0.5, 3.0, 0.4 * 0.7, 1.5 * 0.7)
    assert (float(x), float(y)) == (float(xa), float(ya))
    assert float(tha) > math.pi and th == pytest.approx(float(tha) - 2 * math.pi, abs=1e-15)


# ---------------------------------------------------------------------------------- wrap_angle
def test_wrap_angle_plus_and_minus_pi_exactly():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    np.testing.assert_array_equal(wrap_angle(np.array([math.pi, -math.pi])), [math.pi, math.pi])
    assert wrap_angle(np.nextafter(-math.pi, 0.0)) == np.nextafter(-math.pi, 0.0)
    for a in (np.nextafter(math.pi, 4.0), np.nextafter(-math.pi, -4.0), 3 * math.pi, -3 * math.pi):
        w = wrap_angle(a)  # one ulp past +-pi lands on pi (the double nearest -pi + ulp is -pi)
        assert -math.pi < w <= math.pi and min(abs(w - math.pi), abs(w + math.pi)) < 1e-15
    assert wrap_angle(math.pi + 1e-9) == pytest.approx(-math.pi + 1e-9, abs=1e-15)


def test_wrap_angle_keeps_angles_in_range_bit_for_bit_and_returns_floats_for_scalars():
    a = np.random.default_rng(2).uniform(-math.pi, math.pi, 1000)
    np.testing.assert_array_equal(wrap_angle(a), a)
    # positive control: the arithmetic form alone does change some of them by an ulp
    arithmetic = np.pi - np.mod(np.pi - a, 2 * np.pi)
    assert np.any(arithmetic != a)
    assert type(wrap_angle(7.0)) is float and isinstance(wrap_angle(a), np.ndarray)
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi, abs=1e-15)
