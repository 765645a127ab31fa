"""Planning never blocks the API: /healthz p99 stays under 50 ms (on a quiet machine; on a loaded one a few
times its own baseline, see :mod:`harness.latency`) while ten plans run in the pool."""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest

from harness import latency
from harness.service import start, start_service, wait_robots

pytestmark = pytest.mark.process

PREFIX = "load"
HEALTH_P99 = 0.050  # [s] required bound on a quiet machine (see harness.latency)
BUDGET = 1.5  # [s] planner time budget: each unreachable goal uses all of it
# A closed box around (9, 4): every plan into it searches for the whole budget, then NO_PATH_FOUND.
BOXED = {
    "bounds": [0.0, 0.0, 12.0, 8.0],
    "obstacles": [
        {"polygon": [[7, 2], [11, 2], [11, 2.3], [7, 2.3]]},
        {"polygon": [[7, 5.7], [11, 5.7], [11, 6], [7, 6]]},
        {"polygon": [[7, 2], [7.3, 2], [7.3, 6], [7, 6]]},
        {"polygon": [[10.7, 2], [11, 2], [11, 6], [10.7, 6]]},
    ],
}


@pytest.mark.solo  # a latency bound: run alone, after the parallel part (see the Makefile)
def test_healthz_p99_while_ten_plans_run(hub: str, tmp_path: Path):
    map_path = tmp_path / "boxed.json"
    map_path.write_text(json.dumps(BOXED))
    robots = [f"l{i}" for i in range(10)]
    argv = ["sim", "--rate", "20", "--connect", hub, "--prefix", PREFIX]
    for i, r in enumerate(robots):
        argv += ["--robot", r, "--pose", f"1.0,{0.7 + 0.7 * i},0"]
    sim = start("sim-load", argv)
    svc = None
    try:
        svc = start_service(
            "service-load",
            hub,
            tmp_path / "g.sqlite3",
            env={"REFCART_PLAN_TIME_BUDGET": str(BUDGET)},
            extra=["--prefix", PREFIX, "--map", str(map_path)],
        )
        wait_robots(svc, robots)

        def post(robot: str) -> tuple[int, dict, float]:
            with httpx.Client(base_url=svc.base, headers=svc.auth, timeout=120.0) as c:
                t0 = time.perf_counter()
                r = c.post(f"/v1/robots/{robot}/goals", json={"pose": [9.0, 4.0, 0.0]})
                return r.status_code, r.json(), time.perf_counter() - t0

        base = latency.baseline(svc.base)
        prober = latency.Prober(svc.base)
        t_start = time.perf_counter()
        with ThreadPoolExecutor(10) as ex:
            futs = [ex.submit(post, r) for r in robots]
            time.sleep(0.3)
            prober.start()
            results = [f.result() for f in futs]
        latencies = prober.stop()
        wall = time.perf_counter() - t_start

        assert all(code == 422 and body["code"] == "NO_PATH_FOUND" for code, body, _ in results), results
        # the plans really searched (each POST waited for a search of a good part of the budget, ten
        # of them on two workers) while the probe was measuring
        assert min(t for _, _, t in results) >= 0.3 * BUDGET, results
        assert wall >= 5 * 0.3 * BUDGET, wall
        assert len(latencies) >= 50, len(latencies)
        p99, limit = latency.p99(latencies), latency.bound(HEALTH_P99, base)
        print(
            f"healthz under 10 plans: n={len(latencies)} p50={np.median(latencies) * 1e3:.1f} ms "
            f"p99={p99 * 1e3:.1f} ms, plans wall {wall:.1f} s; "
            f"baseline p99 {latency.p99(base) * 1e3:.1f} ms, bound {limit * 1e3:.1f} ms"
        )
        assert not prober.errors, prober.errors[:3]
        assert p99 < limit, f"healthz p99 {p99 * 1e3:.1f} ms, bound {limit * 1e3:.1f} ms"
        with httpx.Client(base_url=svc.base, headers=svc.auth) as c:
            assert c.get("/v1/goals").json()["total"] == 0  # refused plans record nothing
            text = c.get("/metrics").text
            assert 'refcart_plan_seconds_count{outcome="NO_PATH_FOUND"} 10.0' in text
    finally:
        if svc:
            svc.proc.stop()
        sim.stop()
