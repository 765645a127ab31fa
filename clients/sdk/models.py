"""Typed results of the SDK: frozen dataclasses built from the service's JSON.

Each model keeps the decoded JSON in ``raw`` so that fields added by a newer service are
never lost.  Units are SI throughout: metres, radians, seconds, UNIX-second stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class GoalState(StrEnum):
    """Life cycle of a goal (the tracker's states plus the service's own: ``waiting`` for traffic,
    ``aborted``)."""

    WAITING = "waiting"
    ACCEPTED = "accepted"
    EXECUTING = "executing"
    PARKING = "parking"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELED = "canceled"
    PREEMPTED = "preempted"
    ABORTED = "aborted"

    @property
    def terminal(self) -> bool:
        """True once the goal can no longer change."""
        return self in _TERMINAL


_TERMINAL = frozenset(
    {GoalState.SUCCEEDED, GoalState.FAILED, GoalState.CANCELED, GoalState.PREEMPTED, GoalState.ABORTED}
)


class GoalMode(StrEnum):
    """How a goal is reached: a planned path, the parking motion, or point stabilisation."""

    PATH = "path"
    PARK = "park"
    POINT = "point"


class Timing(StrEnum):
    """How a path goal's reference is timed."""

    CC = "cc"  # curvature-continuous (the default): the cart rests only at cusps and the goal
    RS_EXACT = "rs_exact"  # the paper's exact Reeds-Shepp path, at rest at every change of curvature


class Reversing(StrEnum):
    """Whether a path goal's cart may drive backwards."""

    ALLOWED = "allowed"  # reverse metres cost as much as forward ones, cusps are free
    PENALISED = "penalised"  # reverse_penalty per reverse metre, cusp_penalty per cusp
    FORBIDDEN = "forbidden"  # forward only (a goal with no forward path fails NO_PATH_FOUND)
    FORWARD_FIRST = "forward_first"  # forward wherever a forward path is found, else penalised
    QUICKEST = "quickest"  # the default: the least time cost of the best forward and penalised plans


def _state(value: Any) -> GoalState | str:
    try:
        return GoalState(value)
    except ValueError:
        return str(value)


def _float(value: Any, default: float | None = None) -> float | None:
    if value is None:
        return default
    try:
        out = float(value)
    except (TypeError, ValueError):
        return default
    return out if math.isfinite(out) else default


def _names(v: Any) -> tuple[str, ...] | None:
    """A list of robot ids, or None."""
    return tuple(str(x) for x in v) if isinstance(v, list) else None


def _triple(value: Any) -> tuple[float, float, float] | None:
    if isinstance(value, dict):
        value = [value.get("x"), value.get("y"), value.get("theta")]
    if not isinstance(value, list | tuple) or len(value) < 3:
        return None
    items = [_float(v) for v in value[:3]]
    if any(v is None for v in items):
        return None
    return (items[0], items[1], items[2])  # type: ignore[return-value]


def _first(d: dict[str, Any], *names: str, default: Any = None) -> Any:
    for name in names:
        if name in d and d[name] is not None:
            return d[name]
    return default


@dataclass(frozen=True)
class Progress:
    """How far a goal has come."""

    fraction: float | None  # [-] in [0, 1]
    distance_left: float | None  # [m]
    time_left: float | None  # [s]
    via_passed: int | None = None  # [-] a goal through vias: how many its reference has passed

    @classmethod
    def from_json(cls, d: Any) -> Progress | None:
        if not isinstance(d, dict):
            return None
        passed = d.get("via_passed")
        return cls(_float(d.get("fraction")), _float(d.get("distance_left")), _float(d.get("time_left")),
                   passed if isinstance(passed, int) and not isinstance(passed, bool) else None)


