"""The goal pipeline of ``POST /v1/robots/{robot}/goals``: check-law → plan → record → publish.

:meth:`service.core.Runtime.submit_goal` runs the steps in order, holding the robot's lock from the
plan on, so two goals for one robot never interleave.  Each step is a small function with explicit
inputs, testable alone:

1. :func:`check_goal` (pure): the law against the mode (``control.catalogue.LAWS``: kind, default d,
   design point) and the settings' defaults → :class:`CheckedGoal`; refuses with
   :class:`~service.errors.LawInvalid` before anything else happens.
2. :func:`start_pose` then :func:`plan_goal`: the robot's fresh pose (robot unknown, offline or stale →
   refused), then for mode ``path`` one :class:`~service.planning.PlanRequest` to the planner, with the
   goal's planning options (timing, reversing, penalties: :func:`planning_options`) → :class:`Plan`;
   modes ``park`` and ``point`` plan nothing (the tracker builds the parking reference; eq. (14) needs
   none).
3. :func:`record_goal`: the reference is encoded first (a payload the protocol refuses is a 422 and
   nothing is recorded), then the goal is inserted ``accepted`` and the robot's previous active goal
   marked ``preempted`` → :class:`Recorded`.
4. :func:`publish_goal`: the reference goes to the tracker; if that fails the goal just recorded is
   marked ``failed`` (``ZENOH_UNAVAILABLE``) and the request answers 503.

The service never sends a reference whose start ``t0`` lies further from now than the trackers take
(:data:`T0_PAST_MAX`, :data:`T0_FUTURE_MAX`): :func:`check_t0` runs when the reference is built (step
3) and again just before it is published (step 4, for references built earlier, e.g. a scheduled goal
that waited).
"""

from __future__ import annotations

import asyncio
import json
import time
import uuid
from dataclasses import dataclass
from typing import Any

from control.catalogue import LAWS, make_law
from control.laws import LawError, LawKind
from planner.limits import Limits
from planner.paths.cost import DEFAULT_CUSP_PENALTY, DEFAULT_REVERSE_PENALTY
from service import errors
from service.db import GoalStore
from service.planning import Planner, PlanRequest
from service.schemas import (
    DEFAULT_REVERSING,
    DEFAULT_TIMING,
    PENALISED_MODES,
    GoalIn,
    GoalState,
    LawIn,
    Mode,
    PlanningOut,
    Reversing,
    TrajectorySummary,
)
from service.settings import Settings
from service.transport import Transport
from wire.errors import ProtocolError
from wire.payloads import Reference

Pose3 = tuple[float, float, float]  # (x [m], y [m], theta [rad])

#: A reference starts at most this long before now, and at most this long after it (the trackers'
#: defaults ``ref_past_max`` and ``ref_future_max``, which refuse what lies further) [s].
T0_PAST_MAX = 5.0
T0_FUTURE_MAX = 60.0


def check_t0(t0: float, now: float | None = None) -> None:
    """Refuse a reference start ``t0`` [s, UNIX time] further from ``now`` than the trackers take.

    Raises :class:`~service.errors.InvalidRequest` naming ``t0``.
    """
    now = time.time() if now is None else now
    if not now - T0_PAST_MAX <= t0 <= now + T0_FUTURE_MAX:
        raise errors.InvalidRequest(
            f"the reference would start {t0 - now:+.1f} s from now (trackers take {-T0_PAST_MAX:+g} "
            f"to {T0_FUTURE_MAX:+g} s)", field="t0")


# ------------------------------------------------------------------------------------ 1 check-law


@dataclass(frozen=True)
class LawChoice:
    """The law a goal's tracker runs, as the protocol carries it."""

    spec: dict[str, Any] | None  # {"name", "gains"}; None = the tracker's default law for the mode
    d: float | None  # [m] controlled-point offset of a point goal; None = the tracker's default


def check_law(mode: Mode, law: LawIn | None) -> LawChoice:
    """Check ``law`` against ``mode`` and the law's own conditions.

    Parameters
    ----------
    mode : Mode
        The goal's mode: ``point`` takes a point law (eq13, eq14), ``path`` and ``park`` a tracking law.
    law : LawIn or None
        The requested law; None keeps the tracker's default for the mode.

    Returns
    -------
    LawChoice
        The law spec and, for a point goal, the law's default controlled point d [m] (eq13: 0).

    Raises
    ------
    service.errors.LawInvalid
        Wrong kind for the mode (field ``law.name``), a broken condition (``law``), or a linear law
        without its fixed design point (``law.gains``).
    """
    if law is None:
        return LawChoice(None, None)
    spec = law.model_dump()
    point = mode == Mode.POINT
    info = LAWS[spec["name"]]
    if (info.kind is LawKind.POINT) != point:
        need = "a point law (eq13, eq14)" if point else "a tracking law (eq25, lq, eq26, eq28)"
        raise errors.LawInvalid(f"mode {mode.value} needs {need}, got {spec['name']}", field="law.name")
    d = info.default_d  # [m] the law's own controlled point
    try:
        make_law(spec, d=d)
    except LawError as exc:
        raise errors.LawInvalid(str(exc), field="law") from exc
    if info.needs_design_point and "v_r" not in spec["gains"]:
        # Planned and parking references come to rest (cusps, the goal), where a linear law scheduled
        # on the current (v_r, omega_r) is undefined (paper §5.2): refuse it now rather than accept a
        # goal that fails at its first stop.
        need = "v_r" if spec["name"] == "eq25" else "v_r and omega_r"
        raise errors.LawInvalid(
            f"{spec['name']} needs a design point (gains {need}): the references of mode "
            f"{mode.value} come to rest, where the linear law is undefined",
            field="law.gains",
        )
    return LawChoice(spec, d if point else None)


