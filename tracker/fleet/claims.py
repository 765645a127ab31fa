"""Which tracker drives which robot: rendezvous assignment plus an exclusive claim hand-over.

Pure logic (standard library only, no Zenoh): :class:`ClaimArbiter` is fed what a tracker sees
through Zenoh liveliness and returns the liveliness operations to perform; the Zenoh adapter is
:mod:`tracker.fleet.member`.  The scheme (see ``docs/deploy.md``):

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
   drops every claim before commanding again and goes through the claim steps afresh, once it has
   re-synced with the fleet (:meth:`ClaimArbiter.mark_synced`; nothing is declared before): it may
   have missed references and statuses while another tracker drove its robots.  So does a tracker
   whose link to the router was lost.  A tracker that stops receiving a robot's poses
   (``unreachable``) drops that claim: it may be cut off from the robot while another tracker takes it
   over.
6. **Epochs (fencing on the robot side).**  Every claim has an *epoch*, an integer that only grows
   per robot, carried by every command of the claim; a robot drops commands older than the newest
   epoch it has seen.  A claim's epoch is a hybrid logical clock: ``max(wall clock [ms], newest epoch
   seen for the robot + 1)`` (:meth:`ClaimArbiter.next_epoch`), published as a claim record beside
   the claim token.  A tracker that saw a rival claim while holding its own takes a fresh epoch
   before commanding again (``ClaimOp.EPOCH``), so the survivor of a partition always outranks the
   claims made on the other side.
7. **Owner and standby.**  The tracker of second-highest weight is the robot's *standby*: it alone
   keeps the goal hot (:func:`rendezvous_ranking`); the others keep only the reference.

Safety (never two trackers commanding one robot) holds as long as liveliness changes propagate
within ``settle`` seconds and the stall limit is below the session lease; liveness (every robot has a
commanding tracker) holds once the trackers' views of the live set agree.
"""

from __future__ import annotations

import enum
import hashlib
import math
import time
from collections.abc import Callable, Iterable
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
    "rendezvous_ranking",
    "assignment",
    "wall_clock_ms",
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

    DECLARE = "declare"  # declare the claim token and the claim record of ``epoch``
    RELEASE = "release"  # undeclare both
    EPOCH = "epoch"  # keep the claim token, replace the claim record by one of the new ``epoch``


@dataclass(frozen=True)
class ClaimAction:
    """Declare or undeclare the claim token of ``robot`` (key :meth:`wire.keys.Keys.claim`) and its
    claim record (:meth:`wire.keys.Keys.claim_epoch`) of ``epoch`` [-] (0 for a release)."""

    op: ClaimOp
    robot: str
    epoch: int = 0


def wall_clock_ms() -> int:
    """[ms] UNIX wall-clock time, the physical part of a claim epoch."""
    return time.time_ns() // 1_000_000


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


