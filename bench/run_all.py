"""``make bench``: run every benchmark, then write bench/results.json, docs/performance.md and
docs/img/perf_*.png.

Each benchmark is a script of its own (run here as a subprocess, each writing ``bench/out/<name>.json``):

- ``bench/planner.py``  planning latency (Reeds-Shepp + Ruckig) against rsplan; OMPL planners on maps;
- ``bench/tracker.py``  tick time and deadline jitter against fleet size at 50 and 200 Hz; largest fleet;
- ``bench/service.py``  POST goal -> first command latency; /healthz while plans run;
- ``bench/laws.py``     law evaluations per second, scalar and vectorised;
- ``bench/accuracy.py`` RMS tracking error along planned trajectories with pose noise; final parking error;
- ``bench/rest.py``     REST throughput against concurrency, the best at p99 < 100 ms;
- ``bench/fleet.py``    tick time of one fleet tracker, then of two sharing the same carts.
- ``bench/traffic.py``  the traffic scenarios (makespan, waiting, clearance, collisions), scheduling latency;
- ``bench/lifelong.py`` N = 10, 25, 50, 100 carts sent from station to station through ``refcart up`` for
  T = 10 min each, against no coordination and one goal at a time (about 2 h 15 min on 2 cores).

A benchmark that fails is reported as such (its error in results.json and in the report) and the exit
code is 1; the others still run.  Usage::

    .venv/bin/python -m bench.run_all            # everything (about 2.5-3 h on 2 cores, lifelong most of it)
    .venv/bin/python -m bench.run_all --quick    # smaller runs of each (a few minutes)
    .venv/bin/python -m bench.run_all --reuse    # rebuild the report from the existing bench/out/*.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from bench.plots import IMG, PLOTTERS, machine_line

ROOT = Path(__file__).resolve().parents[1]

BENCH = ROOT / "bench"
OUT = BENCH / "out"  # each benchmark's own JSON (bench/<name>.json stays whatever its script last wrote)
DOC = ROOT / "docs" / "performance.md"

FULL = {
    "planner": [],
    "timing": ["--queries", "2000"],
    "tracker": [],
    "service": [],
    "laws": [],
    "accuracy": [],
    "rest": [],
    "fleet": [],
    "traffic": [],
    "lifelong": ["--carts", "10,25,50,100", "--minutes", "10"],
}
QUICK = {
    "planner": [
        "--queries",
        "300",
        "--map-queries",
        "2",
        "--repeats",
        "1",
        "--planners",
        "RRTConnect,AORRTC",
    ],
    "timing": ["--queries", "200", "--map-queries", "2"],
    "tracker": ["--carts", "1,10,100", "--rates", "50", "--no-search", "--warmup", "1", "--measure", "3"],
    "service": ["--trials", "20"],
    "laws": [],
    "accuracy": ["--trajectories", "4", "--carts", "4", "--park-carts", "4"],
    "rest": ["--seconds", "1"],
    "fleet": ["--carts", "50"],
    "traffic": ["--queries", "10"],
    "lifelong": ["--carts", "10", "--minutes", "2"],
}


def machine() -> dict:
    import numpy

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "platform": platform.platform(),
        "loadavg_at_start": list(os.getloadavg()),
    }


def run_one(name: str, extra: list[str]) -> dict:
    OUT.mkdir(parents=True, exist_ok=True)
    out = OUT / f"{name}.json"
    cmd = [sys.executable, "-m", f"bench.{name}", *extra, "--out", str(out)]
    print(f"\n=== {name}: {' '.join(cmd[1:])}", flush=True)
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=str(ROOT))
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        return {
            "ok": False,
            "error": f"exit code {proc.returncode}",
            "wall_s": wall,
            "loadavg_after": list(os.getloadavg()),
        }
    meta = {"wall_s": wall, "loadavg_after": list(os.getloadavg()), "finished_at": time.time(), "args": extra}
    (OUT / f"{name}.run.json").write_text(json.dumps(meta, indent=2) + "\n")  # reported again by --reuse
    return {"ok": True, **meta, "data": json.loads(out.read_text())}


# --------------------------------------------------------------------------------------------- report


def timing_section(d: dict) -> list[str]:
    """The table of bench/timing.py: refcart's duration over TOPP-RA's on the same paths."""
    L = ["| set | queries | ÷ toppra p50 / max | ÷ (toppra + 2 a_max/j_max) p50 / max | "
         "÷ (toppra + a_max/j_max per run) p50 / max | plan p50 / p99 [ms] | reversed |",
         "|---|---|---|---|---|---|---|"]
    for name, s in d["sets"].items():
        s = s["summary"]
        L.append(f"| {name} | {s['n']} | {s['ratio']['p50']:.3f} / {s['ratio']['max']:.3f} | "
                 f"{s['ratio_allowance']['p50']:.3f} / {s['ratio_allowance']['max']:.3f} | "
                 f"{s['ratio_per_run']['p50']:.3f} / {s['ratio_per_run']['max']:.3f} | "
                 f"{s['plan_ms']['p50']:.0f} / {s['plan_ms']['p99']:.0f} | {s['reversed']} |")
    free = d["sets"].get("free space", {}).get("summary")
    L += [""]
    if free:
        saved = free["time_cost_saved_by_reversing_s"]
        L += [f"In free space {free['reversed']} of {free['n']} plans reverse (the default, `quickest`); "
              f"the time cost they save over the forward plan: {saved:.1f} s in all.", ""]
    return L


def _f(x, fmt="{:.2f}") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def report(results: dict, figs: dict[str, str]) -> str:
    m = results["machine"]
    L = [
        "# Performance",
        "",
        "Generated by `make bench` (`bench/run_all.py`) on "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(results['finished_at']))}; the raw figures are in "
        "`bench/results.json` and `bench/out/<name>.json`.",
        "",
        f"**Machine:** {machine_line(m)} (`{m['platform']}`).  The machine is shared: the load average "
        "after each benchmark is given with it; figures taken under load are pessimistic.",
        "",
    ]
    B = results["benchmarks"]

    def failed(name: str) -> bool:
        b = B.get(name)
        if b is None:
            L.extend([f"*{name}: not run.*", ""])
            return True
        if not b["ok"]:
            L.extend([f"*{name}: failed ({b['error']}); no figures.*", ""])
            return True
        return False

    def load(name: str) -> str:
        return f"(load average after: {B[name]['loadavg_after'][0]:.1f}, wall {B[name]['wall_s']:.0f} s)"

    L += ["## Control laws: evaluations per second", ""]
    if not failed("laws"):
        d = B["laws"]["data"]
        L += [
            "| law | scalar loop [1/s] | " + " | ".join(f"N={s}" for s in d["sizes"]) + " |",
            "|---|---|" + "---|" * len(d["sizes"]),
        ]
        for name, row in d["laws"].items():
            L.append(
                f"| {name} | {row['scalar']:,.0f} | "
                + " | ".join(f"{row['vectorised'][str(s)]:,.0f}" for s in d["sizes"])
                + " |"
            )
        L += [
            "",
            f"Method: `bench/laws.py` {load('laws')}.  Each law through `make_law` (its input checks "
            "included), random tracking errors; scalar = one call per cart with Python floats; vectorised "
            "= one call on arrays of N carts; best of 5 repeats of at least 0.2 s.",
            "",
            f"![laws]({figs['laws']})",
            "",
        ]

    L += ["## Tracker: fleet size per process, tick time and deadline jitter", ""]
    if not failed("tracker"):
        d = B["tracker"]["data"]
        L += [
            "| rate [Hz] | carts | active | tick p50 [ms] | tick p99 [ms] | tick max [ms] | jitter p99 [ms] "
            "| overruns / ticks | cmd interval median / p99 [ms] | load |",
            "|---" * 10 + "|",
        ]
        for r in sorted(d["results"] + d.get("search_50hz", []), key=lambda r: (r["rate"], r["carts"])):
            L.append(
                f"| {r['rate']:g} | {r['carts']} | {r['active_min']} | {r['tick_p50_ms']:.2f} | "
                f"{r['tick_p99_ms']:.2f} | {r['tick_max_ms']:.2f} | {r['jitter_p99_ms']:.2f} | "
                f"{r['overruns']} / {r['ticks']} | {_f(r['cmd_interval_median_ms'], '{:.1f}')} / "
                f"{_f(r['cmd_interval_p99_ms'], '{:.1f}')} | {r['loadavg_1min']:.1f} |"
            )
        L += [
            "",
            f"Largest fleet one tracker process holds at 50 Hz with p99 tick time below the period and "
            f"every cart active: **{d.get('largest_fleet_50hz')}** carts.  *active* is the smallest number "
            "of carts with an active goal seen during the measured interval: a row with fewer active "
            "carts than carts measured a tracker that was not driving them all (its tick times do not "
            "count).",
            "",
            f"Method: `bench/tracker.py` {load('tracker')}: a router in the benchmark process, `refcart sim "
            "--robots N` and `refcart tracker --rate R` in two other processes; every cart has a park goal "
            "(tolerance 0.1 mm so it stays active); after a warm-up, the tracker's own statistics over the "
            "measured interval; command intervals of cart1 measured on arrival.",
            "",
            f"![tracker]({figs['tracker']})",
            "",
        ]

    L += ["## Planning latency against rsplan", ""]
    if not failed("planner"):
        fs = B["planner"]["data"]["free_space"]
        L += [
            "| | p50 [ms] | p99 [ms] |",
            "|---|---|---|",
            f"| refcart plan (Reeds-Shepp path + Ruckig timing) | {fs['plan_ms']['p50']:.3f} | "
            f"{fs['plan_ms']['p99']:.3f} |",
            *(f"| {label} | {fs[k]['p50']:.3f} | {fs[k]['p99']:.3f} |" for label, k in (
                ("refcart Reeds-Shepp path only", "path_only_ms"), ("rsplan, default", "rsplan_default_ms"),
                ("rsplan, shortest", "rsplan_shortest_ms"))),
            "",
            f"Over {fs['queries']} random queries (turning radius {fs['turning_radius']} m): rsplan's "
            "default path was longer than ours in "
            f"{fs['rsplan_default']['rsplan_longer']} cases, ours longer "
            f"in {fs['rsplan_default']['ours_longer']}.  Obstacle maps and OMPL planners: see "
            "`bench/out/planner.json` (`obstacles`).",
            "",
            f"Method: `bench/planner.py` {load('planner')}.",
            "",
            f"![planner]({figs['planner']})",
            "",
        ]

    L += ["## Timing against TOPP-RA", ""]
    if not failed("timing"):
        L += timing_section(B["timing"]["data"])
        L += [f"Method: `bench/timing.py` {load('timing')}.", ""]

    L += ["## POST goal -> first command", ""]
    if not failed("service"):
        d = B["service"]["data"]
        L += ["| | n | p50 [ms] | p99 [ms] | max [ms] |", "|---|---|---|---|---|"]
        for label, k in (
            ("POST -> first command", "post_to_first_cmd"),
            ("POST response", "post_response"),
            ("plan time", "plan_time"),
            ("/healthz while 10 plans run", "healthz_under_10_plans"),
        ):
            if k in d:
                v = d[k]
                L.append(
                    f"| {label} | {v['n']} | {v['p50_ms']:.1f} | {v['p99_ms']:.1f} | {v['max_ms']:.1f} |"
                )
        L += [
            "",
            f"Method: `bench/service.py` {load('service')}: `refcart serve`, `refcart tracker`, "
            "`refcart sim --robots 4` on loopback; the time from sending the POST (path mode, planned in the "
            "pool) to the first `P/<cart>/cmd` carrying the new goal id on a Zenoh subscription.",
            "",
            f"![service]({figs['service']})",
            "",
        ]

    L += ["## Tracking accuracy", ""]
    if not failed("accuracy"):
        d = B["accuracy"]["data"]
        t = d["tracking_offline"]
        L += [
            f"Along planned trajectories ({t['trajectories']} trajectories of "
            f"{t['trajectory_duration_s']['min']:.1f}-{t['trajectory_duration_s']['max']:.1f} s, "
            f"{t['carts_per_noise_level']} noise seeds each, 50 Hz):",
            "",
            "| pose noise sigma_xy [mm] / sigma_theta [rad] | RMS error median [mm] | RMS p95 [mm] | "
            "max error p95 [mm] | end-of-path error median [mm] |",
            "|---|---|---|---|---|",
        ]
        for r in t["rows"]:
            L.append(
                f"| {1e3 * r['sigma_xy_m']:.1f} / {r['sigma_theta_rad']:.3f} | "
                f"{1e3 * r['rms_error_m']['median']:.2f} | {1e3 * r['rms_error_m']['p95']:.2f} | "
                f"{1e3 * r['max_error_m_p95']:.2f} | {1e3 * r['final_error_m']['median']:.2f} |"
            )
        pk = d["parking_processes"]
        L += [
            "",
            f"Parking (processes): {pk['succeeded']}/{pk['carts']} carts reached 1 cm / 1 deg"
            + (
                f" in {pk['time_s']['median']:.1f} s (median"
                + (f", p90 {pk['time_s']['p90']:.1f} s" if "p90" in pk["time_s"] else "")
                + f", max {pk['time_s']['max']:.1f} s); final pose "
                f"error at most {1e3 * pk['final_position_error_m_max']:.1f} mm and "
                f"{math.degrees(pk['final_heading_error_rad_max']):.3f} deg (measured on the cart's poses "
                "0.5 s after success)"
                if pk.get("succeeded")
                else ""
            )
            + ".",
            "",
            f"Method: `bench/accuracy.py` {load('accuracy')}.  Tracking: offline, law (28) with the "
            "tracker's "
            "default gains sampled at 50 Hz with zero-order hold, the motion under each held command "
            "integrated exactly, wheels saturated at 25 rad/s, Gaussian noise added to the pose the law "
            "sees; "
            "the error is the true |M - M_r|.  Parking: `refcart tracker` + `refcart sim` (noise-free) on "
            "loopback, park goals at the offsets `PARK_OFFSETS` (ahead, aside, turned; 0.3 m, 0.2 m, "
            "0.3 rad first) from each cart.",
            "",
            f"![accuracy]({figs['accuracy']})",
            "",
        ]

    L += ["## REST throughput at p99 < 100 ms", ""]
    if not failed("rest"):
        d = B["rest"]["data"]
        L += [
            "| route | best throughput with p99 < 100 ms [req/s] | at concurrency | p50 / p99 there [ms] |",
            "|---|---|---|---|",
        ]
        for route, v in d["routes"].items():
            b = v["best_under_p99_100ms"]
            L.append(
                f"| `{route}` | "
                + (
                    f"{b['rps']:.0f} | {b['concurrency']} | {b['p50_ms']:.1f} / {b['p99_ms']:.1f} |"
                    if b
                    else "none | | |"
                )
            )
        L += [
            "",
            f"Method: `bench/rest.py` {load('rest')}: one `refcart serve` (one uvicorn worker) with tracker "
            "and 4 simulated carts; c asyncio httpx clients with keep-alive send back-to-back requests for a "
            "fixed time per level; the load generator runs on the same 2 cores, so beyond a few clients the "
            "two compete for CPU and throughput falls.",
            "",
            f"![rest]({figs['rest']})",
            "",
        ]
    L += ["## Fleet trackers sharing the carts", ""]
    if not failed("fleet"):
        d = B["fleet"]["data"]
        L += ["| carts | trackers | tracker | carts driven | carts evaluated | tick p50 [ms] | "
              "tick p99 [ms] | jitter p99 [ms] |", "|---|---|---|---|---|---|---|---|"]
        for row in d["rows"]:
            for k, phase in sorted(row["phases"].items(), key=lambda kv: -int(kv[0])):
                for tid, v in phase.items():
                    L.append(f"| {row['carts']} | {k} | {tid} | {v['owned']} | {v['evaluated']} | "
                             f"{v['tick_p50_ms']:.2f} | {v['tick_p99_ms']:.2f} | {v['jitter_p99_ms']:.2f} |")
            for f in row["failovers"]:
                p50, worst = 1e3 * f["failover_p50_s"], 1e3 * f["failover_max_s"]
                L.append(f"| {row['carts']} | kill {f['killed']} | | {f['moved']}/{f['carts']} moved | | "
                         f"failover p50 {p50:.0f} ms | max {worst:.0f} ms | |")
        L += ["", f"Method: `bench/fleet.py` {load('fleet')}: `refcart sim --robots N` and K = 3, 2, 1 "
              "`refcart tracker --fleet` at 50 Hz, park goals that keep every cart active; each robot is "
              "evaluated by its owner and one standby (the top two by rendezvous rank); the newest tracker "
              "is killed between the phases, and a cart's failover is the time to the first command batch "
              "of its new driver.", ""]
    L += ["## Traffic: carts that never collide", ""]
    if not failed("traffic"):
        from bench.traffic import markdown as traffic_markdown

        L += traffic_markdown(B["traffic"]["data"], load("traffic"))
    L += ["## Lifelong: carts sent from station to station for T minutes", ""]
    if not failed("lifelong"):
        from bench.lifelong import markdown as lifelong_markdown

        L += lifelong_markdown(B["lifelong"]["data"], load("lifelong"))
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller runs of every benchmark")
    ap.add_argument("--reuse", action="store_true",
                    help="do not run: report from the existing bench/out/*.json")
    ap.add_argument(
        "--only", default=None, help="comma-separated benchmarks to run (others reused if present)"
    )
    args = ap.parse_args(argv)
    m = machine()
    prev = BENCH / "results.json"
    if args.reuse and prev.exists():  # the report describes the machine as it was when measured
        m = json.loads(prev.read_text()).get("machine", m)
    params = QUICK if args.quick else FULL
    only = set(args.only.split(",")) if args.only else None
    benchmarks: dict[str, dict] = {}
    for name, extra in params.items():
        path = OUT / f"{name}.json"
        if args.reuse or (only is not None and name not in only):
            if path.exists():
                run = OUT / f"{name}.run.json"  # when and under what load it was measured
                meta = (json.loads(run.read_text()) if run.exists()
                        else {"wall_s": float("nan"), "loadavg_after": [float("nan")] * 3})
                benchmarks[name] = {"ok": True, "reused": True, **meta, "data": json.loads(path.read_text())}
            continue
        benchmarks[name] = run_one(name, extra)
    results = {"machine": m, "quick": args.quick, "finished_at": time.time(), "benchmarks": benchmarks}
    figs: dict[str, str] = {}
    import matplotlib

    matplotlib.use("Agg")
    for name, fn in PLOTTERS.items():
        b = benchmarks.get(name)
        if b and b["ok"]:
            try:
                figs[name] = fn(b["data"], m)
            except (KeyError, TypeError, ValueError) as exc:  # a benchmark's JSON changed shape
                b["ok"], b["error"] = False, f"report: {type(exc).__name__}: {exc}"
    (BENCH / "results.json").write_text(json.dumps(results, indent=2, default=str) + "\n")
    DOC.write_text(report(results, figs))
    print(f"\nwrote {BENCH / 'results.json'}, {DOC} and {len(figs)} figure(s) in {IMG}")
    bad = [n for n, b in benchmarks.items() if not b["ok"]]
    if bad:
        print(f"failed: {', '.join(bad)}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