@dataclass(frozen=True)
class CheckedGoal:
    """A goal that passed step 1, defaults filled in."""

    robot: str
    mode: Mode
    pose: Pose3  # [m, m, rad] goal pose
    tolerance: tuple[float, float]  # [m, rad] success tolerance
    limits: dict[str, float] | None  # [m/s, m/s^2, m/s^3, rad/s, rad/s^2] as given; None = planner's
    law: LawChoice
    planning: PlanningOut | None = None  # path goals: the planning options, defaults filled in


def planning_options(body: GoalIn) -> PlanningOut | None:
    """The planning options of a path goal with the planner's defaults filled in (None for park and
    point goals, which plan no path): what the goal's record shows and the planner gets.

    The penalties are None unless reversing is penalised or forward_first (the schema refuses them
    otherwise).
    """
    if Mode(body.mode) is not Mode.PATH:
        return None
    reversing = Reversing(body.reversing or DEFAULT_REVERSING)
    if reversing not in PENALISED_MODES:
        return PlanningOut(timing=body.timing or DEFAULT_TIMING, reversing=reversing)
    return PlanningOut(
        timing=body.timing or DEFAULT_TIMING,
        reversing=reversing,
        reverse_penalty=DEFAULT_REVERSE_PENALTY if body.reverse_penalty is None else body.reverse_penalty,
        cusp_penalty=DEFAULT_CUSP_PENALTY if body.cusp_penalty is None else body.cusp_penalty,
    )


def check_goal(robot: str, body: GoalIn, default_tolerance: tuple[float, float]) -> CheckedGoal:
    """Step 1: :func:`check_law`, then the tolerance default [m, rad] and the planning options;
    raises LawInvalid."""
    law = check_law(body.mode, body.law)
    limits = body.limits.model_dump(exclude_none=True) if body.limits is not None else None
    return CheckedGoal(
        robot=robot,
        mode=Mode(body.mode),
        pose=tuple(body.pose),
        tolerance=tuple(body.tolerance or default_tolerance),
        limits=limits,
        law=law,
        planning=planning_options(body),
    )


# ----------------------------------------------------------------------------------------- 2 plan


def start_pose(transport: Transport, store: GoalStore, robot: str, stale_after: float) -> Pose3:
    """The robot's latest pose [m, m, rad]; raises RobotUnknown, RobotOffline or PoseStale.

    ``stale_after`` [s]: a pose received longer ago than this cannot start a goal.
    """
    info = transport.robot(robot)
    if info is None:
        if robot in store.robots():
            raise errors.RobotOffline(f"robot {robot} is offline")
        raise errors.RobotUnknown(f"robot {robot} has never been seen on Zenoh")
    if not info.online:
        raise errors.RobotOffline(f"robot {robot} is offline (no liveliness token)")
    age = None if info.pose_rx is None else time.time() - info.pose_rx
    if info.pose is None or age is None or age > stale_after:
        raise errors.PoseStale(f"robot {robot} has no pose newer than {stale_after:g} s")
    return (info.pose.x, info.pose.y, info.pose.theta)


@dataclass(frozen=True)
class Plan:
    """The outcome of step 2."""

    start: Pose3  # [m, m, rad] the robot's pose the goal starts from
    reference: dict[str, Any] | None  # planner reference JSON (mode path); None for park and point
    summary: TrajectorySummary


def plan_request(
    goal: CheckedGoal, start: Pose3, map_ref: tuple[str, int] | None, settings: Settings
) -> PlanRequest:
    """The planner's request for ``goal`` from ``start``; ``map_ref`` = (map file, version) or None."""
    opts = goal.planning or PlanningOut(timing=DEFAULT_TIMING, reversing=DEFAULT_REVERSING)
    return PlanRequest(
        start=start,
        goal=goal.pose,
        map_ref=map_ref,
        limits=Limits.from_dict(goal.limits),
        turning_radius=settings.turning_radius,
        time_budget=settings.plan_time_budget,
        dt=settings.trajectory_dt,
        timing=opts.timing.value,
        reversing=opts.reversing.value,
        reverse_penalty=opts.reverse_penalty,
        cusp_penalty=opts.cusp_penalty,
    )


