"""Which tracker drives which robot: rendezvous assignment plus an exclusive claim hand-over.

Pure logic (standard library only, no Zenoh): :class:`ClaimArbiter` is fed what a tracker sees
through Zenoh liveliness and returns the liveliness operations to perform; the Zenoh adapter is
:mod:`tracker.fleet`.  The scheme (see ``docs/deploy.md``):

1. **Assignment.**  The *desired owner* of robot ``r`` is the live tracker ``t`` of highest
   rendezvous weight ``w(r, t)`` (highest-random-weight hashing, :func:`rendezvous_owner`).  The
   live trackers are those whose token ``P/alive/tracker/<t>`` is present.  When a tracker joins or
   leaves, only the robots whose highest weight changes move (about 1/n of the fleet).
2. **Exclusive claim.**  A tracker commands ``r`` only while it holds the liveliness token
   ``P/claim/<r>/<t>``.  It declares that token only when it is the desired owner *and* it sees no
   other claim for ``r``; it starts commanding only after holding the claim for ``settle`` seconds
   with no other claim visible (this covers two trackers declaring at the same moment: each sees the
   other's claim within the propagation delay, both stay silent and the one that is not the desired
   owner withdraws).
3. **Hand-over.**  A tracker that stops being the desired owner (a tracker of higher weight joined)
   stops commanding at once and undeclares its claim; the new owner waits until that claim is gone,
   declares its own, waits ``settle``, then continues the same time-indexed reference.
4. **Failure.**  A dead tracker's tokens vanish when its Zenoh session closes (TCP reset: at once;
   silent host: after the session lease), which frees its claims for the next owner.
5. **Self-fencing.**  A tracker whose own ticks stall for longer than ``stall_limit`` (process
   paused, CPU starved: its session lease may have expired meanwhile and another tracker taken over)
   drops every claim before commanding again and goes through the claim steps afresh.

Safety (never two trackers commanding one robot) holds as long as liveliness changes propagate
within ``settle`` seconds and the stall limit is below the session lease; liveness (every robot has a
commanding tracker) holds once the trackers' views of the live set agree.
"""

from __future__ import annotations

import enum
import hashlib
import math
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = [
    "DEFAULT_SETTLE",
    "DEFAULT_STALL_LIMIT",
    "ClaimState",
    "ClaimOp",
    "ClaimAction",
    "ClaimArbiter",
    "rendezvous_weight",
    "rendezvous_owner",
    "assignment",
]

DEFAULT_SETTLE = 0.1  # [s] claim held with no rival before the first command (>> loopback/LAN propagation)
DEFAULT_STALL_LIMIT = 0.5  # [s] a tick gap longer than this drops every claim (keep below the session lease)


class ClaimState(enum.StrEnum):
    """State of one robot as seen by one tracker."""

    IDLE = "idle"  # no claim held (not the desired owner, or waiting for another claim to go)
    PENDING = "pending"  # claim held, not yet commanding (settling, or a rival claim is visible)
    ACTIVE = "active"  # claim held and settled: this tracker commands the robot


class ClaimOp(enum.StrEnum):
    """Liveliness operation requested by :meth:`ClaimArbiter.update`."""

    DECLARE = "declare"
    RELEASE = "release"


@dataclass(frozen=True)
class ClaimAction:
    """Declare or undeclare the claim token of ``robot`` (key :meth:`wire.keys.Keys.claim`)."""

    op: ClaimOp
    robot: str


def rendezvous_weight(robot: str, tracker: str) -> int:
    """Rendezvous weight of ``(robot, tracker)``: 64 bits of BLAKE2b, the same in every process."""
    h = hashlib.blake2b(f"{robot}\x00{tracker}".encode(), digest_size=8)
    return int.from_bytes(h.digest(), "big")


def rendezvous_owner(robot: str, trackers: Iterable[str]) -> str | None:
    """The tracker of highest weight for ``robot`` (ties broken by id), None if ``trackers`` is empty."""
    best: tuple[int, str] | None = None
    for t in trackers:
        key = (rendezvous_weight(robot, t), t)
        if best is None or key > best:
            best = key
    return None if best is None else best[1]


def assignment(robots: Iterable[str], trackers: Iterable[str]) -> dict[str, str | None]:
    """Desired owner of every robot among ``trackers``."""
    ts = list(trackers)
    return {r: rendezvous_owner(r, ts) for r in robots}


