"""A park or point goal posted to the service reserves every footprint the tracker then drives through.

The real app and runtime in process (a :class:`~service.robots.transport.LocalTransport` for the robots'
side): a goal is posted, the region the admission reserved is read from the schedule, and the same goal
(the reference the service sent) is driven from the cart's pose by the real tracker core offline
(:func:`harness.sweep.drive`).  Every footprint must lie inside the region.

Positive controls: the park to (4.0, 0.8, pi) from the origin leaves the old straight capsule by 0.35 m;
the point goal straight behind the cart leaves the capsule the admission used to build for a goal
without a law (its d taken as 0, while the tracker's eq14 runs at d = 0.2 m) by 0.09 m.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from harness.sweep import drive, excursion
from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.goals.reference import T0_PAST_MAX
from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from traffic.reservations import Track
from wire.payloads import DEFAULT_PARK, Pose, Reference

pytestmark = pytest.mark.unit

TOKEN = "test-token-regions"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CARTS = {"cart1": (0.0, 0.0, 0.0), "cart2": (0.0, 10.0, 0.0)}  # far apart: nothing makes a goal wait


@contextmanager
def in_process(tmp: Path) -> Iterator[tuple[TestClient, Runtime, LocalTransport]]:
    settings = Settings(token=TOKEN, open_reads=False, db_path=tmp / "goals.sqlite3", map_store=tmp / "map",
                        pose_stale_after=3600.0, plan_time_budget=1.0)
    transport = LocalTransport()
    runtime = Runtime(settings, planner=InlinePlanner(), transport=transport)
    for robot, (x, y, th) in CARTS.items():
        transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:
        yield client, runtime, transport


def _posted(client, transport, robot: str, mode: str, goal) -> Reference:
    r = client.post(f"/v1/robots/{robot}/goals", json={"mode": mode, "pose": list(goal)}, headers=AUTH)
    assert r.status_code == 202 and r.json()["state"] == "accepted", r.text
    gid = r.json()["id"]
    return next(m for _, m in transport.sent if isinstance(m, Reference) and m.goal_id == gid)


def test_park_and_point_regions_hold_what_the_tracker_drives(tmp_path):
    with in_process(tmp_path) as (client, runtime, transport):
        sched = runtime.traffic.schedule
        base = sched.settings.base_radius
        # park from the origin to (4.0, 0.8, pi), the goal the hostile round measured
        park_goal = (4.0, 0.8, math.pi)
        ref = _posted(client, transport, "cart1", "park", park_goal)
        region = sched.get("cart1")
        assert region.kind.value == "region" and region.goal_id == ref.goal_id
        pts, end = drive("park", CARTS["cart1"], park_goal, np.random.default_rng(1), noisy=False, t0=ref.t0,
                         law=ref.law)
        assert end == "succeeded"
        u, g = np.array([-1.0, 0.0]), np.array(park_goal[:2])
        amp = float(DEFAULT_PARK["amplitude"])
        old = (Track.static(np.array([CARTS["cart1"][:2], g]), base),
               Track.static(np.array([g - amp * u, g + amp * u]), base))
        assert excursion(pts, old) > 0.3  # positive control
        assert excursion(pts, region.tracks) <= 0.0
        # a point goal without a law, straight behind the cart (the tracker's eq14 at d = 0.2 m)
        x2, y2, _ = CARTS["cart2"]
        point_goal = (x2 - 2.0, y2, 0.0)
        ref = _posted(client, transport, "cart2", "point", point_goal)
        assert ref.law is None and ref.d is None  # the tracker's defaults
        region = sched.get("cart2")
        pts, end = drive("point", CARTS["cart2"], point_goal, np.random.default_rng(2), noisy=False,
                         t0=ref.t0)
        assert end == "succeeded"
        old = (Track.static(np.array([CARTS["cart2"][:2], point_goal[:2]]), base),)  # |d| = 0
        assert excursion(pts, old) > 0.05  # positive control
        assert excursion(pts, region.tracks) <= 0.0


#: [s] the region's simulation is held up this long (past the oldest start the trackers take)
HELD_UP = T0_PAST_MAX + 1.0


def test_a_park_goal_whose_region_is_simulated_late_starts_after_it(tmp_path):
    """The park region is simulated on a worker thread; on a loaded machine it may start, or end, seconds
    after the request came.  The reference then starts once the region is known, not when the admission
    began: the goal is accepted (a start taken before would be older than T0_PAST_MAX: 422 on ``t0``), and
    its region is reserved from that start.  The wait is made real by a busy thread pool (one worker,
    asleep for HELD_UP) rather than by the machine's load."""
    with in_process(tmp_path) as (client, runtime, transport):
        async def one_busy_worker() -> None:
            loop = asyncio.get_running_loop()
            loop.set_default_executor(ThreadPoolExecutor(1))
            loop.run_in_executor(None, time.sleep, HELD_UP)  # the region's simulation queues behind it

        # positive control: with a free worker, the goal's reference starts within the request
        t_post = time.time()
        ref = _posted(client, transport, "cart2", "park", (1.0, 10.5, 0.0))
        assert t_post <= ref.t0 <= time.time()
        client.portal.call(one_busy_worker)
        t_post = time.time()
        ref = _posted(client, transport, "cart1", "park", (1.0, 0.5, 0.0))
        assert ref.t0 >= t_post + HELD_UP, (ref.t0 - t_post)
        region = runtime.traffic.schedule.get("cart1")
        assert region.goal_id == ref.goal_id and region.t_start == ref.t0


