"""Traffic benchmark (a script, not a test): prints figures and writes bench/traffic.json.

1. The scenarios of :mod:`traffic.testing.scenarios` (four-cart crossing, six carts through a 1.5 m
   corridor, 8 carts x 20 seeded random goals) in pure planning code, the reference carts following their
   references: makespan, total waiting (time in WAIT + holds and slower runs), least footprint clearance,
   against running the goals one at a time (each planned around the others, started when the previous one
   ends) and against no coordination (all at once, as planned alone: collisions counted).
2. Latency of scheduling a new goal with 0, 10, 50, 200 and 1000 live moving reservations on the floor: the
   schedule alone, and planning (around the idle carts) plus the schedule.  The floor keeps the density of
   50 carts on 30 x 30 m (its side grows as sqrt(N) beyond 50) and every trip's goal lies in a 30 x 30 m
   square around its start, so the rows differ in fleet size only.

Usage: ``.venv/bin/python -m bench.traffic [--queries N] [--live 0,10,50,200,1000] [--no-scenarios]
[--out bench/traffic.json]``
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from planner.api import plan
from planner.errors import PlannerError
from planner.maps.obstacles import obstacle_map
from traffic.outcome import ScheduleStatus
from traffic.schedule import TrafficSchedule, TrafficSettings
from traffic.testing.scenarios import SCENARIOS, make_plan_fn
from traffic.testing.sim import collisions, min_clearance, run_goals

ROOT = Path(__file__).resolve().parents[1]

SETTINGS = TrafficSettings()
#: [m] side of the floor up to DENSITY_CARTS carts, and of the square a trip's goal is drawn in.
TRIP_SPAN = 30.0
#: Carts on a TRIP_SPAN x TRIP_SPAN floor: the density kept for larger fleets.
DENSITY_CARTS = 50
#: [m] least distance between two carts' starts.
START_SPACING = 1.5
#: Default live-reservation counts of the latency table.
DEFAULT_LIVE = (0, 10, 50, 200, 1000)
#: [s] the schedule's latency targets: p99 of scheduling a new goal alone with N live moving reservations.
SCHEDULE_P99_TARGETS = {50: 0.010, 200: 0.020, 1000: 0.050}
#: [s] the target p99 of planning plus scheduling a new goal, with N live reservations.
PLAN_AND_SCHEDULE_P99_TARGETS = {200: 0.100}


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a), q)) if len(a) else float("nan")


def sequential(sc, plan_fn) -> dict:
    """The goals one at a time, in posting order, each planned around every other cart."""
    sched = TrafficSchedule(SETTINGS)
    poses = dict(sc.starts)
    for r, p in poses.items():
        sched.set_idle(r, p, 0.0)
    t = 0.0
    total_wait = 0.0
    for robot, goal in sc.jobs:
        start = poses[robot]
        world = obstacle_map(sc.world, sched.idle_keepouts(robot, (start, goal)), (start, goal))
        ref = plan_fn(start, goal, world)
        total_wait += t  # every goal is posted at 0 and waits for the ones before it
        t += float(ref.duration)
        poses[robot] = goal
        sched.set_idle(robot, goal, t)
    return {"makespan": t, "total_wait": total_wait}


def scenario_figures(name: str) -> dict:
    sc = SCENARIOS[name]()
    plan_fn = make_plan_fn(seed=11)
    t_wall = time.perf_counter()
    res = run_goals(sc.starts, sc.jobs, plan_fn, sc.world, SETTINGS, clock=time.perf_counter)
    wall = time.perf_counter() - t_wall
    clearance, pair, when = min_clearance(res, SETTINGS.footprint_radius)
    waited = sum(g.waited for g in res.goals)
    delay = sum(g.delay for g in res.goals)
    alone = run_goals(sc.starts, sc.jobs, plan_fn, sc.world, SETTINGS, coordinate=False)
    c_alone, pair_alone, _ = min_clearance(alone, SETTINGS.footprint_radius)
    seq = sequential(sc, plan_fn)
    resolutions: dict[str, int] = {}
    for g in res.goals:
        resolutions[g.resolution or g.status] = resolutions.get(g.resolution or g.status, 0) + 1
    return {
        "goals": len(res.goals),
        "succeeded": sum(g.status == "succeeded" for g in res.goals),
        "makespan": res.makespan,
        "total_waiting": waited + delay,
        "waiting_in_wait_state": waited,
        "holds_and_slowdowns": delay,
        "min_clearance": clearance,
        "min_clearance_pair": list(pair),
        "min_clearance_time": when,
        "resolutions": resolutions,
        "schedule_calls": len(res.latencies),
        "schedule_p50": pct(res.latencies, 50),
        "schedule_max": max(res.latencies) if res.latencies else float("nan"),
        "wall": wall,
        "sequential": seq,
        "uncoordinated": {
            "makespan": alone.makespan,
            "collisions": collisions(alone, SETTINGS.footprint_radius),
            "min_clearance": c_alone,
            "min_clearance_pair": list(pair_alone),
        },
    }


def floor_side(n: int) -> float:
    """[m] side of the square floor of n carts: TRIP_SPAN up to DENSITY_CARTS carts, then the same density."""
    return TRIP_SPAN * max(1.0, math.sqrt(n / DENSITY_CARTS))


def trip_goal(a: np.ndarray, side: float, rng) -> np.ndarray:
    """[m] a goal drawn uniformly in the TRIP_SPAN square of the floor that holds the start ``a`` (2,) [m]
    (on a TRIP_SPAN floor: anywhere on it)."""
    corner = np.clip(a - 0.5 * TRIP_SPAN, 0.0, side - TRIP_SPAN)
    return corner + rng.uniform(0.0, TRIP_SPAN, 2)


def live_floor(n: int, rng) -> TrafficSchedule:
    """n carts moving from t = 0 across a floor of side :func:`floor_side` (starts START_SPACING apart)."""
    sched = TrafficSchedule(SETTINGS)
    side = floor_side(n)
    placed = 0
    starts = np.zeros((0, 2))
    while placed < n:
        a = rng.uniform(0.0, side, 2)
        if starts.shape[0] and np.hypot(*(starts - a).T).min() < START_SPACING:
            continue
        b = trip_goal(a, side, rng)
        ref = plan(
            (a[0], a[1], rng.uniform(-math.pi, math.pi)),
            (b[0], b[1], rng.uniform(-math.pi, math.pi)),
            planner="RRTConnect",
        )
        out = sched.schedule(f"live{placed}", None, ref, 0.0)
        if out.status != ScheduleStatus.OK:
            continue
        sched.commit(out)
        starts = np.vstack([starts, a])
        placed += 1
    return sched


def latency(n_live: int, queries: int, seed: int = 3) -> dict:
    rng = np.random.default_rng(seed)
    t_floor = time.perf_counter()
    sched = live_floor(n_live, rng)
    t_floor = time.perf_counter() - t_floor
    side = floor_side(n_live)
    t_sched = []
    cpu_sched = []
    t_total = []
    cpu_total = []
    status = {}
    done = 0
    while done < queries:
        a = rng.uniform(0.0, side, 2)
        b = trip_goal(a, side, rng)
        start = (a[0], a[1], rng.uniform(-math.pi, math.pi))
        goal = (b[0], b[1], rng.uniform(-math.pi, math.pi))
        if sched.occupants("new", start, 0.0):
            continue
        c0, p0 = time.perf_counter(), time.process_time()
        keep = sched.idle_keepouts("new", (start, goal))
        try:
            ref = plan(
                start,
                goal,
                map=obstacle_map(None, keep, (start, goal)),
                planner="RRTConnect",
                time_budget=0.5,
            )
        except PlannerError:
            continue
        c1, p1 = time.perf_counter(), time.process_time()
        out = sched.schedule("new", None, ref, 1.0)
        c2, p2 = time.perf_counter(), time.process_time()
        t_sched.append(c2 - c1)
        cpu_sched.append(p2 - p1)
        t_total.append(c2 - c0)
        cpu_total.append(p2 - p0)
        status[out.resolution or out.status] = status.get(out.resolution or out.status, 0) + 1
        done += 1
    return {
        "live": n_live,
        "floor_side": side,
        "floor_build_s": t_floor,
        "queries": queries,
        "schedule_p50": pct(t_sched, 50),
        "schedule_p99": pct(t_sched, 99),
        "schedule_cpu_p50": pct(cpu_sched, 50),
        "schedule_cpu_p99": pct(cpu_sched, 99),
        "plan_and_schedule_p50": pct(t_total, 50),
        "plan_and_schedule_p99": pct(t_total, 99),
        "plan_and_schedule_cpu_p50": pct(cpu_total, 50),
        "plan_and_schedule_cpu_p99": pct(cpu_total, 99),
        "outcomes": {str(k): v for k, v in status.items()},
    }


def targets(latency: list[dict]) -> list[dict]:
    """The latency rows the targets name (:data:`SCHEDULE_P99_TARGETS`,
    :data:`PLAN_AND_SCHEDULE_P99_TARGETS`), each with its p50 and p99 [s], the target [s] and whether it is
    met, for the live counts measured."""
    rows = {r["live"]: r for r in latency}
    out = []
    for what, key, goal in (
        ("schedule", "schedule", SCHEDULE_P99_TARGETS),
        ("plan_and_schedule", "plan_and_schedule", PLAN_AND_SCHEDULE_P99_TARGETS),
    ):
        for n, target in goal.items():
            r = rows.get(n)
            if r is None:
                continue
            p99 = r[f"{key}_p99"]
            out.append(
                {
                    "what": what,
                    "live": n,
                    "p50": r[f"{key}_p50"],
                    "p99": p99,
                    "cpu_p50": r.get(f"{key}_cpu_p50"),
                    "cpu_p99": r.get(f"{key}_cpu_p99"),
                    "p99_target": target,
                    "met": bool(p99 <= target),
                }
            )
    return out


def markdown(d: dict, load: str = "") -> list[str]:
    """The docs/performance.md section of a bench/traffic.json report (also used by bench/run_all.py)."""
    L = [
        "| scenario | goals | makespan [s] | total waiting [s] | least clearance [m] "
        "| one at a time: makespan [s] | no coordination: makespan [s] | collisions |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, f in d["scenarios"].items():
        u = f["uncoordinated"]
        L.append(
            f"| {name} | {f['succeeded']}/{f['goals']} | {f['makespan']:.1f} | {f['total_waiting']:.1f} | "
            f"{f['min_clearance']:.3f} | {f['sequential']['makespan']:.1f} | {u['makespan']:.1f} | "
            f"{u['collisions']} |"
        )
    L += [
        "",
        "| live reservations | floor [m] | schedule p50 [ms] | p99 [ms] | CPU p50 [ms] | CPU p99 [ms] "
        "| plan + schedule p50 [ms] | p99 [ms] | floor built in [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in d["latency"]:
        side = r.get("floor_side", TRIP_SPAN)
        cpu50, cpu99 = r.get("schedule_cpu_p50", math.nan), r.get("schedule_cpu_p99", math.nan)
        L.append(
            f"| {r['live']} | {side:.0f} x {side:.0f} | {1e3 * r['schedule_p50']:.1f} | "
            f"{1e3 * r['schedule_p99']:.1f} | {1e3 * cpu50:.1f} | {1e3 * cpu99:.1f} | "
            f"{1e3 * r['plan_and_schedule_p50']:.1f} | {1e3 * r['plan_and_schedule_p99']:.1f} | "
            f"{r.get('floor_build_s', math.nan):.0f} |"
        )
    rows = d.get("targets") or targets(d["latency"])
    if rows:
        L += [
            "",
            "| target | live reservations | p50 [ms] | p99 [ms] | CPU p99 [ms] | p99 target [ms] | met |",
            "|---|---|---|---|---|---|---|",
        ]
        for t in rows:
            cpu = t.get("cpu_p99")
            cpu_text = "—" if cpu is None else f"{1e3 * cpu:.1f}"
            what = "schedule alone" if t["what"] == "schedule" else "plan + schedule"
            L.append(
                f"| {what} | {t['live']} | {1e3 * t['p50']:.1f} | {1e3 * t['p99']:.1f} | {cpu_text} | "
                f"{1e3 * t['p99_target']:.0f} | {'yes' if t['met'] else 'no'} |"
            )
    L += [
        "",
        f"Method: `bench/traffic.py` {load}: the scenarios of `traffic.testing.scenarios` in pure "
        "planning code "
        "(`traffic.testing.sim`, the reference carts follow their references; docs/traffic.md): "
        "the four-cart crossing, six carts swapping ends of a 1.5 m corridor, 8 carts x 20 seeded "
        "random goals.  Total waiting = time in `waiting` + holds and slower runs.  One at a time: "
        "each goal planned around the others and started when the previous one ends.  No "
        "coordination: every goal planned alone and started at once (pairs of carts whose footprints "
        "overlap counted).  Least clearance: between footprints (r = 0.25 m), sampled every 10 ms; "
        "the margins (2 x 0.10 m) are never entered.  Latency: scheduling a new goal on a floor with N "
        "carts moving (30 x 30 m up to 50 carts, then the same density; every trip's goal in a 30 x 30 m "
        "square around its start; no replan; WAIT and GOAL_OCCUPIED answers included), wall clock and "
        "CPU time of the process, and planning it around the idle carts first.",
        "",
    ]
    return L


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=100, help="new goals timed per live-reservation count")
    ap.add_argument(
        "--live",
        default=",".join(str(n) for n in DEFAULT_LIVE),
        help="live-reservation counts of the latency table, comma-separated",
    )
    ap.add_argument("--no-scenarios", action="store_true", help="the latency table only")
    ap.add_argument("--out", default=str(ROOT / "bench" / "traffic.json"))
    args = ap.parse_args()
    try:
        lives = [int(v) for v in args.live.split(",") if v.strip()]
    except ValueError:
        ap.error(f"--live must be comma-separated integers, got {args.live!r}")
    if any(n < 0 for n in lives):
        ap.error("--live counts must be >= 0")
    report = {
        "machine": platform.platform(),
        "python": platform.python_version(),
        "settings": {
            "slice": SETTINGS.dt,
            "margin": SETTINGS.margin,
            "horizon": SETTINGS.horizon,
            "footprint_radius": SETTINGS.footprint_radius,
        },
        "scenarios": {},
        "latency": [],
    }
    print(
        f"{'scenario':10} {'goals':>5} {'makespan':>9} {'waiting':>8} {'min clr':>8} | {'one at a time':>13} "
        f"| {'uncoord. makespan':>17} {'collisions':>10}"
    )
    for name in () if args.no_scenarios else SCENARIOS:
        f = scenario_figures(name)
        report["scenarios"][name] = f
        print(
            f"{name:10} {f['succeeded']:>2}/{f['goals']:<2} {f['makespan']:8.1f}s {f['total_waiting']:7.1f}s "
            f"{f['min_clearance']:7.3f}m | {f['sequential']['makespan']:12.1f}s | "
            f"{f['uncoordinated']['makespan']:16.1f}s {f['uncoordinated']['collisions']:>10}"
        )
    print(
        f"\n{'live reservations':>17} {'schedule p50':>12} {'p99':>8} {'CPU p50':>8} {'p99':>8} "
        f"{'plan+schedule p50':>17} {'p99':>8}"
    )
    for n in lives:
        r = latency(n, args.queries)
        report["latency"].append(r)
        print(
            f"{n:>17} {1e3 * r['schedule_p50']:10.1f}ms {1e3 * r['schedule_p99']:6.1f}ms "
            f"{1e3 * r['schedule_cpu_p50']:6.1f}ms {1e3 * r['schedule_cpu_p99']:6.1f}ms "
            f"{1e3 * r['plan_and_schedule_p50']:15.1f}ms {1e3 * r['plan_and_schedule_p99']:6.1f}ms  "
            f"{r['outcomes']} (floor {r['floor_side']:.0f} m, built in {r['floor_build_s']:.0f} s)",
            flush=True,
        )
    report["targets"] = targets(report["latency"])
    if report["targets"]:
        print(f"\n{'target':>17} {'live':>5} {'p50':>8} {'p99':>8} {'CPU p99':>8} {'p99 target':>10}")
    for t in report["targets"]:
        cpu = t["cpu_p99"] if t["cpu_p99"] is not None else math.nan
        print(
            f"{t['what']:>17} {t['live']:>5} {1e3 * t['p50']:6.1f}ms {1e3 * t['p99']:6.1f}ms "
            f"{1e3 * cpu:6.1f}ms {1e3 * t['p99_target']:8.0f}ms  {'met' if t['met'] else 'NOT met'}"
        )
    Path(args.out).write_text(json.dumps(report, indent=1, allow_nan=False, default=float) + "\n")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
