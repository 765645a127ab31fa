"""The service's Zenoh side: robots seen through liveliness and poses, tracker status/telemetry/stats in,
references and cancels out.

Zenoh callbacks run on Zenoh's threads: they decode with :mod:`wire.payloads` and :mod:`wire.batch` (a
bad payload is counted and dropped), update the thread-safe robot table, and hand events to the asyncio
loop with ``call_soon_threadsafe``.  Everything published goes through
:func:`session.zconf.declare_publisher` so the QoS per key is the protocol's (references and cancels:
RELIABLE, BLOCK).

**Telemetry comes in batches.**  The service reads each tracker's :class:`wire.batch.TelemetryBatch`
(``P/batch/<tracker>/telemetry``, one subscriber for every tracker), not the per-robot
``P/<robot>/telemetry`` keys: a batch is decoded in one go (``np.frombuffer``), the rows that may reach
the service are chosen with numpy, and only those become per-robot dicts (:func:`wire.batch.telemetry_dicts`)
handed to the loop in one call.  A row is taken when its tracker may speak for its robot (below) and it
says something: a goal, a hold, a state that changed since the last batch of that id table, or an idle
robot not heard for :data:`IDLE_TELEMETRY_PERIOD` (an idle fleet costs the loop one row per robot a
second, as the per-robot keys did).  The per-robot telemetry keys stay for other readers (the SDK,
viewers); no path of the service needs them: every tracker publishes the batch, and the service's goal
ids (32 hex digits) are always within the batch's goal-id bound.  Since the service no longer subscribes
to them, a tracker encodes per-robot telemetry only for those other readers.

Bounded by construction (a flood of fake ids costs neither memory, nor the event loop, nor the GIL):

- a robot exists only once announced by its liveliness token ``P/alive/robot/<id>``, and the service
  subscribes to the poses of announced robots only (``P/<robot>/pose``, declared by a thread of its
  own): the router does not even forward the samples of other ids, and one that slips through is
  dropped (counted ``unannounced``); a batch row of a robot not announced is dropped and counted
  likewise; a robot whose token went away is forgotten ``robot_ttl`` s after it was last seen; at most
  ``max_robots`` are kept (a new one past the cap takes the place of the longest-offline one, or is
  dropped, counted ``robots``);
- trackers alive (``P/alive/tracker/<id>``) and fleet claims (``P/claim/<robot>/<tracker>``) are
  capped likewise (``trackers``, ``claims``); a tracker or claim that went away still counts for
  :data:`OWNER_GRACE` s, so a final status racing its token is not refused;
- a status or telemetry whose robot differs from its key's, or a batch whose sender is not its key's,
  is dropped (``mismatch``);
- a telemetry batch that does not decode (over :data:`wire.batch.MAX_TELEMETRY_BATCH_BYTES`, a broken
  layout, ids that break the robot-id rule) is dropped whole (``batch``, and ``decode_errors``); a row
  with a non-finite number or a code out of range is dropped (``records``); rows of a tracker that may
  not speak for their robot are dropped (``not_speaker``); at most :data:`MAX_TABLES` id tables are
  remembered (their row state: a few bytes a row), with at most ``2 * max_robots`` +
  :data:`wire.batch.MAX_BATCH_ROBOTS` rows in all.

Who may speak for a robot (:meth:`ZenohBridge.may_report`): a tracker alive that holds its claim, or,
when no tracker alive does, any tracker alive.  The runtime binds each goal to the tracker that first
reports it (:mod:`service.goals.owners`).
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from process.ratelog import RateLimitedLog
from service.robots.transport import RobotInfo
from session import zconf
from wire.batch import MAX_BATCH_ROBOTS, TelemetryBatch, decode_telemetry_batch, telemetry_dicts
from wire.errors import ProtocolError
from wire.keys import DEFAULT_MAX_ROBOTS, Keys, validate_robot_id
from wire.payloads import Cancel, Pose, Status, TrackerStats

log = logging.getLogger("refcart.service.bridge")

#: A tracker or claim that went away still speaks for this long (its last status races the token) [s].
OWNER_GRACE = 2.0
#: Default number of robots kept, and how long one is remembered after its token went away [-], [s].
DEFAULT_ROBOT_TTL = 60.0
#: Default number of trackers kept (alive or just gone) [-].
DEFAULT_MAX_TRACKERS = 64
#: Most trackers claiming one robot at a time that are remembered [-].
MAX_CLAIMS_PER_ROBOT = 8
#: Longest wait for a subscriber of a reference while the tracker restarts; under the trackers' 5 s
#: limit on a past start (service.goals.pipeline.T0_PAST_MAX) [s].
REFERENCE_MATCH_WAIT = 4.0
REFERENCE_MATCH_POLL = 0.05  # [s]
#: [s] an idle robot's batch row reaches the service this often (a row with a goal, a hold or a changed
#: state: every batch); the per-robot keys' idle rate
IDLE_TELEMETRY_PERIOD = 1.0
#: [s] which robots of an id table the batch's tracker may speak for is looked up again this often (a
#: tracker or claim gone counts OWNER_GRACE s longer); at once after any liveliness or claim change
SPEAKERS_TTL = 0.5
#: [-] telemetry id tables (tracker, robots) whose row state is remembered, the least recent dropped; and
#: at most this many rows in all of them over ``2 * max_robots`` (a flood of made-up tables costs a bound)
MAX_TABLES = 64


class _Table:
    """What the bridge remembers of one telemetry id table (one tracker's batch of these robots)."""

    __slots__ = ("known", "speaks", "version", "at", "state", "done")

    def __init__(self, n: int) -> None:
        self.known = np.zeros(n, dtype=bool)  # [-] the robot is announced
        self.speaks = np.zeros(n, dtype=bool)  # [-] announced, and the tracker may speak for it
        self.version = -1  # [-] the bridge's table version the masks were computed at
        self.at = -np.inf  # [s monotonic] when they were computed
        self.state = np.full(n, 255, dtype=np.uint8)  # [-] each row's state code in the last batch
        self.done = np.full(n, -np.inf)  # [s monotonic] when each row last reached the loop


class ZenohBridge:
    """One Zenoh session for the service (the :class:`service.robots.transport.Transport` it runs).

    Parameters
    ----------
    setup : session.zconf.ZenohSetup
        Endpoints, config file, mode and prefix.
    loop : asyncio.AbstractEventLoop
        Loop on which ``on_event(kind, robot, payload_dict)`` is called.
    on_event : callable
        Receives ``("status" | "pose" | "stats", robot_or_tracker, dict)``, and
        ``("telemetry_batch", tracker, {"tracker", "rows": [telemetry dict, ...]})`` for the rows of a
        telemetry batch taken (each row the dict a per-robot ``telemetry`` message decodes to).
    max_robots, robot_ttl, max_trackers
        [-], [s], [-] the bounds of the module docstring.
    """

    def __init__(
        self,
        setup: zconf.ZenohSetup,
        loop: asyncio.AbstractEventLoop,
        on_event: Callable[[str, str, dict[str, Any]], None],
        *,
        max_robots: int = DEFAULT_MAX_ROBOTS,
        robot_ttl: float = DEFAULT_ROBOT_TTL,
        max_trackers: int = DEFAULT_MAX_TRACKERS,
    ) -> None:
        self.setup = setup
        self.keys = Keys(setup.prefix)
        self._loop = loop
        self._on_event = on_event
        self.max_robots, self.robot_ttl, self.max_trackers = max_robots, robot_ttl, max_trackers
        self._lock = threading.Lock()
        self._robots: dict[str, RobotInfo] = {}
        self._trackers: dict[str, float | None] = {}  # id -> None while alive, else monotonic time it left
        self._claims: dict[str, dict[str, float | None]] = {}  # robot -> tracker -> None while held / left
        self._publishers: dict[str, Any] = {}
        self._pub_lock = threading.Lock()
        self._subs: list[Any] = []
        self._robot_subs: dict[str, list[Any]] = {}  # robot -> its pose and telemetry subscribers
        self._robot_subs_lock = threading.Lock()
        self._sub_jobs: queue.SimpleQueue[str | None] = queue.SimpleQueue()  # robots to (un)subscribe
        self._sub_thread: threading.Thread | None = None
        self.session: Any = None
        self.decode_errors = 0
        self.messages: dict[str, int] = {"pose": 0, "telemetry": 0, "status": 0, "stats": 0,
                                          "telemetry_batch": 0}
        self.dropped: dict[str, int] = {"robots": 0, "trackers": 0, "claims": 0, "unannounced": 0,
                                        "mismatch": 0, "batch": 0, "records": 0, "not_speaker": 0}
        self._version = 0  # [-] +1 at every change of the robots, trackers or claims (speakers recomputed)
        self._tables: OrderedDict[tuple[str, tuple[str, ...]], _Table] = OrderedDict()
        self._table_rows = 0  # [-] rows of the tables remembered
        self.rows_taken = 0  # [-] telemetry batch rows handed to the loop
        self._warn = RateLimitedLog(log)

    # ----------------------------------------------------------------------------------- life cycle

    def open(self) -> None:
        """Open the session and declare the subscribers (raises ``zconf.ZConfError``)."""
        self.session = zconf.open_session(self.setup)
        s, k = self.session, self.keys
        self._sub_thread = threading.Thread(target=self._subscriber_worker, name="robot-subs", daemon=True)
        self._sub_thread.start()
        self._subs = [
            s.declare_subscriber(k.all("status"), self._on_status),
            s.declare_subscriber(k.all_batches("telemetry"), self._on_telemetry_batch),
            s.declare_subscriber(k.all_stats(), self._on_stats),
            s.liveliness().declare_subscriber(k.all_alive_robots(), self._on_robot_alive, history=True),
            s.liveliness().declare_subscriber(k.all_alive_trackers(), self._on_tracker_alive, history=True),
            s.liveliness().declare_subscriber(k.all_claims(), self._on_claim, history=True),
        ]

    def close(self) -> None:
        if self.session is None:
            return
        if self._sub_thread is not None:
            self._sub_jobs.put(None)
            self._sub_thread.join(5.0)
            self._sub_thread = None
        with self._robot_subs_lock:
            robot_subs = [x for subs in self._robot_subs.values() for x in subs]
            self._robot_subs.clear()
        for sub in self._subs + robot_subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subs = []
        try:
            self.session.close()
        finally:
            self.session = None

    def connected(self) -> bool:
        """Session open and linked to a router or peer (or hosting the endpoint itself)."""
        s = self.session
        if s is None or s.is_closed():
            return False
        info = s.info
        return bool(list(info.routers_zid()) or list(info.peers_zid()) or self.setup.listen)

    # ------------------------------------------------------------------------------------- robots

    def robot(self, robot: str) -> RobotInfo | None:
        with self._lock:
            self._expire(time.time())
            r = self._robots.get(robot)
            return None if r is None else RobotInfo(**vars(r))

    def robots(self) -> list[RobotInfo]:
        with self._lock:
            self._expire(time.time())
            return [RobotInfo(**vars(r)) for r in self._robots.values()]

    def trackers(self) -> list[str]:
        with self._lock:
            return sorted(t for t, left in self._trackers.items() if left is None)

    def _expire(self, now: float) -> None:
        """Forget the robots offline for more than ``robot_ttl`` s (under the lock)."""
        old = [r.id for r in self._robots.values()
               if not r.online and now - (r.last_seen or 0.0) > self.robot_ttl]
        for rid in old:
            self._forget(rid)

    def _forget(self, robot: str) -> None:
        del self._robots[robot]
        self._version += 1
        self._sub_jobs.put(robot)  # the worker unsubscribes it

    def _subscriber_worker(self) -> None:
        """Declare the pose subscribers of the robots in the table, undeclare the others.

        A thread of its own: subscribers are never declared from a Zenoh callback.
        """
        while (robot := self._sub_jobs.get()) is not None:
            with self._lock:
                wanted = robot in self._robots
            with self._robot_subs_lock:
                have = self._robot_subs.get(robot)
            try:
                if wanted and have is None:
                    k = self.keys
                    subs = [self.session.declare_subscriber(k.pose(robot), self._on_pose)]
                    with self._robot_subs_lock:
                        self._robot_subs[robot] = subs
                elif have is not None and not wanted:
                    with self._robot_subs_lock:
                        del self._robot_subs[robot]
                    for sub in have:
                        sub.undeclare()
            except Exception as exc:  # noqa: BLE001 - a closing session; the next job retries
                log.warning("subscribers of %s not updated: %s", robot, exc)

    def subscribed(self) -> list[str]:
        """Robots whose poses the session subscribes to now."""
        with self._robot_subs_lock:
            return sorted(self._robot_subs)

    def _admit(self, robot: str, now: float) -> RobotInfo | None:
        """The entry of an announced ``robot``, made room for within ``max_robots`` (under the lock)."""
        r = self._robots.get(robot)
        if r is not None:
            return r
        self._expire(now)
        if len(self._robots) >= self.max_robots:
            offline = [x for x in self._robots.values() if not x.online]
            if not offline:
                self.dropped["robots"] += 1
                self._warn.warning("robots", "robot %s not admitted: %d robots already online "
                                   "(REFCART_MAX_ROBOTS)", robot, self.max_robots)
                return None
            self._forget(min(offline, key=lambda x: x.last_seen or 0.0).id)
        r = self._robots[robot] = RobotInfo(robot)
        self._version += 1
        self._sub_jobs.put(robot)  # the worker subscribes to it
        return r

    # ------------------------------------------------------------------------------ who may speak

    def _fresh(self, left: float | None, now: float) -> bool:
        return left is None or now - left <= OWNER_GRACE

    def tracker_alive(self, tracker: str) -> bool:
        """Whether ``tracker``'s token is declared (or went away less than OWNER_GRACE s ago)."""
        with self._lock:
            return tracker in self._trackers and self._fresh(self._trackers[tracker], time.monotonic())

    def claimants(self, robot: str) -> set[str]:
        """The trackers holding ``robot``'s fleet claim (or that released it less than OWNER_GRACE s ago)."""
        now = time.monotonic()
        with self._lock:
            return {t for t, left in self._claims.get(robot, {}).items() if self._fresh(left, now)}

    def holds_claim(self, robot: str, tracker: str) -> bool:
        return tracker in self.claimants(robot)

    def may_report(self, robot: str, tracker: str) -> bool:
        """Whether ``tracker`` may speak for ``robot``: it claims it, or no live tracker does, and it is
        alive (a fleet tracker declares both tokens)."""
        claimants = {t for t in self.claimants(robot) if self.tracker_alive(t)}
        return self.tracker_alive(tracker) and (tracker in claimants or not claimants)

    # ---------------------------------------------------------------------------------- publishing

    def _publisher(self, robot: str) -> Any:
        with self._pub_lock:
            pub = self._publishers.get(robot)
            if pub is None:
                pub = zconf.declare_publisher(self.session, self.keys.reference(robot), "reference")
                self._publishers[robot] = pub
            return pub

    def send_reference(self, robot: str, payload: bytes) -> None:
        """Publish an encoded reference message on the robot's reference key (RELIABLE, BLOCK).

        Zenoh delivers a put only to the subscribers matching at that moment: while a tracker is seen
        (or was) but none subscribes to the key (a crashed tracker being restarted), this waits up to
        :data:`REFERENCE_MATCH_WAIT` s for one, so a goal posted in that window is not lost.
        """
        pub = self._publisher(robot)
        if self._trackers and not pub.matching_status.matching:
            deadline = time.monotonic() + REFERENCE_MATCH_WAIT
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(REFERENCE_MATCH_POLL)
            if not pub.matching_status.matching:
                log.warning("%s: no tracker subscribes to its reference after %g s; sent anyway",
                            robot, REFERENCE_MATCH_WAIT)
        pub.put(payload)

    def send_cancel(self, robot: str, goal_id: str | None, preempted_by: str | None = None,
                    failed: str | None = None) -> None:
        """Publish a cancel for ``goal_id`` on the robot's reference key (RELIABLE, BLOCK); ``preempted_by``
        names the goal replacing it (the tracker ends it ``preempted``); ``failed``, the reason the service
        failed it with (the tracker ends it ``failed`` with it)."""
        msg = Cancel(goal_id=goal_id, t=time.time(), preempted_by=preempted_by, failed=failed)
        self._publisher(robot).put(msg.encode())

    # ----------------------------------------------------------------------------------- callbacks

    def _emit(self, kind: str, who: str, data: dict[str, Any]) -> None:
        self.messages[kind] = self.messages.get(kind, 0) + 1
        try:
            self._loop.call_soon_threadsafe(self._on_event, kind, who, data)
        except RuntimeError:  # loop closed during shutdown
            pass

    def _decode(self, cls: Any, sample: Any) -> Any:
        try:
            return cls.decode(sample.payload.to_bytes())
        except ProtocolError as exc:
            self.decode_errors += 1
            log.debug("dropped bad %s on %s: %s", cls.__name__, sample.key_expr, exc)
            return None

    def _robot_from_key(self, sample: Any) -> str | None:
        try:
            return self.keys.robot_of(str(sample.key_expr))
        except ProtocolError:
            return None

    def _known(self, robot: str | None, kind: str, key: Any) -> bool:
        """Whether ``robot`` was announced; counts and logs (rate-limited) what is dropped otherwise."""
        with self._lock:
            known = robot is not None and robot in self._robots
        if not known:
            self.dropped["unannounced"] += 1
            self._warn.warning("unannounced", "dropped %s on %s: robot not announced by liveliness",
                               kind, key)
        return known

    def _mismatch(self, robot: str | None, claimed: str, kind: str, key: Any) -> bool:
        if robot == claimed:
            return False
        self.dropped["mismatch"] += 1
        self._warn.warning("mismatch", "dropped %s on %s naming robot %s", kind, key, claimed)
        return True

    def _on_pose(self, sample: Any) -> None:
        robot = self._robot_from_key(sample)
        if not self._known(robot, "pose", sample.key_expr):
            return
        pose = self._decode(Pose, sample)
        if pose is None:
            return
        now = time.time()
        with self._lock:
            r = self._robots.get(robot)
            if r is None:  # forgotten meanwhile
                return
            r.pose, r.pose_rx, r.last_seen = pose, now, now
        self._emit("pose", robot, {"robot": robot, **pose.to_dict()})

    def _on_status(self, sample: Any) -> None:
        robot = self._robot_from_key(sample)
        st = self._decode(Status, sample)
        if st is not None and not self._mismatch(robot, st.robot, "status", sample.key_expr):
            self._emit("status", st.robot, st.to_dict())

    def _on_telemetry_batch(self, sample: Any) -> None:
        """A tracker's telemetry batch: decoded in one go, the rows to take chosen with numpy, those
        handed to the loop as one ``telemetry_batch`` event of per-robot dicts (module docstring)."""
        try:
            self._telemetry_batch(str(sample.key_expr), sample.payload.to_bytes())
        except Exception as exc:  # noqa: BLE001 - a callback never raises into Zenoh
            self.dropped["batch"] += 1
            self._warn.warning("batch", "dropped telemetry batch on %s: %s", sample.key_expr, exc)

    def _telemetry_batch(self, key: str, payload: bytes) -> None:
        try:
            b = decode_telemetry_batch(payload)
        except ProtocolError as exc:
            self.decode_errors += 1
            self.dropped["batch"] += 1
            self._warn.warning("batch", "dropped telemetry batch on %s: %s", key, exc)
            return
        if self.keys.batch(b.sender, "telemetry") != key:
            self.dropped["mismatch"] += 1
            self._warn.warning("mismatch", "dropped telemetry batch on %s naming sender %s", key, b.sender)
            return
        if b.dropped:
            self.dropped["records"] += b.dropped
            self._warn.warning("records", "dropped %d telemetry rows on %s: a non-finite number or a code "
                               "out of range", b.dropped, key)
        self.messages["telemetry_batch"] += 1
        if not b.robots:
            return
        now = time.monotonic()
        tab = self._table(b, now)
        state, held = b.records["state"], b.records["held"]
        if not tab.speaks.all():
            unknown = int(np.count_nonzero(~tab.known))
            refused = int(np.count_nonzero(tab.known & ~tab.speaks))
            if unknown:
                self.dropped["unannounced"] += unknown
                self._warn.warning("unannounced", "dropped %d telemetry rows on %s: robots not announced",
                                   unknown, key)
            if refused:
                self.dropped["not_speaker"] += refused
                self._warn.warning("not_speaker", "dropped %d telemetry rows on %s: tracker %s does not "
                                   "speak for them", refused, key, b.sender)
        take = tab.speaks & ((state != 0) | (held != 0) | (state != tab.state)
                             | (now - tab.done >= IDLE_TELEMETRY_PERIOD))
        tab.state[:] = state
        rows = np.flatnonzero(take)
        if rows.size == 0:
            return
        tab.done[rows] = now
        self.rows_taken += int(rows.size)
        self.messages["telemetry"] += int(rows.size)
        self._emit_batch(b.sender, telemetry_dicts(b, rows))

    def _table(self, b: TelemetryBatch, now: float) -> _Table:
        """The remembered state of ``b``'s id table, its speakers looked up when stale."""
        key = (b.sender, b.robots)
        tab = self._tables.get(key)
        if tab is None:
            tab = self._tables[key] = _Table(len(b.robots))
            self._table_rows += len(b.robots)
            while len(self._tables) > MAX_TABLES or (self._table_rows > 2 * self.max_robots + MAX_BATCH_ROBOTS
                                                     and len(self._tables) > 1):
                (_, robots), _old = self._tables.popitem(last=False)
                self._table_rows -= len(robots)
        else:
            self._tables.move_to_end(key)
        if tab.version != self._version or now - tab.at > SPEAKERS_TTL:
            tab.version, tab.at = self._version, now
            tab.known[:], tab.speaks[:] = self._speakers(b.sender, b.robots, now)
        return tab

    def _speakers(self, tracker: str, robots: tuple[str, ...], mono: float) -> tuple[np.ndarray, np.ndarray]:
        """Per robot: announced, and announced and ``tracker`` may speak for it (:meth:`may_report`,
        for a whole id table under one lock)."""
        n = len(robots)
        known = np.zeros(n, dtype=bool)
        speaks = np.zeros(n, dtype=bool)
        with self._lock:
            table, claims, trackers = self._robots, self._claims, self._trackers
            alive = tracker in trackers and self._fresh(trackers[tracker], mono)
            for j, r in enumerate(robots):
                if r not in table:
                    continue
                known[j] = True
                held = claims.get(r)
                if not alive:
                    continue
                if not held:
                    speaks[j] = True
                    continue
                live = [t for t, left in held.items() if self._fresh(left, mono)
                        and t in trackers and self._fresh(trackers[t], mono)]
                speaks[j] = tracker in live or not live
        return known, speaks

    def _emit_batch(self, tracker: str, rows: list[dict[str, Any]]) -> None:
        try:
            self._loop.call_soon_threadsafe(self._on_event, "telemetry_batch", tracker,
                                            {"tracker": tracker, "rows": rows})
        except RuntimeError:  # loop closed during shutdown
            pass

    def _on_stats(self, sample: Any) -> None:
        stats = self._decode(TrackerStats, sample)
        if stats is not None:
            self._emit("stats", stats.tracker, stats.to_dict())

    def _on_robot_alive(self, sample: Any) -> None:
        import zenoh

        robot = self.keys.last_segment(str(sample.key_expr))
        try:
            validate_robot_id(robot)
        except ProtocolError:
            return
        now = time.time()
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                r = self._admit(robot, now)
                if r is not None:
                    r.online, r.last_seen = True, now
            elif (r := self._robots.get(robot)) is not None:
                r.online, r.last_seen = False, now

    def _prune(self, table: dict[str, float | None], now: float) -> None:
        for k in [k for k, left in table.items() if not self._fresh(left, now)]:
            del table[k]

    def _on_tracker_alive(self, sample: Any) -> None:
        import zenoh

        tid = self.keys.last_segment(str(sample.key_expr))
        now = time.monotonic()
        with self._lock:
            self._version += 1
            self._prune(self._trackers, now)
            if sample.kind != zenoh.SampleKind.PUT:
                if tid in self._trackers:
                    self._trackers[tid] = now
            elif tid in self._trackers or len(self._trackers) < self.max_trackers:
                self._trackers[tid] = None
            else:
                self.dropped["trackers"] += 1
                self._warn.warning("trackers", "tracker %s not admitted: %d trackers known "
                                   "(REFCART_MAX_TRACKERS)", tid, self.max_trackers)

    def _on_claim(self, sample: Any) -> None:
        import zenoh

        parsed = self.keys.parse_claim(str(sample.key_expr))
        if parsed is None:
            return
        robot, tid = parsed
        now = time.monotonic()
        with self._lock:
            self._version += 1
            held = self._claims.get(robot)
            if sample.kind != zenoh.SampleKind.PUT:
                if held is not None and tid in held:
                    held[tid] = now
                return
            if held is None:
                for h in self._claims.values():
                    self._prune(h, now)
                for r in [r for r, h in self._claims.items() if not h]:
                    del self._claims[r]
                if len(self._claims) >= self.max_robots:
                    self.dropped["claims"] += 1
                    return
                held = self._claims[robot] = {}
            self._prune(held, now)
            if tid in held or len(held) < MAX_CLAIMS_PER_ROBOT:
                held[tid] = None
            else:
                self.dropped["claims"] += 1
