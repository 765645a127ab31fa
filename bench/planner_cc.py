"""Cost-aware, curvature-continuous planning against the AORRTC baseline (a script, not a test).

Prints the figures and writes ``bench/planner_cc.json``:

1. Obstacles: the example maps, the maze of ``bench/planner.py`` and the 16 x 12 m map with four
   obstacles, fixed queries whose direct path is blocked.  Per map: cost (forward metres + 2 x reverse
   metres + 1 m per cusp) relative to the best found for the query (a long AORRTC run included),
   reversing distance, cusps, stops before the goal, plan latency p50/p99, duration.
2. Free space: random queries, duration relative to 1.25 (L / v_max + a_max / j_max + v_max / a_max),
   reversing, stops, latency; and the 3.8 m S-curves.

Methods: ``before`` = AORRTC 1 s + exact Reeds-Shepp timing (the baseline), ``lattice_rs`` =
cost-aware Hybrid-A* + exact timing, ``after`` = the default (Hybrid-A* + curvature-continuous
timing, reversing ``forward_first``: forward only wherever a forward path is found, else penalised),
``penalised`` = the same with reversing penalised throughout, ``aorrtc_long`` =
AORRTC with a long budget (path cost only).  For ``after``: how often it fell back to reversing
(``fallback_share``) and the time its forward searches took then (``fallback_forward_ms``).

Usage: ``.venv/bin/python -m bench.planner_cc [--queries N] [--map-queries K] [--long-budget S] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from planner.api import geometric_path, path_is_free, plan
from planner.errors import NoPathFound
from planner.limits import Limits
from planner.maps.map import load_map, map_from_dict
from planner.paths.cost import CostModel, count_cusps, reverse_length
from planner.paths.rs import ReedsShepp

ROOT = Path(__file__).resolve().parents[1]

RHO = 0.5  # [m]
#: The benchmark's limits [m/s, m/s^2, m/s^3, rad/s, rad/s^2].
LIMITS = Limits(v_max=1.0, a_max=0.5, j_max=1.0, omega_max=1.2, alpha_max=1.5)
MODEL = CostModel()  # default (forward_first), priced as penalised: reverse x2, 1 m per cusp
#: The baseline's options: the shortest Reeds-Shepp path (reversing costs as much as driving
#: forward, cusps are free), timed rest to rest along its exact segments.
BEFORE = {"timing": "rs_exact", "reversing": "allowed"}
#: The 16 x 12 m example map with four obstacles and the maze, as JSON documents.
OBSTACLES_MAP = json.loads((ROOT / "examples/maps/obstacles-16x12.json").read_text())
MAZE = json.loads((ROOT / "examples/maps/maze.json").read_text())


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a, dtype=float), q)) if len(a) else float("nan")


def bound(length: float, lim: Limits = LIMITS) -> float:
    """[s] the duration bound 1.25 (L / v_max + a_max / j_max + v_max / a_max)."""
    return 1.25 * (length / lim.v_max + lim.a_max / lim.j_max + lim.v_max / lim.a_max)


def summary(ref) -> dict:
    segs = ref.segments
    stops = len(ref.stops) if hasattr(ref, "stops") else max(0, len(segs) - 1)
    return {
        "length": ref.length,
        "duration": ref.duration,
        "reverse_length": reverse_length(segs),
        "cusps": count_cusps(segs),
        "stops": stops,
        "cost": MODEL.cost(segs),
        "deviation": getattr(ref, "rs_deviation", 0.0),
        "forward": getattr(ref, "info", {}).get("forward"),
        "forward_search_time": getattr(ref, "info", {}).get("forward_search_time"),
    }


def maps() -> dict:
    return {
        "warehouse.json": load_map(ROOT / "examples/maps/warehouse.json"),
        "room.yaml": load_map(ROOT / "examples/maps/room.yaml"),
        "maze": map_from_dict(MAZE),
        "obstacles 16x12": map_from_dict(OBSTACLES_MAP),
    }


def fixed_queries(world, k: int, seed: int) -> list[tuple[tuple, tuple]]:
    """k valid start/goal pairs at least half the map's width apart whose direct path is blocked."""
    rng = np.random.default_rng(seed)
    rs = ReedsShepp(RHO)
    xmin, ymin, xmax, ymax = world.bounds
    out = []
    while len(out) < k:
        poses = rng.uniform([xmin, ymin, -math.pi], [xmax, ymax, math.pi], size=(2, 3))
        if not world.is_valid(poses[:, 0], poses[:, 1], poses[:, 2]).all():
            continue
        if math.hypot(*(poses[0, :2] - poses[1, :2])) < 0.5 * (xmax - xmin):
            continue
        if path_is_free(world, poses[0], rs.segments(poses[0], poses[1])):
            continue
        out.append((tuple(poses[0]), tuple(poses[1])))
    return out


