"""Planner benchmark (a script, not a test): prints figures and writes bench/planner.json.

Sections (``--sections``, all by default):

``free``
    Free space: exact Reeds-Shepp path + Ruckig timing latency (p50/p99) over random queries, and the
    same queries through rsplan (pure-Python Reeds-Shepp): latency ratio, and how often each one's path
    is longer than the other's.
``obstacles``
    Latency, success rate, path length, cusps and trajectory duration per OMPL planner on fixed maps
    and fixed queries, under a time budget.
``cc``
    The AORRTC baseline against the cost-aware, curvature-continuous default, by ``bench/planner_cc.py``:
    on the example maps, the maze and the 16 x 12 m map with four obstacles, and on the free-space queries,
    duration relative to 1.25 (L / v_max + a_max / j_max + v_max / a_max), reversing distance, stops,
    plan latency and the cost gap to a long (10 s) AORRTC run; the 3.8 m S-curves.

``free`` and ``obstacles`` run the baseline's options (:data:`BEFORE`: ``timing="rs_exact"``,
``reversing="allowed"``, the shortest Reeds-Shepp path timed rest to rest), so their figures compare
the planners on the shortest path.  Run time: ``free`` ~1 min, ``obstacles`` ~5 min (6 planners x 3 maps
x 8 queries x 2 runs x 1 s), ``cc`` ~8 min (its 10 s AORRTC runs); ``--quick`` cuts each to under a minute.

Usage: ``.venv/bin/python -m bench.planner [--sections free,obstacles,cc] [--queries N] [--budget S]
[--map-queries K] [--long-budget S] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from bench.planner_cc import fixed_queries, random_queries
from planner.api import plan
from planner.errors import NoPathFound
from planner.limits import Limits
from planner.maps.map import load_map
from planner.paths.rs import ReedsShepp

ROOT = Path(__file__).resolve().parents[1]

RHO = 0.5  # [m]
#: The baseline's options (what the figures of ``free`` and ``obstacles`` are measured with).
BEFORE = {"timing": "rs_exact", "reversing": "allowed"}
SECTIONS = ("free", "obstacles", "cc")
#: The methods of bench/planner_cc.py on the maps (its METHODS).
CC_METHODS = ("before", "lattice_rs", "after", "penalised", "lattice_allowed", "forward_only", "aorrtc_long")
LENGTH_RTOL = 1e-6  # a path is "longer" when it exceeds the other by more than this (relative)


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a), q))


def free_space(n: int, seed: int) -> dict:
    import rsplan.planner as rsp

    starts, goals = random_queries(n, seed)
    rs = ReedsShepp(RHO)
    limits = Limits()
    plan((0, 0, 0), (1, 1, 1), **BEFORE)  # warm-up (imports)
    t_plan = []
    t_path = []
    t_rsplan = []
    t_rsplan0 = []
    ours_len = []
    rsp_len = []
    rsp0_len = []
    for p, q in zip(starts, goals, strict=True):
        p, q = tuple(p), tuple(q)
        t0 = time.perf_counter()
        ref = plan(p, q, limits=limits, turning_radius=RHO, **BEFORE)
        t_plan.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        segs = rs.segments(p, q)
        t_path.append(time.perf_counter() - t0)
        ours_len.append(sum(s.length for s in segs))
        assert abs(ours_len[-1] - ref.length) < 1e-9
        t0 = time.perf_counter()
        rp = rsp.path(p, q, RHO, 0.0, 0.05)
        t_rsplan.append(time.perf_counter() - t0)
        rsp_len.append(float(rp.total_length))
        t0 = time.perf_counter()
        rp0 = rsp.path(p, q, RHO, 0.0, 0.05, length_tolerance=0.0)
        t_rsplan0.append(time.perf_counter() - t0)
        rsp0_len.append(float(rp0.total_length))
    ours_len, rsp_len, rsp0_len = map(np.asarray, (ours_len, rsp_len, rsp0_len))

    def longer(a, b):
        return int(np.sum(a > b * (1 + LENGTH_RTOL) + 1e-9))

    return {
        "queries": n,
        "turning_radius": RHO,
        "plan_ms": {
            "p50": 1e3 * pct(t_plan, 50),
            "p99": 1e3 * pct(t_plan, 99),
            "mean": 1e3 * float(np.mean(t_plan)),
        },
        "path_only_ms": {"p50": 1e3 * pct(t_path, 50), "p99": 1e3 * pct(t_path, 99)},
        "rsplan_default_ms": {"p50": 1e3 * pct(t_rsplan, 50), "p99": 1e3 * pct(t_rsplan, 99)},
        "rsplan_shortest_ms": {"p50": 1e3 * pct(t_rsplan0, 50), "p99": 1e3 * pct(t_rsplan0, 99)},
        "latency_ratio_rsplan_over_ours_path": pct(t_rsplan, 50) / pct(t_path, 50),
        "latency_ratio_rsplan_over_ours_plan": pct(t_rsplan, 50) / pct(t_plan, 50),
        "rsplan_default": {
            "ours_longer": longer(ours_len, rsp_len),
            "rsplan_longer": longer(rsp_len, ours_len),
            "max_excess_m": float(np.max(rsp_len - ours_len)),
        },
        "rsplan_length_tolerance_0": {
            "ours_longer": longer(ours_len, rsp0_len),
            "rsplan_longer": longer(rsp0_len, ours_len),
            "max_excess_m": float(np.max(rsp0_len - ours_len)),
        },
    }


def bench_maps() -> dict:
    return {
        "warehouse.json": load_map(ROOT / "examples/maps/warehouse.json"),
        "room.yaml": load_map(ROOT / "examples/maps/room.yaml"),
        "maze": load_map(ROOT / "examples/maps/maze.json"),
    }


def obstacles(planners: list[str], budget: float, k: int, repeats: int, seed: int) -> dict:
    """Per map: each planner on the same k queries, ``repeats`` times (OMPL is randomised)."""
    results: dict = {}
    for name, world in bench_maps().items():
        queries = fixed_queries(world, k, seed)
        runs: dict[str, list[list[dict]]] = {p: [[] for _ in queries] for p in planners}
        for _r in range(repeats):
            for planner in planners:
                for i, (p, q) in enumerate(queries):
                    t0 = time.perf_counter()
                    try:
                        ref = plan(
                            p, q, map=world, turning_radius=RHO, time_budget=budget, planner=planner, **BEFORE
                        )
                        rec = {
                            "ok": True,
                            "latency": time.perf_counter() - t0,
                            "length": ref.length,
                            "duration": ref.duration,
                            "cusps": len(ref.cusps),
                        }
                    except NoPathFound:
                        rec = {"ok": False, "latency": time.perf_counter() - t0}
                    runs[planner][i].append(rec)
        # arrival time = planning latency + trajectory duration; compared per (query, repeat)
        # against the best planner on it, over the (query, repeat) cells every planner solved.
        cells = [
            (i, r)
            for i in range(len(queries))
            for r in range(repeats)
            if all(runs[pl][i][r]["ok"] for pl in planners)
        ]
        results[name] = {"queries": [list(map(list, qq)) for qq in queries], "common_solved": len(cells)}
        for planner in planners:
            recs = [rec for per_q in runs[planner] for rec in per_q]
            ok = [rec for rec in recs if rec["ok"]]
            ratios = []
            for i, r in cells:
                best = min(runs[pl][i][r]["latency"] + runs[pl][i][r]["duration"] for pl in planners)
                mine = runs[planner][i][r]
                ratios.append((mine["latency"] + mine["duration"]) / best)
            row = {
                "success_rate": len(ok) / len(recs),
                "latency_s": {
                    "p50": pct([x["latency"] for x in recs], 50),
                    "p99": pct([x["latency"] for x in recs], 99),
                },
                "length_m_mean": float(np.mean([x["length"] for x in ok])) if ok else None,
                "duration_s_mean": float(np.mean([x["duration"] for x in ok])) if ok else None,
                "cusps_mean": float(np.mean([x["cusps"] for x in ok])) if ok else None,
                "arrival_ratio_to_best_mean": float(np.mean(ratios)) if ratios else None,
            }
            results[name][planner] = row
            print(
                f"  {name:15s} {planner:12s} success {row['success_rate']:4.0%}  "
                f"latency p50 {row['latency_s']['p50']:.3f}s p99 {row['latency_s']['p99']:.3f}s  "
                f"length {row['length_m_mean'] or float('nan'):6.2f} m  cusps {row['cusps_mean'] or 0:.1f}  "
                f"duration {row['duration_s_mean'] or float('nan'):5.1f} s  "
                f"arrival/best {row['arrival_ratio_to_best_mean'] or float('nan'):.3f}",
                flush=True,
            )
    summary = {}
    for planner in planners:
        rows = [results[m][planner] for m in results]
        summary[planner] = {
            "success_rate": float(np.mean([r["success_rate"] for r in rows])),
            "arrival_ratio_to_best_mean": float(
                np.mean(
                    [
                        r["arrival_ratio_to_best_mean"]
                        for r in rows
                        if r["arrival_ratio_to_best_mean"] is not None
                    ]
                )
            ),
            "latency_p50_s": float(np.median([r["latency_s"]["p50"] for r in rows])),
        }
    # choice: highest success rate, then lowest arrival time relative to the best
    choice = min(
        planners,
        key=lambda p: (-round(summary[p]["success_rate"], 6), summary[p]["arrival_ratio_to_best_mean"]),
    )
    print(
        "  summary (all maps): "
        + "; ".join(
            f"{p} success {v['success_rate']:.0%} arrival/best {v['arrival_ratio_to_best_mean']:.3f}"
            for p, v in summary.items()
        )
    )
    print(f"  choice by data: {choice}")
    return {"maps": results, "summary": summary, "choice": choice}


def cost_aware(args) -> dict:
    """The ``cc`` section: bench/planner_cc.py's before/after figures (its functions, its JSON layout)."""
    from bench import planner_cc

    print(
        f"cost-aware default, before ({planner_cc.BEFORE}) and after: {args.queries} free-space queries, "
        f"{args.map_queries} fixed queries per map, {args.long_budget:g} s AORRTC runs",
        flush=True,
    )
    return {
        "limits": planner_cc.LIMITS.to_dict(),
        "turning_radius": planner_cc.RHO,
        "cost_model": planner_cc.MODEL.to_dict(),
        "s_curves": planner_cc.s_curves(),
        "dead_end": planner_cc.dead_end(),
        "free_space": planner_cc.free_space(args.queries, args.cc_seed),
        "obstacles": planner_cc.obstacles(
            args.map_queries,
            args.long_budget,
            args.cc_repeats,
            args.cc_seed,
            only_maps=[m for m in args.cc_maps.split(",") if m],
            methods=[m for m in args.cc_methods.split(",") if m],
        ),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated, of {SECTIONS}")
    ap.add_argument("--queries", type=int, default=2000, help="free-space queries")
    ap.add_argument("--budget", type=float, default=1.0, help="sampling-planner time budget [s]")
    ap.add_argument("--map-queries", type=int, default=8, help="fixed queries per map")
    ap.add_argument("--repeats", type=int, default=2, help="runs per planner and query")
    ap.add_argument("--planners", default="RRTConnect,AORRTC,BITstar,RRTstar,PRMstar,KPIECE1")
    ap.add_argument("--long-budget", type=float, default=10.0, help="the long AORRTC run of `cc` [s]")
    ap.add_argument("--cc-repeats", type=int, default=3, help="runs per lattice method and query in `cc`")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cc-seed", type=int, default=0, help="queries of `cc` (bench/planner_cc.py's default)")
    ap.add_argument("--cc-maps", default="", help="comma-separated subset of the maps of `cc` (default all)")
    ap.add_argument("--cc-methods", default=",".join(CC_METHODS), help="methods of `cc` on the maps")
    ap.add_argument("--quick", action="store_true", help="200 queries, 2 per map, 1 run, 2 s long runs")
    ap.add_argument("--out", default=str(ROOT / "bench" / "planner.json"))
    args = ap.parse_args()
    sections = [x for x in args.sections.split(",") if x]
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        ap.error(f"unknown sections {sorted(unknown)} (choose from {SECTIONS})")
    if args.quick:
        args.queries = 200
        args.map_queries = 2
        args.repeats = 1
        args.long_budget = 2.0
        args.cc_repeats = 1
    out: dict = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "configuration_before": BEFORE,
    }
    if "free" in sections:
        out["free_space"] = report_free_space(args)
    if "obstacles" in sections:
        planners = [p for p in args.planners.split(",") if p]
        print(f"obstacles: {args.map_queries} fixed queries per map, budget {args.budget} s", flush=True)
        obs = obstacles(planners, args.budget, args.map_queries, args.repeats, args.seed)
        out["obstacles"] = {
            "budget_s": args.budget,
            "queries_per_map": args.map_queries,
            "repeats": args.repeats,
            **obs,
        }
    if "cc" in sections:
        out["cost_aware"] = cost_aware(args)
    Path(args.out).write_text(json.dumps(out, indent=2, default=float))
    print(f"wrote {args.out}")
    return 0


def report_free_space(args) -> dict:
    """The ``free`` section, printed."""
    print(f"free space: {args.queries} random queries, rho = {RHO} m", flush=True)
    fs = free_space(args.queries, args.seed)
    print(
        f"  plan (exact path + Ruckig timing): p50 {fs['plan_ms']['p50']:.3f} ms, "
        f"p99 {fs['plan_ms']['p99']:.3f} ms"
    )
    print(f"  path only: p50 {fs['path_only_ms']['p50']:.3f} ms, p99 {fs['path_only_ms']['p99']:.3f} ms")
    print(
        f"  rsplan (default): p50 {fs['rsplan_default_ms']['p50']:.3f} ms, "
        f"p99 {fs['rsplan_default_ms']['p99']:.3f} ms"
        f"  -> ratio rsplan/ours {fs['latency_ratio_rsplan_over_ours_path']:.1f}x (path), "
        f"{fs['latency_ratio_rsplan_over_ours_plan']:.1f}x (full plan)"
    )
    for key in ("rsplan_default", "rsplan_length_tolerance_0"):
        r = fs[key]
        print(
            f"  {key}: ours longer {r['ours_longer']}, rsplan longer {r['rsplan_longer']} "
            f"(max excess {r['max_excess_m']:.3f} m)"
        )
    return fs


if __name__ == "__main__":
    sys.exit(main())
