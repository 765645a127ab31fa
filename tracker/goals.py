"""The goal factory: a decoded :class:`wire.payloads.Reference` becomes a ready-to-run :class:`Goal`.

:class:`GoalFactory` does, off the control loop (in the Zenoh callback that receives the
reference), everything a goal needs before the tick only swaps it in: the law (built by
:func:`control.catalogue.make_law`, at the reference's ``d`` or the catalogue's
:func:`~control.catalogue.default_d`, cached so that carts sharing a law share one object and are
evaluated in one call), the parking parameters, the planner reference rebuilt from its JSON (or a
parking reference built around the goal), the arc-length table of a path and the first window of
reference samples.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control import catalogue, laws
from control import kinematics as kin
from wire.errors import ProtocolError
from wire.payloads import DEFAULT_PARK, Reference
from wire.states import GoalState, Mode

__all__ = ["Event", "Goal", "GoalFactory", "PARK_MIN_AMPLITUDE", "PARK_SHRINK_GAIN", "RETIMED", "is_retimed"]

#: detail of the status of a goal whose reference a higher revision replaced in place (tracker.core)
RETIMED = "re-timed (rev {rev})"


def is_retimed(detail: str | None) -> bool:
    """Whether a status detail is :data:`RETIMED`'s (a re-timed goal's repeated state is news)."""
    return bool(detail) and detail.startswith(RETIMED.split("{", 1)[0])

#: parking: target amplitude = PARK_SHRINK_GAIN * error, never below PARK_MIN_AMPLITUDE [m]
PARK_SHRINK_GAIN = 4.0
PARK_MIN_AMPLITUDE = 0.03  # [m]
#: samples of the arc-length table of a path: one per ARC_TABLE_DT [s], within ARC_TABLE_SIZE
ARC_TABLE_DT = 0.02  # [s]
ARC_TABLE_SIZE = (2, 2000)  # [-] fewest, most samples


@dataclass
class Goal:
    """One accepted goal (owned by the loop thread once applied)."""

    goal_id: str
    robot: str
    mode: Mode
    t0: float  # [s] UNIX stamp of reference time 0
    goal: tuple[float, float, float]  # [m, m, rad]
    tolerance: tuple[float, float]  # [m, rad]
    law: Any  # control.laws.Law
    law_id: int  # [-] index in GoalFactory.law_by_id
    d: float  # [m]
    ref: Any = None  # planner reference (trajectory or parking), None for point
    park: dict = field(default_factory=dict)  # parking parameters for the parking phase
    duration: float = math.inf  # [s]
    length: float = 0.0  # [m] path length
    s_t: np.ndarray | None = None  # [s] times of the arc-length table, shape (K,)
    s_s: np.ndarray | None = None  # [m] arc length travelled at s_t, shape (K,)
    amplitude: float | None = None  # [m] last parking amplitude (window refilled when it changes)
    window: tuple[float, Any] | None = None  # first reference window (t_from [s], RefSample), see RefBank
    length0: float = 0.0  # [m] path length before the first re-timing (0: never re-timed)
    retimed: int = 0  # [-] re-timings after holds (tracker.hold)
    rev: int = 0  # [-] revision of the reference (wire.payloads.Reference.rev): a higher one replaces it


@dataclass
class Event:
    """A status transition produced by a tick."""

    robot: str
    goal_id: str | None
    state: GoalState
    reason: str | None = None
    detail: str | None = None


class GoalFactory:
    """Build goals from references; thread-safe (references arrive on Zenoh threads).

    Parameters
    ----------
    tracking_law, point_law : dict
        Default law specs ``{"name", "gains"}`` for path/park and for point goals.
    park_amplitude : float
        [m] default parking amplitude.
    bank : tracker.refbank.RefBank
        Only its geometry (``dt``, ``width``, ``offsets``) is read: the first window of each goal is
        sampled to fit it.
    reference_from_json, parking_factory : callable, optional
        Planner reference from its JSON, and ``parking_factory(goal, amplitude=, shrink=,
        shrink_gain=, min_amplitude=)``; default :func:`planner.reference.codec.from_json` and
        :meth:`planner.reference.parking.ParkingReference.within_limits`.
    """

    def __init__(self, tracking_law: dict, point_law: dict, park_amplitude: float, bank: Any,
                 reference_from_json: Callable[[dict], Any] | None = None,
                 parking_factory: Callable[..., Any] | None = None,
                 clock: Callable[[], float] = time.time):
        if reference_from_json is None or parking_factory is None:
            from planner.reference.codec import from_json as rfj
            from planner.reference.parking import ParkingReference

            reference_from_json = reference_from_json or rfj
            parking_factory = parking_factory or ParkingReference.within_limits
        self.tracking_law = tracking_law
        self.point_law = point_law
        self.park_amplitude = park_amplitude
        self.bank = bank
        self._ref_from_json = reference_from_json
        self._parking = parking_factory
        self._clock = clock
        self._lock = threading.Lock()
        self._laws: dict[tuple, tuple[int, Any]] = {}
        self.law_by_id: list[Any] = []  # [law_id] -> control.laws.Law

    def law(self, spec: dict, d: float) -> tuple[int, Any]:
        """``(law_id, law)`` for ``spec`` at offset ``d`` [m]: one object per (name, gains, d)."""
        key = (spec["name"], json.dumps(spec.get("gains") or {}, sort_keys=True), float(d))
        hit = self._laws.get(key)
        if hit is None:
            law = catalogue.make_law({"name": spec["name"], "gains": spec.get("gains") or {}}, d)
            with self._lock:
                hit = self._laws.setdefault(key, (len(self.law_by_id), law))
                if hit[1] is law:
                    self.law_by_id.append(law)
        return hit

    def make(self, robot: str, ref: Reference) -> Goal:
        """The goal of reference ``ref`` received on the key of ``robot``.

        Raises
        ------
        ProtocolError, ValueError, TypeError, KeyError
            The reference is not for ``robot``, its law is unknown, of the wrong kind or fails its
            conditions (:class:`control.laws.LawConditionError` is a ValueError), or its trajectory
            does not rebuild.
        """
        if ref.robot != robot:
            raise ProtocolError("robot", f"message for {ref.robot!r} published on the key of {robot!r}")
        mode = Mode(ref.mode)
        spec = ref.law or (self.point_law if mode == Mode.POINT else self.tracking_law)
        want = laws.LawKind.POINT if mode == Mode.POINT else laws.LawKind.TRACKING
        name = spec.get("name") if isinstance(spec, dict) else None
        d = ref.d if ref.d is not None else catalogue.default_d(name)
        law_id, law = self.law(spec, d)
        if law.kind != want:
            raise ProtocolError("law.name", f"{spec['name']!r} is a {law.kind.name.lower()} law; mode "
                                            f"{mode.value!r} needs a {want.name.lower()} law")
        park = {**DEFAULT_PARK, "amplitude": self.park_amplitude, **(ref.park or {})}
        goal = Goal(goal_id=ref.goal_id, robot=robot, mode=mode, t0=ref.t0,
                    goal=(ref.goal[0], ref.goal[1], float(kin.wrap_angle(ref.goal[2]))),
                    tolerance=ref.tolerance, law=law, law_id=law_id, d=d, park=park, rev=ref.rev)
        if mode == Mode.PATH:
            goal.ref = self._ref_from_json(ref.trajectory)
            self._arc_table(goal)
        elif mode == Mode.PARK:
            goal.ref = self._ref_from_json(ref.trajectory) if ref.trajectory else self.parking_reference(goal)
        if goal.ref is not None:  # sample the first window here, off the loop thread
            bank = self.bank
            back = (hash(goal.goal_id) % 1000) / 1000.0 * 0.5 * (bank.width - 1) * bank.dt
            t_from = max(self._clock() - goal.t0, 0.0) - 5 * bank.dt - back
            goal.window = (t_from, goal.ref.sample(t_from + bank.offsets))
        return goal

    @staticmethod
    def _arc_table(goal: Goal) -> None:
        """Duration, length and arc-length table s(t) of a path goal (for its progress)."""
        goal.duration = float(goal.ref.duration)
        if not math.isfinite(goal.duration) or goal.duration < 0:
            raise ProtocolError("trajectory", "a path trajectory needs a finite duration")
        goal.length = float(getattr(goal.ref, "length", 0.0))
        n = int(min(ARC_TABLE_SIZE[1], max(ARC_TABLE_SIZE[0], goal.duration / ARC_TABLE_DT)))
        ts = np.linspace(0.0, goal.duration, n)
        vs = np.abs(np.asarray(goal.ref.sample(ts).v, dtype=float))
        goal.s_t = ts
        goal.s_s = np.concatenate([[0.0], np.cumsum(0.5 * (vs[1:] + vs[:-1]) * np.diff(ts))])
        goal.length = float(goal.s_s[-1]) if goal.length <= 0 else goal.length

    def parking_reference(self, goal: Goal) -> Any:
        """The parking reference around ``goal.goal`` with ``goal.park`` (period None: the fastest the
        planner limits allow).  Raises ValueError or TypeError if it cannot be built."""
        park = goal.park
        min_amp = min(PARK_MIN_AMPLITUDE, park["amplitude"])
        if park.get("period") is None:
            return self._parking(goal.goal, amplitude=park["amplitude"], shrink=bool(park["shrink"]),
                                 shrink_gain=PARK_SHRINK_GAIN, min_amplitude=min_amp)
        from planner.reference.parking import ParkingReference

        return ParkingReference(goal.goal, park["amplitude"], park["period"], shrink=bool(park["shrink"]),
                                shrink_gain=PARK_SHRINK_GAIN, min_amplitude=min_amp)
