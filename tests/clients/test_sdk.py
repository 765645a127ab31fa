"""The SDK against the real system (``refcart up``: service, tracker, simulated carts over Zenoh).

This module drives cart1 (sync client) and cart4 (async client) only, with goals in the free region
left of the first wall of the test map (x < 1.6 m, y < 0.5 m for cart1; y > 2.5 m for cart4).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

import pytest

from clients.sdk import (
    AsyncRefcart,
    AuthError,
    Conflict,
    ConnectionFailed,
    GoalMode,
    GoalState,
    GoalTimeout,
    InvalidRequest,
    NotFound,
    PlanningFailed,
    Refcart,
    Robot,
    RobotUnavailable,
    Status,
    Telemetry,
    ZenohTelemetry,
)
from harness import wait_until
from harness.floor import clear_goal

pytestmark = pytest.mark.system

TOL = (0.05, 0.1)  # [m, rad] success tolerance of the test goals (keeps parking short)
WAIT = 90.0  # [s] upper bound on one short goal on two shared cores
MOVED = 0.05  # [m] a cart that went at least this far from where it was has moved
V_MOVING = 0.05  # [m/s] and this fast is under way, not creeping
V_REST, OMEGA_REST = 1e-3, 1e-3  # [m/s], [rad/s] below these a cart is at rest
STOP_WAIT = 5.0  # [s] cancel -> at rest (the smooth stop from 0.5 m/s at 1.5 m/s^2 takes 1/3 s; margin)


@pytest.fixture
def api(system):
    with system.api() as client:
        yield client


def _dist(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _dtheta(a: float, b: float) -> float:
    return abs(math.atan2(math.sin(a - b), math.cos(a - b)))


def _at_rest(r: Robot) -> bool:
    return r.v is not None and abs(r.v) < V_REST and abs(r.omega) < OMEGA_REST


def _robot_if(api: Refcart, robot: str, pred: Callable[[Robot], bool]) -> Robot | None:
    """The robot as the service sees it now, if ``pred`` holds for it (a ``wait_until`` predicate)."""
    r = api.robot(robot)
    return r if r.pose is not None and r.v is not None and pred(r) else None


def test_robots_lists_every_cart_online_with_a_pose(api, system):
    robots = {r.id: r for r in api.robots()}
    assert {f"cart{i}" for i in range(1, system.carts + 1)} <= set(robots)
    for r in robots.values():
        assert r.online and r.pose is not None and all(math.isfinite(v) for v in r.pose)
    one = api.robot("cart4")
    assert one.id == "cart4" and one.online and one.last_seen is not None


def test_map_round_trip(api, system):
    m = api.get_map()
    assert m.format == "json" and m.bounds == tuple(system.map["bounds"])
    assert m.obstacles == system.map["obstacles"]
    assert m.footprint["width"] == system.map["footprint"]["width"]
    assert api.health() == {"status": "ok"} and api.ready()["ready"] is True
    assert "refcart_" in api.metrics()


def test_path_goal_plans_tracks_and_succeeds_within_tolerance(api):
    start = api.robot("cart1").pose
    goal_pose = (1.0, 0.4, 0.5)
    goal = api.send_goal("cart1", goal_pose, GoalMode.PATH, tolerance=TOL)
    assert goal.state is GoalState.ACCEPTED and goal.robot == "cart1" and goal.mode is GoalMode.PATH
    assert goal.trajectory["kind"] == "trajectory" and goal.trajectory["length"] > 1.0

    samples = api.trajectory(goal.id, dt=0.1)
    n = len(samples.t)
    assert n > 5 and all(len(col) == n for col in (samples.x, samples.y, samples.theta, samples.v))
    assert _dist((samples.x[0], samples.y[0]), start) < 0.05
    assert _dist((samples.x[-1], samples.y[-1]), goal_pose) < 1e-3
    assert _dtheta(samples.theta[-1], goal_pose[2]) < 1e-3

    seen = []
    final = api.wait(goal.id, timeout=WAIT, on_update=seen.append)
    assert final.state is GoalState.SUCCEEDED, (final.state, final.reason, final.detail)
    assert any(g.state in (GoalState.EXECUTING, GoalState.PARKING) for g in seen)
    assert final.finished_at is not None and final.finished_at >= final.created_at
    pose = api.robot("cart1").pose
    assert _dist(pose, goal_pose) <= TOL[0] + 0.01
    assert _dtheta(pose[2], goal_pose[2]) <= TOL[1] + 0.01


def test_list_goals_filters_by_robot_and_state(api):
    page = api.list_goals(robot="cart1", limit=5)
    assert page.items and all(g.robot == "cart1" for g in page.items)
    assert page.total >= len(page.items) and page.limit == 5
    done = api.list_goals(robot="cart1", state="succeeded")
    assert done.items and all(g.state is GoalState.SUCCEEDED for g in done.items)


def test_iter_goals_walks_every_page(api, system):
    listed = api.list_goals(limit=500)
    ids = [g.id for g in api.iter_goals(page_size=2)]
    assert len(ids) == listed.total and ids == [g.id for g in listed.items]

    async def collect():
        async with AsyncRefcart(system.url, system.token) as a:
            return [g.id async for g in a.iter_goals(robot="cart1", page_size=1)]

    assert asyncio.run(collect()) == [g.id for g in api.list_goals(robot="cart1", limit=500).items]


def test_preempt_then_cancel_stops_the_cart(api):
    first = api.send_goal("cart1", (0.5, -0.8, 0.0), "path", tolerance=TOL)
    second = api.send_goal("cart1", (-1.0, -1.0, 0.0), "path", tolerance=TOL)
    assert api.wait(first.id, timeout=10).state is GoalState.PREEMPTED
    wait_until(lambda: api.get_goal(second.id).state is not GoalState.ACCEPTED, 20,
               message="the second goal under way")
    assert api.get_goal(second.id).state in (GoalState.EXECUTING, GoalState.PARKING)
    before = api.robot("cart1").pose
    # the cart really moves under the second goal: also the positive control of the stop check below
    moving = wait_until(lambda: _robot_if(api, "cart1", lambda r: _dist(r.pose, before) > MOVED and
                                          abs(r.v) > V_MOVING), 20, 0.1, "cart1 moving under the second goal")
    assert not _at_rest(moving)
    canceled = api.cancel(second.id)
    assert canceled.id == second.id
    final = api.wait(second.id, timeout=10)
    assert final.state is GoalState.CANCELED
    # the smooth stop is bounded by the acceleration limit
    wait_until(lambda: _robot_if(api, "cart1", _at_rest), STOP_WAIT, 0.1,
               lambda: f"cart1 at rest after the cancel: {api.robot('cart1')}")
    with pytest.raises(Conflict) as ei:
        api.cancel(second.id)
    assert ei.value.status == 409 and ei.value.reason == "GOAL_NOT_ACTIVE"


def test_wait_times_out_with_the_last_state(api):
    target = clear_goal(api, "cart1", [(0.0, 0.3), (0.0, -0.3), (0.3, 0.0), (-0.3, 0.0)])
    goal = api.park("cart1", target, tolerance=(0.005, 0.01))
    t0 = time.monotonic()
    with pytest.raises(GoalTimeout) as ei:
        api.wait(goal.id, timeout=0.5)
    assert time.monotonic() - t0 < 3.0
    assert ei.value.goal.id == goal.id and not ei.value.goal.terminal
    api.cancel(goal.id)


def test_sse_telemetry_of_an_active_goal(api):
    goal = api.point("cart1", (0.0, -0.5), tolerance=TOL)
    got: list[Telemetry] = []
    statuses: list[Status] = []
    deadline = time.monotonic() + 30
    for msg in api.telemetry("cart1"):
        if isinstance(msg, Status):
            statuses.append(msg)
        elif msg.goal_id == goal.id and msg.error is not None:
            got.append(msg)
        if len(got) >= 5 or time.monotonic() > deadline:
            break
    assert len(got) >= 5
    assert all(m.robot == "cart1" and m.cmd is not None and all(map(math.isfinite, m.error)) for m in got)
    assert all(m.state in ("accepted", "executing", "parking") for m in got)
    api.cancel(goal.id)
    api.wait(goal.id, timeout=10)


def test_zenoh_telemetry_straight_from_the_tracker(api, system):
    with ZenohTelemetry("cart1", connect=[system.zenoh]) as tel:
        first = None
        deadline = time.monotonic() + 15
        while first is None and time.monotonic() < deadline:
            msg = tel.get(timeout=1.0)
            if isinstance(msg, Telemetry):
                first = msg
    assert first is not None and first.robot == "cart1" and first.pose is not None
    assert abs(first.t - time.time()) < 5.0

    async def first_async():
        with ZenohTelemetry(None, connect=[system.zenoh], status=False) as tel:  # every robot
            seen = set()
            async for msg in tel:
                seen.add(msg.robot)
                if len(seen) == system.carts:
                    return seen

    robots = asyncio.run(asyncio.wait_for(first_async(), 20))
    assert robots == {f"cart{i}" for i in range(1, system.carts + 1)}


def test_errors_carry_status_reason_and_field(api, system):
    before = api.list_goals(limit=1).total
    with pytest.raises(RobotUnavailable) as ei:
        api.park("no_such_cart", (0.0, 0.0, 0.0))
    assert ei.value.status == 404 and ei.value.reason == "ROBOT_UNKNOWN"
    with pytest.raises(InvalidRequest) as ei:
        api.park("cart1", (5000.0, 0.0, 0.0))
    assert ei.value.status == 422 and ei.value.field == "pose.0"
    with pytest.raises(PlanningFailed) as ei:
        api.path("cart1", (2.2, 0.0, 0.0))  # inside the first wall of the test map
    assert ei.value.status == 422 and ei.value.reason == "GOAL_IN_COLLISION"
    with pytest.raises(NotFound) as ei:
        api.get_goal("0" * 32)
    assert ei.value.status == 404
    with Refcart(system.url, token="wrong") as bad, pytest.raises(AuthError) as ei:
        bad.park("cart1", (0.0, 0.0, 0.0))
    assert ei.value.status == 401
    assert api.list_goals(limit=1).total == before  # nothing recorded
    with Refcart("http://127.0.0.1:9", token="x", timeout=2.0) as nowhere, pytest.raises(ConnectionFailed):
        nowhere.robots()


def test_async_client_goal_and_telemetry(system):
    async def scenario():
        async with AsyncRefcart(system.url, system.token) as api:
            robots = await api.robots()
            start = next(r for r in robots if r.id == "cart4").pose
            goal = await api.park("cart4", (start[0] + 0.25, start[1] + 0.1, 0.2), tolerance=TOL)
            assert goal.mode is GoalMode.PARK
            first = None
            async for msg in api.telemetry("cart4"):
                if isinstance(msg, Telemetry) and msg.goal_id == goal.id:
                    first = msg
                    break
            final = await api.wait(goal.id, timeout=WAIT)
            return first, final

    first, final = asyncio.run(asyncio.wait_for(scenario(), WAIT + 30))
    assert first is not None and first.robot == "cart4"
    assert final.state is GoalState.SUCCEEDED, (final.state, final.reason, final.detail)
