"""The slot table: one numpy array of shape (capacity,) per per-cart quantity, one slot per robot.

Every column is declared once below with its dtype, fill value (the value of a new slot) and unit.
:meth:`SlotTable.add` gives a robot its slot (doubling every column when full); :meth:`SlotTable.free`
gives a departed robot's slot back: every column of it returns to its fill value, the slot goes on a
free list that the next new robot takes (the lowest free slot first), and free slots at the end are
trimmed off ``robots``.  So the slots in use never exceed the most robots present at once, however
many come and go.  A slot index is stable while its robot holds it; :attr:`SlotTable.version` changes
whenever a slot changes hands, so a cache keyed by slots (an id table, a publisher) knows when to
drop what it holds.  A free slot inside ``robots`` is named ``""`` (no robot id is empty) and has no
pose (``pt`` is -inf): it is neither commanded nor reported.  Growing replaces the arrays: keep no
view of a column across a call that may add a robot.
"""

from __future__ import annotations

import enum
import math
from dataclasses import InitVar, dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["ACTIVE_LUT", "ACTIVE_PHASES", "Phase", "SlotTable"]


class Phase(enum.IntEnum):
    """What a slot is doing this tick (the ``phase`` column)."""

    IDLE = 0  # no command sent
    TRACK = 1  # path: following the planned trajectory
    PARK = 2  # parking reference around the goal
    POINT = 3  # eq14-type stabilisation of N
    STOPPING = 4  # smooth stop after cancel (rate-limited to zero)
    HOLD = 5  # zero commands until hold_until


#: phases in which a slot has a goal
ACTIVE_PHASES = (Phase.TRACK, Phase.PARK, Phase.POINT)
#: lookup table of ACTIVE_PHASES by phase code: ``ACTIVE_LUT[phase]`` is the mask of slots with a goal
#: (an index instead of ``np.isin``, ten times cheaper on the tick's arrays)
ACTIVE_LUT = np.zeros(len(Phase), dtype=bool)
ACTIVE_LUT[[int(ph) for ph in ACTIVE_PHASES]] = True


def _col(fill: Any, dtype: Any = np.float64) -> Any:
    return field(init=False, repr=False, metadata={"fill": fill, "dtype": dtype})


