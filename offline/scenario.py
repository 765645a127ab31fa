"""Scenario files for the offline simulator: strict parsing, running, and CSV output.

A scenario is a JSON object::

    {"cart": {"pose": [0.0, -1.0, 2.5], "d": 0.0, "wheel_radius": 0.05, "half_axle": 0.2,
              "max_wheel_speed": null},
     "law": {"name": "eq28", "gains": {"g1": 1.0, "g2": 1.0, "g3": 1.5}},
     "reference": {"kind": "constant", "pose": [0.0, 0.0, 0.0], "v": 1.0, "omega": 0.0},
     "duration": 20.0, "dt": 0.01, "control_period": null}

Required: ``cart.pose``, ``law.name``, ``reference`` and ``duration``.  Defaults: ``cart.d`` 0 [m]
(the law's controlled-point offset), ``cart.wheel_radius`` and ``cart.half_axle`` those of
:data:`control.cart.DEFAULT_CART` (0.05 m, 0.2 m), ``cart.max_wheel_speed`` null (unlimited, as in
the paper) [rad/s], ``law.gains`` the law's defaults, ``dt`` 0.01 [s], ``control_period`` null
(continuous) [s].  Reference kinds:

- ``constant``: ``pose`` [m, m, rad], ``v`` [m/s], ``omega`` [rad/s] (default 0);
- ``point``: ``target`` [m, m] (for eq13/eq14);
- ``park``: ``goal`` [m, m, rad], ``amplitude`` [m], ``period`` [s], optional ``tolerance``
  [m, rad] (the cart stops once its pose is that close to the goal);
- ``trajectory``: ``file``, a planned trajectory JSON (relative paths are relative to the scenario
  file), rebuilt by ``planner.reference.codec.from_json``.

Unknown keys and bad values raise :class:`ScenarioError` whose message names the key.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from control.cart import DEFAULT_CART, CartParams
from control.catalogue import make_law
from control.laws import Law, LawConditionError, LawKind
from offline.references import ConstantReference, ParkReference, PointTarget
from offline.simulate import COLUMNS, SimResult, StopCondition, simulate

__all__ = [
    "MAX_STEPS",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
    "run_scenario",
    "write_csv",
]

#: a scenario may not ask for more integration steps than this (duration / dt)
MAX_STEPS = 2_000_000

_TOP = {"cart", "law", "reference", "duration", "dt", "control_period"}
_CART = {"pose", "d", "wheel_radius", "half_axle", "max_wheel_speed"}
_LAW = {"name", "gains"}
_REF: dict[str, tuple[set[str], set[str]]] = {  # kind -> (required, optional) keys besides "kind"
    "constant": ({"pose", "v"}, {"omega"}),
    "point": ({"target"}, set()),
    "park": ({"goal", "amplitude", "period"}, {"tolerance"}),
    "trajectory": ({"file"}, set()),
}


class ScenarioError(ValueError):
    """A scenario file is unreadable or invalid; the message names the file and the key."""


@dataclass(frozen=True)
class Scenario:
    """A validated scenario."""

    pose0: tuple[float, float, float]  # initial mid-axle pose [m, m, rad]
    cart: CartParams  # r, R, wheel limit (None = unlimited)
    law: Law  # carries d [m], the controlled point's offset (the scenario's cart.d)
    reference: Any  # a reference cart (ConstantReference, ParkReference, planner reference) or a PointTarget
    reference_kind: str
    duration: float  # [s]
    dt: float  # [s]
    control_period: float | None  # [s]
    stop: StopCondition | None
    source: str  # file name, for messages


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number(v: Any, key: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if not _is_number(v):
        raise ScenarioError(f"{key}: must be a number, got {json.dumps(v)}")
    v = float(v)
    if not math.isfinite(v):
        raise ScenarioError(f"{key}: must be finite, got {v}")
    if positive and not v > 0.0:
        raise ScenarioError(f"{key}: must be > 0, got {v:g}")
    if nonneg and v < 0.0:
        raise ScenarioError(f"{key}: must be >= 0, got {v:g}")
    return v


def _vector(v: Any, key: str, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != n:
        raise ScenarioError(f"{key}: must be a list of {n} numbers {what}, got {json.dumps(v)}")
    return tuple(_number(a, f"{key}[{i}]") for i, a in enumerate(v))


def _object(v: Any, key: str, allowed: set[str], required: set[str]) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise ScenarioError(f"{key}: must be an object, got {json.dumps(v)}")
    prefix = f"{key}." if key else ""
    unknown = sorted(set(v) - allowed)
    if unknown:
        raise ScenarioError(f"{prefix}{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})")
    missing = sorted(required - set(v))
    if missing:
        raise ScenarioError(f"{prefix}{missing[0]}: missing required key")
    return v


def _json_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


def _read_json(path: Path) -> Any:
    """The JSON document in ``path`` (NaN and Infinity refused); :class:`ScenarioError` naming the file."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        return json.loads(text, parse_constant=_json_constant)
    except ValueError as exc:
        raise ScenarioError(f"{path} is not valid JSON: {exc}") from None