@dataclass(frozen=True)
class Goal:
    """A goal as recorded by the service."""

    id: str
    robot: str
    state: GoalState | str
    mode: GoalMode | str | None = None
    pose: tuple[float, float, float] | None = None  # [m, m, rad] goal pose
    reason: str | None = None
    detail: str | None = None
    progress: Progress | None = None
    created_at: float | None = None  # [s] UNIX
    updated_at: float | None = None  # [s] UNIX
    finished_at: float | None = None  # [s] UNIX
    trajectory: dict[str, Any] | None = None  # summary of the planned trajectory
    #: the service ended the goal (a cancel: ``DELETE`` answered 202) but its tracker has not confirmed the
    #: stop yet: the cart may still be driving it; the service sends the cancel again until it does
    cancel_pending: bool = False
    #: a YIELD goal (an idle cart sent aside out of another goal's way, or back): the goal it makes way for
    yield_for: str | None = None
    #: a goal waiting for traffic: the robots whose reservations it waits for (None otherwise)
    waiting_for: tuple[str, ...] | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def terminal(self) -> bool:
        """True once the goal can no longer change."""
        return isinstance(self.state, GoalState) and self.state.terminal

    @property
    def stopped(self) -> bool:
        """True once the goal is over and its tracker confirmed it (no cancel pending)."""
        return self.terminal and not self.cancel_pending

    @property
    def planning(self) -> dict[str, Any] | None:
        """The planning options of a path goal as the service planned it (``timing``, ``reversing``,
        ``reverse_penalty`` [-], ``cusp_penalty`` [m]; defaults filled in), None for park and point goals."""
        p = (self.trajectory or {}).get("planning")
        return p if isinstance(p, dict) else None

    @property
    def via(self) -> list[dict[str, Any]]:
        """A path goal through vias: where its reference passes each (``pose``, ``tolerance``,
        ``heading`` [rad], ``t`` [s], ``s`` [m], ``error`` [m], ``v`` [m/s]); empty otherwise."""
        v = (self.trajectory or {}).get("via")
        return [p for p in v if isinstance(p, dict)] if isinstance(v, list) else []

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Goal:
        mode = d.get("mode")
        try:
            mode = GoalMode(mode) if mode is not None else None
        except ValueError:
            pass
        return cls(
            id=str(_first(d, "id", "goal_id", default="")),
            robot=str(d.get("robot", "")),
            state=_state(d.get("state")),
            mode=mode,
            pose=_triple(_first(d, "pose", "goal")),
            reason=d.get("reason"),
            detail=d.get("detail"),
            progress=Progress.from_json(d.get("progress")),
            created_at=_float(_first(d, "created_at", "created")),
            updated_at=_float(_first(d, "updated_at", "updated")),
            finished_at=_float(_first(d, "finished_at", "ended_at", "finished")),
            trajectory=d.get("trajectory") if isinstance(d.get("trajectory"), dict) else None,
            cancel_pending=d.get("cancel_pending") is True,
            yield_for=d["yield_for"] if isinstance(d.get("yield_for"), str) else None,
            waiting_for=_names(d.get("waiting_for")),
            raw=d,
        )


@dataclass(frozen=True)
class GoalPage:
    """One page of ``GET /v1/goals``."""

    items: list[Goal]
    total: int | None = None
    limit: int | None = None
    offset: int | None = None
    next_offset: int | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, d: Any) -> GoalPage:
        if isinstance(d, list):
            return cls([Goal.from_json(g) for g in d], total=len(d), raw={"items": d})
        items = [Goal.from_json(g) for g in _first(d, "items", "goals", default=[])]
        total = d.get("total")
        limit = d.get("limit")
        offset = d.get("offset")
        nxt = d.get("next_offset")
        if nxt is None and isinstance(total, int) and isinstance(offset, int) and offset + len(items) < total:
            nxt = offset + len(items)
        return cls(items, total, limit, offset, nxt, raw=d)


