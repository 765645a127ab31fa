"""``PLAN_TIMEOUT`` with a real slow plan: a maze whose plan outlives budget + grace, then an easy goal.

The map is a 60 m square with 18 walls, each with one 1.5 m gate at alternating ends (a 1056 m
zig-zag; the goal asks for reversing penalised, whose search finds it within the 1 s budget).  Smoothing
and timing that path takes seconds more, past the pool's limit (one worker: budget x 2 + grace = 2.2 s),
so the plan is declared hung, the pool is replaced and the request answers 504.  A goal 1 m ahead (40 ms to
plan in a cold worker) then plans in the new pool: it recovered.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from harness import Procs, ZenohHub
from harness.service import start_service, wait_robots

pytestmark = pytest.mark.process

PREFIX = "plantimeout"
SIDE = 60.0  # [m] the map's side
WALLS = 18  # [-]
GATE = 1.5  # [m] width of each wall's gate
BUDGET = 1.0  # [s] REFCART_PLAN_TIME_BUDGET
GRACE = 0.2  # [s] REFCART_PLAN_GRACE
LIMIT = BUDGET * 2 + GRACE  # [s] the pool's limit for one plan on one worker (service.planning)
RECOVER_WITHIN = 30.0  # [s] the replaced pool plans an easy goal within this (cold worker, loaded cores)
ANSWER_SLACK = 10.0  # [s] the 504 arrives within LIMIT + this (pool replacement on loaded cores)
START = (1.0, SIDE / 2, 0.0)  # [m, m, rad]


def maze() -> dict:
    """The JSON map: WALLS walls 0.2 m thick across the square, gates alternately low and high."""
    obstacles = []
    for k in range(WALLS):
        x = SIDE * (k + 1) / (WALLS + 1)
        gate_y = 1.0 if k % 2 == 0 else SIDE - 1.0 - GATE
        obstacles.append({"polygon": [[x, 0], [x + 0.2, 0], [x + 0.2, gate_y], [x, gate_y]]})
        obstacles.append({"polygon": [[x, gate_y + GATE], [x + 0.2, gate_y + GATE], [x + 0.2, SIDE],
                                      [x, SIDE]]})
    return {"bounds": [0, 0, SIDE, SIDE], "resolution": 0.1, "obstacles": obstacles,
            "footprint": {"radius": 0.25, "margin": 0.05}}


def test_hung_plan_is_a_504_and_the_pool_recovers(procs: Procs, zenoh_hub: ZenohHub, tmp_path: Path):
    map_file = tmp_path / "maze.json"
    map_file.write_text(json.dumps(maze()))
    procs.refcart("sim", "sim", "--robot", "m1", "--pose", ",".join(map(str, START)), "--prefix", PREFIX)
    svc = start_service("service", zenoh_hub.endpoint, tmp_path / "goals.sqlite3", procs=procs,
                        extra=["--prefix", PREFIX, "--plan-workers", "1", "--map", str(map_file)],
                        env={"REFCART_PLAN_TIME_BUDGET": str(BUDGET), "REFCART_PLAN_GRACE": str(GRACE)})
    wait_robots(svc, ["m1"])
    with svc.client() as c:
        t0 = time.monotonic()
        far = {"pose": [SIDE - 1.0, SIDE / 2, 0.0], "reversing": "penalised"}
        r = c.post("/v1/robots/m1/goals", json=far)
        elapsed = time.monotonic() - t0
        assert r.status_code == 504 and r.json()["code"] == "PLAN_TIMEOUT", r.text
        assert LIMIT <= elapsed <= LIMIT + ANSWER_SLACK, elapsed  # waited for the limit, not longer
        assert "replacing the planning pool" in svc.proc.text()
        assert c.get("/v1/goals").json()["total"] == 0  # nothing recorded
        # the new pool plans the next goal (the same settings, an easy one); its fresh worker starts cold
        # (imports, the 40 m map's clearance field), which on a loaded machine can outlast LIMIT itself:
        # poll with a deadline, every refusal being a PLAN_TIMEOUT
        deadline = time.monotonic() + RECOVER_WITHIN
        while True:
            r = c.post("/v1/robots/m1/goals", json={"pose": [START[0] + 1.0, START[1], 0.0]})
            if r.status_code != 504 or time.monotonic() > deadline:
                break
            assert r.json()["code"] == "PLAN_TIMEOUT", r.text
        assert r.status_code == 202, r.text
        g = r.json()
        assert g["trajectory"]["kind"] == "trajectory" and abs(g["trajectory"]["length"] - 1.0) < 0.05, g
        assert g["trajectory"]["plan_time"] < LIMIT
        assert c.get("/readyz").status_code == 200
        assert c.get("/v1/goals").json()["total"] == 1
