"""The service's composition root: one :class:`Runtime` per app instance.

It builds the collaborators and hands each what it needs (the goal log, the transport link, the planner,
the map store, the traffic admission, the goal pipeline, the ownership rules, reconciliation, the
live-event hub, the metrics), starts and stops them, routes the robots' live events to them, and answers
the routes with response models.  Routes call its methods only; its errors are :mod:`service.errors`
(mapped to HTTP by :mod:`service.api.errors`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from typing import Any

import numpy as np

from service import errors
from service.api.schemas import (
    GoalIn,
    GoalOut,
    GoalPage,
    JsonMapIn,
    MapIn,
    MapOut,
    PausedOut,
    Ready,
    RobotList,
    RobotOut,
    TrajectorySamples,
    YieldingOut,
)
from service.api.tickets import TicketBook
from service.events import LiveEvents
from service.goals.delivery import Delivery
from service.goals.locks import RobotLocks
from service.goals.owners import GoalOwners
from service.goals.pipeline import GoalPipeline
from service.goals.progress import with_via_passed
from service.goals.reconcile import Reconciler
from service.goals.retention import Retention
from service.goals.states import ACTIVE_STATES, GoalState
from service.goals.store import GoalStore, Probe
from service.hub import Hub, Subscription
from service.maps import MapStore
from service.metrics import Metrics
from service.planning import Planner, PlanPool
from service.robots.transport import Link, Transport
from service.settings import Settings
from service.traffic.admission import Traffic
from service.traffic.deadlock import Deadlocks
from service.traffic.keepouts import KeepoutPlanner
from service.traffic.yielding import Yielding
from session import zconf
from traffic.schedule import TrafficSchedule
from traffic.waitfor import WaitForGraph

log = logging.getLogger("refcart.service")

MAX_TRAJECTORY_SAMPLES = 20_000  # [-] per GET /trajectory
SAMPLE_EPS = 1e-9  # [s] slack when the last sample falls on the end of the reference
READY_PROBE_PERIOD = 1.0  # [s] the goal log's write probe runs at most this often (GET /readyz is open)
_ACTIVE = {s.value for s in ACTIVE_STATES}


class Runtime:
    """Everything one service instance owns.  Create, ``await start()``, ``await stop()``.

    Parameters
    ----------
    settings : Settings
    planner : Planner, optional
        Default :class:`~service.planning.PlanPool` (worker processes);
        :class:`~service.planning.InlinePlanner` plans in this process.
    transport : Transport, optional
        Default: a :class:`~service.robots.bridge.ZenohBridge` opened at :meth:`start`;
        :class:`~service.robots.transport.LocalTransport` keeps the robots' side in this process.
    """

    def __init__(
        self, settings: Settings, *, planner: Planner | None = None, transport: Transport | None = None
    ) -> None:
        self.settings = settings
        self.store = GoalStore(settings.db_path, max_bytes=settings.db_max_bytes,
                               reference_max_bytes=settings.db_reference_max_bytes)
        self.retention = Retention(self.store, settings.retention_max_age, settings.retention_max_goals,
                                   settings.retention_period)
        self._probe: tuple[float, Probe] | None = None  # ([s monotonic], the last probe)
        self._probe_lock = asyncio.Lock()  # one probe at a time
        self.link = Link(transport)
        self.maps = MapStore(settings.resolved_map_store(), settings.map_path, settings.map_limits())
        self.hub = Hub(settings.telemetry_queue)
        self.tickets = TicketBook()
        pool = planner or PlanPool(
            settings.plan_workers, settings.plan_nice, settings.plan_grace, map_limits=settings.map_limits()
        )
        self._map_lock = asyncio.Lock()  # one map upload at a time
        schedule = TrafficSchedule(None, origin=math.floor(time.time()))  # the live traffic schedule
        # plans around the idle carts (with the traffic schedule off, each goal is planned alone)
        self.planner: Planner = KeepoutPlanner(pool, schedule) if settings.traffic else pool
        # the wait-for graph of the waiting goals: its cycles (deadlocks) are resolved by the retry
        self.deadlocks = Deadlocks(WaitForGraph(), self.planner, self.maps, settings)
        self.traffic = Traffic(schedule, self.store, self.link, self.planner, self.maps, settings,
                               waits=self.deadlocks)
        self.deadlocks.on_cycle(self.traffic.changed)
        self.owners = GoalOwners(self.link, self.store)
        self.metrics = Metrics(self._metric_source)
        locks = RobotLocks()
        # what is published counts once a tracker confirms it: references and cancels sent until then
        self.delivery = Delivery(self.store, self.link, self.traffic, locks, self.owners.owner,
                                 settings.reference_confirm_timeout)
        # idle carts in a goal's way sent aside (YIELD goals), per the fleet's and each robot's setting
        self.yielding = Yielding(lambda: self.traffic.schedule, self.store, self.link, self.planner,
                                 self.maps, settings, locks)
        self.goals = GoalPipeline(self.store, self.link, self.planner, self.maps, self.traffic, self.metrics,
                                  settings, locks, self.delivery, self.yielding, deadlocks=self.deadlocks)
        # goals active at the last stop: adopted, settled or aborted by the trackers' word
        self.events = LiveEvents(self.store, self.owners, self.goals, self.traffic, self.hub, settings,
                                 self.delivery)
        self.reconciler = Reconciler(self.store, self.link, self.owners, self.hub, self.events.apply_status,
                                     self.delivery.recancel, settings.reconcile_window,
                                     settings.reconcile_period)
        self.delivery.board = self.reconciler.board
        self.started = False

    @property
    def transport(self) -> Transport | None:
        """The robots' transport, None before :meth:`start` opened it."""
        return self.link.transport

    # ----------------------------------------------------------------------------------- life cycle

    async def start(self) -> None:
        await self.planner.start()  # before Zenoh: the forkserver must not inherit its threads
        if self.maps.ref is not None and self.maps.state.summary is None:  # the initial map: built once
            self.maps.set_summary(await self.planner.validate_map(self.maps.ref))
        await self.planner.warm(self.maps.ref)
        if self.link.transport is None:
            from service.robots.bridge import ZenohBridge

            s = self.settings
            setup = zconf.ZenohSetup(
                connect=list(s.connect),
                listen=list(s.listen),
                config_file=str(s.zenoh_config) if s.zenoh_config else None,
                mode=s.zenoh_mode,
                prefix=s.prefix,
            )
            self.link.transport = ZenohBridge(setup, asyncio.get_running_loop(), self.events.on_event,
                                              max_robots=s.max_robots, robot_ttl=s.robot_ttl,
                                              max_trackers=s.max_trackers)
        await asyncio.to_thread(self.link.transport.open)
        self.started = True
        self.goals.start()
        self.delivery.start()
        await self.reconciler.start()
        self.retention.start()

    async def stop(self) -> None:
        await self.retention.stop()
        await self.goals.stop()
        await self.delivery.stop()
        await self.reconciler.stop()
        self.started = False
        if self.transport is not None:
            await asyncio.to_thread(self.transport.close)
        self.planner.close()
        self.store.close()

    async def ready(self) -> Ready:
        """Zenoh connected, the planning pool up, reconciliation settled, and the goal log writable with
        room for a goal (:meth:`GoalStore.probe <service.goals.store.GoalStore.probe>`, on a thread)."""
        z = self.transport is not None and self.transport.connected()
        probe = await self.probe_storage()
        parts = {"zenoh": z, "planner": self.planner.ready, "db": probe.ok}
        return Ready(ready=all(parts.values()) and self.reconciler.settled, db_problem=probe.problem, **parts)

    async def probe_storage(self) -> Probe:
        """The goal log's write probe, rerun at most every :data:`READY_PROBE_PERIOD` s (a flood of
        ``GET /readyz`` makes no more writes)."""
        async with self._probe_lock:
            now = time.monotonic()
            if self._probe is None or now - self._probe[0] >= READY_PROBE_PERIOD:
                probe = await asyncio.to_thread(self.store.probe, self.settings.db_min_free_bytes)
                last = None if self._probe is None else self._probe[1]
                if not probe.ok and (last is None or last.ok):
                    log.warning("goal log not ready: %s", probe.problem)
                elif probe.ok and last is not None and not last.ok:
                    log.warning("goal log ready again")
                self._probe = (time.monotonic(), probe)
            return self._probe[1]

    def metrics_text(self) -> bytes:
        """The Prometheus exposition of this instance."""
        return self.metrics.render()

    def _metric_source(self) -> dict[str, Any]:
        t = self.transport
        robots = t.robots() if t else []
        online = sum(r.online for r in robots)
        return {
            "goal_counts": self.store.counts_by_state(),
            "robots_online": online,
            "robots_offline": len(set(self.store.robots()) | {r.id for r in robots}) - online,
            "trackers": len(t.trackers()) if t else 0,
            "plans_in_flight": self.planner.in_flight,
            "messages": dict(t.messages) if t else {},
            "decode_errors": t.decode_errors if t else 0,
            "dropped": dict(getattr(t, "dropped", {})) if t else {},
            "status_rejected": dict(self.owners.rejected),
            "telemetry_rejected": self.owners.telemetry_rejected,
            "goals_reopened": self.owners.reopened,
            "tracker_stats": self.events.fresh_tracker_stats(),
            "dropped_trackers": self.events.dropped_trackers,
            "goals_pruned": self.retention.pruned,
        }

    # ---------------------------------------------------------------------------------- live events

    def subscribe(self, robots: frozenset[str] | None, kinds: frozenset[str]) -> Subscription:
        """A live-event subscription (``robots`` None = every robot); end it with :meth:`unsubscribe`."""
        return self.hub.subscribe(robots, kinds)

    def unsubscribe(self, sub: Subscription) -> None:
        self.hub.unsubscribe(sub)

    # ---------------------------------------------------------------------------------------- goals

    def _goal_out(self, row: dict[str, Any]) -> GoalOut:
        out = dict(row)
        out["trajectory"] = out.pop("summary", None)
        prog = self.events.progress(out["id"]) if out["state"] in _ACTIVE else None
        if prog is not None:
            out["progress"] = with_via_passed(prog, out["trajectory"])
        out["cancel_pending"] = self.delivery.cancel_pending(out["id"])
        w = self.traffic.waiting.get(out["id"]) if out["state"] == GoalState.WAITING.value else None
        out["waiting_for"] = None if w is None else list(w.blocking)
        return GoalOut.model_validate(out)

    def _row(self, goal_id: str) -> dict[str, Any]:
        row = self.store.get(goal_id)
        if row is None:
            raise errors.GoalNotFound(f"no goal {goal_id}")
        return row

    def get_goal(self, goal_id: str) -> GoalOut:
        return self._goal_out(self._row(goal_id))

    def list_goals(
        self, robot: str | None, state: GoalState | None, limit: int, offset: int
    ) -> GoalPage:
        """Goals newest first, filtered by robot and state, ``limit`` from ``offset``."""
        rows, total = self.store.list(robot, state.value if state else None, limit, offset)
        return GoalPage(items=[self._goal_out(r) for r in rows], total=total, limit=limit, offset=offset)

    async def submit_goal(self, robot: str, body: GoalIn) -> GoalOut:
        """Run the goal pipeline (:meth:`service.goals.pipeline.GoalPipeline.submit`) for ``robot``.

        Returns the goal, state ``accepted`` or ``waiting``; raises a
        :class:`~service.errors.ServiceError` with nothing recorded, except a failed publish (the goal is
        recorded ``failed``).
        """
        return self.get_goal(await self.goals.submit(robot, body))

    async def cancel_goal(self, goal_id: str) -> GoalOut:
        """Publish a cancel for the goal, whatever the log says, so the cart always stops
        (:meth:`service.goals.pipeline.GoalPipeline.cancel`).

        An active goal is marked canceled.  A goal the log has as ended is canceled too when its owner
        still reports it running (a forged terminal status, :mod:`service.goals.owners`), or while an earlier
        stop of it is not confirmed yet; only a goal that truly ended per its owner answers
        :class:`~service.errors.GoalNotActive` (409).  The goal's ``cancel_pending`` says whether its
        owner has confirmed the stop within ``cancel_confirm_wait`` s (the cancel is sent again until it
        does).

        When the goal log is full the cancel is still sent (and followed) and the cart stops; the answer
        is :class:`~service.errors.StorageFull` (507) saying the cancel was sent.
        """
        row = self._row(goal_id)
        still_runs = self.owners.live_goal(row["robot"]) == goal_id
        wait = self.settings.cancel_confirm_wait
        await self.goals.cancel(row, self.events.progress(goal_id), still_runs, wait)
        return self.get_goal(goal_id)

    def trajectory(self, goal_id: str, dt: float) -> TrajectorySamples:
        """The goal's planned reference sampled every ``dt`` [s] (its end included)."""
        row = self._row(goal_id)
        text = self.store.reference(goal_id)
        if text is None and (size := self.store.reference_bytes(goal_id)) is not None:
            raise errors.NoTrajectory(
                f"goal {goal_id}'s reference ({size} bytes) was longer than the goal log keeps "
                f"({self.settings.db_reference_max_bytes} bytes): only its summary is kept")
        if text is None:
            raise errors.NoTrajectory(f"goal {goal_id} ({row['mode']} mode) has no planned trajectory")
        from planner.reference import codec

        ref = codec.from_json(json.loads(text))
        duration = float(ref.duration)
        span = duration if math.isfinite(duration) else float(getattr(ref, "period", 0.0) or 0.0)
        n = int(span / dt) + 2
        if n > MAX_TRAJECTORY_SAMPLES:
            raise errors.InvalidRequest(
                f"dt={dt} gives {n} samples (at most {MAX_TRAJECTORY_SAMPLES})", field="dt"
            )
        t = np.arange(int(math.floor(span / dt + SAMPLE_EPS)) + 1) * dt  # (n,) [s]
        if span - t[-1] > SAMPLE_EPS:
            t = np.append(t, span)
        s = ref.sample(t)
        return TrajectorySamples(
            goal_id=goal_id,
            kind=row["summary"]["kind"] if row["summary"] else "trajectory",
            duration=duration if math.isfinite(duration) else None,
            dt=dt,
            t=t.tolist(),
            **{k: np.asarray(getattr(s, k), dtype=float).tolist() for k in ("x", "y", "theta", "v", "omega")},
        )

    # --------------------------------------------------------------------------------------- robots

    def get_robot(self, robot: str) -> RobotOut:
        """What is known of ``robot``; raises RobotUnknown for a robot never seen nor in the goal log."""
        info = self.transport.robot(robot) if self.transport else None
        if info is None and robot not in self.store.robots():
            raise errors.RobotUnknown(f"robot {robot} has never been seen")
        active = self.store.active_for(robot)
        return RobotOut(
            id=robot,
            online=bool(info and info.online),
            pose=info.pose.to_dict() if info and info.pose else None,
            last_seen=info.last_seen if info else None,
            current_goal=active["id"] if active else None,
            goal_state=active["state"] if active else None,
            may_yield=self.yielding.may_yield(robot),
            paused=robot in self.traffic.paused,
        )

    def set_yielding(self, robot: str, allowed: bool) -> YieldingOut:
        """Allow or forbid sending ``robot`` aside out of other goals' way (kept in memory: a restart
        allows every robot again); raises RobotUnknown for a robot never seen nor in the goal log."""
        self.get_robot(robot)
        self.yielding.set_allowed(robot, allowed)
        return YieldingOut(robot=robot, allowed=self.yielding.allowed(robot),
                           may_yield=self.yielding.may_yield(robot))

    async def set_paused(self, robot: str, paused: bool) -> PausedOut:
        """Pause or resume ``robot`` (:meth:`GoalPipeline.pause`; kept in memory: a restarted service has
        no robot paused); raises RobotUnknown for a robot never seen, NotPausable (nothing changed)."""
        self.get_robot(robot)
        row = await (self.goals.pause(robot) if paused else self.goals.resume(robot))
        return PausedOut(robot=robot, paused=robot in self.traffic.paused, goal_id=row["id"] if row else None,
                         goal_state=row["state"] if row else None)

    def list_robots(self) -> RobotList:
        ids = {r.id for r in self.transport.robots()} if self.transport else set()
        ids |= set(self.store.robots())
        return RobotList(items=[self.get_robot(r) for r in sorted(ids)])

    # ------------------------------------------------------------------------------------------ map

    async def get_map(self) -> MapOut:
        return MapOut.model_validate(await asyncio.to_thread(self.maps.document))

    async def put_map(self, body: MapIn) -> MapOut:
        """Check and stage the map (cheap checks on a thread), have a planning worker build it within
        the map limits and their budget, then switch to it; raises MapInvalid (nothing changes).

        Nothing heavy runs in this process: the rasterisation and the clearance field are the worker's.
        """
        async with self._map_lock:
            if isinstance(body, JsonMapIn):
                staged = await asyncio.to_thread(self.maps.stage_json, body.map)
            else:
                staged = await asyncio.to_thread(self.maps.stage_ros, body.yaml, body.image)
            try:
                summary = await self.planner.validate_map(staged.ref)
            except BaseException:
                await asyncio.to_thread(self.maps.discard, staged)
                raise
            await asyncio.to_thread(self.maps.commit, staged, summary)
        await self.planner.warm(self.maps.ref)  # loaded before the next goal needs it
        return await self.get_map()
