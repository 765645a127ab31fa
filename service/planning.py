"""Planning in a process pool: OMPL holds the GIL while it solves, so plans never run in the API process.

Workers are started by a *forkserver* (never forked from the service, whose Zenoh threads must not be
copied), run at a raised niceness so the API and the telemetry bridge keep the CPU they need, and load
the planning map from its file once per map version.  A plan that outlives its time budget plus a grace
period is declared hung: the pool is replaced and the caller gets :class:`~service.errors.PlanTimeout`.
That time is the workers' own: what they spent waiting for a CPU (a niced worker on a crowded machine) is
not counted (:meth:`PlanPool._worked`).

An uploaded map is validated and rasterised here too (:meth:`PlanPool.validate_map`), never in the API
process: within the map's :class:`~planner.maps.limits.MapLimits` and their time budget, the worker that
built it keeps it, and a build that outlives budget plus grace replaces the pool (a 422 for the map).
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import importlib
import logging
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from planner.limits import Limits
from planner.maps.limits import MapLimits
from planner.paths.cost import DEFAULT_CUSP_PENALTY, DEFAULT_REVERSE_PENALTY, DEFAULT_REVERSING, Reversing
from planner.paths.costaware import Timing
from service.errors import MapInvalid, PlannerUnavailable, PlanningFailed, PlanTimeout

if TYPE_CHECKING:
    from planner.reference.codec import Reference

log = logging.getLogger("refcart.service.planning")

Pose3 = tuple[float, float, float]  # (x [m], y [m], theta [rad])

# --------------------------------------------------------------------------------- worker side

_MAP_CACHE: dict[tuple[str, int], Any] = {}
_MAP_LIMITS: list[MapLimits] = [MapLimits()]  # this worker's map limits (set by _worker_init)
WARM_HOLD = 0.3  # [s] a warm job keeps its worker busy this long so each worker gets one


PARENT_POLL_PERIOD = 1.0  # [s] how often a worker checks that the service process still exists


def _exit_with(service_pid: int) -> None:
    """Exit this worker once the service process is gone (killed with SIGKILL, say).

    Workers are children of the forkserver, not of the service, so nothing else stops them: without
    this an OMPL worker would outlive a crashed service.
    """
    while True:
        time.sleep(PARENT_POLL_PERIOD)
        try:
            os.kill(service_pid, 0)
        except ProcessLookupError:
            os._exit(0)
        except PermissionError:  # pragma: no cover - the pid was reused by another user's process
            os._exit(0)


def _worker_init(nice: int, service_pid: int, map_limits: MapLimits | None = None) -> None:
    if map_limits is not None:
        _MAP_LIMITS[0] = map_limits
    threading.Thread(target=_exit_with, args=(service_pid,), name="parent-watch", daemon=True).start()
    if nice:
        try:
            os.nice(nice)
        except OSError:  # pragma: no cover - not permitted: run at normal priority
            pass
    import planner.api  # noqa: F401 - load OMPL/Ruckig once per worker


def _ping() -> int:
    return os.getpid()


def _warm(map_ref: tuple[str, int] | None, hold: float) -> int:
    """Load the map into this worker's cache, then hold the worker so the next warm job goes elsewhere."""
    _load_map(map_ref)
    time.sleep(hold)
    return os.getpid()


def _load_map(map_ref: tuple[str, int] | None, limits: MapLimits | None = None) -> Any:
    """The map of ``map_ref`` (path, version), from this process's cache or loaded within ``limits``
    (default: this worker's)."""
    if map_ref is None:
        return None
    m = _MAP_CACHE.get(map_ref)
    if m is None:
        from planner.maps.map import load_map

        _MAP_CACHE.clear()
        m = _MAP_CACHE[map_ref] = load_map(map_ref[0], limits=limits or _MAP_LIMITS[0])
    return m


def map_summary(m: Any) -> dict[str, Any]:
    """The summary of a :class:`planner.maps.map.Map` in ``GET /v1/map`` (plain values)."""
    return {
        "bounds": [float(b) for b in m.bounds],
        "resolution": float(m.resolution),
        "polygons": len(m.polygons),
        "circles": len(m.circles),
        "occupied_cells": int(m.occupied.sum()),
        "footprint": m.footprint.to_dict(),
    }