@dataclass(frozen=True)
class Robot:
    """A robot seen by the service through Zenoh liveliness."""

    id: str
    online: bool
    pose: tuple[float, float, float] | None = None  # [m, m, rad]
    v: float | None = None  # [m/s]
    omega: float | None = None  # [rad/s]
    goal_id: str | None = None  # current goal
    goal_state: str | None = None
    last_seen: float | None = None  # [s] UNIX stamp of the latest pose
    paused: bool = False  # held where it stands until resumed (Refcart.pause)
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Robot:
        pose_src = d.get("pose")
        v = omega = None
        if isinstance(pose_src, dict):
            v, omega = _float(pose_src.get("v")), _float(pose_src.get("omega"))
        goal = _first(d, "current_goal", "goal")
        goal_id = d.get("goal_id")
        goal_state = d.get("goal_state")
        if isinstance(goal, dict):
            goal_id = goal_id or _first(goal, "id", "goal_id")
            goal_state = goal_state or goal.get("state")
        elif isinstance(goal, str):
            goal_id = goal_id or goal
        online = d.get("online")
        if online is None:
            online = d.get("state", d.get("status")) == "online"
        return cls(
            id=str(_first(d, "id", "robot", "name", default="")),
            online=bool(online),
            pose=_triple(pose_src),
            v=_float(d.get("v"), v),
            omega=_float(d.get("omega"), omega),
            goal_id=goal_id,
            goal_state=goal_state,
            last_seen=_float(_first(d, "last_seen", "pose_t", "t")),
            paused=d.get("paused") is True,
            raw=d,
        )


@dataclass(frozen=True)
class TrajectorySamples:
    """Samples of a goal's reference trajectory; arrays as lists of equal length N."""

    t: list[float]  # [s] since the reference's t0
    x: list[float]  # [m]
    y: list[float]  # [m]
    theta: list[float]  # [rad]
    v: list[float]  # [m/s]
    omega: list[float]  # [rad/s]
    cusps: list[int]  # indices where v changes sign
    duration: float | None = None  # [s]
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrajectorySamples:
        src = d.get("samples", d)
        if isinstance(src, list):  # list of per-sample dicts
            cols = {k: [s.get(k) for s in src] for k in ("t", "x", "y", "theta", "v", "omega")}
        else:
            cols = {k: list(src.get(k) or []) for k in ("t", "x", "y", "theta", "v", "omega")}
        n = len(cols["x"])
        for k, col in cols.items():
            if len(col) != n:
                cols[k] = (col + [0.0] * n)[:n]
            cols[k] = [_float(c, 0.0) for c in cols[k]]
        cusps = d.get("cusps")
        if not isinstance(cusps, list):
            cusps = cusp_indices(cols["v"])
        return cls(cols["t"], cols["x"], cols["y"], cols["theta"], cols["v"], cols["omega"],
                   [int(c) for c in cusps if isinstance(c, int | float)], _float(d.get("duration")), raw=d)


def cusp_indices(v: list[float], eps: float = 1e-6) -> list[int]:
    """Indices of the samples where the speed ``v`` [m/s] changes sign (the path's cusps)."""
    out: list[int] = []
    sign = 0
    for i, vi in enumerate(v):
        s = 1 if vi > eps else (-1 if vi < -eps else 0)
        if s and sign and s != sign:
            out.append(i)
        if s:
            sign = s
    return out


@dataclass(frozen=True)
class MapInfo:
    """The planning map (``GET /v1/map``): bounds, obstacles, the robots' footprint."""

    format: str  # "json", "ros" or "none" (free space)
    version: int | None
    bounds: tuple[float, float, float, float] | None  # [m] (x_min, y_min, x_max, y_max)
    obstacles: list[dict[str, Any]]  # {"polygon": [[x, y], ...]} [m] or {"circle": [x, y, r]} [m]
    footprint: dict[str, float] | None  # {"radius"} or {"front", "rear", "width"}, plus "margin" [m]
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> MapInfo:
        doc = d.get("map") if isinstance(d.get("map"), dict) else {}
        summary = d.get("summary") if isinstance(d.get("summary"), dict) else {}
        b = doc.get("bounds", summary.get("bounds"))
        if isinstance(b, dict):
            b = [b.get("x_min"), b.get("y_min"), b.get("x_max"), b.get("y_max")]
        bounds = None
        if isinstance(b, list | tuple) and len(b) == 4 and all(_float(v) is not None for v in b):
            bounds = (float(b[0]), float(b[1]), float(b[2]), float(b[3]))
        fp = doc.get("footprint", summary.get("footprint"))
        footprint = None
        if isinstance(fp, dict):
            footprint = {k: float(v) for k, v in fp.items() if _float(v) is not None}
        obstacles = doc.get("obstacles") if isinstance(doc.get("obstacles"), list) else []
        version = d.get("version") if isinstance(d.get("version"), int) else None
        fmt = str(d.get("format", "json" if doc else "none"))
        return cls(fmt, version, bounds, obstacles, footprint, raw=d)


