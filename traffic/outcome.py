"""The outcome of scheduling a goal: its status, how it was made conflict-free, why it waits."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from planner.reference.held import HeldReference
from traffic.reservations import Reservation


class ScheduleStatus(StrEnum):
    """Outcome of scheduling a goal."""

    OK = "OK"  # a conflict-free reference (possibly held, slowed or replanned)
    WAIT = "WAIT"  # not within the horizon: the goal waits (reason, blocking robots)
    GOAL_OCCUPIED = "GOAL_OCCUPIED"  # the final pose lies in another cart's footprint


class Resolution(StrEnum):
    """How an OK goal was made conflict-free, in order of preference."""

    NONE = "NONE"  # free as planned
    HOLD = "HOLD"  # holds at rest points
    SLOW = "SLOW"  # holds and slower runs
    REPLAN = "REPLAN"  # a new path around blocking reservations (then held / slowed as needed)


class WaitReason(StrEnum):
    """Why a goal waits."""

    TRAFFIC = "TRAFFIC"


@dataclass
class ScheduleOutcome:
    """Result of :meth:`TrafficSchedule.schedule`; ``reservation`` is what :meth:`commit` would add."""

    status: ScheduleStatus
    robot: str
    goal_id: str | None
    resolution: Resolution | None = None
    reference: HeldReference | None = None
    reservation: Reservation | None = None
    t0: float | None = None  # [s]
    delay: float = 0.0  # [s] duration - duration as first planned (holds and slower runs)
    reason: WaitReason | None = None
    blocking: tuple[str, ...] = ()
    replans: int = 0
    detail: str = ""
    base_duration: float | None = field(default=None)  # [s]