def map_job(map_ref: tuple[str, int], limits: MapLimits) -> dict[str, Any]:
    """Validate and build the map of ``map_ref`` within ``limits`` (in a worker, which keeps it).

    Returns ``{"ok": True, "summary": dict, "build_time" [s]}`` or ``{"ok": False, "field": str,
    "message": str}``; never raises for a refused map.
    """
    from planner.errors import PlannerError

    t0 = time.perf_counter()
    _MAP_CACHE.pop(map_ref, None)
    try:
        m = _load_map(map_ref, limits)
    except PlannerError as exc:
        return {"ok": False, "field": getattr(exc, "field", None) or "map", "message": str(exc)}
    return {"ok": True, "summary": map_summary(m), "build_time": time.perf_counter() - t0}


def free_job(map_ref: tuple[str, int] | None, poses: list[Pose3]) -> list[bool]:
    """Whether the cart's footprint at each pose (x [m], y [m], theta [rad]) is free on the map of
    ``map_ref`` (None: free space, every pose is), as the planner checks a goal
    (:meth:`planner.maps.map.Map.is_valid`); in a worker, which keeps the map."""
    m = _load_map(map_ref)
    if m is None or not poses:
        return [True] * len(poses)
    import numpy as np

    a = np.asarray(poses, dtype=float).reshape(-1, 3)
    return [bool(v) for v in m.is_valid(a[:, 0], a[:, 1], a[:, 2])]


def _map_result(out: dict[str, Any]) -> dict[str, Any]:
    """The :func:`map_job` outcome as the map's summary, or :class:`MapInvalid` naming ``map.<field>``."""
    if not out["ok"]:
        field = out["field"]
        raise MapInvalid(out["message"], field="map" if field == "map" else f"map.{field}")
    return out["summary"]


@dataclass(frozen=True)
class PlanRequest:
    """One plan for a worker: everything :func:`plan_job` needs, picklable (plain values only)."""

    start: Pose3  # [m, m, rad] pose planned from (the robot's latest pose)
    goal: Pose3  # [m, m, rad] goal pose
    map_ref: tuple[str, int] | None  # (map file path, map version) loaded by the worker; None = free space
    limits: Limits  # [m/s, m/s^2, m/s^3, rad/s, rad/s^2] bounds of the reference cart
    turning_radius: float | None  # [m] None = the planner's default
    time_budget: float  # [s] OMPL solve budget
    # (x [m], y [m], clearance [m]) discs the cart's mid-axle point keeps out of: the other carts' held
    # footprints (service.traffic.admission), added to the map as circle obstacles
    keepouts: tuple[tuple[float, float, float], ...] = ()
    # the goal's planning options (service.api.schemas.GoalIn), by default the planner's defaults; a penalty
    # None = the planner's default (it is unused unless reversing is penalised, forward_first or quickest)
    timing: Timing = Timing.CC  # how the reference is timed along its path
    reversing: Reversing = DEFAULT_REVERSING  # where the path may drive backwards
    reverse_penalty: float | None = DEFAULT_REVERSE_PENALTY  # [-] cost factor of a reverse metre
    cusp_penalty: float | None = DEFAULT_CUSP_PENALTY  # [m] cost of a change of direction
    # [s] the longest reference accepted (planner.api.plan: ReferenceTooLong before it is timed or
    # sampled); None = no cap
    max_duration: float | None = None
    # the poses passed on the way (planner.via.parse_vias: {"pose": [m, m(, rad)], "tolerance": ...})
    via: tuple[dict[str, Any], ...] = ()
    # [m/s] a speed cap per leg of the path (len(via) + 1; None: limits.v_max only): planner.caps
    leg_v_max: tuple[float | None, ...] | None = None


