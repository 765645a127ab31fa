"""The law catalogue: one entry per control law of the paper, and :func:`make_law`, its facade.

Each :class:`LawInfo` says what a law is (its :class:`~control.laws.LawKind`), where its controlled
point N = M + d·i_M sits by default, which ``d`` it allows, which gains it takes, and whether a goal
whose reference comes to rest needs a fixed design point.  :func:`make_law` looks the name up in
:data:`LAWS` and calls that entry's builder, which checks the law's conditions once and returns a
:class:`~control.laws.Law`.  The service's goal validation and the tracker's goal factory both read
this table, so "eq13 means d = 0" is said here once.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from control.laws import (
    LQ_CACHE_SIZE,
    REST_TOL,
    Array,
    Law,
    LawConditionError,
    LawFn,
    LawKind,
    _check_matrix,
    eq13,
    eq14,
    eq25,
    eq25_gain,
    eq26,
    eq28,
    lq,
    lq_gain,
)

__all__ = [
    "DEFAULT_GAINS",
    "DEFAULT_POINT_D",
    "DEFAULT_TRACKING_D",
    "LAWS",
    "LAW_NAMES",
    "MATRIX_GAINS",
    "DRule",
    "LawInfo",
    "default_d",
    "make_law",
]

DEFAULT_POINT_D = 0.2  # [m] controlled point of eq14 when a goal leaves d out
DEFAULT_TRACKING_D = 0.0  # [m] controlled point of the tracking laws (eq28 assumes d = 0)


class DRule(enum.Enum):
    """The offset ``d`` [m] of the controlled point a law allows."""

    ZERO = "d = 0"
    NONZERO = "d != 0"
    ANY = "any d"


Builder = Callable[[dict[str, Any], float], tuple[LawFn, dict[str, Any]]]


@dataclass(frozen=True)
class LawInfo:
    """One law of the catalogue.

    Attributes
    ----------
    name : str
        The paper's equation number (``"eq28"``) or ``"lq"``.
    kind : LawKind
        ``POINT`` (section 4: stabilise a point) or ``TRACKING`` (section 5: follow a reference cart).
    default_d : float
        [m] offset of the controlled point when a goal gives none.
    d_rule : DRule
        Which offsets the law allows.
    why_d : str
        The reason for ``d_rule`` (quoted in the error).
    default_gains : dict
        Gains a spec may leave out, with their values.
    optional_gains : tuple of str
        Gains with no default: the fixed design point of the linear laws.
    matrix_gains : dict
        Gains that are square matrices: name -> side n (an n x n matrix or its n-diagonal).
    needs_design_point : bool
        True for the linear laws (25) and LQ: a reference that comes to rest (every planned and parking
        reference does) needs their fixed design point, since a gain scheduled on the current
        (v_r, omega_r) is undefined at rest (paper §5.2).
    build : callable
        ``build(gains, d) -> (fn, gains_in_use)``; raises :class:`LawConditionError`.
    """

    name: str
    kind: LawKind
    default_d: float
    d_rule: DRule
    why_d: str
    default_gains: Mapping[str, Any]
    build: Builder = field(repr=False, compare=False)
    optional_gains: tuple[str, ...] = ()
    matrix_gains: Mapping[str, int] = field(default_factory=dict)
    needs_design_point: bool = False

    def check_d(self, d: float) -> None:
        """Raise :class:`LawConditionError` when ``d`` [m] breaks :attr:`d_rule`."""
        if self.d_rule is DRule.ZERO and d != 0.0:
            raise LawConditionError(self.name, "d = 0", f"got d = {d:g} m; {self.why_d}")
        if self.d_rule is DRule.NONZERO and d == 0.0:
            raise LawConditionError(self.name, "d != 0", self.why_d)


def _number(law: str, gains: Mapping[str, Any], key: str) -> float:
    val = gains[key]
    if isinstance(val, bool) or not isinstance(val, int | float | np.integer | np.floating):
        raise LawConditionError(law, f"{key} is a number", f"got {val!r}")
    val = float(val)
    if not math.isfinite(val):
        raise LawConditionError(law, f"{key} finite", f"got {val!r}")
    return val


def _positive(law: str, gains: Mapping[str, Any], key: str) -> float:
    val = _number(law, gains, key)
    if not val > 0.0:
        raise LawConditionError(law, f"{key} > 0", f"got {val:g}")
    return val


def _fixed(K: Array) -> LawFn:
    def fn(e_x: Array, e_y: Array, e_theta: Array, v_r: Array, omega_r: Array) -> tuple[Array, Array]:
        return lq(e_x, e_y, e_theta, v_r, omega_r, K)

    return fn


def _scheduled_lq(Q: Array, R: Array, d: float) -> LawFn:
    @lru_cache(maxsize=LQ_CACHE_SIZE)
    def gain(v_r: float, omega_r: float) -> Array:
        return lq_gain(v_r, omega_r, d, Q, R)

    def fn(e_x: Array, e_y: Array, e_theta: Array, v_r: Array, omega_r: Array) -> tuple[Array, Array]:
        if v_r.ndim == 0 and omega_r.ndim == 0:
            return lq(e_x, e_y, e_theta, v_r, omega_r, gain(float(v_r), float(omega_r)))
        shape = np.broadcast_shapes(e_x.shape, v_r.shape, omega_r.shape)
        pairs = np.stack([np.broadcast_to(v_r, shape).ravel(), np.broadcast_to(omega_r, shape).ravel()], 1)
        uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
        Ks = np.stack([gain(float(a), float(b)) for a, b in uniq])[inverse.ravel()].reshape(*shape, 2, 3)
        return lq(e_x, e_y, e_theta, v_r, omega_r, Ks)

    return fn


def _scheduled_eq25(
    e_x: Array, e_y: Array, e_theta: Array, v_r: Array, omega_r: Array
) -> tuple[Array, Array]:
    if np.any(np.abs(v_r) <= REST_TOL):
        raise LawConditionError("eq25", "v_r != 0", "the reference cart is at rest at this sample")
    if np.any(np.abs(omega_r) > REST_TOL):
        raise LawConditionError("eq25", "theta_r_dot = 0", "use lq for a turning reference")
    return eq25(e_x, e_y, e_theta, v_r, omega_r)


# ------------------------------------------------------------------------------ per-law builders


def _build_eq13(gains: dict[str, Any], d: float) -> tuple[LawFn, dict[str, Any]]:
    k1 = _positive("eq13", gains, "k1")
    k2 = _number("eq13", gains, "k2")
    if k2 == 0.0:
        raise LawConditionError("eq13", "k2 != 0")
    return (lambda e_x, e_y, e_theta, v_r, omega_r: eq13(e_x, e_y, k1, k2)), gains


def _build_eq14(gains: dict[str, Any], d: float) -> tuple[LawFn, dict[str, Any]]:
    k1, k2 = _positive("eq14", gains, "k1"), _positive("eq14", gains, "k2")
    return (lambda e_x, e_y, e_theta, v_r, omega_r: eq14(e_x, e_y, k1, k2, d)), gains


def _build_eq25(gains: dict[str, Any], d: float) -> tuple[LawFn, dict[str, Any]]:
    if "v_r" not in gains:
        return _scheduled_eq25, gains
    v_design = _number("eq25", gains, "v_r")
    if abs(v_design) <= REST_TOL:
        raise LawConditionError("eq25", "v_r != 0", "the design velocity of (25) must not be zero")
    return _fixed(eq25_gain(v_design)), gains


def _build_lq(gains: dict[str, Any], d: float) -> tuple[LawFn, dict[str, Any]]:
    Q = _check_matrix("lq", "Q", gains["Q"], MATRIX_GAINS["lq"]["Q"], definite=False)
    R = _check_matrix("lq", "R", gains["R"], MATRIX_GAINS["lq"]["R"], definite=True)
    has_v, has_w = "v_r" in gains, "omega_r" in gains
    if has_v != has_w:
        raise LawConditionError("lq", "v_r and omega_r given together (a design point) or not at all")
    gains = {**gains, "Q": Q.tolist(), "R": R.tolist()}
    if has_v:
        return _fixed(lq_gain(_number("lq", gains, "v_r"), _number("lq", gains, "omega_r"), d, Q, R)), gains
    return _scheduled_lq(Q, R, d), gains


def _build_eq26(gains: dict[str, Any], d: float) -> tuple[LawFn, dict[str, Any]]:
    k1, k2, k3, k5 = (_positive("eq26", gains, k) for k in ("k1", "k2", "k3", "k5"))
    k4 = _number("eq26", gains, "k4")
    if k4 < 0.0:
        raise LawConditionError("eq26", "k4 >= 0", f"got {k4:g}")
    if not k4 * k4 < k5:
        raise LawConditionError("eq26", "k4^2 < k5", f"k4^2 = {k4 * k4:g}, k5 = {k5:g}")
    k6 = _number("eq26", gains, "k6")

    def fn(e_x: Array, e_y: Array, e_theta: Array, v_r: Array, omega_r: Array) -> tuple[Array, Array]:
        return eq26(e_x, e_y, e_theta, v_r, omega_r, k1, k2, k3, k4, k5, k6, d)

    return fn, gains


def _build_eq28(gains: dict[str, Any], d: float) -> tuple[LawFn, dict[str, Any]]:
    g1, g2, g3 = (_positive("eq28", gains, g) for g in ("g1", "g2", "g3"))
    return (lambda e_x, e_y, e_theta, v_r, omega_r: eq28(e_x, e_y, e_theta, v_r, omega_r, g1, g2, g3)), gains


_IDENTITY_Q = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
_IDENTITY_R = [[1.0, 0.0], [0.0, 1.0]]

#: the catalogue, in the paper's order
LAWS: dict[str, LawInfo] = {
    info.name: info
    for info in (
        LawInfo("eq13", LawKind.POINT, 0.0, DRule.ZERO,
                "(13) stabilises the mid-axle point; use eq14 for d != 0",
                {"k1": 1.0, "k2": 1.0}, _build_eq13),
        LawInfo("eq14", LawKind.POINT, DEFAULT_POINT_D, DRule.NONZERO,
                "(14) stabilises N = M + d i_M off the axle; use eq13 for d = 0",
                {"k1": 1.0, "k2": 1.0}, _build_eq14),
        LawInfo("eq25", LawKind.TRACKING, DEFAULT_TRACKING_D, DRule.ZERO,
                "(25) is the LQ gain for d = 0; use lq for d != 0",
                {}, _build_eq25, optional_gains=("v_r",), needs_design_point=True),
        LawInfo("lq", LawKind.TRACKING, DEFAULT_TRACKING_D, DRule.ANY, "",
                {"Q": _IDENTITY_Q, "R": _IDENTITY_R}, _build_lq, optional_gains=("v_r", "omega_r"),
                matrix_gains={"Q": 3, "R": 2}, needs_design_point=True),
        # the (27) choice that makes eq26 equal to eq28 with its defaults (g1 = k3 k5, g2 = 1/k2, g3 = k3/k2)
        LawInfo("eq26", LawKind.TRACKING, DEFAULT_TRACKING_D, DRule.ANY, "",
                {"k1": 1.0, "k2": 1.0, "k3": 1.5, "k4": 0.0, "k5": 2.0 / 3.0, "k6": 0.0}, _build_eq26),
        LawInfo("eq28", LawKind.TRACKING, DEFAULT_TRACKING_D, DRule.ZERO,
                "(28) is (26) with the choice (27), which sets d = 0; use eq26",
                {"g1": 1.0, "g2": 1.0, "g3": 1.5}, _build_eq28),
    )
}
LAW_NAMES: tuple[str, ...] = tuple(LAWS)
#: default gains of each law (used for the gains a spec leaves out)
DEFAULT_GAINS: dict[str, Mapping[str, Any]] = {n: info.default_gains for n, info in LAWS.items()}
#: gains that are square matrices, by law: name -> side n (an n x n matrix, or its diagonal of n numbers)
MATRIX_GAINS: dict[str, Mapping[str, int]] = {
    n: info.matrix_gains for n, info in LAWS.items() if info.matrix_gains
}


def default_d(name: str) -> float:
    """[m] default controlled-point offset of law ``name`` (:class:`LawConditionError` if unknown)."""
    info = LAWS.get(name)
    if info is None:
        raise LawConditionError("spec", f"name is one of {', '.join(LAW_NAMES)}", f"got {name!r}")
    return info.default_d


def make_law(spec: Mapping[str, Any], d: float | None = None) -> Law:
    """Build a validated law from ``{"name": ..., "gains": {...}}``.

    Gains left out take their :data:`DEFAULT_GAINS` value.  Gain names: eq13/eq14 ``k1, k2``; eq25
    optional ``v_r``; lq ``Q, R`` and optional ``v_r, omega_r``; eq26 ``k1 ... k6``; eq28 ``g1, g2,
    g3``.  See :mod:`control.laws` for the design-point / gain-scheduling modes of eq25 and lq.

    Parameters
    ----------
    spec : mapping
        ``name`` (one of :data:`LAW_NAMES`) and optional ``gains``.
    d : float or None
        Offset of the controlled point N [m]; None takes the law's :attr:`LawInfo.default_d`.

    Returns
    -------
    Law
        ``law(e_x, e_y, e_theta, v_r, omega_r) -> (v, omega)`` on arrays of shape (N,).

    Raises
    ------
    LawConditionError
        Unknown name or gain, a gain that is not a finite number, or a failed condition; the message
        names the condition (e.g. ``eq14: condition d != 0 does not hold``).
    """
    if not isinstance(spec, Mapping):
        raise LawConditionError("spec", "spec is an object with 'name' and 'gains'", f"got {spec!r}")
    extra = set(spec) - {"name", "gains"}
    if extra:
        raise LawConditionError("spec", "only the keys 'name' and 'gains'", f"unknown key(s) {sorted(extra)}")
    name = spec.get("name")
    info = LAWS.get(name) if isinstance(name, str) else None
    if info is None:
        raise LawConditionError("spec", f"name is one of {', '.join(LAW_NAMES)}", f"got {name!r}")
    given = spec.get("gains") or {}
    if not isinstance(given, Mapping):
        raise LawConditionError(name, "gains is an object", f"got {given!r}")
    allowed = set(info.default_gains) | set(info.optional_gains)
    unknown = set(given) - allowed
    if unknown:
        raise LawConditionError(
            name, f"gains among {', '.join(sorted(allowed)) or '(none)'}", f"unknown gain {sorted(unknown)}"
        )
    if d is None:
        d = info.default_d
    if isinstance(d, bool) or not isinstance(d, int | float | np.integer | np.floating) or not np.isfinite(d):
        raise LawConditionError(name, "d is a finite number [m]", f"got {d!r}")
    d = float(d)
    info.check_d(d)
    fn, gains = info.build({**info.default_gains, **given}, d)
    return Law(name=name, kind=info.kind, gains=dict(gains), d=d, _fn=fn)