class ClaimArbiter:
    """Claim decisions of one tracker (single-threaded; feed it, then call :meth:`update` each tick).

    Parameters
    ----------
    tracker_id : str
        This tracker's id (always counted as live).
    settle : float
        [s] time a claim must be held with no rival claim visible before commanding.
    stall_limit : float
        [s] gap between two :meth:`update` calls beyond which every claim is dropped (self-fencing).
    """

    def __init__(self, tracker_id: str, settle: float = DEFAULT_SETTLE,
                 stall_limit: float = DEFAULT_STALL_LIMIT):
        if not (math.isfinite(settle) and settle >= 0):
            raise ValueError(f"settle must be a finite number >= 0 [s], got {settle!r}")
        if not (math.isfinite(stall_limit) and stall_limit > 0):
            raise ValueError(f"stall_limit must be a finite number > 0 [s], got {stall_limit!r}")
        self.tracker_id = tracker_id
        self.settle = float(settle)
        self.stall_limit = float(stall_limit)
        self._live: set[str] = set()
        self._claims: dict[str, set[str]] = {}  # robot -> trackers seen holding a claim (others and self)
        self._robots: set[str] = set()
        self._eligible: set[str] | None = None
        self._held: dict[str, float] = {}  # robot -> time since which the claim has been uncontested
        self._active: set[str] = set()
        self._last_update: float | None = None
        self.synced = False  # no claim is declared before the initial view of the tokens is complete
        self.fenced = 0  # [-] number of self-fencing events (stalls)

    # ------------------------------------------------------------------ inputs (liveliness view)

    def mark_synced(self) -> None:
        """The initial liveliness query (current trackers and claims) has been fully received."""
        self.synced = True

    def reset_view(self) -> None:
        """Forget the liveliness view (before a fresh query, e.g. after the link to the router came
        back); nothing is declared until :meth:`mark_synced`."""
        self._live.clear()
        self._claims.clear()
        self.synced = False

    def tracker_up(self, tracker: str) -> None:
        self._live.add(tracker)

    def tracker_down(self, tracker: str) -> None:
        self._live.discard(tracker)

    def claim_up(self, robot: str, tracker: str) -> None:
        self._claims.setdefault(robot, set()).add(tracker)

    def claim_down(self, robot: str, tracker: str) -> None:
        s = self._claims.get(robot)
        if s is not None:
            s.discard(tracker)
            if not s:
                del self._claims[robot]

    def set_robots(self, robots: Iterable[str], eligible: Iterable[str] | None = None) -> None:
        """The robots this fleet knows, and those this tracker may claim now (default: all of them;
        e.g. only those whose pose it receives).  A claim already held is kept while the robot is known."""
        self._robots = set(robots)
        self._eligible = None if eligible is None else set(eligible)

    # ------------------------------------------------------------------------------- queries

    @property
    def live_trackers(self) -> frozenset[str]:
        return frozenset(self._live | {self.tracker_id})

    def desired_owner(self, robot: str) -> str | None:
        return rendezvous_owner(robot, self.live_trackers)

    def rivals(self, robot: str) -> frozenset[str]:
        """Other trackers currently seen holding a claim on ``robot``."""
        return frozenset(self._claims.get(robot, set()) - {self.tracker_id})

    def owns(self, robot: str) -> bool:
        """True when this tracker may command ``robot`` now."""
        return robot in self._active

    def state(self, robot: str) -> ClaimState:
        if robot in self._active:
            return ClaimState.ACTIVE
        if robot in self._held:
            return ClaimState.PENDING
        return ClaimState.IDLE

    @property
    def active(self) -> frozenset[str]:
        return frozenset(self._active)

    @property
    def held(self) -> frozenset[str]:
        return frozenset(self._held)

    def release_all(self) -> list[ClaimAction]:
        """Give up every claim now (leaving the fleet); the tracker must stop commanding first."""
        actions = [ClaimAction(ClaimOp.RELEASE, r) for r in sorted(self._held)]
        self._held.clear()
        self._active.clear()
        self._robots = set()
        return actions

    # ------------------------------------------------------------------------------- decision

    def update(self, now: float) -> list[ClaimAction]:
        """Advance the claim state to ``now`` [s, monotonic]; return the token operations to perform.

        The caller performs the returned operations before the tick's commands are published;
        :meth:`owns` reflects the new state.
        """
        actions: list[ClaimAction] = []
        stalled = self._last_update is not None and now - self._last_update > self.stall_limit
        self._last_update = now
        if stalled and self._held:
            self.fenced += 1
            for robot in sorted(self._held):
                actions.append(ClaimAction(ClaimOp.RELEASE, robot))
            self._held.clear()
            self._active.clear()
            return actions
        live = self.live_trackers
        for robot in sorted(self._robots | set(self._held)):
            mine = robot in self._held
            if robot not in self._robots or rendezvous_owner(robot, live) != self.tracker_id:
                if mine:
                    actions.append(ClaimAction(ClaimOp.RELEASE, robot))
                    del self._held[robot]
                    self._active.discard(robot)
                continue
            rivals = self.rivals(robot)
            if not mine:
                if self.synced and not rivals and (self._eligible is None or robot in self._eligible):
                    actions.append(ClaimAction(ClaimOp.DECLARE, robot))
                    self._held[robot] = now
                continue
            if rivals:  # contested: silent until the rival withdraws, then settle again
                self._held[robot] = now
                self._active.discard(robot)
            elif now - self._held[robot] >= self.settle:
                self._active.add(robot)
        return actions