async def plan_goal(
    goal: CheckedGoal,
    start: Pose3,
    planner: Planner,
    map_ref: tuple[str, int] | None,
    settings: Settings,
) -> Plan:
    """Step 2 (after :func:`start_pose`): plan a ``path`` goal; raises PlanningFailed, PlanTimeout or
    PlannerUnavailable.  ``park`` and ``point`` goals get a summary only."""
    if goal.mode != Mode.PATH:
        return Plan(start, None, TrajectorySummary(kind=goal.mode.value, plan_time=0.0, start=start))
    res = await planner.plan(plan_request(goal, start, map_ref, settings))
    summary = TrajectorySummary(
        kind="trajectory", duration=res.duration, length=res.length, plan_time=res.plan_time, start=start,
        planning=goal.planning, reverse_length=res.reverse_length, cusps=res.cusps,
    )
    return Plan(start, res.reference, summary)


# --------------------------------------------------------------------------------------- 3 record


@dataclass(frozen=True)
class Recorded:
    """The outcome of step 3."""

    goal_id: str
    robot: str
    payload: bytes  # the encoded wire.payloads.Reference to publish
    preempted: str | None  # id of the robot's previous active goal, now preempted


def reference_payload(goal: CheckedGoal, goal_id: str, t0: float, trajectory: dict | None,
                      rev: int = 0) -> bytes:
    """The encoded :class:`wire.payloads.Reference` of ``goal`` starting at ``t0`` [s UNIX], revision
    ``rev`` (the one builder of the references the service sends); raises ProtocolError."""
    return Reference(
        goal_id=goal_id,
        robot=goal.robot,
        mode=goal.mode.value,
        t0=t0,
        goal=goal.pose,
        tolerance=goal.tolerance,
        law=goal.law.spec,
        trajectory=trajectory,
        park=None,
        d=goal.law.d,
        rev=rev,
    ).encode()


def record_goal(store: GoalStore, goal: CheckedGoal, plan: Plan, now: float | None = None) -> Recorded:
    """Step 3: encode the reference, insert the goal ``accepted``, preempt the robot's active goal.

    ``now`` [s] UNIX time, the reference's t0 (default: the current time).  Raises InvalidRequest
    (nothing recorded) when the protocol refuses the reference.
    """
    goal_id = uuid.uuid4().hex
    now = time.time() if now is None else now
    check_t0(now)  # nothing recorded for a start far from now
    try:  # NaN/Inf or a bad field: refused before anything is recorded
        payload = reference_payload(goal, goal_id, now, plan.reference)
    except ProtocolError as exc:
        raise errors.InvalidRequest(str(exc), field=exc.field or "body") from exc
    prev = store.active_for(goal.robot)
    record = {
        "id": goal_id,
        "robot": goal.robot,
        "mode": goal.mode.value,
        "state": GoalState.ACCEPTED.value,
        "pose": list(goal.pose),
        "tolerance": list(goal.tolerance),
        "limits": goal.limits,
        "law": goal.law.spec,
        "created_at": now,
        "updated_at": now,
        "started_at": now,
        "summary": plan.summary.model_dump(mode="json"),
    }
    reference = None if plan.reference is None else json.dumps(plan.reference, allow_nan=False)
    store.insert(record, reference)
    if prev is not None:
        store.transition(prev["id"], GoalState.PREEMPTED.value, "PREEMPTED", f"preempted by goal {goal_id}")
    return Recorded(goal_id, goal.robot, payload, prev["id"] if prev is not None else None)


# -------------------------------------------------------------------------------------- 4 publish


async def publish_goal(transport: Transport, store: GoalStore, rec: Recorded) -> None:
    """Step 4: check the reference's start (:func:`check_t0`) and send it to the tracker.

    A start far from now marks the goal failed (``INVALID_REFERENCE``) and raises
    :class:`~service.errors.InvalidRequest` (nothing is sent); a transport failure marks it failed
    (``ZENOH_UNAVAILABLE``) and raises :class:`~service.errors.TransportUnavailable`.
    """
    def send() -> None:  # on a thread: the payload may be large
        check_t0(float(json.loads(rec.payload)["t0"]))
        transport.send_reference(rec.robot, rec.payload)

    try:
        await asyncio.to_thread(send)
    except errors.InvalidRequest as exc:
        store.transition(rec.goal_id, GoalState.FAILED.value, "INVALID_REFERENCE", exc.detail)
        raise
    except Exception as exc:  # noqa: BLE001 - any transport failure
        store.transition(rec.goal_id, GoalState.FAILED.value, "ZENOH_UNAVAILABLE", str(exc))
        raise errors.TransportUnavailable(f"cannot publish the reference: {exc}") from exc
