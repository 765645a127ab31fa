"""Kinematics of the two-wheel cart (Samson & Ait-Abderrahim, §2 and §5.1).

Pure numpy.  Every function is vectorised: arguments are arrays of shape ``(N,)`` (scalars
broadcast) and results have the broadcast shape.  Conventions:

- world frame F0; pose ``(x, y, theta)`` of the mid-axle point M, ``theta`` counter-clockwise
  from the x axis, wrapped to (-pi, pi];
- ``N = M + d * i_M`` is the controlled point (``d`` [m], signed);
- wheel map (4): ``(v, omega) = D (q1_dot, q2_dot)``, ``D = [[r/2, r/2], [r/(2R), -r/(2R)]]``,
  ``q1_dot`` the right wheel, ``r`` the wheel radius [m], ``R`` the half axle [m];
- tracking error (§5.1): ``(e_x, e_y)`` the coordinates of N->N_r in the cart frame F_M,
  ``e_theta = wrap(theta - theta_r)``;
- point error (§4): ``(e_x, e_y)`` the coordinates of N->O in F_M.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SINC_TAYLOR_TOL",
    "RefSample",
    "TWO_PI",
    "wrap_angle",
    "sinc",
    "cosc",
    "controlled_point",
    "tracking_error",
    "point_error",
    "wheels_from_twist",
    "twist_from_wheels",
    "saturate_wheels",
    "arc_step",
    "integrate_exact",
    "cart_dynamics",
    "error_matrices",
    "error_dynamics",
    "point_error_dynamics",
    "linearised_error_matrices",
]

TWO_PI = 2.0 * np.pi
#: below this |x| [rad], sin(x)/x is evaluated by its Taylor series 1 - x^2/6 + x^4/120
SINC_TAYLOR_TOL = 1e-4

Array = NDArray[np.float64]


class RefSample(NamedTuple):
    """State of the reference cart at time(s) t, what every reference's ``sample(t)`` returns.

    The planner's references and the simulator's reference carts all sample to it.  Each field is
    a float for a scalar t, else an array shaped like t.
    """

    x: Any  # [m] mid-axle x_r
    y: Any  # [m] mid-axle y_r
    theta: Any  # [rad] theta_r, wrapped to (-pi, pi]
    v: Any  # [m/s] signed translational velocity v_r
    omega: Any  # [rad/s] omega_r = theta_r dot
    a: Any  # [m/s^2] v_r dot
    alpha: Any  # [rad/s^2] omega_r dot


def _f(a: ArrayLike) -> Array:
    return np.asarray(a, dtype=float)


def wrap_angle(a: ArrayLike) -> Array | float:
    """Wrap angles to (-pi, pi].

    The one angle wrap of the package (the planner, the tracker and the simulators use it).

    Parameters
    ----------
    a : array_like, shape (N,)
        Angles [rad].

    Returns
    -------
    ndarray, shape (N,), or float
        ``a`` modulo 2 pi in (-pi, pi]; ``pi`` and ``-pi`` both map to ``pi``; angles already in
        (-pi, pi] are returned bit-for-bit.  A scalar argument gives a Python ``float`` (JSON-ready).
    """
    a = _f(a)
    r = np.pi - np.mod(np.pi - a, TWO_PI)
    # np.mod may round up to exactly 2*pi for arguments just above pi
    r = np.where(r <= -np.pi, r + TWO_PI, r)
    w = np.where((a > -np.pi) & (a <= np.pi), a, r)
    return float(w) if w.ndim == 0 else w


def sinc(x: ArrayLike) -> Array:
    """``sin(x) / x`` (unnormalised), equal to 1 at 0 and accurate to machine precision near 0.

    Below :data:`SINC_TAYLOR_TOL` the Taylor series is used (its truncation error there is below
    1e-18, relative); measured against a 60-digit reference over |x| in [1e-12, 3]: relative
    error <= 0.5 eps below the guard, <= 1 eps above it.

    Parameters
    ----------
    x : array_like, shape (N,)
        Argument [rad].
    """
    x = _f(x)
    small = np.abs(x) < SINC_TAYLOR_TOL
    safe = np.where(small, 1.0, x)
    x2 = x * x
    return np.where(small, 1.0 - x2 / 6.0 + x2 * x2 / 120.0, np.sin(safe) / safe)


def cosc(x: ArrayLike) -> Array:
    """``(cos(x) - 1) / x``, 0 at 0: ``-2 sin^2(x/2) / x`` (no cancellation), its series near 0.

    The half-angle form keeps full precision just above the guard, where ``(cos x - 1) / x`` loses
    up to 1e-8 (relative) to cancellation at x = 1e-4.  Measured against a 60-digit reference over
    |x| in [1e-12, 3]: relative error <= 2 eps.

    Parameters
    ----------
    x : array_like, shape (N,)
        Argument [rad].
    """
    x = _f(x)
    small = np.abs(x) < SINC_TAYLOR_TOL  # series there: sin^2(x/2) would underflow for tiny x
    safe = np.where(small, 1.0, x)
    s = np.sin(0.5 * safe)
    return np.where(small, x * (-0.5 + x * x / 24.0), -2.0 * s * s / safe)


def controlled_point(x: ArrayLike, y: ArrayLike, theta: ArrayLike, d: ArrayLike) -> tuple[Array, Array]:
    """World coordinates [m] of ``N = M + d * i_M`` for the mid-axle pose ``(x, y, theta)``."""
    theta = _f(theta)
    return _f(x) + d * np.cos(theta), _f(y) + d * np.sin(theta)


def tracking_error(
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    x_r: ArrayLike,
    y_r: ArrayLike,
    theta_r: ArrayLike,
    d: ArrayLike = 0.0,
) -> tuple[Array, Array, Array]:
    """Error state X = (e_x, e_y, e_theta) of §5.1 between the cart and the reference cart.

    Parameters
    ----------
    x, y, theta : array_like, shape (N,)
        Cart mid-axle pose [m, m, rad].
    x_r, y_r, theta_r : array_like, shape (N,)
        Reference cart mid-axle pose [m, m, rad].
    d : float or array_like
        Signed offset of the controlled point N along i_M [m] (the same on both carts).

    Returns
    -------
    e_x, e_y : ndarray, shape (N,)
        Coordinates [m] of N->N_r in the cart frame F_M.
    e_theta : ndarray, shape (N,)
        ``wrap(theta - theta_r)`` [rad].
    """
    theta = _f(theta)
    theta_r = _f(theta_r)
    c, s = np.cos(theta), np.sin(theta)
    px = _f(x_r) + d * np.cos(theta_r) - (_f(x) + d * c)
    py = _f(y_r) + d * np.sin(theta_r) - (_f(y) + d * s)
    return c * px + s * py, -s * px + c * py, wrap_angle(theta - theta_r)


def point_error(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike, x_o: ArrayLike, y_o: ArrayLike, d: ArrayLike = 0.0
) -> tuple[Array, Array]:
    """Point-stabilisation error of §4: coordinates [m] of N->O in F_M.

    Parameters
    ----------
    x, y, theta : array_like, shape (N,)
        Cart mid-axle pose [m, m, rad].
    x_o, y_o : array_like, shape (N,)
        Target point O [m].
    d : float or array_like
        Signed offset of N along i_M [m].
    """
    theta = _f(theta)
    c, s = np.cos(theta), np.sin(theta)
    px = _f(x_o) - (_f(x) + d * c)
    py = _f(y_o) - (_f(y) + d * s)
    return c * px + s * py, -s * px + c * py


def wheels_from_twist(v: ArrayLike, omega: ArrayLike, r: float, R: float) -> tuple[Array, Array]:
    """Wheel speeds from the twist, the inverse of the wheel map (4).

    Parameters
    ----------
    v : array_like, shape (N,)
        Translational velocity of M along i_M [m/s].
    omega : array_like, shape (N,)
        Angular velocity [rad/s].
    r : float
        Wheel radius [m].
    R : float
        Half axle (half the distance between the wheels) [m].

    Returns
    -------
    wheel_right, wheel_left : ndarray, shape (N,)
        ``q1_dot`` (right) and ``q2_dot`` (left) [rad/s].
    """
    v, omega = _f(v), _f(omega)
    return (v + R * omega) / r, (v - R * omega) / r


def twist_from_wheels(
    wheel_right: ArrayLike, wheel_left: ArrayLike, r: float, R: float
) -> tuple[Array, Array]:
    """Twist ``(v [m/s], omega [rad/s])`` from the wheel speeds [rad/s] by the wheel map (4)."""
    q1, q2 = _f(wheel_right), _f(wheel_left)
    return 0.5 * r * (q1 + q2), 0.5 * r / R * (q1 - q2)


def saturate_wheels(
    v: ArrayLike, omega: ArrayLike, r: float, R: float, max_wheel_speed: float | None
) -> tuple[Array, Array]:
    """Scale the twist so that neither wheel exceeds ``max_wheel_speed`` [rad/s].

    Both wheels are scaled by the same factor, so the commanded curvature ``omega / v`` is kept.
    ``max_wheel_speed=None`` means no limit.

    Returns
    -------
    v, omega : ndarray, shape (N,)
        Saturated twist [m/s, rad/s].
    """
    v, omega = _f(v), _f(omega)
    if max_wheel_speed is None:
        return v, omega
    if not (max_wheel_speed > 0.0 and np.isfinite(max_wheel_speed)):
        raise ValueError(f"max_wheel_speed must be a positive finite number [rad/s], got {max_wheel_speed!r}")
    q1, q2 = wheels_from_twist(v, omega, r, R)
    peak = np.maximum(np.abs(q1), np.abs(q2))
    scale = np.where(peak > max_wheel_speed, max_wheel_speed / np.where(peak > 0.0, peak, 1.0), 1.0)
    return v * scale, omega * scale


def arc_step(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike, sigma: ArrayLike, phi: ArrayLike
) -> tuple[Array, Array, Array]:
    """Exact pose after travelling along an arc: the one arc step of the package.

    The mid-axle point moves a signed arc length ``sigma`` while the heading turns by ``phi``
    (curvature ``phi / sigma`` held constant; ``sigma = 0`` turns on the spot, ``phi = 0`` is a
    straight segment).  The displacement is the chord ``sigma sinc(phi / 2)`` along the mean
    heading ``theta + phi / 2``, exact for any ``phi``.

    Parameters
    ----------
    x, y, theta : array_like, shape (N,)
        Start pose [m, m, rad].
    sigma : array_like, shape (N,)
        Signed arc length travelled by M [m] (negative backwards).
    phi : array_like, shape (N,)
        Heading change [rad].

    Returns
    -------
    x, y, theta : ndarray, shape (N,)
        End pose [m, m, rad]; the heading is ``theta + phi``, NOT wrapped (the planner keeps
        continuous headings; :func:`integrate_exact` wraps).
    """
    theta = _f(theta)
    half = 0.5 * _f(phi)
    chord = _f(sigma) * sinc(half)
    mid = theta + half
    return _f(x) + chord * np.cos(mid), _f(y) + chord * np.sin(mid), theta + 2.0 * half


def integrate_exact(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: ArrayLike
) -> tuple[Array, Array, Array]:
    """Exact motion of the mid-axle pose under a twist held for ``dt`` [s] (an arc or a segment).

    :func:`arc_step` with ``sigma = v dt``, ``phi = omega dt``.

    Parameters
    ----------
    x, y, theta : array_like, shape (N,)
        Start pose [m, m, rad].
    v, omega : array_like, shape (N,)
        Held twist [m/s, rad/s].
    dt : float or array_like, shape (N,)
        Duration [s].

    Returns
    -------
    x, y, theta : ndarray, shape (N,)
        Pose after ``dt`` [m, m, rad], theta wrapped to (-pi, pi].
    """
    dt = _f(dt)
    x1, y1, th1 = arc_step(x, y, theta, _f(v) * dt, _f(omega) * dt)
    return x1, y1, wrap_angle(th1)


def cart_dynamics(t: float, state: ArrayLike, u: ArrayLike, params: dict[str, Any] | None = None) -> Array:
    """World-frame kinematics of M: ``d/dt (x, y, theta) = (v cos theta, v sin theta, omega)``.

    Parameters
    ----------
    t : float
        Time [s] (unused; the model is time-invariant).
    state : array_like, shape (3,) or (3, N)
        ``(x, y, theta)`` [m, m, rad].
    u : array_like, shape (2,) or (2, N)
        ``(v, omega)`` [m/s, rad/s].
    params : dict, optional
        Unused.
    """
    state, u = _f(state), _f(u)
    theta = state[2]
    return np.stack([u[0] * np.cos(theta), u[0] * np.sin(theta), u[1] * np.ones_like(theta)])


def error_matrices(X: ArrayLike, v_r: ArrayLike, omega_r: ArrayLike, d: float = 0.0) -> tuple[Array, Array]:
    """Matrices A(X, t) (18) and B(X) (19) of the error dynamics (17).

    Parameters
    ----------
    X : array_like, shape (3,) or (3, N)
        Error state ``(e_x, e_y, e_theta)`` [m, m, rad].
    v_r, omega_r : array_like
        Reference velocities at time t [m/s, rad/s].
    d : float
        Offset of N [m].

    Returns
    -------
    A : ndarray, shape (3, 3) or (3, 3, N)
    B : ndarray, shape (3, 2) or (3, 2, N)
    """
    X = _f(X)
    e_x, e_y, e_t = X[0], X[1], X[2]
    v_r = _f(v_r) + 0.0 * e_x
    omega_r = _f(omega_r) + 0.0 * e_x
    h1 = v_r * cosc(e_t) + d * omega_r * sinc(e_t)  # (21)
    h2 = d * omega_r * cosc(e_t) - v_r * sinc(e_t)  # (22)
    z = np.zeros_like(e_x)
    one = np.ones_like(e_x)
    A = np.array([[z, omega_r, h1], [-omega_r, z, h2], [z, z, z]])
    B = np.array([[-one, e_y], [z, -(d + e_x)], [z, one]])
    return A, B


def error_dynamics(t: float, X: ArrayLike, U: ArrayLike, params: dict[str, Any]) -> Array:
    """Error dynamics (17)-(22): ``X_dot = A(X, t) X + B(X) U``.

    Parameters
    ----------
    t : float
        Time [s] (the reference velocities are taken from ``params``).
    X : array_like, shape (3,) or (3, N)
        ``(e_x, e_y, e_theta)`` [m, m, rad].
    U : array_like, shape (2,) or (2, N)
        ``(v_tilde, theta_tilde_dot) = (v - v_r, omega - omega_r)`` [m/s, rad/s] (20).
    params : dict
        ``v_r`` [m/s], ``omega_r`` [rad/s] (values at t, float or shape (N,)), ``d`` [m] (default 0).

    Returns
    -------
    ndarray, shape (3,) or (3, N)
    """
    X, U = _f(X), _f(U)
    A, B = error_matrices(X, params["v_r"], params["omega_r"], float(params.get("d", 0.0)))
    return np.einsum("ij...,j...->i...", A, X) + np.einsum("ij...,j...->i...", B, U)


def point_error_dynamics(t: float, X: ArrayLike, U: ArrayLike, params: dict[str, Any] | None = None) -> Array:
    """Point-stabilisation dynamics (11)-(12): ``d/dt (e_x, e_y) = (-v + e_y omega, -(d + e_x) omega)``.

    ``X`` shape (2,) or (2, N) [m]; ``U = (v, omega)`` [m/s, rad/s]; ``params["d"]`` [m].
    """
    X, U = _f(X), _f(U)
    d = float((params or {}).get("d", 0.0))
    return np.stack([-U[0] + X[1] * U[1], -(d + X[0]) * U[1]])


def linearised_error_matrices(v_r: float, omega_r: float, d: float = 0.0) -> tuple[Array, Array]:
    """A(0, t) and B(0) of the linearisation (23) about X = 0, U = 0 for given reference velocities.

    Returns
    -------
    A0 : ndarray, shape (3, 3)
        ``[[0, omega_r, d omega_r], [-omega_r, 0, -v_r], [0, 0, 0]]``.
    B0 : ndarray, shape (3, 2)
        ``[[-1, 0], [0, -d], [0, 1]]``.
    """
    A0 = np.array([[0.0, omega_r, d * omega_r], [-omega_r, 0.0, -v_r], [0.0, 0.0, 0.0]])
    B0 = np.array([[-1.0, 0.0], [0.0, -d], [0.0, 1.0]])
    return A0, B0