@dataclass(frozen=True)
class Telemetry:
    """One periodic telemetry message of a tracker (see docs/protocol.md)."""

    t: float  # [s] UNIX
    robot: str
    goal_id: str | None
    state: str | None
    pose: tuple[float, float, float] | None  # [m, m, rad]
    reference: tuple[float, float, float] | None  # [m, m, rad]
    error: tuple[float, float, float] | None  # (e_x [m], e_y [m], e_theta [rad])
    cmd: tuple[float, float] | None  # (v [m/s], omega [rad/s])
    progress: Progress | None
    tracker: str | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Telemetry:
        cmd = d.get("cmd")
        cmd_t = None
        if isinstance(cmd, list | tuple) and len(cmd) >= 2:
            v, w = _float(cmd[0]), _float(cmd[1])
            cmd_t = (v, w) if v is not None and w is not None else None
        return cls(
            t=_float(d.get("t"), 0.0) or 0.0,
            robot=str(d.get("robot", "")),
            goal_id=d.get("goal_id"),
            state=d.get("state"),
            pose=_triple(d.get("pose")),
            reference=_triple(d.get("reference")),
            error=_triple(d.get("error")),
            cmd=cmd_t,
            progress=Progress.from_json(d.get("progress")),
            tracker=d.get("tracker"),
            raw=d,
        )


@dataclass(frozen=True)
class Status:
    """A goal state change reported by a tracker or the service."""

    t: float  # [s] UNIX
    robot: str
    goal_id: str | None
    state: GoalState | str
    reason: str | None = None
    detail: str | None = None
    tracker: str | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def terminal(self) -> bool:
        return isinstance(self.state, GoalState) and self.state.terminal

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Status:
        return cls(
            t=_float(d.get("t"), 0.0) or 0.0,
            robot=str(d.get("robot", "")),
            goal_id=d.get("goal_id"),
            state=_state(d.get("state")),
            reason=d.get("reason"),
            detail=d.get("detail"),
            tracker=d.get("tracker"),
            raw=d,
        )


@dataclass(frozen=True)
class PoseEvent:
    """A robot's pose as bridged by the service (``event: pose``)."""

    t: float  # [s] UNIX
    robot: str
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad]
    v: float | None = None  # [m/s]
    omega: float | None = None  # [rad/s]
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)

    @classmethod
    def from_json(cls, d: dict[str, Any], robot: str = "") -> PoseEvent:
        return cls(t=_float(d.get("t"), 0.0) or 0.0, robot=str(d.get("robot", robot)),
                   x=_float(d.get("x"), 0.0) or 0.0, y=_float(d.get("y"), 0.0) or 0.0,
                   theta=_float(d.get("theta"), 0.0) or 0.0, v=_float(d.get("v")),
                   omega=_float(d.get("omega")), raw=d)


LiveEvent = Telemetry | Status | PoseEvent


def event_from_json(kind: str | None, d: dict[str, Any], robot: str = "") -> LiveEvent:
    """Build a :class:`Telemetry`, :class:`Status` or :class:`PoseEvent` from a bridged event.

    ``kind`` is the SSE event name or the Zenoh key's last chunk when known; otherwise the
    payload's shape decides (telemetry carries a ``pose`` list, a pose carries ``x``).
    """
    k = (kind or "").lower()
    if not k:
        k = "telemetry" if "pose" in d else ("pose" if "x" in d and "theta" in d else "status")
    if k == "status":
        return Status.from_json(d)
    if k == "pose":
        return PoseEvent.from_json(d, robot)
    tel = Telemetry.from_json(d)
    if not tel.robot and robot:
        tel = Telemetry.from_json({**d, "robot": robot})
    return tel