@pytest.mark.parametrize("late_admissions", [1, 3])
def test_a_goal_the_service_ran_late_on_is_admitted_afresh_or_answered_503(tmp_path, monkeypatch,
                                                                           late_admissions):
    """The service (an overloaded machine) takes longer between choosing a goal's start and recording it
    than the trackers take: it admits the goal afresh from a new start, and after LATE_ADMISSIONS late
    ones answers 503 SERVICE_LATE, nothing recorded -- never a 422 naming a t0 the client never sent."""
    from service.goals import pipeline, reference

    past = 0.3  # [s] the trackers' oldest start, shrunk so that a short delay makes the service late
    monkeypatch.setattr(reference, "T0_PAST_MAX", past)
    monkeypatch.setattr(pipeline, "T0_PAST_MAX", past)
    monkeypatch.setattr(pipeline, "LATE_MARGIN", 0.0)
    calls = []
    encode = pipeline.GoalPipeline.encode

    def slow_encode(self, goal, plan, t0, *a, **kw):
        calls.append(t0)
        if len(calls) <= late_admissions:
            time.sleep(2 * past)  # the service falls behind the start it chose
        return encode(self, goal, plan, t0, *a, **kw)

    monkeypatch.setattr(pipeline.GoalPipeline, "encode", slow_encode)
    with in_process(tmp_path) as (client, runtime, transport):
        body = {"mode": "path", "pose": [2.0, 0.5, 0.0]}
        r = client.post("/v1/robots/cart1/goals", json=body, headers=AUTH)
        if late_admissions < pipeline.LATE_ADMISSIONS:
            assert r.status_code == 202, r.text
            assert len(calls) == late_admissions + 1 and calls[-1] > calls[0]  # admitted afresh, later
            sent = [m for _, m in transport.sent if isinstance(m, Reference)]
            assert [m.t0 for m in sent] == [calls[-1]]  # only the fresh admission's reference went out
        else:
            assert r.status_code == 503 and r.json()["code"] == "SERVICE_LATE", r.text
            assert len(calls) == pipeline.LATE_ADMISSIONS
            assert client.get("/v1/goals", headers=AUTH).json()["total"] == 0  # nothing recorded
            # positive control: the same goal, the service on time, is accepted
            calls.clear()
            monkeypatch.setattr(pipeline.GoalPipeline, "encode", encode)
            ok = client.post("/v1/robots/cart1/goals", json=body, headers=AUTH)
            assert ok.status_code == 202, ok.text