def plan_job(req: PlanRequest) -> dict[str, Any]:
    """Run :func:`planner.api.plan` for ``req`` (in a worker) and return a picklable outcome.

    Returns ``{"ok": True, "reference": Reference, "duration" [s], "length" [m], "plan_time" [s],
    "planning_map": dict, ...}`` (the planner's reference object itself, pickled back to the service: it
    is written to JSON once, for the wire; the map it was planned on, ``LocalPlan.summary``) or
    ``{"ok": False, "code": str, "message": str}``; never raises for a planning error.  The request's
    keepouts are planned around on a local map (:func:`planner.around.plan_around`).
    """
    from planner.api import plan
    from planner.around import plan_around
    from planner.errors import PlannerError
    from planner.paths.cost import reverse_length
    from planner.via import parse_vias, with_headings
    from traffic.keepouts import Keepout

    def plan_on(world: Any, time_budget: float) -> Any:
        return plan(
            req.start,
            req.goal,
            map=world,
            limits=req.limits,
            turning_radius=req.turning_radius,
            time_budget=time_budget,
            timing=req.timing,
            reversing=req.reversing,
            reverse_penalty=req.reverse_penalty,
            cusp_penalty=req.cusp_penalty,
            max_duration=req.max_duration,
            via=vias or None,
            leg_v_max=req.leg_v_max,
        )

    t0 = time.perf_counter()
    try:
        # the other carts' keepouts: on the smallest window around the start and goal that holds a path
        keep = [Keepout(x, y, c, "") for x, y, c in req.keepouts]
        # the vias parsed once, a position-only one's heading filled in: the planner takes them as they are
        # (every window's plan), and the circles keep a footprint at each free
        vias = with_headings(req.start, parse_vias(list(req.via)), req.goal)
        local = plan_around(plan_on, _load_map(req.map_ref), keep, req.start, req.goal, req.time_budget,
                            via=[(v.x, v.y, v.theta) for v in vias])
        ref = local.reference
        return {
            "ok": True,
            "reference": ref,
            "duration": float(ref.duration),
            "length": float(ref.length),
            "plan_time": time.perf_counter() - t0,
            "reverse_length": float(reverse_length(_rs_segments(ref))),
            "cusps": len(ref.cusps),
            "planning_map": local.summary(),
            "via": list(ref.info.get("via", [])) if req.via else [],
            "leg_v_max": _leg_caps(req),
        }
    except PlannerError as exc:
        return {"ok": False, "code": str(getattr(exc.code, "value", exc.code)), "message": str(exc),
                "field": exc.field}


def _leg_caps(req: PlanRequest) -> list[float] | None:
    """[m/s] the speed cap of each leg the reference was timed with (:func:`planner.caps.leg_caps`: the
    request's caps clipped to its v_max, v_max where it gave none); None when the request gave none."""
    from planner.caps import leg_caps

    if req.leg_v_max is None:
        return None
    caps = leg_caps(req.leg_v_max, len(req.leg_v_max), req.limits)
    return [float(c) for c in caps] if caps is not None else [req.limits.v_max] * len(req.leg_v_max)


def _rs_segments(ref: Any) -> list[Any]:
    """The constant-curvature segments a reference was planned on (a curvature-continuous reference
    keeps its Reeds-Shepp path in ``rs_segments``; the directions are the same)."""
    return list(getattr(ref, "rs_segments", None) or ref.segments)


# -------------------------------------------------------------------------------- service side


@dataclass(frozen=True)
class PlanResult:
    reference: Reference  # the planned reference cart (planner.reference.codec.Reference)
    duration: float  # [s]
    length: float  # [m]
    plan_time: float  # [s] wall time from submission to result, queueing included
    reverse_length: float | None = None  # [m] length driven backwards
    cusps: int | None = None  # [-] changes of direction
    # the map the path was found on (planner.around.LocalPlan.summary): its window [m], circles [-], the
    # windows tried
    planning_map: dict[str, Any] | None = None
    # path goals through vias: where the reference passes each (planner.via.passes, with the via)
    via: tuple[dict[str, Any], ...] = ()
    # [m/s] path goals with leg_v_max: the cap each leg was timed with
    leg_v_max: list[float] | None = None