@dataclass(eq=False)
class SlotTable:
    """Per-cart arrays of shape (capacity,), indexed by slot.

    Parameters
    ----------
    capacity : int
        Initial number of slots (>= 1).
    """

    capacity: InitVar[int] = 16
    # newest pose (merged by the core from the poses received since the last tick)
    px: NDArray[np.float64] = _col(0.0)  # [m] x of M
    py: NDArray[np.float64] = _col(0.0)  # [m] y of M
    pth: NDArray[np.float64] = _col(0.0)  # [rad] theta
    pv: NDArray[np.float64] = _col(0.0)  # [m/s] measured v
    pw: NDArray[np.float64] = _col(0.0)  # [rad/s] measured omega
    pt: NDArray[np.float64] = _col(-math.inf)  # [s] UNIX stamp (-inf: no pose yet)
    # loop state
    phase: NDArray[np.int8] = _col(Phase.IDLE, np.int8)  # [-] Phase
    law_id: NDArray[np.int32] = _col(-1, np.int32)  # [-] id of the goal's law (GoalFactory.law_by_id)
    d: NDArray[np.float64] = _col(0.0)  # [m] offset of the controlled point N
    cmd_v: NDArray[np.float64] = _col(0.0)  # [m/s] last command
    cmd_w: NDArray[np.float64] = _col(0.0)  # [rad/s] last command
    seq: NDArray[np.int64] = _col(0, np.int64)  # [-] command sequence number
    accepted_at: NDArray[np.float64] = _col(-math.inf)  # [s] UNIX time the goal was accepted
    hold_until: NDArray[np.float64] = _col(-math.inf)  # [s] UNIX end of the zero-command hold
    best_g: NDArray[np.float64] = _col(math.inf)  # [m] best goal error so far
    progress_at: NDArray[np.float64] = _col(-math.inf)  # [s] UNIX time of the last progress
    ref_t0: NDArray[np.float64] = _col(0.0)  # [s] UNIX stamp of reference time 0
    goal_x: NDArray[np.float64] = _col(0.0)  # [m] goal of the active goal
    goal_y: NDArray[np.float64] = _col(0.0)  # [m]
    goal_th: NDArray[np.float64] = _col(0.0)  # [rad]
    tol_xy: NDArray[np.float64] = _col(0.0)  # [m] position tolerance
    tol_th: NDArray[np.float64] = _col(0.0)  # [rad] heading tolerance
    dur: NDArray[np.float64] = _col(math.inf)  # [s] duration of the reference (inf: parking, point)
    g0: NDArray[np.float64] = _col(math.nan)  # [m] goal error at start (NaN: not yet measured)
    # holds (tracker.hold): the goal stays, the cart gets zero commands, the reference clock pauses
    held: NDArray[np.int8] = _col(0, np.int8)  # [-] 0: not held, else 1 + index in wire.states.HOLD_REASONS
    held_since: NDArray[np.float64] = _col(-math.inf)  # [s] UNIX start of the current hold
    held_tref: NDArray[np.float64] = _col(0.0)  # [s] reference time the clock is paused at
    held_total: NDArray[np.float64] = _col(0.0)  # [s] time the current goal has spent held
    lag_sign: NDArray[np.float64] = _col(1.0)  # [-] direction of travel of the reference when held BEHIND
    pose_ok_run: NDArray[np.int32] = _col(1 << 30, np.int32)  # [-] consecutive plausible poses
    # a parked cart (tracker.rest): where its last goal ended within tolerance, and how far it may move
    rest_x: NDArray[np.float64] = _col(math.nan)  # [m] x of the goal it parked at (NaN: not parked)
    rest_y: NDArray[np.float64] = _col(math.nan)  # [m]
    rest_r: NDArray[np.float64] = _col(math.nan)  # [m] its at-rest margin (control.loop.rest_margin)
    rest_t: NDArray[np.float64] = _col(math.inf)  # [s] UNIX time it parked (its poses since are checked)
    # last tick's values (telemetry); NaN where not computed
    ref_x: NDArray[np.float64] = _col(math.nan)  # [m] reference x (N_r for point goals)
    ref_y: NDArray[np.float64] = _col(math.nan)  # [m]
    ref_th: NDArray[np.float64] = _col(math.nan)  # [rad]
    err_x: NDArray[np.float64] = _col(math.nan)  # [m] e_x in F_M
    err_y: NDArray[np.float64] = _col(math.nan)  # [m] e_y
    err_th: NDArray[np.float64] = _col(math.nan)  # [rad] e_theta
    # the goal of each slot (tracker.goals.Goal or None) and the JSON of its id (commands)
    goals: NDArray[np.object_] = _col(None, object)  # [-]
    goal_json: NDArray[np.object_] = _col("null", object)  # [-] json.dumps(goal_id)

    def __post_init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity!r}")
        self.robots: list[str] = []  # robot of each slot ("" for a free one)
        self.index: dict[str, int] = {}  # slot of each robot
        self.version = 0  # [-] +1 whenever a slot is freed or a free slot is taken again
        self._free: set[int] = set()  # free slots below len(robots)
        self._size = 0
        self.grow(capacity)

    @classmethod
    def columns(cls) -> tuple[str, ...]:
        """Names of the per-cart arrays, in declaration order."""
        return tuple(f.name for f in fields(cls) if "fill" in f.metadata)

    @property
    def size(self) -> int:
        """[-] capacity of every column."""
        return self._size

    def grow(self, capacity: int) -> None:
        """Make every column at least ``capacity`` long (existing slots keep their values)."""
        if capacity <= self._size:
            return
        for f in fields(self):
            if "fill" not in f.metadata:
                continue
            out = np.full(capacity, f.metadata["fill"], dtype=f.metadata["dtype"])
            if self._size:
                out[: self._size] = getattr(self, f.name)
            setattr(self, f.name, out)
        self._size = capacity

    def add(self, robot: str) -> int:
        """Slot of ``robot``, created (and every column doubled when full) on first use.

        Not thread-safe: the caller serialises calls (the core holds its lock).
        """
        i = self.index.get(robot)
        if i is not None:
            return i
        if self._free:
            i = min(self._free)
            self._free.discard(i)
            self.robots[i] = robot
            self.version += 1
        else:
            i = len(self.robots)
            if i >= self._size:
                self.grow(2 * self._size)
            self.robots.append(robot)
        self.index[robot] = i
        return i

    def free(self, robot: str) -> int:
        """Give ``robot``'s slot back (every column reset to its fill value); returns it, -1 if none.

        Not thread-safe: the caller serialises calls (the core holds its lock).
        """
        i = self.index.pop(robot, None)
        if i is None:
            return -1
        for f in fields(self):
            if "fill" in f.metadata:
                getattr(self, f.name)[i] = f.metadata["fill"]
        self.robots[i] = ""
        self._free.add(i)
        while self.robots and self.robots[-1] == "":  # trailing free slots: the table shrinks
            self.robots.pop()
            self._free.discard(len(self.robots))
        self.version += 1
        return i

    @property
    def live(self) -> int:
        """[-] slots held by a robot."""
        return len(self.index)
