"""Timing benchmark (a script, not a test): refcart's reference duration against TOPP-RA's time-optimal
parameterisation of the same path under the same limits, side by side in one run; writes bench/timing.json.

For each query the default plan (``planner.api.plan``) is made, and ``toppra`` (0.6.10, the peer) times the
same curvature-continuous path, run by run between the rests (cusps, the goal), as the 2-DoF path
q(s) = (s, theta(s)) under |s_dot| <= v_max, |theta_dot| <= omega_max, |s_ddot| <= a_max and
|theta_ddot| <= alpha_max, with no jerk bound: a lower bound.  Printed per query set: the ratio of
refcart's duration to toppra's, to toppra's plus 2 a_max / j_max (the jerk allowance, once per query) and
to toppra's plus a_max / j_max per run (each rest-to-rest run pays the jerk ramp once).

Usage: ``.venv/bin/python -m bench.timing [--queries N] [--map-queries K] [--seed S] [--out PATH]``
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from bench.planner_cc import LIMITS, RHO, fixed_queries, random_queries
from planner.api import plan
from planner.errors import PlannerError
from planner.maps.map import load_map
from planner.smoothing.clothoid import rests

ROOT = Path(__file__).resolve().parents[1]
MAPS = ("obstacles-16x12.json", "maze.json", "warehouse.json", "dead-end.json")
#: [m] grid of the peer's path
PEER_DS = 0.01


def runs(pieces):
    cuts = [i + 1 for i in rests(pieces)]
    return [pieces[a:b] for a, b in zip([0, *cuts], [*cuts, len(pieces)], strict=True)]


def toppra_run(pieces, limits, ds: float = PEER_DS) -> float:
    """[s] TOPP-RA's duration along one run of pieces, at rest at both ends."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    total = sum(p.length for p in pieces)
    n = max(20, math.ceil(total / ds))
    ss = np.linspace(0.0, total, n + 1)
    ends = np.cumsum([0.0] + [p.length for p in pieces])
    idx = np.clip(np.searchsorted(ends, ss, side="right") - 1, 0, len(pieces) - 1)
    loc = ss - ends[idx]
    k0 = np.array([p.kappa for p in pieces])[idx]
    sh = np.array([p.sharpness for p in pieces])[idx]
    th0 = np.concatenate([[0.0], np.cumsum([p.kappa * p.length + 0.5 * p.sharpness * p.length**2
                                            for p in pieces])])
    theta = th0[idx] + k0 * loc + 0.5 * sh * loc**2
    path = ta.SplineInterpolator(ss, np.stack([ss, theta], 1))
    vel = constraint.JointVelocityConstraint(np.array([[-limits.v_max, limits.v_max],
                                                       [-limits.omega_max, limits.omega_max]]))
    acc = constraint.JointAccelerationConstraint(np.array([[-limits.a_max, limits.a_max],
                                                           [-limits.alpha_max, limits.alpha_max]]))
    inst = algo.TOPPRA([vel, acc], path, gridpoints=ss, parametrizer="ParametrizeConstAccel")
    traj = inst.compute_trajectory(0, 0)
    if traj is None:
        raise RuntimeError("toppra failed")
    return float(traj.duration)


def measure(ref, limits) -> dict:
    rr = runs(ref.pieces)
    peer = sum(toppra_run(r, limits) for r in rr)
    ramp = limits.a_max / limits.j_max
    rev = float(sum(p.length for p in ref.pieces if p.direction < 0))
    return {"duration": float(ref.duration), "toppra": peer, "runs": len(rr), "ratio": ref.duration / peer,
            "ratio_allowance": ref.duration / (peer + 2.0 * ramp),
            "ratio_per_run": ref.duration / (peer + ramp * len(rr)), "reverse_length": rev,
            "reversing_chosen": ref.info.get("reversing"),
            "quickest": ref.info.get("quickest")}


def summary(rows: list[dict]) -> dict:
    out = {"n": len(rows)}
    for k in ("ratio", "ratio_allowance", "ratio_per_run"):
        a = np.array([r[k] for r in rows])
        out[k] = {"p50": float(np.median(a)), "max": float(np.max(a))}
    out["plan_ms"] = {"p50": float(np.median([r["plan_ms"] for r in rows])),
                      "p99": float(np.percentile([r["plan_ms"] for r in rows], 99))}
    out["reversed"] = sum(1 for r in rows if r["reverse_length"] > 0.0)
    # the time cost saved by reversing: the forward candidate's (timed, first) minus the chosen one's
    saved = [r["quickest"]["candidates"][0]["time_cost"] - r["quickest"]["time_cost"]
             for r in rows if r.get("quickest") and r["reverse_length"] > 0.0
             and r["quickest"]["candidates"][0]["forward"] and r["quickest"]["candidates"][0]["time_cost"]]
    out["time_cost_saved_by_reversing_s"] = float(np.sum(saved)) if saved else 0.0
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=200, help="free-space queries")
    ap.add_argument("--map-queries", type=int, default=3, help="queries per map")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "timing.json", help="the JSON written")
    args = ap.parse_args(argv)
    import toppra as ta

    ta.setup_logging("WARNING")
    plan((0, 0, 0), (1, 1, 1), limits=LIMITS)  # warm-up
    results: dict = {"limits": LIMITS.to_dict(), "turning_radius": RHO, "sets": {}}
    sets = [(name, load_map(ROOT / "examples/maps" / name)) for name in MAPS]
    print(f"{'set':22s} {'n':>4s} {'ratio p50/max':>15s} {'+2a/j p50/max':>15s} {'+a/j/run p50/max':>17s}"
          f" {'plan ms p50/p99':>16s} {'reversed':>8s}")
    for name, world in [*sets, ("free space", None)]:
        rows: list[dict] = []
        failures: list[str] = []
        if world is None:
            starts, goals = random_queries(args.queries, args.seed)
            queries = list(zip(map(tuple, starts), map(tuple, goals), strict=True))
        else:
            queries = fixed_queries(world, args.map_queries, args.seed)
        for p, q in queries:
            t0 = time.perf_counter()
            try:
                ref = plan(p, q, map=world, limits=LIMITS, turning_radius=RHO, time_budget=3.0)
            except PlannerError as exc:  # counted, not timed
                failures.append(f"{type(exc).__name__}: {exc}")
                continue
            dt = time.perf_counter() - t0
            if not ref.pieces or ref.length < 1e-6:
                continue
            row = measure(ref, LIMITS)
            row["plan_ms"] = 1e3 * dt
            rows.append(row)
        s = summary(rows)
        s["failures"] = len(failures)
        results["sets"][name] = {"summary": s, "queries": rows, "failures": failures}
        print(f"{name:22s} {s['n']:4d} {s['ratio']['p50']:7.3f}/{s['ratio']['max']:.3f}"
              f" {s['ratio_allowance']['p50']:7.3f}/{s['ratio_allowance']['max']:.3f}"
              f" {s['ratio_per_run']['p50']:9.3f}/{s['ratio_per_run']['max']:.3f}"
              f" {s['plan_ms']['p50']:8.0f}/{s['plan_ms']['p99']:.0f} {s['reversed']:8d}")
    args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