def _reference(ref: Any, base: Path) -> tuple[str, Any, StopCondition | None]:
    if not isinstance(ref, Mapping):
        raise ScenarioError(f"reference: must be an object, got {json.dumps(ref)}")
    kind = ref.get("kind")
    if kind not in _REF:
        raise ScenarioError(f"reference.kind: must be one of {', '.join(_REF)}, got {json.dumps(kind)}")
    required, optional = _REF[kind]
    _object(ref, "reference", required | optional | {"kind"}, required)
    if kind == "constant":
        pose = _vector(ref["pose"], "reference.pose", 3, "[x, y, theta]")
        v = _number(ref["v"], "reference.v")
        omega = _number(ref.get("omega", 0.0), "reference.omega")
        return kind, ConstantReference(pose, v, omega), None
    if kind == "point":
        tx, ty = _vector(ref["target"], "reference.target", 2, "[x, y]")
        return kind, PointTarget(tx, ty), None
    if kind == "park":
        goal = _vector(ref["goal"], "reference.goal", 3, "[x, y, theta]")
        amplitude = _number(ref["amplitude"], "reference.amplitude", positive=True)
        period = _number(ref["period"], "reference.period", positive=True)
        stop = None
        if ref.get("tolerance") is not None:
            tol_m, tol_rad = _vector(ref["tolerance"], "reference.tolerance", 2, "[metres, radians]")
            if not (tol_m > 0.0 and tol_rad > 0.0):
                raise ScenarioError(f"reference.tolerance: both entries must be > 0, got {[tol_m, tol_rad]}")
            stop = StopCondition(goal, tol_m, tol_rad)
        return kind, ParkReference(goal, amplitude, period), stop
    # trajectory
    name = ref["file"]
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"reference.file: must be a file name, got {json.dumps(name)}")
    path = Path(name) if Path(name).is_absolute() else base / name
    try:
        doc = _read_json(path)
    except ScenarioError as exc:
        raise ScenarioError(f"reference.file: {exc}") from None
    try:
        from planner.reference import codec
    except ImportError as exc:
        raise ScenarioError(f"reference.file: the planner is not available: {exc}") from None
    try:
        reference = codec.from_json(doc)
    except Exception as exc:  # noqa: BLE001 - any planner error becomes a message naming the key
        raise ScenarioError(f"reference.file: {path} is not a valid trajectory: {exc}") from None
    return kind, reference, None


def parse_scenario(doc: Any, base: str | os.PathLike[str] = ".", source: str = "scenario") -> Scenario:
    """Validate a scenario document (already parsed JSON).

    Parameters
    ----------
    doc : object
        The JSON document.
    base : path
        Directory that relative trajectory file names are resolved against.
    source : str
        Name used in messages.

    Raises
    ------
    ScenarioError
        The first problem found, as ``"<key>: <problem>"``.
    """
    top = _object(doc, "", _TOP, {"cart", "law", "reference", "duration"})
    c = _object(top["cart"], "cart", _CART, {"pose"})
    pose0 = _vector(c["pose"], "cart.pose", 3, "[x, y, theta]")
    d = _number(c.get("d", 0.0), "cart.d")
    r = _number(c.get("wheel_radius", DEFAULT_CART.wheel_radius), "cart.wheel_radius", positive=True)
    R = _number(c.get("half_axle", DEFAULT_CART.half_axle), "cart.half_axle", positive=True)
    wmax = c.get("max_wheel_speed")
    wmax = None if wmax is None else _number(wmax, "cart.max_wheel_speed", positive=True)
    cart = CartParams(wheel_radius=r, half_axle=R, max_wheel_speed=wmax)

    lspec = _object(top["law"], "law", _LAW, {"name"})
    if "gains" in lspec and not isinstance(lspec["gains"], Mapping):
        raise ScenarioError(f"law.gains: must be an object, got {json.dumps(lspec['gains'])}")
    try:
        law = make_law(dict(lspec), d=d)
    except LawConditionError as exc:
        key = "law.name" if exc.law == "spec" else "law.gains"
        if "d = 0" in exc.condition or "d != 0" in exc.condition:
            key = "cart.d"
        raise ScenarioError(f"{key}: {exc}") from None

    kind, reference, stop = _reference(top["reference"], Path(base))
    if (law.kind is LawKind.POINT) != (kind == "point"):
        need = "reference.kind 'point'" if law.kind is LawKind.POINT else "a moving reference (not 'point')"
        raise ScenarioError(f"reference.kind: law {law.name} is a {law.kind.value} law and needs {need}")

    duration = _number(top["duration"], "duration", positive=True)
    dt = _number(top.get("dt", 0.01), "dt", positive=True)
    if dt > duration:
        raise ScenarioError(f"dt: must not exceed duration ({duration:g} s), got {dt:g}")
    if duration / dt > MAX_STEPS:
        raise ScenarioError(f"dt: duration / dt = {duration / dt:.3g} steps exceeds the limit of {MAX_STEPS}")
    cp = top.get("control_period")
    if cp is not None:
        cp = _number(cp, "control_period", positive=True)
        ratio = cp / dt
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
            raise ScenarioError(f"control_period: must be an integer multiple of dt ({dt:g} s), got {cp:g}")
    return Scenario(pose0, cart, law, reference, kind, duration, dt, cp, stop, source)


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a scenario file; every problem raises :class:`ScenarioError` naming it."""
    p = Path(path)
    doc = _read_json(p)
    try:
        return parse_scenario(doc, base=p.parent, source=str(p))
    except ScenarioError as exc:
        raise ScenarioError(f"{p}: {exc}") from None


def run_scenario(sc: Scenario) -> SimResult:
    """Simulate a scenario (raises :class:`offline.simulate.SimulationError` if the loop fails)."""
    return simulate(
        np.array(sc.pose0),
        sc.law,
        sc.reference,
        sc.cart,
        duration=sc.duration,
        dt=sc.dt,
        control_period=sc.control_period,
        stop=sc.stop,
    )


def write_csv(result: SimResult, path: str | os.PathLike[str], cart: int = 0) -> None:
    """Write one cart's run as CSV (header :data:`offline.simulate.COLUMNS`), atomically."""
    p = Path(path)
    table = result.table(cart)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent if str(p.parent) else ".")
    try:
        with os.fdopen(fd, "w") as fh:
            np.savetxt(fh, table, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.12g")
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