def run(method: str, world, p, q, long_budget: float):
    t0 = time.perf_counter()
    c0 = time.process_time()
    if method == "before":
        ref = plan(p, q, map=world, limits=LIMITS, planner="AORRTC", time_budget=1.0, **BEFORE)
    elif method == "lattice_rs":
        ref = plan(p, q, map=world, limits=LIMITS, timing="rs_exact")
    elif method == "after":
        ref = plan(p, q, map=world, limits=LIMITS)
    elif method == "penalised":
        ref = plan(p, q, map=world, limits=LIMITS, reversing="penalised")
    elif method == "forward_only":
        ref = plan(p, q, map=world, limits=LIMITS, reversing="forbidden")
    elif method == "lattice_allowed":
        ref = plan(p, q, map=world, limits=LIMITS, reversing="allowed")
    elif method == "aorrtc_long":
        segs = geometric_path(p, q, world, ReedsShepp(RHO), long_budget, planner="AORRTC")
        return {
            "cost": MODEL.cost(segs),
            "length": sum(s.length for s in segs),
            "reverse_length": reverse_length(segs),
            "cusps": count_cusps(segs),
            "latency": time.perf_counter() - t0,
            "cpu": time.process_time() - c0,
        }
    else:
        raise ValueError(method)
    out = summary(ref)
    out["latency"] = time.perf_counter() - t0
    out["cpu"] = time.process_time() - c0
    return out


METHODS = ("before", "lattice_rs", "after", "penalised", "lattice_allowed", "forward_only", "aorrtc_long")