def rendezvous_ranking(robot: str, trackers: Iterable[str], k: int | None = None) -> list[str]:
    """``trackers`` by decreasing weight for ``robot`` (the first ``k``): owner, standby, then the rest."""
    ranked = sorted(trackers, key=lambda t: (rendezvous_weight(robot, t), t), reverse=True)
    return ranked if k is None else ranked[:k]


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
    clock_ms : callable, optional
        ``() -> int`` [ms] wall clock of the epochs (default :func:`wall_clock_ms`).
    """

    def __init__(self, tracker_id: str, settle: float = DEFAULT_SETTLE,
                 stall_limit: float = DEFAULT_STALL_LIMIT, clock_ms: Callable[[], int] | None = None):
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
        self.fenced = 0  # [-] number of self-fencing events (stalls while holding claims)
        self.stalls = 0  # [-] number of stalls (each leaves the arbiter unsynced until mark_synced)
        self._clock_ms = clock_ms or wall_clock_ms
        self._epoch: dict[str, int] = {}  # robot -> epoch of the claim this tracker holds
        self._seen: dict[str, int] = {}  # robot -> newest epoch seen in any claim record (kept for ever)
        self._contested: set[str] = set()  # held claims that saw a rival: a fresh epoch before commanding
        self._unreachable: set[str] = set()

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

    def epoch_seen(self, robot: str, epoch: int) -> None:
        """A claim record of ``epoch`` for ``robot`` (any tracker's, this one's included)."""
        if epoch > self._seen.get(robot, -1):
            self._seen[robot] = int(epoch)

    def set_robots(self, robots: Iterable[str], eligible: Iterable[str] | None = None,
                   unreachable: Iterable[str] = ()) -> None:
        """The robots this fleet knows, those this tracker may claim now (default: all of them;
        e.g. only those whose pose it receives), and those it has lost touch with (no pose for long:
        a held claim on them is dropped).  Other claims already held are kept while the robot is known."""
        self._robots = set(robots)
        self._eligible = None if eligible is None else set(eligible)
        self._unreachable = set(unreachable)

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

    def epoch(self, robot: str) -> int | None:
        """Epoch of this tracker's claim on ``robot`` (None when it holds none)."""
        return self._epoch.get(robot)

    def next_epoch(self, robot: str) -> int:
        """The epoch of a new claim on ``robot``: ``max(wall clock [ms], newest seen + 1, own + 1)``."""
        return max(int(self._clock_ms()), self._seen.get(robot, -1) + 1, self._epoch.get(robot, -1) + 1)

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
        self._drop_all()
        self._robots = set()
        return actions

    def _drop_all(self) -> None:
        self._held.clear()
        self._active.clear()
        self._epoch.clear()
        self._contested.clear()

    def _declare(self, robot: str, now: float, op: ClaimOp) -> ClaimAction:
        e = self.next_epoch(robot)
        self._epoch[robot] = e
        self.epoch_seen(robot, e)
        self._held[robot] = now
        self._active.discard(robot)
        self._contested.discard(robot)
        return ClaimAction(op, robot, e)

    def _release(self, robot: str) -> ClaimAction:
        del self._held[robot]
        self._active.discard(robot)
        self._epoch.pop(robot, None)
        self._contested.discard(robot)
        return ClaimAction(ClaimOp.RELEASE, robot)

    # ------------------------------------------------------------------------------- decision

    def update(self, now: float) -> list[ClaimAction]:
        """Advance the claim state to ``now`` [s, monotonic]; return the token operations to perform.

        The caller performs the returned operations before the tick's commands are published;
        :meth:`owns` reflects the new state.
        """
        actions: list[ClaimAction] = []
        stalled = self._last_update is not None and now - self._last_update > self.stall_limit
        self._last_update = now
        if stalled:  # whatever it held: its view may miss what happened meanwhile (re-sync, mark_synced)
            self.stalls += 1
            self.synced = False
            if self._held:
                self.fenced += 1
                for robot in sorted(self._held):
                    actions.append(ClaimAction(ClaimOp.RELEASE, robot))
                self._drop_all()
            return actions
        live = self.live_trackers
        for robot in sorted(self._robots | set(self._held)):
            mine = robot in self._held
            if (robot not in self._robots or robot in self._unreachable
                    or rendezvous_owner(robot, live) != self.tracker_id):
                if mine:
                    actions.append(self._release(robot))
                continue
            rivals = self.rivals(robot)
            if not mine:
                if self.synced and not rivals and (self._eligible is None or robot in self._eligible):
                    actions.append(self._declare(robot, now, ClaimOp.DECLARE))
                continue
            if rivals:  # contested: silent until the rival withdraws, then a fresh epoch and settle again
                self._held[robot] = now
                self._active.discard(robot)
                self._contested.add(robot)
            elif robot in self._contested or self._seen.get(robot, -1) > self._epoch[robot]:
                actions.append(self._declare(robot, now, ClaimOp.EPOCH))  # outrank the rival's epoch
            elif now - self._held[robot] >= self.settle:
                self._active.add(robot)
        return actions
