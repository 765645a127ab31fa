"""The planning pool with real worker processes (OMPL, Ruckig): results, planner errors, a killed worker."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
from pathlib import Path

import pytest

from planner.limits import Limits
from service.api.errors import http_status
from service.errors import PlannerUnavailable, PlanningFailed
from service.planning import PlanPool, PlanRequest

pytestmark = pytest.mark.process

WALLED = {
    "bounds": [0.0, 0.0, 6.0, 4.0],
    "obstacles": [{"polygon": [[2.8, 0.0], [3.2, 0.0], [3.2, 3.0], [2.8, 3.0]]}],
}


def run(coro):
    return asyncio.run(coro)


@pytest.fixture(scope="module")
def map_ref(tmp_path_factory) -> tuple[str, int]:
    p = Path(tmp_path_factory.mktemp("map")) / "walled.json"
    p.write_text(json.dumps(WALLED))
    return (str(p), 1)


def test_pool_plans_maps_errors_and_survives_a_killed_worker(map_ref):
    async def scenario() -> None:
        pool = PlanPool(workers=2, nice=5, grace=5.0)
        await pool.start()
        try:
            await pool.warm(map_ref)
            kw = {"map_ref": map_ref, "limits": Limits(v_max=0.4), "turning_radius": None,
                  "time_budget": 0.6}
            # around the wall: a real plan, timed, its JSON ready for the tracker
            res = await pool.plan(PlanRequest((1.0, 1.0, 0.0), (5.0, 1.0, 0.0), **kw))
            doc = res.reference.to_json(dt=0.25)  # the planned reference, as the service sends it
            assert doc["kind"] == "trajectory" and res.length > 4.0 and res.duration > 0
            assert max(abs(v) for v in doc["samples"]["v"]) <= 0.4 + 1e-9
            # planner errors keep their code
            with pytest.raises(PlanningFailed) as e:
                await pool.plan(PlanRequest((1.0, 1.0, 0.0), (3.0, 1.0, 0.0), **kw))
            assert e.value.code == "GOAL_IN_COLLISION" and http_status(e.value) == 422
            with pytest.raises(PlanningFailed) as e:
                await pool.plan(PlanRequest((3.0, 1.0, 0.0), (1.0, 1.0, 0.0), **kw))
            assert e.value.code == "START_IN_COLLISION" and http_status(e.value) == 409
            # the map check of candidate poses (an idle cart sent aside): free, in the wall, out of bounds
            assert await pool.free_poses(map_ref, [(1.0, 1.0, 0.0), (3.0, 1.0, 0.0), (-1.0, 1.0, 0.0)]) == [
                True, False, False]
            assert await pool.free_poses(None, [(3.0, 1.0, 0.0)]) == [True]  # free space: no map
            # concurrent plans do not block the event loop
            t0 = time.perf_counter()
            ticks = 0

            async def ticker() -> None:
                nonlocal ticks
                while True:
                    await asyncio.sleep(0.01)
                    ticks += 1

            tk = asyncio.create_task(ticker())
            outs = await asyncio.gather(
                *(pool.plan(PlanRequest((1.0, 1.0 + 0.2 * i, 0.0), (5.0, 1.0, 0.0), **kw)) for i in range(6))
            )
            tk.cancel()
            assert len(outs) == 6 and ticks >= 0.5 * (time.perf_counter() - t0) / 0.01
            # a worker dies (SIGKILL): that request fails cleanly, the pool is replaced, the next one plans
            victim = pool.worker_pids()[0]
            os.kill(victim, signal.SIGKILL)
            await asyncio.sleep(0.5)
            with pytest.raises(PlannerUnavailable):
                await pool.plan(PlanRequest((1.0, 1.0, 0.0), (5.0, 1.0, 0.0), **kw))
            res = await pool.plan(PlanRequest((1.0, 1.0, 0.0), (5.0, 1.0, 0.0), **kw))
            assert res.length > 4.0
            assert victim not in pool.worker_pids()
        finally:
            pool.close()

    run(scenario())


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (children, grandchildren, ...), from /proc."""
    parent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            parent[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - found
        found |= frontier
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_planning_workers_exit_when_the_service_is_killed():
    """A pool owner killed with SIGKILL leaves no planning process behind (workers are the forkserver's
    children, not the owner's, so they watch the owner themselves)."""
    import subprocess
    import sys

    code = (
        "import asyncio, time\n"
        "from service.planning import PlanPool\n"
        "pool = PlanPool(workers=2)\n"
        "asyncio.run(pool.start())\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    owner = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert owner.stdout.readline().strip() == "ready"
        below = _descendants(owner.pid)
        assert len(below) >= 2, below  # the forkserver and its workers at least
        owner.send_signal(signal.SIGKILL)
        owner.wait(timeout=5)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(_alive(p) for p in below):
            time.sleep(0.1)
        assert not [p for p in below if _alive(p)], "planning processes outlived their owner"
    finally:
        if owner.poll() is None:
            owner.kill()