def obstacles(k: int, long_budget: float, repeats: int, seed: int, only_maps=None, methods=METHODS) -> dict:
    """Per map (``only_maps``: a subset of the names of :func:`maps`), each method on the same queries."""
    methods = list(methods)
    results: dict = {}
    for name, world in maps().items():
        if only_maps and name not in only_maps:
            continue
        queries = fixed_queries(world, k, seed)
        if name == "warehouse.json":
            queries = [((1.0, 1.0, 0.0), (10.0, 6.0, 1.57)), *queries]  # the README's example
        rows: dict[str, list] = {m: [] for m in methods}
        lat: dict[str, list] = {m: [] for m in methods}
        cpu: dict[str, list] = {m: [] for m in methods}
        for p, q in queries:
            for m in methods:
                best = None
                for _ in range(1 if m in ("aorrtc_long", "before") else repeats):
                    try:
                        r = run(m, world, p, q, long_budget)
                    except NoPathFound:
                        r = None
                    if r is not None:
                        lat[m].append(r["latency"])
                        cpu[m].append(r["cpu"])
                        best = r
                rows[m].append(best)
        table = {}
        for m in methods:
            ok = [i for i, r in enumerate(rows[m]) if r is not None]
            rel = []
            rel_len = []
            rel_long = []
            for i in ok:
                costs = [rows[mm][i]["cost"] for mm in methods if rows[mm][i] is not None]
                rel.append(rows[m][i]["cost"] / min(costs))
                if "aorrtc_long" in rows and rows["aorrtc_long"][i] is not None:
                    rel_len.append(rows[m][i]["length"] / rows["aorrtc_long"][i]["length"])
                    rel_long.append(rows[m][i]["cost"] / rows["aorrtc_long"][i]["cost"])
            entry = {
                "success": len(ok) / len(queries),
                "cost_rel_best_mean": float(np.mean(rel)) if rel else None,
                "cost_rel_best_max": float(np.max(rel)) if rel else None,
                "reverse_m_mean": float(np.mean([rows[m][i]["reverse_length"] for i in ok])) if ok else None,
                "cusps_mean": float(np.mean([rows[m][i]["cusps"] for i in ok])) if ok else None,
                "length_rel_aorrtc_long_mean": float(np.mean(rel_len)) if rel_len else None,
                # the cost gap to the long AORRTC run: cost / its cost - 1 (negative: cheaper than it)
                "cost_gap_aorrtc_long_mean": float(np.mean(rel_long)) - 1.0 if rel_long else None,
                "latency_ms_p50": 1e3 * pct(lat[m], 50),
                "latency_ms_p99": 1e3 * pct(lat[m], 99),
                "cpu_ms_p50": 1e3 * pct(cpu[m], 50),
                "cpu_ms_p99": 1e3 * pct(cpu[m], 99),
            }
            if m == "after":
                fb = [rows[m][i] for i in ok if rows[m][i]["forward"] is False]
                entry["fallback_share"] = len(fb) / len(ok) if ok else None
                entry["fallback_forward_ms"] = [1e3 * r["forward_search_time"] for r in fb]
            if m != "aorrtc_long":
                entry["stops_mean"] = float(np.mean([rows[m][i]["stops"] for i in ok])) if ok else None
                entry["duration_s_mean"] = (
                    float(np.mean([rows[m][i]["duration"] for i in ok])) if ok else None
                )
                entry["deviation_m_max"] = (
                    float(np.max([rows[m][i]["deviation"] for i in ok])) if ok else None
                )
                entry["duration_over_bound_mean"] = (
                    float(np.mean([rows[m][i]["duration"] / bound(rows[m][i]["length"]) for i in ok]))
                    if ok
                    else None
                )
            table[m] = entry
        results[name] = {"queries": len(queries), "methods": table, "rows": rows}
        print(f"\n{name} ({len(queries)} queries)")
        print(
            f"  {'method':15s} {'ok':>5s} {'cost/best':>9s} {'max':>6s} {'gap/long':>8s} {'len/long':>8s} "
            f"{'rev m':>6s} {'cusps':>5s} {'stops':>5s} {'dur s':>6s} {'dur/bnd':>7s} {'p50 ms':>7s} "
            f"{'p99 ms':>7s} {'cpu50':>6s} {'cpu99':>6s}"
        )
        for m, e in table.items():

            def f(v, fmt):
                return format(v, fmt) if v is not None else "-"

            print(
                f"  {m:15s} {e['success']:5.2f} {f(e['cost_rel_best_mean'], '9.3f')} "
                f"{f(e['cost_rel_best_max'], '6.2f')} {f(e['cost_gap_aorrtc_long_mean'], '+8.3f')} "
                f"{f(e['length_rel_aorrtc_long_mean'], '8.3f')} "
                f"{f(e['reverse_m_mean'], '6.2f')} {f(e['cusps_mean'], '5.2f')} "
                f"{f(e.get('stops_mean'), '5.2f')} {f(e.get('duration_s_mean'), '6.2f')} "
                f"{f(e.get('duration_over_bound_mean'), '7.3f')} "
                f"{e['latency_ms_p50']:7.1f} {e['latency_ms_p99']:7.1f} "
                f"{e['cpu_ms_p50']:6.1f} {e['cpu_ms_p99']:6.1f}"
            )
        if "after" in table and table["after"]["fallback_share"] is not None:
            fb = table["after"]["fallback_forward_ms"]
            print(
                f"  after: fell back to reversing in {100 * table['after']['fallback_share']:.0f} % of the "
                f"queries, its forward searches then took {pct(fb, 50):.1f} ms p50, {pct(fb, 100):.1f} ms max"
            )
    return results


