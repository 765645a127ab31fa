"""The control laws of Samson & Ait-Abderrahim (1991): (13), (14), (25), general LQ, (26), (28).

Pure numpy/scipy calculators, vectorised over N carts (arrays of shape ``(N,)``, scalars broadcast),
and :class:`Law`, the callable ``law(e_x, e_y, e_theta, v_r, omega_r) -> (v, omega)`` that
:func:`control.catalogue.make_law` builds after checking a law's conditions once.

Every law returns the *absolute* command ``(v [m/s], omega [rad/s])``.  The tilde laws (25), LQ and
(26) compute ``U = (v_tilde, theta_tilde_dot)`` of (20) and return ``v = v_r + v_tilde``,
``omega = omega_r + theta_tilde_dot``.  Point laws (13), (14) use the point error of §4 and ignore
``e_theta``, ``v_r`` and ``omega_r``.

Linear laws in a time-varying reference (``eq25``, ``lq``)
----------------------------------------------------------
Both are designed on the linearisation (23) for *constant* reference velocities.  ``make_law``
offers two modes, chosen by the gains:

- fixed design point: ``eq25`` with gain ``"v_r"``, ``lq`` with gains ``"v_r"`` and ``"omega_r"``;
  the gain matrix K is computed once (conditions checked at construction) and applied whatever the
  current reference velocities are (a plain ``U = K X``);
- gain scheduling (default, no design point given): K is recomputed at the *current* ``(v_r,
  omega_r)`` of each cart, with an LRU cache of :data:`LQ_CACHE_SIZE` design points, so a constant
  reference solves the Riccati equation once.  A sample where the design conditions fail (the
  reference at rest, or ``omega_r != 0`` for ``eq25``) raises :class:`LawConditionError` naming the
  condition; use a fixed design point, or ``eq28``, for references that stop.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from control.kinematics import cosc, linearised_error_matrices, sinc

__all__ = [
    "LQ_CACHE_SIZE",
    "REST_TOL",
    "Law",
    "LawConditionError",
    "LawError",
    "LawInputError",
    "LawKind",
    "eq13",
    "eq14",
    "eq25",
    "eq26",
    "eq28",
    "eq25_gain",
    "lq",
    "lq_gain",
]

Array = NDArray[np.float64]

#: |v_r| [m/s] and |omega_r| [rad/s] at or below this count as zero in the design conditions
REST_TOL = 1e-9
#: closed-loop eigenvalues of A0 + B0 K must have real part below -STABILITY_MARGIN [1/s]
STABILITY_MARGIN = 1e-9
#: tolerance on the symmetry and semi-definiteness of Q and R (relative to their norm)
MATRIX_TOL = 1e-9
#: number of (v_r, omega_r) design points an LQ law keeps in its cache when gain scheduling
LQ_CACHE_SIZE = 4096


class LawKind(enum.Enum):
    """What a law regulates."""

    TRACKING = "tracking"  #: the error state X = (x, y, theta_tilde) to a moving reference cart
    POINT = "point"  #: the position of N to a fixed point O


class LawError(ValueError):
    """Base of the errors of :mod:`control.laws`."""


class LawConditionError(LawError):
    """A law's spec, gains or preconditions do not hold.

    Attributes
    ----------
    law : str
        The law's name (or ``"spec"`` when the name itself is wrong).
    condition : str
        The condition that failed, e.g. ``"d != 0"`` or ``"k4^2 < k5"``.
    """

    def __init__(self, law: str, condition: str, detail: str = "") -> None:
        self.law = law
        self.condition = condition
        msg = f"{law}: condition {condition} does not hold"
        super().__init__(f"{msg}: {detail}" if detail else msg)


class LawInputError(LawError):
    """A law was called with a non-finite error state or reference velocity."""




def _f(a: ArrayLike) -> Array:
    return np.asarray(a, dtype=float)


# --------------------------------------------------------------------------------------------------
# Pure calculators.  No validation here: make_law checks the conditions once.
# --------------------------------------------------------------------------------------------------


def eq13(e_x: ArrayLike, e_y: ArrayLike, k1: float, k2: float) -> tuple[Array, Array]:
    """Law (13): point stabilisation of the mid-axle point (d = 0), ``U = (k1 x, k2 y)``.

    Parameters
    ----------
    e_x, e_y : array_like, shape (N,)
        Coordinates of M->O in F_M [m].
    k1 : float
        Gain [1/s], > 0.
    k2 : float
        Gain [1/(m s)], != 0.

    Returns
    -------
    v, omega : ndarray, shape (N,)
        Command [m/s, rad/s].
    """
    return k1 * _f(e_x), k2 * _f(e_y)


def eq14(e_x: ArrayLike, e_y: ArrayLike, k1: float, k2: float, d: float) -> tuple[Array, Array]:
    """Law (14): point stabilisation of N (d != 0), ``U = (k1 x, sign(d) k2 y)``.

    ``||X||`` decays exponentially at a rate of at least ``min(k1, k2 |d|)``.

    Parameters
    ----------
    e_x, e_y : array_like, shape (N,)
        Coordinates of N->O in F_M [m].
    k1 : float
        Gain [1/s], > 0.
    k2 : float
        Gain [1/(m s)], > 0.
    d : float
        Offset of N [m], != 0.
    """
    return k1 * _f(e_x), math.copysign(k2, d) * _f(e_y)


def eq25_gain(v_r: float) -> Array:
    """Gain matrix K of law (25): ``[[1, 0, 0], [0, sign(v_r), -sqrt(1 + 2 |v_r|)]]``, shape (2, 3).

    It is the LQ gain of (23) for d = 0, constant ``v_r != 0`` [m/s], ``omega_r = 0``, Q = R = I.
    """
    return np.array([[1.0, 0.0, 0.0], [0.0, math.copysign(1.0, v_r), -math.sqrt(1.0 + 2.0 * abs(v_r))]])


def eq25(
    e_x: ArrayLike,
    e_y: ArrayLike,
    e_theta: ArrayLike,
    v_r: ArrayLike,
    omega_r: ArrayLike = 0.0,
    v_design: float | None = None,
) -> tuple[Array, Array]:
    """Law (25), the LQ tracker for d = 0, constant ``v_r != 0``, ``theta_r_dot = 0``.

    ``v_tilde = x``, ``theta_tilde_dot = sign(v_r) y - sqrt(1 + 2 |v_r|) theta_tilde``.

    Parameters
    ----------
    e_x, e_y, e_theta : array_like, shape (N,)
        Error state X [m, m, rad].
    v_r, omega_r : array_like, shape (N,)
        Current reference velocities [m/s, rad/s]; the command is ``(v_r + v_tilde, omega_r +
        theta_tilde_dot)``.
    v_design : float, optional
        Design velocity [m/s] of the gains; by default the current ``v_r`` (which must then be != 0).
    """
    v_r = _f(v_r)
    vd = v_r if v_design is None else _f(v_design)
    e_x, e_y, e_theta = _f(e_x), _f(e_y), _f(e_theta)
    theta_tilde_dot = np.sign(vd) * e_y - np.sqrt(1.0 + 2.0 * np.abs(vd)) * e_theta
    return v_r + e_x, _f(omega_r) + theta_tilde_dot


def _check_matrix(law: str, name: str, M: Any, n: int, definite: bool) -> Array:
    try:
        A = np.asarray(M, dtype=float)
    except (TypeError, ValueError):
        raise LawConditionError(law, f"{name} is a {n}x{n} matrix of numbers", f"got {M!r}") from None
    if A.shape == (n,):
        A = np.diag(A)
    if A.shape != (n, n):
        raise LawConditionError(law, f"{name} is {n}x{n} (or its diagonal)", f"shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise LawConditionError(law, f"{name} is finite")
    scale = max(1.0, float(np.max(np.abs(A))))
    if np.max(np.abs(A - A.T)) > MATRIX_TOL * scale:
        raise LawConditionError(law, f"{name} symmetric")
    eig_min = float(np.min(np.linalg.eigvalsh(0.5 * (A + A.T))))
    if definite and eig_min <= MATRIX_TOL * scale:
        raise LawConditionError(law, f"{name} positive definite", f"smallest eigenvalue {eig_min:g}")
    if not definite and eig_min < -MATRIX_TOL * scale:
        raise LawConditionError(law, f"{name} positive semi-definite", f"smallest eigenvalue {eig_min:g}")
    return 0.5 * (A + A.T)


def lq_gain(v_r: float, omega_r: float, d: float, Q: ArrayLike, R: ArrayLike) -> Array:
    """LQ gain K (shape (2, 3)) of the linearisation (23) for constant ``(v_r, omega_r)``.

    Minimises ``J = integral(X' Q X + U' R U) dt`` for ``X_dot = A0 X + B0 U`` with ``U = K X``,
    ``K = -R^-1 B0' P`` and P the stabilising solution of the continuous-time algebraic Riccati
    equation (:func:`scipy.linalg.solve_continuous_are`).

    Parameters
    ----------
    v_r : float
        Reference translational velocity [m/s].
    omega_r : float
        Reference angular velocity [rad/s]; ``v_r`` and ``omega_r`` must not both be zero.
    d : float
        Offset of N [m].
    Q : array_like, shape (3, 3) or (3,)
        State weight, symmetric positive semi-definite (a vector is its diagonal).
    R : array_like, shape (2, 2) or (2,)
        Command weight, symmetric positive definite.

    Raises
    ------
    LawConditionError
        The reference is at rest (the pair (A0, B0) is then not controllable), a weight is invalid,
        or the Riccati equation has no stabilising solution.
    """
    Qm = _check_matrix("lq", "Q", Q, 3, definite=False)
    Rm = _check_matrix("lq", "R", R, 2, definite=True)
    for name, val in (("v_r", v_r), ("omega_r", omega_r), ("d", d)):
        if not math.isfinite(float(val)):
            raise LawConditionError("lq", f"{name} finite", f"got {val!r}")
    if abs(v_r) <= REST_TOL and abs(omega_r) <= REST_TOL:
        raise LawConditionError(
            "lq", "v_r and omega_r not both zero", "the linearisation (23) at rest is not controllable"
        )
    A0, B0 = linearised_error_matrices(float(v_r), float(omega_r), float(d))
    try:
        P = scipy.linalg.solve_continuous_are(A0, B0, Qm, Rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise LawConditionError("lq", "(A0, Q^1/2) detectable", f"no Riccati solution: {exc}") from None
    K = -np.linalg.solve(Rm, B0.T @ P)
    eig = np.linalg.eigvals(A0 + B0 @ K)
    if not (np.all(np.isfinite(K)) and np.max(eig.real) < -STABILITY_MARGIN):
        raise LawConditionError(
            "lq", "(A0, Q^1/2) detectable", f"closed-loop eigenvalues {np.round(eig, 6).tolist()} not stable"
        )
    return K


def lq(
    e_x: ArrayLike, e_y: ArrayLike, e_theta: ArrayLike, v_r: ArrayLike, omega_r: ArrayLike, K: ArrayLike
) -> tuple[Array, Array]:
    """Linear tracker (24): ``U = K X``, returned as the absolute command ``(v_r + U0, omega_r + U1)``.

    Parameters
    ----------
    e_x, e_y, e_theta : array_like, shape (N,)
        Error state X [m, m, rad].
    v_r, omega_r : array_like, shape (N,)
        Reference velocities [m/s, rad/s].
    K : array_like, shape (2, 3) or (N, 2, 3)
        Gain matrix (see :func:`lq_gain`).
    """
    K = _f(K)
    e_x, e_y, e_theta = _f(e_x), _f(e_y), _f(e_theta)
    if K.ndim == 2:
        u0 = K[0, 0] * e_x + K[0, 1] * e_y + K[0, 2] * e_theta
        u1 = K[1, 0] * e_x + K[1, 1] * e_y + K[1, 2] * e_theta
    else:
        u0 = K[..., 0, 0] * e_x + K[..., 0, 1] * e_y + K[..., 0, 2] * e_theta
        u1 = K[..., 1, 0] * e_x + K[..., 1, 1] * e_y + K[..., 1, 2] * e_theta
    return _f(v_r) + u0, _f(omega_r) + u1


def eq26(
    e_x: ArrayLike,
    e_y: ArrayLike,
    e_theta: ArrayLike,
    v_r: ArrayLike,
    omega_r: ArrayLike,
    k1: float,
    k2: float,
    k3: float,
    k4: float,
    k5: float,
    k6: float,
    d: float = 0.0,
) -> tuple[Array, Array]:
    """The nonlinear family (26) (left-hand sides ``theta_tilde_dot = h_theta`` and ``v_tilde``).

    ``h_theta = -(k3/k2) th - (k1/k2) h2 (y + d th) + (k6/k2) x``,
    ``v_tilde = k3 k5 x + (2 k3 k4 + h1 + k6) th + ((1 - k1) y - k1 d th)(h_theta + omega_r)``,
    with ``th = theta_tilde`` and h1, h2 of (21), (22).  Along the closed loop
    ``V = (x^2 + k1 (y + d th)^2 + k2 th^2) / 2`` has ``V_dot = -k3 (k5 x^2 + 2 k4 x th + th^2) <= 0``.

    Parameters
    ----------
    e_x, e_y, e_theta : array_like, shape (N,)
        Error state X [m, m, rad].
    v_r, omega_r : array_like, shape (N,)
        Reference velocities [m/s, rad/s].
    k1, k2, k3, k5 : float
        Gains, > 0; ``k4 >= 0`` with ``k4^2 < k5``; ``k6`` any real.
    d : float
        Offset of N [m].

    Returns
    -------
    v, omega : ndarray, shape (N,)
        Absolute command ``(v_r + v_tilde, omega_r + h_theta)`` [m/s, rad/s].
    """
    x, y, th = _f(e_x), _f(e_y), _f(e_theta)
    v_r, omega_r = _f(v_r), _f(omega_r)
    s, c = sinc(th), cosc(th)
    h1 = v_r * c + d * omega_r * s  # (21)
    h2 = d * omega_r * c - v_r * s  # (22)
    h_theta = -(k3 / k2) * th - (k1 / k2) * h2 * (y + d * th) + (k6 / k2) * x
    v_tilde = (
        k3 * k5 * x + (2.0 * k3 * k4 + h1 + k6) * th + ((1.0 - k1) * y - k1 * d * th) * (h_theta + omega_r)
    )
    return v_r + v_tilde, omega_r + h_theta


def eq28(
    e_x: ArrayLike,
    e_y: ArrayLike,
    e_theta: ArrayLike,
    v_r: ArrayLike,
    omega_r: ArrayLike,
    g1: float,
    g2: float,
    g3: float,
) -> tuple[Array, Array]:
    """Law (28), refcart's default tracker (d = 0).

    ``v = v_r cos(th) + g1 x``, ``omega = omega_r - g3 th + g2 v_r (sin(th)/th) y``.
    It is (26) with the choice (27) and ``g1 = k3 k5``, ``g2 = 1/k2``, ``g3 = k3/k2``; along the closed
    loop ``V = x^2 + y^2 + th^2/g2`` has ``V_dot = -2 (g1 x^2 + (g3/g2) th^2) <= 0``.

    Parameters
    ----------
    e_x, e_y, e_theta : array_like, shape (N,)
        Error state X [m, m, rad].
    v_r, omega_r : array_like, shape (N,)
        Reference velocities [m/s, rad/s].
    g1 : float
        Gain [1/s], > 0.
    g2 : float
        Gain [1/m^2], > 0.
    g3 : float
        Gain [1/s], > 0.
    """
    x, y, th = _f(e_x), _f(e_y), _f(e_theta)
    v_r = _f(v_r)
    return v_r * np.cos(th) + g1 * x, _f(omega_r) - g3 * th + g2 * v_r * sinc(th) * y


# --------------------------------------------------------------------------------------------------
# Facade
# --------------------------------------------------------------------------------------------------

LawFn = Callable[[Array, Array, Array, Array, Array], tuple[Array, Array]]


@dataclass(frozen=True)
class Law:
    """A validated control law: ``law(e_x, e_y, e_theta, v_r, omega_r) -> (v, omega)``.

    Attributes
    ----------
    name : str
        ``"eq13"``, ``"eq14"``, ``"eq25"``, ``"lq"``, ``"eq26"`` or ``"eq28"``.
    kind : LawKind
        ``POINT`` (13, 14) or ``TRACKING``.
    gains : dict
        The gains in use (the spec's, completed with :data:`DEFAULT_GAINS`).
    d : float
        Offset of the controlled point N [m].
    """

    name: str
    kind: LawKind
    gains: Mapping[str, Any]
    d: float
    _fn: LawFn = field(repr=False, compare=False)

    def __call__(
        self,
        e_x: ArrayLike,
        e_y: ArrayLike,
        e_theta: ArrayLike = 0.0,
        v_r: ArrayLike = 0.0,
        omega_r: ArrayLike = 0.0,
    ) -> tuple[Array, Array]:
        """Absolute command ``(v [m/s], omega [rad/s])``, arrays of the broadcast shape (N,).

        Raises
        ------
        LawInputError
            An argument is NaN or infinite.
        LawConditionError
            A gain-scheduled linear law meets a sample where its design conditions fail.
        """
        args = [_f(a) for a in (e_x, e_y, e_theta, v_r, omega_r)]
        total = args[0] + args[1] + args[2] + args[3] + args[4]  # broadcast shape; NaN/Inf propagate
        if not np.isfinite(total).all():
            for name, a in zip(("e_x", "e_y", "e_theta", "v_r", "omega_r"), args, strict=True):
                if not np.isfinite(a).all():
                    raise LawInputError(f"{self.name}: {name} is not finite")
            raise LawInputError(f"{self.name}: inputs too large (their sum overflows)")
        v, omega = self._fn(*args)
        if np.shape(v) != total.shape or np.shape(omega) != total.shape:
            v, omega = np.broadcast_to(v, total.shape).copy(), np.broadcast_to(omega, total.shape).copy()
        if not np.isfinite(v + omega).all():
            raise LawInputError(f"{self.name}: the command overflowed (inputs too large)")
        return v, omega