def _result(out: dict[str, Any], t0: float) -> PlanResult:
    """The :func:`plan_job` outcome as a result, or :class:`PlanningFailed` with the planner's code."""
    if not out["ok"]:
        raise PlanningFailed(out["code"], out["message"], field=out.get("field"))
    return PlanResult(out["reference"], out["duration"], out["length"], time.perf_counter() - t0,
                      out.get("reverse_length"), out.get("cusps"), out.get("planning_map"),
                      tuple(out.get("via", ())), out.get("leg_v_max"))


class Planner(Protocol):
    """What the runtime needs of a planner: :class:`PlanPool` (processes) or :class:`InlinePlanner`."""

    ready: bool  # accepts plans
    in_flight: int  # [-] plans submitted and not finished

    async def start(self) -> None: ...

    async def warm(self, map_ref: tuple[str, int] | None) -> None: ...

    async def plan(self, req: PlanRequest) -> PlanResult: ...

    async def validate_map(self, map_ref: tuple[str, int]) -> dict[str, Any]:
        """Build the map of ``map_ref`` (path, version) off the event loop; its summary, or MapInvalid."""
        ...

    async def free_poses(self, map_ref: tuple[str, int] | None, poses: list[Pose3]) -> list[bool]:
        """Whether the footprint at each pose is free on the map (:func:`free_job`), off the event loop."""
        ...

    def close(self) -> None: ...


class InlinePlanner:
    """Plans in a thread of this process, one at a time (real OMPL and Ruckig, no worker processes).

    For an embedded service and in-process tests: OMPL holds the GIL while it solves, so a service
    under load uses :class:`PlanPool`.
    """

    def __init__(self, map_limits: MapLimits | None = None) -> None:
        self.ready = False
        self.in_flight = 0
        self.map_limits = map_limits or MapLimits()
        self._lock = threading.Lock()

    async def start(self) -> None:
        await asyncio.to_thread(importlib.import_module, "planner.api")  # OMPL/Ruckig, once
        self.ready = True

    async def warm(self, map_ref: tuple[str, int] | None) -> None:
        await asyncio.to_thread(_load_map, map_ref, self.map_limits)

    async def validate_map(self, map_ref: tuple[str, int]) -> dict[str, Any]:
        """Build the map in a thread of this process (within the limits' cooperative time budget)."""
        return _map_result(await asyncio.to_thread(self._locked, map_job, map_ref, self.map_limits))

    def _locked(self, fn: Any, *args: Any) -> Any:
        with self._lock:
            return fn(*args)

    async def free_poses(self, map_ref: tuple[str, int] | None, poses: list[Pose3]) -> list[bool]:
        """:func:`free_job` in a thread of this process."""
        return await asyncio.to_thread(self._locked, free_job, map_ref, list(poses))

    async def plan(self, req: PlanRequest) -> PlanResult:
        """Plan ``req``; raises PlanningFailed or PlannerUnavailable (see :meth:`PlanPool.plan`)."""
        if not self.ready:
            raise PlannerUnavailable("the planner is not running")
        t0 = time.perf_counter()
        self.in_flight += 1
        try:
            out = await asyncio.to_thread(self._plan, req)
        finally:
            self.in_flight -= 1
        return _result(out, t0)

    def _plan(self, req: PlanRequest) -> dict[str, Any]:
        return self._locked(plan_job, req)

    def close(self) -> None:
        self.ready = False


#: [s] how often a plan's wait checks how long the workers waited for a CPU
STARVED_POLL = 0.5


def run_queue_wait(pid: int, tid: int | None = None) -> float | None:
    """[s] the time process ``pid`` (its thread ``tid``, default its main thread) has spent runnable but
    waiting for a CPU (Linux ``/proc/<pid>/task/<tid>/schedstat``, its second field in ns); None where it
    cannot be read."""
    try:
        with open(f"/proc/{pid}/task/{pid if tid is None else tid}/schedstat") as f:
            return int(f.read().split()[1]) * 1e-9
    except (OSError, ValueError, IndexError):
        return None


def _own_threads() -> list[int]:
    """The ids of this process's threads (none where ``/proc`` cannot be read)."""
    try:
        return [int(t) for t in os.listdir(f"/proc/{os.getpid()}/task")]
    except (OSError, ValueError):
        return []