def random_queries(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n seeded random start and goal poses in a 20 x 20 m square, 30 % of the goals within about a metre
    of their start, shape (n, 3) each [m, m, rad]."""
    rng = np.random.default_rng(seed)
    starts = rng.uniform([-10, -10, -math.pi], [10, 10, math.pi], size=(n, 3))
    goals = rng.uniform([-10, -10, -math.pi], [10, 10, math.pi], size=(n, 3))
    near = rng.random(n) < 0.3
    goals[near, :2] = starts[near, :2] + rng.normal(0, 1.0, size=(near.sum(), 2))
    return starts, goals


def free_space(n: int, seed: int) -> dict:
    starts, goals = random_queries(n, seed)
    plan((0, 0, 0), (1, 1, 1), limits=LIMITS)  # warm-up
    out = {}
    for name, kw in (("before", BEFORE), ("penalised", {"reversing": "penalised"}), ("after", {})):
        ratio = []
        lat = []
        cpu = []
        rev = []
        stops = []
        cusps = []
        dev = []
        for p, q in zip(starts, goals, strict=True):
            t0 = time.perf_counter()
            c0 = time.process_time()
            ref = plan(tuple(p), tuple(q), limits=LIMITS, **kw)
            lat.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            s = summary(ref)
            ratio.append(ref.duration / bound(ref.length))
            rev.append(s["reverse_length"])
            cusps.append(s["cusps"])
            stops.append(s["stops"] - s["cusps"])
            dev.append(s["deviation"])
        ratio = np.asarray(ratio)
        nocusp = np.asarray(cusps) == 0
        out[name] = {
            "duration_over_bound": {
                "p50": pct(ratio, 50),
                "p90": pct(ratio, 90),
                "max": float(ratio.max()),
                "share_within": float(np.mean(ratio <= 1.0)),
                "share_within_no_cusp": float(np.mean(ratio[nocusp] <= 1.0)),
            },
            "reversing_queries": int(np.sum(np.asarray(rev) > 0)),
            "reverse_m_mean": float(np.mean(rev)),
            "stops_mean": float(np.mean(np.asarray(stops) + np.asarray(cusps))),
            "stops_between_cusps_mean": float(np.mean(stops)),
            "queries_with_stops_between_cusps": int(np.sum(np.asarray(stops) > 0)),
            "deviation_m": {"p50": pct(dev, 50), "p99": pct(dev, 99), "max": float(np.max(dev))},
            "latency_ms": {"p50": 1e3 * pct(lat, 50), "p99": 1e3 * pct(lat, 99)},
            "cpu_ms": {"p50": 1e3 * pct(cpu, 50), "p99": 1e3 * pct(cpu, 99)},
        }
        d = out[name]
        print(
            f"\nfree space, {n} queries, {name}: duration/bound p50 {d['duration_over_bound']['p50']:.3f} "
            f"p90 {d['duration_over_bound']['p90']:.3f} max {d['duration_over_bound']['max']:.3f}, "
            f"within {100 * d['duration_over_bound']['share_within']:.1f} % "
            f"({100 * d['duration_over_bound']['share_within_no_cusp']:.1f} % of those without cusps); "
            f"reversing in {d['reversing_queries']} queries ({d['reverse_m_mean']:.2f} m mean); "
            f"stops {d['stops_mean']:.2f} mean, between cusps: "
            f"{d['queries_with_stops_between_cusps']} queries; latency p50 {d['latency_ms']['p50']:.2f} ms "
            f"p99 {d['latency_ms']['p99']:.2f} ms"
        )
    return out


#: A 1.2 m wide corridor closed at x = 5.2 m (tests/planner/test_planner_cc.py): facing its end, the goal
#: behind, heading back, has no forward path.
DEAD_END = json.loads((ROOT / "examples/maps/dead-end.json").read_text())


def dead_end(repeats: int = 20) -> dict:
    """Latency of the corridor dead end: the default (forward search, then the penalised fallback) against
    reversing penalised and forbidden (NO_PATH_FOUND)."""
    world = map_from_dict(DEAD_END)
    start, goal = (4.5, 1.5, 0.0), (1.0, 1.5, math.pi)
    out = {}
    for name, kw in (
        ("after", {}),
        ("penalised", {"reversing": "penalised"}),
        ("forbidden", {"reversing": "forbidden"}),
    ):
        lat = []
        fwd = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            try:
                ref = plan(start, goal, map=world, limits=LIMITS, time_budget=3.0, **kw)
                fwd.append(ref.info.get("forward_search_time") or 0.0)
            except NoPathFound:
                pass
            lat.append(time.perf_counter() - t0)
        out[name] = {"latency_ms_p50": 1e3 * pct(lat, 50), "latency_ms_max": 1e3 * max(lat)}
        if fwd and name == "after":
            out[name]["forward_search_ms_p50"] = 1e3 * pct(fwd, 50)
        print(
            f"dead end, {name}: latency p50 {out[name]['latency_ms_p50']:.1f} ms "
            f"max {out[name]['latency_ms_max']:.1f} ms"
        )
    return out


def s_curves() -> list[dict]:
    """3.8 m free-space S-curves (L S R, start and goal headings 0) with lateral offsets 0.5 ... 2.5 m."""
    from scipy.optimize import brentq

    rs = ReedsShepp(RHO)
    out = []
    for y in (0.5, 1.0, 1.5, 2.0, 2.5):
        x = brentq(lambda x, y=y: rs.distance((0, 0, 0), (x, y, 0)) - 3.8, 0.5, 3.8)
        old = plan((0, 0, 0), (x, y, 0), limits=LIMITS, **BEFORE)
        new = plan((0, 0, 0), (x, y, 0), limits=LIMITS)
        b = bound(3.8)
        out.append(
            {
                "goal": [x, y, 0.0],
                "bound_s": b,
                "rs_exact_s": old.duration,
                "rs_exact_stops": len(old.segments) - 1,
                "cc_s": new.duration,
                "cc_over_bound": new.duration / b,
                "cc_stops": len(new.stops),
                "cc_deviation_m": new.rs_deviation,
            }
        )
        print(
            f"S to ({x:.3f}, {y:.1f}, 0): rs_exact {old.duration:.2f} s ({len(old.segments) - 1} stops), "
            f"cc {new.duration:.2f} s = {new.duration / b:.3f} of the bound {b:.3f} s, "
            f"{len(new.stops)} stops, {new.rs_deviation:.3f} m from the RS path"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=2000)
    ap.add_argument("--map-queries", type=int, default=8)
    ap.add_argument("--long-budget", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="200 queries, 4 per map, 2 s long runs")
    ap.add_argument("--out", default=str(ROOT / "bench/planner_cc.json"))
    a = ap.parse_args()
    if a.quick:
        a.queries = 200
        a.map_queries = 4
        a.long_budget = 2.0
        a.repeats = 2
    doc = {
        "machine": platform.platform(),
        "limits": LIMITS.to_dict(),
        "turning_radius": RHO,
        "cost_model": MODEL.to_dict(),
        "s_curves": s_curves(),
        "dead_end": dead_end(),
        "free_space": free_space(a.queries, a.seed),
        "obstacles": obstacles(a.map_queries, a.long_budget, a.repeats, a.seed),
    }
    Path(a.out).write_text(json.dumps(doc, indent=1, default=float))
    print(f"\nwrote {a.out}")


if __name__ == "__main__":
    main()
