"""The tracker node: a :class:`tracker.core.TrackerCore` on Zenoh.

:class:`TrackerNode` owns the Zenoh side: the pose ring and the reference subscriber, per-robot
command/telemetry/status publishers (declared by a worker thread), a liveliness token and the stats
key, and runs the core in a :class:`process.loop.FixedRateLoop` (its thread optionally under SCHED_FIFO,
``rt_priority``).  Commands are published by :class:`tracker.cmdout.CommandOut`, telemetry (one
batch per tick, the per-robot keys on demand) by :class:`tracker.telemetry.TelemetryOut`; which carts
it speaks for is its core's ownership policy (:mod:`tracker.ownership`).

The receive path (:mod:`tracker.ingest`): per-robot poses (``P/*/pose``) and pose batches
(``P/batch/*/pose``) are drained from bounded rings at each tick, the newest per key; robots get a
slot only while announced by liveliness (``P/alive/robot/*``) and up to ``max_robots``.  Departed
robots give their slot back (:meth:`TrackerNode.depart`, every :data:`DEPARTURE_SCAN_PERIOD`): an idle
robot (no goal, not stopping) whose token left, or whose pose has been silent for ``departure_time``;
its publishers are undeclared, its goal board entries stay (history), and a robot that comes back is
given a slot again.  The commands
of carts whose poses come in a sim's batches go back to that sim as one :class:`wire.batch.CmdBatch`
per tick (``P/batch/<sim>/cmd``), the others on their own ``cmd`` key.  Every message is isolated:
one that fails to decode (or whose handling raises) is counted and dropped, its key logged
(rate-limited), and the loop goes on.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import os
import queue
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from process.loop import FixedRateLoop
from tracker.cmdout import CommandOut
from tracker.core import TrackerCore
from tracker.goalboard import GoalBoard
from tracker.goals import Event
from tracker.ingest import MAX_POSE_AHEAD, PoseIntake
from tracker.params import TrackerParams
from tracker.slots import ACTIVE_PHASES
from tracker.telemetry import TelemetryOut
from wire.codecs import decode_pose
from wire.errors import ProtocolError
from wire.keys import Keys
from wire.payloads import MAX_SMALL_BYTES, Status, TrackerStats, decode_reference_message
from wire.states import GoalState

__all__ = ["TrackerNode"]

log = logging.getLogger("refcart.tracker")

#: a tick longer than this many periods is logged with its breakdown
SLOW_TICK_PERIODS = 5
#: poses buffered between two ticks (the oldest are dropped beyond)
POSE_RING_CAPACITY = 65536
#: pose batches buffered between two ticks (a few per sim)
BATCH_RING_CAPACITY = 256
GC_FULL_PERIOD = 600.0  # [s] between two full garbage collections (see TrackerNode._gc)
DEPARTURE_SCAN_PERIOD = 1.0  # [s] between two looks for departed robots (TrackerNode.depart)
#: [-] status repeats (tracker.goalboard) handed to the worker per tick: the goals accepted together fall
#: due together, and a thousand puts at once on the worker thread would hold the interpreter (GIL) for
#: a large part of a period
REPEATS_PER_TICK = 32
_ACTIVE_CODES = np.array([int(p) for p in ACTIVE_PHASES], dtype=np.int8)


class TrackerNode:
    """A :class:`TrackerCore` on Zenoh.

    Parameters
    ----------
    session : zenoh.Session
    params : TrackerParams
    keys : Keys
    core : TrackerCore, optional
        Default ``TrackerCore(params)``; its params are the node's.
    """

    def __init__(self, session, params: TrackerParams | None = None, keys: Keys | None = None,
                 core: TrackerCore | None = None):
        from session.zconf import declare_publisher, publisher_options

        self._declare = declare_publisher
        self.session = session
        self.keys = keys or Keys()
        self.core = core or TrackerCore(params)
        self.policy = self.core.policy  # which carts this tracker speaks for (tracker.ownership)
        self.p = self.core.p
        self.tid = self.p.tracker_id
        self.loop = FixedRateLoop(self.p.rate, window=self.p.stats_window)
        # publishers are declared, and status messages (RELIABLE, BLOCK) sent, by a worker thread:
        # a burst of new robots or of goal transitions never stalls the control loop; until a
        # robot's publishers exist its commands go out through session.put with the same QoS
        self.telemetry = TelemetryOut(self)
        self._status_pubs: dict[str, Any] = {}
        self._declared: dict[int, str] = {}  # slot -> robot whose publishers were requested for it
        self._declared_n = 0  # [-] slots looked at by _pubs_for at _declared_version
        self._declared_version = 0  # [-] the slot table's version then
        self._pub_lock = threading.Lock()  # a slot's publishers installed (worker) or released (loop)
        self._last_departures = time.monotonic()  # [s monotonic] last look for departed robots
        self.departed = 0  # [-] slots given back
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()
        self._repeats: deque[tuple[str, bytes]] = deque()  # status repeats not yet handed to the worker
        self._worker = threading.Thread(target=self._work, name="tracker-outbox", daemon=True)
        self._worker.start()
        self.poses_rejected = 0
        self.refs_rejected = 0
        self._last_stats = -math.inf
        self._last_full_gc = time.monotonic()
        self._last_log = time.monotonic()
        self.stats_log_period = self.p.stats_log_period  # [s]
        self._stage_sum = [0.0] * 5  # [s] per stage of the tick (poses, control, commands, status, telemetry)
        self._stage_ticks = 0  # [-] ticks summed in _stage_sum (reset at each stats line)
        self._stats_pub = declare_publisher(session, self.keys.stats(self.tid), "stats")
        self._token = session.liveliness().declare_token(self.keys.alive_tracker(self.tid))
        self.goals = GoalBoard(session, self.keys, self.tid, self.policy.may_report)  # queryable + repeats
        # poses go through a bounded ring (newest win) drained by the loop: no backlog can build up
        # behind a busy interpreter, as it would with a callback per sample
        import zenoh

        self.intake = PoseIntake(self.core, self.keys, self.p.max_robots)
        self._put_kind = zenoh.SampleKind.PUT
        self._alive_sub = session.liveliness().declare_subscriber(self.keys.all_alive_robots(),
                                                                  self._on_alive, history=True)
        self._pose_ring = session.declare_subscriber(self.keys.all("pose"),
                                                     zenoh.handlers.RingChannel(POSE_RING_CAPACITY))
        self._batch_ring = session.declare_subscriber(self.keys.all_batches("pose"),
                                                      zenoh.handlers.RingChannel(BATCH_RING_CAPACITY))
        cmd_put = {k: v for k, v in publisher_options("cmd").items() if k != "reliability"}
        self.commands = CommandOut(session, self.keys, self.core, self.intake, declare_publisher, cmd_put,
                                   lambda i, robot: self._outbox.put(("declare_cmd", i, robot)))
        self._ref_sub = session.declare_subscriber(self.keys.all("reference"), self._on_reference)

    # ------------------------------------------------------------------------- subscribers
    def _robot(self, key: str) -> str | None:
        robot = self.intake.robot_of_key(key)
        return robot if robot is not None and self.core.handles(robot) else None

    def _on_alive(self, sample) -> None:
        try:
            self.intake.on_alive(str(sample.key_expr), sample.kind == self._put_kind)
        except Exception as exc:  # noqa: BLE001 - a callback never raises into Zenoh
            self.intake.bad("liveliness", str(sample.key_expr), exc)

    def _drain_poses(self) -> int:
        """Take every pose batch and pose waiting; use the newest of each key.  Returns the count."""
        intake = self.intake
        batches: dict[str, Any] = {}
        recv = self._batch_ring.try_recv
        for _ in range(BATCH_RING_CAPACITY):
            sample = recv()
            if sample is None:
                break
            batches[str(sample.key_expr)] = sample
        n = 0
        mono = time.monotonic()
        for key, sample in batches.items():
            try:
                n += intake.ingest_batch(key, sample.payload.to_bytes(), mono)
            except Exception as exc:  # noqa: BLE001 - one bad batch never stops the loop
                intake.bad("batch", key, exc)
        latest: dict[str, Any] = {}
        recv = self._pose_ring.try_recv
        wall = time.time()
        k = 0
        while k < POSE_RING_CAPACITY:
            sample = recv()
            if sample is None:
                break
            latest[str(sample.key_expr)] = sample
            k += 1
        for key, sample in latest.items():
            try:
                robot = intake.robot_of_key(key)
                if robot is None:
                    intake.bad("pose", key, "not a robot's pose key")
                    continue
                if intake.slot(robot, key) < 0:  # admission first: a robot with no slot costs no decoding
                    continue
                t, x, y, th, v, w = decode_pose(sample.payload.to_bytes())
                if t > wall + MAX_POSE_AHEAD:
                    intake.bad("future", key, f"stamp {t - wall:.3g} s ahead")
                else:
                    self.core.set_pose(robot, t, x, y, th, v, w)
            except Exception as exc:  # noqa: BLE001 - one bad sample never stops the loop
                self.poses_rejected += 1
                intake.bad("pose", key, exc)
        return n + k

    def _on_reference(self, sample) -> None:
        try:
            self._reference(sample)
        except Exception as exc:  # noqa: BLE001 - a callback never raises into Zenoh
            self.refs_rejected += 1
            self.intake.bad("reference", str(sample.key_expr), exc)

    def _reference(self, sample) -> None:
        robot = self._robot(str(sample.key_expr))
        if robot is None or not self.policy.wants(robot):  # a fleet tracker's cold robot: not for the core
            return
        raw = sample.payload.to_bytes()
        try:
            msg = decode_reference_message(raw)
        except ProtocolError as exc:
            self.refs_rejected += 1
            goal_id = None
            try:
                goal_id = json.loads(raw).get("goal_id") if len(raw) <= MAX_SMALL_BYTES else None
                goal_id = goal_id if isinstance(goal_id, str) and goal_id else None
            except Exception:  # noqa: BLE001 - unreadable message: no goal id
                pass
            self.intake.bad("reference", str(sample.key_expr), exc)
            self.core.submit(robot, exc, goal_id)
            return
        try:
            self.core.submit(robot, msg)
        except Exception as exc:  # noqa: BLE001 - a planner error must not kill the callback
            log.warning("%s: reference rejected: %s", robot, exc)
            self.core.submit(robot, exc, getattr(msg, "goal_id", None))

    # ---------------------------------------------------------------------------- publishing
    def _pubs_for(self, n: int) -> None:
        """Ask the worker for the publishers of slots not yet requested for their robot (all slots are
        looked at again only after a slot changed hands)."""
        version = self.core.slots.version
        start = self._declared_n if version == self._declared_version else 0
        robots, declared = self.core.robots, self._declared
        for i in range(start, n):
            robot = robots[i]
            if robot and declared.get(i) != robot:
                declared[i] = robot
                self._outbox.put(("declare", i, robot))
        self._declared_n, self._declared_version = n, version

    def _holds(self, i: int, robot: str) -> bool:
        robots = self.core.robots
        return i < len(robots) and robots[i] == robot

    def depart(self, now: float) -> list[str]:
        """Give back the slots of the departed robots (:meth:`tracker.core.TrackerCore.departed`) at
        ``now`` [s UNIX]: their publishers undeclared (by the worker), the intake's maps and the output
        caches dropped.  Returns the robots."""
        if not self.policy.frees_departed():
            return []
        core = self.core
        robots = core.departed(now, self.intake.gone(core.robots))
        for robot in robots:
            with self._pub_lock:
                i = core.free(robot)
                if i < 0:
                    continue
                self._declared.pop(i, None)
                dead = self.telemetry.release(i) + self.commands.release(i)
            self.intake.release(i)
            self._outbox.put(("release", robot, dead))
            self.departed += 1
        if robots:
            log.info("%d departed robots gave their slot back (%d slots in use, %d robots): %s",
                     len(robots), len(core.robots), core.slots.live, ",".join(robots[:8]))
        return robots

    def _status(self, ev: Event, now: float) -> None:
        st = Status(t=now, robot=ev.robot, tracker=self.tid, goal_id=ev.goal_id, state=ev.state.value,
                    reason=ev.reason, detail=ev.detail)
        payload = st.encode()
        self.goals.record(st, payload)
        self._outbox.put(("status", ev, payload))

    def _work(self) -> None:
        """Worker: declare publishers, publish status messages in order, log transitions."""
        while True:
            item = self._outbox.get()
            if item is None:
                return
            try:
                if item[0] == "declare":  # a cart's cmd publisher only once it is sent a per-robot cmd
                    _, i, robot = item
                    pub = self._declare(self.session, self.keys.telemetry(robot), "telemetry")
                    with self._pub_lock:
                        held = self._holds(i, robot)  # the slot may have been given back meanwhile
                        if held:
                            self.telemetry.declared(i, pub)
                    if not held:
                        pub.undeclare()
                elif item[0] == "declare_cmd":
                    _, i, robot = item
                    pub = self._declare(self.session, self.keys.cmd(robot), "cmd")
                    with self._pub_lock:
                        held = self._holds(i, robot)
                        if held:
                            self.commands.pubs[i] = pub
                    if not held:
                        pub.undeclare()
                elif item[0] == "release":  # a departed robot's slot was given back
                    _, robot, dead = item
                    status = self._status_pubs.pop(robot, None)  # declared again by a later repeat
                    for obj in [*dead, *([status] if status is not None else [])]:
                        obj.undeclare()
                elif item[0] == "status":
                    _, ev, payload = item
                    self._status_pub(ev.robot).put(payload)
                    (log.warning if ev.state == GoalState.FAILED else log.info)(
                        "%s goal %s: %s%s%s", ev.robot, ev.goal_id, ev.state.value,
                        f" {ev.reason}" if ev.reason else "", f" ({ev.detail})" if ev.detail else "")
                elif item[0] == "repeat":  # tracker.goalboard: the latest status again, unchanged
                    self._status_pub(item[1]).put(item[2])
                elif item[0] == "flush":
                    item[1].set()
            except Exception as exc:  # noqa: BLE001 - a closed session on the way out
                log.warning("outbox: %s", exc)

    def _status_pub(self, robot: str) -> Any:
        pub = self._status_pubs.get(robot)
        if pub is None:
            pub = self._status_pubs[robot] = self._declare(self.session, self.keys.status(robot), "status")
        return pub

    def _flush_outbox(self, timeout: float = 5.0) -> None:
        done = threading.Event()
        self._outbox.put(("flush", done))
        done.wait(timeout)

    def stats(self, now: float | None = None) -> TrackerStats:
        """Current loop statistics as the stats payload."""
        s = self.loop.snapshot()
        core = self.core
        n = len(core.robots)
        return TrackerStats(t=time.time() if now is None else now, tracker=self.tid, rate=s.rate,
                            carts=core.slots.live,
                            active=int(np.isin(core.slots.phase[:n], _ACTIVE_CODES).sum()),
                            ticks=s.ticks, overruns=s.overruns, window=s.window, tick_p50=s.tick_p50,
                            tick_p99=s.tick_p99, tick_max=s.tick_max, jitter_p50=s.jitter_p50,
                            jitter_p99=s.jitter_p99)

    def _gc(self) -> None:
        """Keep the cyclic garbage collector's full passes out of the ticks.

        A full (generation 2) collection scans every goal and array of the fleet: with a thousand
        carts it lasts longer than a control period.  Every survivor is frozen once a second
        (``gc.freeze``: never scanned again), so a collection only scans what the last second
        allocated; every :data:`GC_FULL_PERIOD` the frozen objects are unfrozen and collected once, so
        cyclic garbage cannot pile up.
        """
        mono = time.monotonic()
        if mono - self._last_full_gc >= GC_FULL_PERIOD:
            self._last_full_gc = mono
            gc.unfreeze()
            c = time.perf_counter()
            found = gc.collect()
            log.info("full garbage collection: %d objects freed in %.1f ms", found,
                     1e3 * (time.perf_counter() - c))
        gc.freeze()

    def _stats(self, now: float) -> None:
        if now - self._last_stats < self.p.stats_period:
            return
        self._last_stats = now
        self._gc()
        st = self.stats(now)
        self._stats_pub.put(st.encode())
        mono = time.monotonic()
        if mono - self._last_log >= self.stats_log_period:
            self._last_log = mono
            log.info("stats: %d carts (%d active), %d ticks, %d overruns, %d tick gaps held, "
                     "tick p50 %.2f ms p99 %.2f ms max %.2f ms, jitter p50 %.2f ms p99 %.2f ms", st.carts,
                     st.active, st.ticks,
                     st.overruns, self.core.tick_gaps, 1e3 * st.tick_p50, 1e3 * st.tick_p99,
                     1e3 * st.tick_max, 1e3 * st.jitter_p50, 1e3 * st.jitter_p99)
            k = max(self._stage_ticks, 1)
            log.info("stages, mean per tick over %d ticks: poses %.3f ms, control %.3f ms, commands %.3f ms, "
                     "status %.3f ms, telemetry+stats %.3f ms; %d carts", self._stage_ticks,
                     *(1e3 * x / k for x in self._stage_sum), st.carts)
            self._stage_sum = [0.0] * 5
            self._stage_ticks = 0

    # --------------------------------------------------------------------------------- loop
    def tick(self, k: int = 0, deadline: float = 0.0) -> None:
        """One control tick: compute, publish commands, statuses, telemetry and stats."""
        c0 = time.perf_counter()
        drained = self._drain_poses()
        now = time.time()
        c1 = time.perf_counter()
        send, events = self.core.tick(now)
        c2 = time.perf_counter()
        n = len(self.core.robots)  # robots may appear meanwhile (pose callbacks): use one count
        self._pubs_for(n)
        if send.size:
            self.commands.send(send, now)
        c3 = time.perf_counter()
        for ev in events:
            self._status(ev, now)
        self._repeats.extend(self.goals.due())
        for _ in range(min(len(self._repeats), REPEATS_PER_TICK)):  # spread: no burst for the worker
            robot, payload = self._repeats.popleft()
            self._outbox.put(("repeat", robot, payload))
        for ev in self.policy.take_quiet():  # goals taken over with no status to publish: answered now
            self.goals.record_state(ev.robot, ev.goal_id, ev.state.value, ev.reason, ev.detail)
            log.info("%s goal %s: answered by this tracker now (%s, taken over)", ev.robot, ev.goal_id,
                     ev.state.value)
        c4 = time.perf_counter()
        self.telemetry.publish(now, n)
        mono = time.monotonic()
        if mono - self._last_departures >= DEPARTURE_SCAN_PERIOD:
            self._last_departures = mono
            self.depart(now)
        self._stats(now)
        c5 = time.perf_counter()
        st = self._stage_sum
        st[0] += c1 - c0
        st[1] += c2 - c1
        st[2] += c3 - c2
        st[3] += c4 - c3
        st[4] += c5 - c4
        self._stage_ticks += 1
        if c5 - c0 > SLOW_TICK_PERIODS * self.loop.period:
            log.warning("slow tick %.1f ms: poses %.1f ms (%d samples), control %.1f ms, "
                        "%d commands %.1f ms, %d status %.1f ms, telemetry+stats %.1f ms",
                        1e3 * (c5 - c0), 1e3 * (c1 - c0), drained, 1e3 * (c2 - c1), send.size,
                        1e3 * (c3 - c2), len(events), 1e3 * (c4 - c3), 1e3 * (c5 - c4))

    def run(self) -> None:
        """Run at ``params.rate`` until :meth:`stop`, then stop every cart."""
        log.info("tracker %s at %.0f Hz under %r (robots %s)", self.tid, self.p.rate, self.keys.prefix,
                 ",".join(self.p.robots))
        self._realtime()
        try:
            self.loop.run(self.tick)
        finally:
            self._shutdown()

    def _realtime(self) -> None:
        """Run the calling (loop) thread under SCHED_FIFO at ``rt_priority`` (0: leave it as it is).

        A control loop's usual deployment: its work each period is not queued behind the other
        processes of a busy host.  Only this thread: the outbox worker and Zenoh's threads keep
        their scheduling.  Without the privilege (CAP_SYS_NICE) it says so and runs as it is.
        """
        prio = int(getattr(self.p, "rt_priority", 0))
        if prio <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))  # 0: this thread (Linux)
            log.info("control loop thread under SCHED_FIFO priority %d", prio)
        except (OSError, AttributeError) as exc:
            log.warning("control loop thread left under normal scheduling (SCHED_FIFO %d refused: %s)",
                        prio, exc)

    def stop(self) -> None:
        self.loop.stop()

    def _shutdown(self) -> None:
        now = time.time()
        send, events = self.core.shutdown(now)
        self._pubs_for(len(self.core.robots))
        try:
            if send.size:
                self.commands.send(send, now)
            for ev in events:
                self._status(ev, now)
            self._flush_outbox()
        except Exception as exc:  # noqa: BLE001 - best effort on the way out
            log.warning("shutdown: %s", exc)

    def close(self) -> None:
        """Undeclare every Zenoh entity of the node."""
        self._outbox.put(None)
        self._worker.join(5.0)
        self.goals.close()
        for obj in [self._pose_ring, self._batch_ring, self._alive_sub, self._ref_sub, self._token,
                    self._stats_pub, *self.commands.entities(),
                    *self.telemetry.entities(), *self._status_pubs.values()]:
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001 - session may already be closed
                pass