class PlanPool:
    """A process pool for :func:`plan_job` with a hard time limit per plan.

    Parameters
    ----------
    workers : int
        Worker processes.
    nice : int
        Niceness added to each worker.
    grace : float
        [s] time past a plan's or a map build's budget before the worker is declared hung.
    map_limits : MapLimits, optional
        Limits of an uploaded map (its build's cooperative time budget among them).
    map_builder : callable, optional
        The job that builds a map in a worker, ``(map_ref, limits) -> dict`` (default :func:`map_job`);
        a module-level function, since it is sent to the worker by name.
    planner : callable, optional
        The job that plans in a worker, ``PlanRequest -> dict`` (default :func:`plan_job`), module-level
        for the same reason.
    """

    def __init__(self, workers: int = 2, nice: int = 5, grace: float = 10.0,
                 map_limits: MapLimits | None = None,
                 map_builder: Callable[[tuple[str, int], MapLimits], dict[str, Any]] | None = None,
                 planner: Callable[[PlanRequest], dict[str, Any]] | None = None) -> None:
        self.workers = workers
        self.nice = nice
        self.grace = grace
        self.map_limits = map_limits or MapLimits()
        self.map_builder = map_builder or map_job
        self.planner = planner or plan_job
        self._ctx = mp.get_context("forkserver")
        self._pool: cf.ProcessPoolExecutor | None = None
        self.in_flight = 0
        self.ready = False
        self.replacements = 0  # [-] pools replaced (a worker hung or died)

    def worker_pids(self) -> list[int]:
        """The process ids of the current pool's workers."""
        return list(getattr(self._pool, "_processes", None) or {})

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(
            self.workers, mp_context=self._ctx, initializer=_worker_init,
            initargs=(self.nice, os.getpid(), self.map_limits),
        )

    async def start(self) -> None:
        """Start the workers and wait until each has loaded the planner."""
        self._pool = self._new_pool()
        loop = asyncio.get_running_loop()
        await asyncio.gather(*(loop.run_in_executor(self._pool, _ping) for _ in range(self.workers)))
        self.ready = True

    async def warm(self, map_ref: tuple[str, int] | None) -> None:
        """Have every worker load ``map_ref`` now (a large map's clearance field takes seconds to build)."""
        pool = self._pool
        if pool is None or map_ref is None:
            return
        loop = asyncio.get_running_loop()
        try:
            await asyncio.gather(
                *(loop.run_in_executor(pool, _warm, map_ref, WARM_HOLD) for _ in range(self.workers))
            )
        except Exception as exc:  # noqa: BLE001 - a bad map fails at plan time with its own error
            log.warning("warming the planning map failed: %s", exc)

    def close(self) -> None:
        self.ready = False
        pool, self._pool = self._pool, None
        if pool is not None:
            self._kill(pool)

    @staticmethod
    def _kill(pool: cf.ProcessPoolExecutor) -> None:
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            try:
                p.kill()
            except Exception:  # noqa: BLE001 - already gone
                pass
        for p in procs:
            p.join(timeout=2.0)

    def _replace(self, pool: cf.ProcessPoolExecutor, kill: bool) -> None:
        """A new pool in place of ``pool`` (killed when ``kill``), unless another call replaced it."""
        if self._pool is pool:
            self._pool = self._new_pool()
            self.replacements += 1
            if kill:
                self._kill(pool)

    async def validate_map(self, map_ref: tuple[str, int]) -> dict[str, Any]:
        """Build the map in a worker within the limits' budget (plus the grace period, then the pool is
        replaced); returns its summary, raises MapInvalid or PlannerUnavailable."""
        pool = self._pool
        if pool is None or not self.ready:
            raise PlannerUnavailable("the planning pool is not running")
        loop = asyncio.get_running_loop()
        budget = self.map_limits.time_budget
        limit = None if budget is None else budget + self.grace
        self.in_flight += 1
        try:
            job = loop.run_in_executor(pool, self.map_builder, map_ref, self.map_limits)
            out = await asyncio.wait_for(job, limit)
        except TimeoutError:
            log.error("building a map exceeded %.1f s: replacing the planning pool", limit)
            self._replace(pool, kill=True)
            raise MapInvalid(f"the map did not build within {limit:.1f} s: use fewer or smaller obstacles, "
                             "or a coarser resolution", field="map") from None
        except (cf.process.BrokenProcessPool, RuntimeError) as exc:
            self._replace(pool, kill=False)
            raise PlannerUnavailable(f"planning worker failed: {exc}") from exc
        finally:
            self.in_flight -= 1
        return _map_result(out)

    async def free_poses(self, map_ref: tuple[str, int] | None, poses: list[Pose3]) -> list[bool]:
        """:func:`free_job` in a worker (which keeps the map), within the grace period; raises
        PlannerUnavailable."""
        pool = self._pool
        if pool is None or not self.ready:
            raise PlannerUnavailable("the planning pool is not running")
        loop = asyncio.get_running_loop()
        try:
            return await asyncio.wait_for(loop.run_in_executor(pool, free_job, map_ref, list(poses)),
                                          self.grace)
        except TimeoutError:
            raise PlannerUnavailable(f"the map check did not finish within {self.grace:.1f} s") from None
        except (cf.process.BrokenProcessPool, RuntimeError) as exc:
            self._replace(pool, kill=False)
            raise PlannerUnavailable(f"planning worker failed: {exc}") from exc

    @staticmethod
    async def _worked(fut: asyncio.Future, limit: float, pool: cf.ProcessPoolExecutor) -> Any:
        """The result of ``fut``, waited for until the pool's workers have had ``limit`` [s] of time not
        spent waiting for a CPU; raises TimeoutError past it.

        Workers run niced: on a crowded machine a plan of a fraction of a CPU second can take tens of
        seconds of wall time, all of it in the run queue.  That worker is starved, not hung, so the wait is
        extended by the most any of the pool's workers, or of this process's threads (which hand the job
        over and take its result), waited for a CPU meanwhile (:func:`run_queue_wait`; none where it cannot
        be read).  A hung job still times out: one that sleeps or is stopped waits for
        no CPU, one that spins has the CPU time it uses counted.
        """
        start = time.monotonic()
        me = os.getpid()
        seen: dict[tuple[int, int], float] = {}  # (pid, tid) -> [s] its run-queue wait when first seen
        while True:
            waited = 0.0
            threads = [(pid, pid) for pid in list(getattr(pool, "_processes", None) or {})]
            threads += [(me, tid) for tid in _own_threads()]  # the threads that hand the job over
            for pid, tid in threads:
                w = run_queue_wait(pid, tid)
                if w is not None:
                    waited = max(waited, w - seen.setdefault((pid, tid), w))
            left = start + limit + waited - time.monotonic()
            if left <= 0.0:
                fut.cancel()
                raise TimeoutError
            try:
                return await asyncio.wait_for(asyncio.shield(fut), min(left, STARVED_POLL))
            except TimeoutError:
                if fut.done():
                    return fut.result()

    async def plan(self, req: PlanRequest) -> PlanResult:
        """Plan in a worker; raises PlanningFailed, PlanTimeout or PlannerUnavailable."""
        pool = self._pool
        if pool is None or not self.ready:
            raise PlannerUnavailable("the planning pool is not running")
        loop = asyncio.get_running_loop()
        t0 = time.perf_counter()
        self.in_flight += 1
        try:
            fut = loop.run_in_executor(pool, self.planner, req)
            # queueing behind other plans is allowed for; a single plan never gets more than budget+grace
            # of its workers' time (the time they spent waiting for a CPU is not counted)
            limit = req.time_budget * (1 + self.in_flight / self.workers) + self.grace
            out = await self._worked(fut, limit, pool)
        except TimeoutError:
            log.error("plan exceeded %.1f s: replacing the planning pool", limit)
            self._replace(pool, kill=True)
            raise PlanTimeout(f"planning did not finish within {limit:.1f} s") from None
        except (cf.process.BrokenProcessPool, RuntimeError) as exc:
            self._replace(pool, kill=False)
            raise PlannerUnavailable(f"planning worker failed: {exc}") from exc
        finally:
            self.in_flight -= 1
        return _result(out, t0)
