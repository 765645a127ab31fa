"""Local planning maps benchmark (a script, not a test): prints figures and writes bench/localmap.json.

A plan around other carts' keepouts as the service's planning worker makes it (:func:`service.planning.
plan_job`: :func:`planner.around.plan_around`, the local map grown as the search needs), against the map
of every cart that was built before (:func:`planner.maps.obstacles.obstacle_map` over all the keepouts,
then :func:`planner.api.plan`), in free space, a 5 m goal:

- ``no cart``: no keepout (both plan in free space);
- ``idle cart 70 m away``, ``idle cart at (50, 50) m``: one keepout far off;
- ``cart on the way``: one keepout between the start and the goal, and the cart 70 m away;
- ``blocked corridor``: a 10 m row of carts across the way (the window grows twice to the detour), and
  carts 70 m and (40, 10) m away.

Per case: wall-clock p50 and p99 of the whole plan (map, search, timing), the map the path was planned
on (its width x height, circles) and the windows tried.

Usage: ``.venv/bin/python -m bench.localmap [--repeats N] [--out bench/localmap.json]``
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from planner.api import plan
from planner.limits import Limits
from planner.maps.obstacles import obstacle_map
from service.planning import PlanRequest, plan_job
from traffic.keepouts import Keepout

ROOT = Path(__file__).resolve().parents[1]

START = (0.0, 0.0, 0.0)  # [m, m, rad]
GOAL = (5.0, 1.0, 0.0)  # [m, m, rad]
BUDGET = 1.0  # [s] the search budget of each plan
CLEARANCE = 0.6  # [m] a keepout's clearance (a 0.3 m map circle for the default footprint)
FAR = (70.0, 0.0, CLEARANCE)
ROW = tuple((3.0, float(y), CLEARANCE) for y in np.arange(-5.0, 5.0 + 1e-9, 0.3))

CASES: dict[str, tuple[tuple[float, float, float], tuple[tuple[float, float, float], ...]]] = {
    "no cart": (GOAL, ()),
    "idle cart 70 m away": (GOAL, (FAR,)),
    "idle cart at (50, 50) m": (GOAL, ((50.0, 50.0, CLEARANCE),)),
    "cart on the way": (GOAL, ((2.5, 0.5, CLEARANCE), FAR)),
    "blocked corridor": ((6.0, 0.0, 0.0), (*ROW, FAR, (40.0, 10.0, CLEARANCE))),
}


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a), q))


def everything(goal, keepouts) -> tuple[float, dict]:
    """[s] one plan on the map of every cart, and that map's size."""
    keep = [Keepout(x, y, c, "") for x, y, c in keepouts]
    t0 = time.perf_counter()
    world = obstacle_map(None, keep, (START, goal), keep_free=(START, goal))
    plan(START, goal, map=world, limits=Limits(), time_budget=BUDGET)
    dt = time.perf_counter() - t0
    if world is None:
        return dt, {"size": [0.0, 0.0], "circles": 0}
    b = world.bounds
    return dt, {"size": [b[2] - b[0], b[3] - b[1]], "circles": len(world.circles)}


def local(goal, keepouts) -> tuple[float, dict]:
    """[s] one plan as the service's planning worker makes it, and its map's summary."""
    req = PlanRequest(START, goal, None, Limits(), None, BUDGET, keepouts=tuple(keepouts))
    t0 = time.perf_counter()
    out = plan_job(req)
    dt = time.perf_counter() - t0
    if not out["ok"]:
        raise RuntimeError(f"plan failed: {out}")
    pm = out["planning_map"]
    w = pm["window"]
    size = [0.0, 0.0] if pm["free_space"] else [w[2] - w[0], w[3] - w[1]]
    return dt, {"size": size, "circles": pm["circles"], "windows": pm["outcomes"]}


def measure(fn, goal, keepouts, repeats: int) -> dict:
    times = []
    info: dict = {}
    for _ in range(repeats):
        dt, info = fn(goal, keepouts)
        times.append(dt)
    return {"p50_ms": 1e3 * pct(times, 50), "p99_ms": 1e3 * pct(times, 99), **info}


def size(r: dict) -> str:
    """A case's map as printed: its width x height [m], or free space."""
    return "free space" if r["size"] == [0.0, 0.0] else f"{r['size'][0]:.0f} x {r['size'][1]:.0f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10, help="plans per case and method")
    ap.add_argument("--out", default=str(ROOT / "bench" / "localmap.json"))
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    plan(START, GOAL)  # OMPL and Ruckig loaded before anything is timed
    report = {"machine": platform.platform(), "python": platform.python_version(), "budget_s": BUDGET,
              "repeats": args.repeats, "cases": {}}
    print(f"{'case':26} | {'local map p50':>13} {'p99':>8} {'map [m]':>13} {'circles':>7} | "
          f"{'map of every cart p50':>21} {'p99':>8} {'map [m]':>13} {'circles':>7} | windows")
    for name, (goal, keepouts) in CASES.items():
        new = measure(local, goal, keepouts, args.repeats)
        old = measure(everything, goal, keepouts, args.repeats)
        report["cases"][name] = {"local": new, "every_cart": old}

        print(f"{name:26} | {new['p50_ms']:11.1f}ms {new['p99_ms']:6.1f}ms {size(new):>13} "
              f"{new['circles']:>7} | {old['p50_ms']:19.1f}ms {old['p99_ms']:6.1f}ms {size(old):>13} "
              f"{old['circles']:>7} | {','.join(new['windows'])}", flush=True)
    Path(args.out).write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
