"""``PLAN_TIMEOUT``: a plan that outlives budget + grace is a 504, its worker is killed with its pool, and
the new pool plans the next goal.

The app runs in process (``TestClient``, a :class:`~service.robots.transport.LocalTransport` robot) on a
real :class:`~service.planning.PlanPool` of one forkserver worker.  The first plan is a job that really
hangs (:func:`harness.jobs.hanging_plan`): the answer cannot depend on how fast the machine solves a hard
query.  Then the pool's job is the real planner again and an easy goal plans in the replaced pool.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from harness.jobs import hanging_plan
from harness.wait import wait_until
from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.planning import PlanPool, plan_job
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from wire.payloads import Pose

pytestmark = pytest.mark.process

TOKEN = "test-token-plan-timeout"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
BUDGET = 1.0  # [s] the plans' time budget (REFCART_PLAN_TIME_BUDGET)
GRACE = 0.2  # [s] the pool's grace past it
LIMIT = BUDGET * 2 + GRACE  # [s] the pool's limit for one plan in flight on one worker (service.planning)
RECOVER_WITHIN = 30.0  # [s] the replaced pool plans an easy goal within this (a cold worker, loaded cores)
ANSWER_SLACK = 10.0  # [s] the 504 arrives within LIMIT + this (pool replacement on loaded cores)
START = (1.0, 1.0, 0.0)  # [m, m, rad]


@pytest.fixture
def app(tmp_path: Path) -> Iterator[tuple[TestClient, PlanPool]]:
    settings = Settings(token=TOKEN, open_reads=False, db_path=tmp_path / "goals.sqlite3",
                        map_store=tmp_path / "map", pose_stale_after=3600.0, plan_time_budget=BUDGET)
    pool = PlanPool(workers=1, nice=5, grace=GRACE, planner=hanging_plan)
    transport = LocalTransport()
    runtime = Runtime(settings, planner=pool, transport=transport)
    transport.announce("m1", Pose(t=time.time(), x=START[0], y=START[1], theta=START[2]))
    api = create_app(settings)
    api.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(api) as client:
        yield client, pool


def test_hung_plan_is_a_504_and_the_pool_recovers(app: tuple[TestClient, PlanPool]):
    c, pool = app
    wait_until(lambda: c.get("/readyz").status_code == 200, 60.0, message="the planning pool started")
    first = pool.worker_pids()
    t0 = time.monotonic()
    r = c.post("/v1/robots/m1/goals", json={"pose": [3.0, 1.0, 0.0]}, headers=AUTH)
    elapsed = time.monotonic() - t0
    assert r.status_code == 504 and r.json()["code"] == "PLAN_TIMEOUT", r.text
    assert LIMIT <= elapsed <= LIMIT + ANSWER_SLACK, elapsed  # waited for the limit, not longer
    assert pool.replacements == 1 and not set(first) & set(pool.worker_pids())  # the hung worker is gone
    assert c.get("/v1/goals", headers=AUTH).json()["total"] == 0  # nothing recorded
    # positive control: the same pool with the real planner plans the next goal; its fresh worker starts
    # cold, which on a loaded machine can outlast LIMIT itself: poll with a deadline, every refusal a 504
    pool.planner = plan_job
    deadline = time.monotonic() + RECOVER_WITHIN
    while True:
        r = c.post("/v1/robots/m1/goals", json={"pose": [START[0] + 1.0, START[1], 0.0]}, headers=AUTH)
        if r.status_code != 504 or time.monotonic() > deadline:
            break
        assert r.json()["code"] == "PLAN_TIMEOUT", r.text
    assert r.status_code == 202, r.text
    g = r.json()
    assert g["trajectory"]["kind"] == "trajectory" and abs(g["trajectory"]["length"] - 1.0) < 0.05, g
    assert c.get("/readyz").status_code == 200
    assert c.get("/v1/goals", headers=AUTH).json()["total"] == 1


HOG = "while True: pass"  # a process that wants a CPU all the time (normal priority)
STARVED_GRACE = 2.0  # [s] the pool's grace here: room for the worker's own disk reads on a loaded machine
STARVED_WITHIN = 180.0  # [s] the starved plan finishes within this (SPIN_CPU at nice 19 behind a hog)


def test_a_starved_worker_is_not_declared_hung():
    """A worker that gets no CPU (niced, pinned with a hog to one CPU) finishes its plan far past the
    limit's wall time: its wait for a CPU is not counted, so it is a result, not a 504 and a new pool."""
    import asyncio
    import os
    import subprocess
    import sys

    from harness.jobs import SPIN_CPU, spinning_plan
    from planner.limits import Limits
    from service.planning import PlanRequest, run_queue_wait

    pool = PlanPool(workers=1, nice=19, grace=STARVED_GRACE, planner=spinning_plan)
    req = PlanRequest(start=START, goal=(START[0] + 1.0, START[1], 0.0), map_ref=None, limits=Limits(),
                      turning_radius=None, time_budget=BUDGET / 5)
    limit = req.time_budget * 2 + STARVED_GRACE  # [s] its wall-time limit: one plan in flight, one worker
    hog = None
    try:
        async def run():
            nonlocal hog
            await pool.start()
            (worker,) = pool.worker_pids()
            if run_queue_wait(worker) is None:
                pytest.skip("no /proc/<pid>/task/<tid>/schedstat here")
            await pool.plan(req)  # warm: the job's modules are loaded before it is starved
            hog = subprocess.Popen([sys.executable, "-c", HOG])
            cpu = {min(os.sched_getaffinity(0))}
            os.sched_setaffinity(worker, cpu)
            os.sched_setaffinity(hog.pid, cpu)
            t0 = time.monotonic()
            res = await asyncio.wait_for(pool.plan(req), STARVED_WITHIN)
            return res, time.monotonic() - t0

        res, elapsed = asyncio.run(run())
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
        pool.close()
    assert abs(res.length - 1.0) < 0.05, res  # the real plan came back
    assert pool.replacements == 0  # the worker was not killed as hung
    # positive control: the worker really was held past its wall-time limit (its own CPU fits in it)
    assert SPIN_CPU < limit < elapsed, (limit, elapsed)
