"""Offline closed-loop simulator of the cart (pure numpy): RK4 or zero-order hold, vectorised over carts.

The world-frame kinematics ``d/dt (x, y, theta) = (v cos theta, v sin theta, omega)`` of the mid-axle
point are integrated at step ``dt`` [s]:

- ``control_period=None`` (default): a continuous-time loop; the law is evaluated at every RK4 stage
  (the reference sampled at the stage time), so the run converges to the exact closed loop at O(dt^4);
- ``control_period=m*dt``: a sampled loop as a real tracker runs it; the command is computed every
  ``control_period`` and held in between (zero-order hold), and the motion under the held command is
  integrated exactly (:func:`control.kinematics.integrate_exact`, arcs and segments).

The cart is a :class:`control.cart.CartParams` (r, R, wheel limit; default
:data:`control.cart.UNLIMITED_CART`, no limit as in the paper) and the controlled point's offset is
the law's ``d``.  Wheel saturation (``max_wheel_speed``) is applied to every command, keeping its
curvature.  All state arrays have shape ``(N,)``: N carts are simulated at once against the same
reference.

References are duck-typed: any object with ``.duration`` [s] and ``.sample(t)`` returning a sample
with fields ``x, y, theta, v, omega`` (the planner's references qualify).
:class:`~offline.references.ConstantReference` and :class:`~offline.references.ParkReference` are in
:mod:`offline.references`; a point-stabilisation law takes a :class:`~offline.references.PointTarget`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.cart import UNLIMITED_CART, CartParams
from control.kinematics import (
    integrate_exact,
    point_error,
    saturate_wheels,
    tracking_error,
    wheels_from_twist,
    wrap_angle,
)
from control.laws import Law, LawError, LawKind
from offline.references import PointTarget, Reference

__all__ = [
    "COLUMNS",
    "SimResult",
    "SimulationError",
    "StopCondition",
    "PERIOD_TOL",
    "simulate",
]

Array = NDArray[np.float64]

#: the CSV / result columns, in order (the first 14 are fixed by the scenario format)
COLUMNS: tuple[str, ...] = (
    "t",  # [s]
    "x",  # [m] cart mid-axle pose
    "y",  # [m]
    "theta",  # [rad]
    "x_r",  # [m] reference mid-axle pose (NaN for a point target)
    "y_r",  # [m]
    "theta_r",  # [rad]
    "v_r",  # [m/s] reference velocities (NaN for a point target)
    "omega_r",  # [rad/s]
    "v",  # [m/s] applied (saturated) command
    "omega",  # [rad/s]
    "e_x",  # [m] the law's error state X
    "e_y",  # [m]
    "e_theta",  # [rad]
    "wheel_right",  # [rad/s] applied wheel speed q1_dot
    "wheel_left",  # [rad/s] applied wheel speed q2_dot
    "stopped",  # [-] 1 once a stop condition has latched, else 0
)
#: control_period must be an integer multiple of dt within this relative tolerance
PERIOD_TOL = 1e-9


class SimulationError(ValueError):
    """The closed loop could not be simulated (bad arguments, or a law failed at some time)."""


@dataclass(frozen=True)
class StopCondition:
    """Stop a cart (command 0 from then on) once its mid-axle pose is within tolerance of ``goal``.

    Parameters
    ----------
    goal : (x, y, theta)
        [m, m, rad].
    position_tol : float
        Distance of M to the goal point [m].
    angle_tol : float
        ``|wrap(theta - theta_goal)|`` [rad].
    """

    goal: tuple[float, float, float]
    position_tol: float
    angle_tol: float

    def reached(self, x: Array, y: Array, theta: Array) -> Array:
        """Boolean mask, shape (N,), of the carts within tolerance."""
        gx, gy, gth = self.goal
        return (np.hypot(x - gx, y - gy) <= self.position_tol) & (
            np.abs(wrap_angle(theta - gth)) <= self.angle_tol
        )


@dataclass
class SimResult:
    """A simulated run: ``data[name]`` has shape (n+1,) for ``t`` and (n+1, N) for the others."""

    data: dict[str, Array] = field(default_factory=dict)
    stop_time: Array | None = None  # [s] per cart, NaN where the stop condition never latched

    @property
    def t(self) -> Array:
        return self.data["t"]

    def __getitem__(self, name: str) -> Array:
        return self.data[name]

    @property
    def n_carts(self) -> int:
        return int(self.data["x"].shape[1])

    def table(self, cart: int = 0) -> Array:
        """The run of one cart as an array of shape (n+1, len(COLUMNS)), columns in :data:`COLUMNS`."""
        cols = [self.data["t"]] + [self.data[c][:, cart] for c in COLUMNS[1:]]
        return np.column_stack(cols)


def _check_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise SimulationError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise SimulationError(f"{name} must be a positive finite number, got {value!r}")
    return value


def simulate(
    pose0: ArrayLike,
    law: Law,
    reference: Reference | PointTarget,
    cart: CartParams | None = None,
    *,
    duration: float,
    dt: float,
    control_period: float | None = None,
    stop: StopCondition | None = None,
) -> SimResult:
    """Simulate the closed loop of ``law`` from ``pose0``.

    Parameters
    ----------
    pose0 : array_like, shape (3,) or (3, N)
        Initial mid-axle pose(s) ``(x, y, theta)`` [m, m, rad].
    law : Law
        From :func:`control.catalogue.make_law`; its ``d`` [m] is the offset of the controlled point.
    reference : Reference or PointTarget
        A reference cart for a tracking law, a :class:`PointTarget` for a point law.
    cart : control.cart.CartParams, optional
        Wheel radius, half axle and wheel limit; default :data:`control.cart.UNLIMITED_CART`
        (:data:`control.cart.DEFAULT_CART`'s wheels, no limit).
    duration : float
        Simulated time [s]; the run has ``n = ceil(duration / dt)`` steps (rows at ``k dt``).
    dt : float
        Integration step [s].
    control_period : float, optional
        Sampling period of the command [s], an integer multiple of ``dt``; None = continuous.
    stop : StopCondition, optional
        Latching stop: a cart within tolerance gets the command (0, 0) from then on.

    Returns
    -------
    SimResult

    Raises
    ------
    SimulationError
        Invalid arguments, or the law failed at some time (the message gives the time).
    """
    cart = UNLIMITED_CART if cart is None else cart
    duration = _check_positive("duration", duration)
    dt = _check_positive("dt", dt)
    if dt > duration:
        raise SimulationError(f"dt ({dt:g} s) must not exceed duration ({duration:g} s)")
    n = max(1, math.ceil(duration / dt - 1e-9))
    hold = None
    if control_period is not None:
        control_period = _check_positive("control_period", control_period)
        ratio = control_period / dt
        hold = round(ratio)
        if hold < 1 or abs(ratio - hold) > PERIOD_TOL * max(1.0, ratio):
            raise SimulationError(
                f"control_period ({control_period:g} s) must be an integer multiple of dt ({dt:g} s)"
            )
    point = law.kind is LawKind.POINT
    if point != isinstance(reference, PointTarget):
        raise SimulationError(
            f"law {law.name} is a {law.kind.value} law: it needs "
            + ("a point target" if point else "a reference cart, not a point target")
        )

    pose0 = np.asarray(pose0, dtype=float)
    if pose0.ndim == 1:
        pose0 = pose0[:, None]
    if pose0.shape[0] != 3 or pose0.ndim != 2 or not np.all(np.isfinite(pose0)):
        raise SimulationError(f"pose0 must be finite with shape (3,) or (3, N), got shape {pose0.shape}")
    N = pose0.shape[1]
    x, y, th = pose0[0].copy(), pose0[1].copy(), wrap_angle(pose0[2])
    d, r, R, wmax = law.d, cart.wheel_radius, cart.half_axle, cart.max_wheel_speed
    stopped = np.zeros(N, dtype=bool)
    stop_time = np.full(N, np.nan)

    out = {c: np.empty((n + 1, N)) for c in COLUMNS[1:]}
    t_grid = np.arange(n + 1) * dt
    nan = np.full(N, np.nan)

    def errors(t: float, x: Array, y: Array, th: Array) -> tuple[Any, ...]:
        if point:
            e_x, e_y = point_error(x, y, th, reference.x, reference.y, d)
            return e_x, e_y, np.zeros(N), None
        ref = reference.sample(t)
        e_x, e_y, e_t = tracking_error(x, y, th, ref.x, ref.y, ref.theta, d)
        return e_x, e_y, e_t, ref

    def command(t: float, x: Array, y: Array, th: Array) -> tuple[Array, Array, tuple[Any, ...]]:
        e = errors(t, x, y, th)
        try:
            if point:
                v, w = law(e[0], e[1])
            else:
                v, w = law(e[0], e[1], e[2], e[3].v, e[3].omega)
        except LawError as exc:
            raise SimulationError(f"at t = {t:.6g} s: {exc}") from None
        v, w = saturate_wheels(v, w, r, R, wmax)
        if stop is not None:
            v, w = np.where(stopped, 0.0, v), np.where(stopped, 0.0, w)
        return np.broadcast_to(v, (N,)), np.broadcast_to(w, (N,)), e

    def record(k: int, v: Array, w: Array, e: tuple[Any, ...]) -> None:
        out["x"][k], out["y"][k], out["theta"][k] = x, y, th
        ref = e[3]
        if ref is None:
            for c in ("x_r", "y_r", "theta_r", "v_r", "omega_r"):
                out[c][k] = nan
        else:
            out["x_r"][k], out["y_r"][k], out["theta_r"][k] = ref.x, ref.y, ref.theta
            out["v_r"][k], out["omega_r"][k] = ref.v, ref.omega
        out["v"][k], out["omega"][k] = v, w
        out["e_x"][k], out["e_y"][k], out["e_theta"][k] = e[0], e[1], e[2]
        out["wheel_right"][k], out["wheel_left"][k] = wheels_from_twist(v, w, r, R)
        out["stopped"][k] = stopped

    def latch(t: float) -> None:
        if stop is not None:
            new = stop.reached(x, y, th) & ~stopped
            stop_time[new] = t
            stopped[new] = True

    latch(0.0)
    v_hold = w_hold = None
    for k in range(n + 1):
        t = k * dt
        if hold is None:
            v1, w1, e = command(t, x, y, th)
            record(k, v1, w1, e)
            if k == n:
                break
            # RK4 with the law evaluated at every stage
            c1, s1 = np.cos(th), np.sin(th)
            k1 = (v1 * c1, v1 * s1, w1)
            xs, ys, ts = x + 0.5 * dt * k1[0], y + 0.5 * dt * k1[1], th + 0.5 * dt * k1[2]
            v2, w2, _ = command(t + 0.5 * dt, xs, ys, ts)
            k2 = (v2 * np.cos(ts), v2 * np.sin(ts), w2)
            xs, ys, ts = x + 0.5 * dt * k2[0], y + 0.5 * dt * k2[1], th + 0.5 * dt * k2[2]
            v3, w3, _ = command(t + 0.5 * dt, xs, ys, ts)
            k3 = (v3 * np.cos(ts), v3 * np.sin(ts), w3)
            xs, ys, ts = x + dt * k3[0], y + dt * k3[1], th + dt * k3[2]
            v4, w4, _ = command(t + dt, xs, ys, ts)
            k4 = (v4 * np.cos(ts), v4 * np.sin(ts), w4)
            x = x + dt / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            y = y + dt / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            th = wrap_angle(th + dt / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]))
        else:
            if k % hold == 0:
                v_hold, w_hold, e = command(t, x, y, th)
            else:
                e = errors(t, x, y, th)
                if stop is not None:  # a cart that latched mid-period stops at once
                    v_hold, w_hold = np.where(stopped, 0.0, v_hold), np.where(stopped, 0.0, w_hold)
            record(k, v_hold, w_hold, e)
            if k == n:
                break
            x, y, th = integrate_exact(x, y, th, v_hold, w_hold, dt)
        latch(t + dt)

    out["t"] = t_grid
    checked = ("x", "y", "theta", "v", "omega", "e_x", "e_y", "e_theta")
    if not all(np.all(np.isfinite(out[c])) for c in checked):
        raise SimulationError("the closed loop diverged (non-finite state); reduce dt or the gains")
    return SimResult(data={"t": t_grid, **{c: out[c] for c in COLUMNS[1:]}}, stop_time=stop_time)
