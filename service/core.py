"""The service's state and goal logic (routes stay thin): goal log, Zenoh bridge, planning pool, map,
live-event hub and metrics, wired together for one app instance.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
import uuid
from typing import Any

import numpy as np

from service import errors
from service.bridge import ZenohBridge
from service.db import GoalStore
from service.hub import Event, Hub
from service.maps import MapStore
from service.metrics import Metrics
from service.planning import PlanPool
from service.schemas import ACTIVE_STATES, GoalIn, Mode
from service.settings import Settings
from wire import protocol, zconf

log = logging.getLogger("refcart.service")

PROGRESS_WRITE_PERIOD = 1.0  # [s] at most one progress write per goal and period
MAX_TRAJECTORY_SAMPLES = 20_000  # [-] per GET /trajectory
_ACTIVE = {s.value for s in ACTIVE_STATES}


class Runtime:
    """Everything one service instance owns.  Create, ``await start()``, ``await stop()``."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.store = GoalStore(settings.db_path)
        self.aborted_at_start = self.store.abort_active("SERVICE_RESTART", "the service restarted")
        self.maps = MapStore(settings.resolved_map_store(), settings.map_path)
        self.hub = Hub(settings.telemetry_queue)
        self.pool = PlanPool(settings.plan_workers, settings.plan_nice, settings.plan_grace)
        self.bridge: ZenohBridge | None = None
        self.metrics = Metrics(self._metric_source)
        self.tracker_stats: dict[str, dict[str, Any]] = {}
        self._progress: dict[str, dict[str, Any]] = {}
        self._progress_written: dict[str, float] = {}
        self._pose_sent: dict[str, float] = {}
        self._locks: dict[str, asyncio.Lock] = {}
        self.started = False

    # ----------------------------------------------------------------------------------- life cycle

    async def start(self) -> None:
        await self.pool.start()  # before Zenoh: the forkserver must not inherit its threads
        await self.pool.warm(self.maps.ref)
        s = self.settings
        setup = zconf.ZenohSetup(
            connect=list(s.connect),
            listen=list(s.listen),
            config_file=str(s.zenoh_config) if s.zenoh_config else None,
            mode=s.zenoh_mode,
            prefix=s.prefix,
        )
        self.bridge = ZenohBridge(setup, asyncio.get_running_loop(), self.on_event)
        await asyncio.to_thread(self.bridge.open)
        self.started = True
        if self.aborted_at_start:
            log.warning(
                "%d goal(s) active at the last stop were marked aborted (SERVICE_RESTART)",
                self.aborted_at_start,
            )

    async def stop(self) -> None:
        self.started = False
        if self.bridge is not None:
            await asyncio.to_thread(self.bridge.close)
        self.pool.close()
        self.store.close()

    def ready(self) -> dict[str, bool]:
        z = self.bridge is not None and self.bridge.connected()
        out = {"zenoh": z, "planner": self.pool.ready, "db": self.store.ping()}
        return {"ready": all(out.values()), **out}

    def _metric_source(self) -> dict[str, Any]:
        robots = self.bridge.robots() if self.bridge else []
        online = sum(r.online for r in robots)
        return {
            "goal_counts": self.store.counts_by_state(),
            "robots_online": online,
            "robots_offline": len(set(self.store.robots()) | {r.id for r in robots}) - online,
            "trackers": len(self.bridge.trackers()) if self.bridge else 0,
            "plans_in_flight": self.pool.in_flight,
            "messages": dict(self.bridge.messages) if self.bridge else {},
            "decode_errors": self.bridge.decode_errors if self.bridge else 0,
            "tracker_stats": dict(self.tracker_stats),
        }

    # ---------------------------------------------------------------------------------- live events

    def on_event(self, kind: str, who: str, data: dict[str, Any]) -> None:
        """Called on the loop thread for each decoded Zenoh message."""
        now = time.monotonic()
        if kind == "pose":
            last = self._pose_sent.get(who, -math.inf)
            if now - last < 1.0 / self.settings.pose_event_rate:
                return
            self._pose_sent[who] = now
        elif kind == "telemetry":
            gid, prog = data.get("goal_id"), data.get("progress")
            if gid and prog is not None and data.get("state") in _ACTIVE:
                self._progress[gid] = prog
                if now - self._progress_written.get(gid, -math.inf) >= PROGRESS_WRITE_PERIOD:
                    self._progress_written[gid] = now
                    self.store.set_progress(gid, prog)
        elif kind == "status":
            gid = data.get("goal_id")
            if gid:
                prog = self._progress.get(gid)
                self.store.transition(gid, data["state"], data.get("reason"), data.get("detail"), prog)
                if data["state"] not in _ACTIVE:  # also for goals the service ended first (cancel, preempt)
                    self._progress.pop(gid, None)
                    self._progress_written.pop(gid, None)
        elif kind == "stats":
            self.tracker_stats[who] = data
            return
        self.hub.publish(Event(kind, who, data))

    # ---------------------------------------------------------------------------------------- goals

    def goal_out(self, row: dict[str, Any]) -> dict[str, Any]:
        out = dict(row)
        out["trajectory"] = out.pop("summary", None)
        if out["state"] in _ACTIVE and out["id"] in self._progress:
            out["progress"] = self._progress[out["id"]]
        return out

    def get_goal(self, goal_id: str) -> dict[str, Any]:
        row = self.store.get(goal_id)
        if row is None:
            raise errors.GoalNotFound(f"no goal {goal_id}")
        return self.goal_out(row)

    def _check_law(self, body: GoalIn) -> tuple[dict[str, Any] | None, float | None]:
        """Validate the law against the mode; returns (law spec or None, controlled-point offset d [m])."""
        if body.law is None:
            return None, None  # the tracker's default law and d for the mode
        from control.catalogue import LAWS, make_law
        from control.laws import LawError, LawKind

        spec = body.law.model_dump()
        point = body.mode == Mode.POINT
        info = LAWS[spec["name"]]
        if (info.kind is LawKind.POINT) != point:
            need = "a point law (eq13, eq14)" if point else "a tracking law (eq25, lq, eq26, eq28)"
            raise errors.InvalidRequest(
                f"mode {body.mode.value} needs {need}, got {spec['name']}",
                field="law.name",
                code="LAW_INVALID",
            )
        d = info.default_d  # the law's own controlled point (eq13: d = 0)
        try:
            make_law(spec, d=d)
        except LawError as exc:
            raise errors.InvalidRequest(str(exc), field="law", code="LAW_INVALID") from exc
        if info.needs_design_point and "v_r" not in spec["gains"]:
            # Planned and parking references come to rest (cusps, the goal), where a linear law
            # scheduled on the current (v_r, omega_r) is undefined (paper §5.2): refuse it now
            # rather than accept a goal that fails at its first stop.
            need = "v_r" if spec["name"] == "eq25" else "v_r and omega_r"
            raise errors.InvalidRequest(
                f"{spec['name']} needs a design point (gains {need}): the references of mode "
                f"{body.mode.value} come to rest, where the linear law is undefined",
                field="law.gains",
                code="LAW_INVALID",
            )
        return spec, (d if point else None)

    def _robot_for_goal(self, robot: str) -> protocol.Pose:
        info = self.bridge.robot(robot) if self.bridge else None
        if info is None:
            if robot in self.store.robots():
                raise errors.RobotOffline(f"robot {robot} is offline")
            raise errors.RobotUnknown(f"robot {robot} has never been seen on Zenoh")
        if not info.online:
            raise errors.RobotOffline(f"robot {robot} is offline (no liveliness token)")
        age = None if info.pose_rx is None else time.time() - info.pose_rx
        if info.pose is None or age is None or age > self.settings.pose_stale_after:
            raise errors.PoseStale(
                f"robot {robot} has no pose newer than {self.settings.pose_stale_after:g} s"
            )
        return info.pose

    async def submit_goal(self, robot: str, body: GoalIn) -> dict[str, Any]:
        """Plan (path mode), preempt the robot's active goal, record, publish; returns the GoalOut dict."""
        mode = Mode(body.mode)
        outcome = "error"
        try:
            law, d = self._check_law(body)
            tolerance = tuple(body.tolerance or self.settings.default_tolerance)
            limits = body.limits.model_dump(exclude_none=True) if body.limits is not None else None
            lock = self._locks.setdefault(robot, asyncio.Lock())
            async with lock:
                pose = self._robot_for_goal(robot)
                start = (pose.x, pose.y, pose.theta)
                trajectory, summary = None, None
                if mode == Mode.PATH:
                    t_plan = time.perf_counter()
                    try:
                        res = await self.pool.plan(
                            start,
                            tuple(body.pose),
                            map_ref=self.maps.ref,
                            limits=limits,
                            turning_radius=self.settings.turning_radius,
                            time_budget=self.settings.plan_time_budget,
                            dt=self.settings.trajectory_dt,
                        )
                    except errors.ServiceError as exc:
                        self.metrics.plan_seconds.labels(exc.code).observe(time.perf_counter() - t_plan)
                        raise
                    self.metrics.plan_seconds.labels("ok").observe(res.plan_time)
                    trajectory = res.reference
                    summary = {
                        "kind": "trajectory",
                        "duration": res.duration,
                        "length": res.length,
                        "plan_time": res.plan_time,
                        "start": list(start),
                    }
                else:
                    # park: the tracker builds the parking reference around the goal (protocol defaults);
                    # point: eq. (14) stabilisation, no reference
                    summary = {
                        "kind": mode.value,
                        "duration": None,
                        "length": None,
                        "plan_time": 0.0,
                        "start": list(start),
                    }
                goal_id = uuid.uuid4().hex
                now = time.time()
                ref = protocol.Reference(
                    goal_id=goal_id,
                    robot=robot,
                    mode=mode.value,
                    t0=now,
                    goal=tuple(body.pose),
                    tolerance=tolerance,
                    law=law,
                    trajectory=trajectory,
                    park=None,
                    d=d,
                )
                payload = ref.encode()  # raises ProtocolError on NaN/Inf: nothing recorded yet
                prev = self.store.active_for(robot)
                record = {
                    "id": goal_id,
                    "robot": robot,
                    "mode": mode.value,
                    "state": "accepted",
                    "pose": list(body.pose),
                    "tolerance": list(tolerance),
                    "limits": limits,
                    "law": law,
                    "created_at": now,
                    "updated_at": now,
                    "started_at": now,
                    "summary": summary,
                }
                self.store.insert(
                    record, None if trajectory is None else json.dumps(trajectory, allow_nan=False)
                )
                if prev is not None:
                    self.store.transition(
                        prev["id"], "preempted", "PREEMPTED", f"preempted by goal {goal_id}"
                    )
                try:
                    await asyncio.to_thread(self.bridge.publisher_put, robot, payload)
                except Exception as exc:  # noqa: BLE001 - any Zenoh failure
                    self.store.transition(goal_id, "failed", "ZENOH_UNAVAILABLE", str(exc))
                    raise errors.TransportUnavailable(f"cannot publish the reference: {exc}") from exc
                outcome = "accepted"
                return self.get_goal(goal_id)
        except errors.ServiceError as exc:
            outcome = exc.code
            raise
        finally:
            self.metrics.goals_submitted.labels(mode.value, outcome).inc()

    async def cancel_goal(self, goal_id: str) -> dict[str, Any]:
        row = self.store.get(goal_id)
        if row is None:
            raise errors.GoalNotFound(f"no goal {goal_id}")
        if row["state"] not in _ACTIVE:
            raise errors.GoalNotActive(f"goal {goal_id} is already {row['state']}")
        try:
            await asyncio.to_thread(self.bridge.send_cancel, row["robot"], goal_id)
        except Exception as exc:  # noqa: BLE001
            raise errors.TransportUnavailable(f"cannot publish the cancel: {exc}") from exc
        self.store.transition(
            goal_id, "canceled", "CANCELED", "canceled by request", self._progress.get(goal_id)
        )
        return self.get_goal(goal_id)

    def trajectory(self, goal_id: str, dt: float) -> dict[str, Any]:
        row = self.store.get(goal_id)
        if row is None:
            raise errors.GoalNotFound(f"no goal {goal_id}")
        text = self.store.reference(goal_id)
        if text is None:
            raise errors.ServiceError(
                f"goal {goal_id} ({row['mode']} mode) has no planned trajectory",
                code="NO_TRAJECTORY",
                status=404,
            )
        from planner.trajectory import reference_from_json

        ref = reference_from_json(json.loads(text))
        duration = float(ref.duration)
        span = duration if math.isfinite(duration) else float(getattr(ref, "period", 0.0) or 0.0)
        n = int(span / dt) + 2
        if n > MAX_TRAJECTORY_SAMPLES:
            raise errors.InvalidRequest(
                f"dt={dt} gives {n} samples (at most {MAX_TRAJECTORY_SAMPLES})", field="dt"
            )
        t = np.arange(int(math.floor(span / dt + 1e-9)) + 1) * dt
        if span - t[-1] > 1e-9:
            t = np.append(t, span)
        s = ref.sample(t)
        return {
            "goal_id": goal_id,
            "kind": row["summary"]["kind"] if row["summary"] else "trajectory",
            "duration": duration if math.isfinite(duration) else None,
            "dt": dt,
            "t": t.tolist(),
            **{k: np.asarray(getattr(s, k), dtype=float).tolist() for k in ("x", "y", "theta", "v", "omega")},
        }

    # --------------------------------------------------------------------------------------- robots

    def robot_out(self, robot: str) -> dict[str, Any]:
        info = self.bridge.robot(robot) if self.bridge else None
        if info is None and robot not in self.store.robots():
            raise errors.RobotUnknown(f"robot {robot} has never been seen")
        active = self.store.active_for(robot)
        return {
            "id": robot,
            "online": bool(info and info.online),
            "pose": info.pose.to_dict() if info and info.pose else None,
            "last_seen": info.last_seen if info else None,
            "current_goal": active["id"] if active else None,
            "goal_state": active["state"] if active else None,
        }

    def robots_out(self) -> list[dict[str, Any]]:
        ids = {r.id for r in self.bridge.robots()} if self.bridge else set()
        ids |= set(self.store.robots())
        return [self.robot_out(r) for r in sorted(ids)]
