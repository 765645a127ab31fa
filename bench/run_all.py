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

A benchmark that fails is reported as such (its error in results.json and in the report) and the exit
code is 1; the others still run.  Usage::

    .venv/bin/python bench/run_all.py            # everything (about 20-30 min on 2 cores)
    .venv/bin/python bench/run_all.py --quick    # smaller runs of each (a few minutes)
    .venv/bin/python bench/run_all.py --reuse    # rebuild the report from the existing bench/out/*.json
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

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"
OUT = BENCH / "out"  # each benchmark's own JSON (bench/<name>.json stays whatever its script last wrote)
IMG = ROOT / "docs" / "img"
DOC = ROOT / "docs" / "performance.md"

FULL = {
    "planner": [],
    "tracker": [],
    "service": [],
    "laws": [],
    "accuracy": [],
    "rest": [],
    "fleet": [],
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
    "tracker": ["--carts", "1,10,100", "--rates", "50", "--no-search", "--warmup", "1", "--measure", "3"],
    "service": ["--trials", "20"],
    "laws": [],
    "accuracy": ["--trajectories", "4", "--carts", "4", "--park-carts", "4"],
    "rest": ["--seconds", "1"],
    "fleet": ["--carts", "50"],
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


def machine_line(m: dict) -> str:
    return (
        f"{m['nproc']} x {m['cpu']}, Python {m['python']}, numpy {m['numpy']}; "
        f"load average at start {m['loadavg_at_start'][0]:.1f}"
    )


def run_one(name: str, extra: list[str]) -> dict:
    OUT.mkdir(parents=True, exist_ok=True)
    out = OUT / f"{name}.json"
    cmd = [sys.executable, str(BENCH / f"{name}.py"), *extra, "--out", str(out)]
    print(f"\n=== {name}: {' '.join(cmd[1:])}", flush=True)
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=str(ROOT), env={**os.environ, "PYTHONPATH": str(ROOT)})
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


# ---------------------------------------------------------------------------------------------- plots


def _footer(fig, m: dict, method: str) -> None:
    fig.text(0.01, 0.01, f"Machine: {machine_line(m)}.\nMethod: {method}", fontsize=7, va="bottom", wrap=True)


def plot_laws(d: dict, m: dict) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.6))
    sizes = [int(s) for s in d["sizes"]]
    for i, (name, row) in enumerate(d["laws"].items()):
        c = f"C{i}"
        ax.plot(sizes, [row["vectorised"][str(s)] for s in sizes], "o-", color=c, label=f"{name} vectorised")
        ax.axhline(row["scalar"], color=c, ls="--", lw=1, label=f"{name} scalar loop")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("carts per call N")
    ax.set_ylabel("law evaluations per second")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Control laws: evaluations per second")
    fig.subplots_adjust(bottom=0.25)
    _footer(
        fig,
        m,
        "control.laws via make_law (input checks included); best of 5 repeats >= 0.2 s; "
        "scalar = one call per cart with Python floats.",
    )
    return _save(fig, "perf_laws.png")


def plot_tracker(d: dict, m: dict) -> str:
    import matplotlib.pyplot as plt

    rows = d["results"] + d.get("search_50hz", [])
    rates = sorted({r["rate"] for r in rows})
    fig, axes = plt.subplots(1, len(rates), figsize=(6 * len(rates), 4.6), squeeze=False)
    for ax, rate in zip(axes[0], rates, strict=True):
        rs = sorted((r for r in rows if r["rate"] == rate and r["active_min"] == r["carts"]),
                    key=lambda r: r["carts"])  # runs where not every cart was active: in the table only
        n = [r["carts"] for r in rs]
        ax.plot(n, [r["tick_p50_ms"] for r in rs], "o-", label="tick time p50")
        ax.plot(n, [r["tick_p99_ms"] for r in rs], "s-", label="tick time p99")
        ax.plot(n, [r["jitter_p99_ms"] for r in rs], "^-", label="wake-up jitter p99")
        ax.axhline(1e3 / rate, color="k", ls=":", label=f"period {1e3 / rate:g} ms")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("carts in one tracker process")
        ax.set_ylabel("[ms]")
        ax.set_title(f"Tracker at {rate:g} Hz")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.subplots_adjust(bottom=0.25)
    _footer(
        fig,
        m,
        "bench/tracker.py: refcart tracker + refcart sim --robots N (other process), park goals "
        "keep every cart active; the tracker's own tick statistics over the measured interval (runs in "
        "which not every cart stayed active are left out).",
    )
    return _save(fig, "perf_tracker.png")


def _p50_p99_bars(m: dict, bars: list[tuple[str, float, float]], *, ylabel: str, title: str, method: str,
                  name: str, rotation: float = 0, bottom: float = 0.25) -> str:
    """One figure of p50/p99 bar pairs, ``bars`` = [(label, p50, p99), ...]."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.6))
    x = range(len(bars))
    ax.bar([i - 0.2 for i in x], [p50 for _, p50, _ in bars], 0.4, label="p50")
    ax.bar([i + 0.2 for i in x], [p99 for _, _, p99 in bars], 0.4, label="p99")
    ax.set_xticks(list(x), [k for k, _, _ in bars], rotation=rotation, fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    ax.grid(True, axis="y", alpha=0.3)
    fig.subplots_adjust(bottom=bottom)
    _footer(fig, m, method)
    return _save(fig, name)


def plot_planner(d: dict, m: dict) -> str:
    fs = d["free_space"]
    items = [
        ("refcart: path + Ruckig timing", fs["plan_ms"]),
        ("refcart: Reeds-Shepp path only", fs["path_only_ms"]),
        ("rsplan (default)", fs["rsplan_default_ms"]),
        ("rsplan (shortest)", fs["rsplan_shortest_ms"]),
    ]
    return _p50_p99_bars(
        m,
        [(k, v["p50"], v["p99"]) for k, v in items],
        ylabel="latency per query [ms]",
        title=f"Planning latency, free space ({fs['queries']} random queries)",
        method="bench/planner.py: the same random start/goal pairs through planner.api.plan and "
        "through rsplan, in one process.",
        name="perf_planner.png",
        rotation=12,
        bottom=0.3,
    )


def plot_service(d: dict, m: dict) -> str:
    keys = [
        ("POST -> first command", "post_to_first_cmd"),
        ("POST response", "post_response"),
        ("plan time", "plan_time"),
        ("/healthz during 10 plans", "healthz_under_10_plans"),
    ]
    return _p50_p99_bars(
        m,
        [(k, d[v]["p50_ms"], d[v]["p99_ms"]) for k, v in keys if v in d],
        ylabel="[ms]",
        title="Service latencies",
        method="bench/service.py: refcart serve + tracker + sim on loopback; first command = first "
        "P/<cart>/cmd carrying the new goal id, seen on a Zenoh subscription.",
        name="perf_service.png",
    )


def plot_accuracy(d: dict, m: dict) -> str:
    import matplotlib.pyplot as plt

    rows = d["tracking_offline"]["rows"]
    s = [1e3 * r["sigma_xy_m"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4.6))
    ax.plot(s, [1e3 * r["rms_error_m"]["median"] for r in rows], "o-", label="RMS |M - M_r| median")
    ax.plot(s, [1e3 * r["rms_error_m"]["p95"] for r in rows], "s--", label="RMS |M - M_r| p95")
    ax.plot(s, [1e3 * r["final_error_m"]["median"] for r in rows], "^-", label="end-of-path error median")
    ax.plot(s, [1e3 * r["max_error_m_p95"] for r in rows], "v:", label="max error along the path, p95")
    ax.set_xlabel("pose noise sigma_xy [mm] (sigma_theta [rad] = sigma_xy [m])")
    ax.set_ylabel("true position error [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    pk = d.get("parking_processes", {})
    if pk.get("succeeded"):
        ax.set_title(
            f"Tracking at 50 Hz along planned paths; parking: {pk['succeeded']}/{pk['carts']} within "
            f"1 cm / 1 deg, final error <= {1e3 * pk['final_position_error_m_max']:.1f} mm",
            fontsize=9,
        )
    fig.subplots_adjust(bottom=0.27)
    _footer(
        fig,
        m,
        "bench/accuracy.py: law (28) at 50 Hz, zero-order hold, exact integration, noise on the "
        "measured pose only; error = true pose vs reference.  Parking: real tracker + sim processes.",
    )
    return _save(fig, "perf_accuracy.png")


def plot_rest(d: dict, m: dict) -> str:
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.6))
    for route, v in d["routes"].items():
        c = [r["concurrency"] for r in v["rows"]]
        a1.plot(c, [r["rps"] for r in v["rows"]], "o-", label=route)
        a2.plot(c, [r["p99_ms"] for r in v["rows"]], "o-", label=route)
    a2.axhline(100, color="k", ls=":", label="p99 = 100 ms")
    for ax, yl in ((a1, "requests per second"), (a2, "p99 latency [ms]")):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("concurrent clients")
        ax.set_ylabel(yl)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    a2.set_yscale("log")
    fig.suptitle("REST throughput (one uvicorn worker)")
    fig.subplots_adjust(bottom=0.25)
    _footer(
        fig,
        m,
        "bench/rest.py: asyncio httpx clients (keep-alive) in one process on the same 2 cores as "
        "the service; back-to-back requests per client; every answer checked 2xx.",
    )
    return _save(fig, "perf_rest.png")


def _save(fig, name: str) -> str:
    IMG.mkdir(parents=True, exist_ok=True)
    fig.savefig(IMG / name, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return f"img/{name}"


# --------------------------------------------------------------------------------------------- report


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
                f" in {pk['time_s']['median']:.1f} s (median, max {pk['time_s']['max']:.1f} s); final pose "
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
            "loopback, park goals 0.3 m ahead, 0.2 m aside, 0.3 rad turned.",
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
    L += ["## Two fleet trackers sharing the carts", ""]
    if not failed("fleet"):
        d = B["fleet"]["data"]
        L += ["| carts | trackers | carts owned | tick p50 [ms] | tick p99 [ms] | jitter p99 [ms] |",
              "|---|---|---|---|---|---|"]
        for row in d["rows"]:
            for label, ph in (("1", row["one_tracker"]), ("2", row["two_trackers"])):
                for tid, v in ph.items():
                    L.append(f"| {row['carts']} | {label} ({tid}) | {v['owned']} | {v['tick_p50_ms']:.2f} | "
                             f"{v['tick_p99_ms']:.2f} | {v['jitter_p99_ms']:.2f} |")
        L += ["", f"Method: `bench/fleet.py` {load('fleet')}: `refcart sim --robots N` and `refcart tracker "
              "--fleet` at 50 Hz, park goals that keep every cart active; phase 1 one tracker, phase 2 a "
              "second one joins and the carts split by rendezvous hashing (owners counted from the claim "
              "tokens); each tracker's own tick statistics over the measured interval.  Each fleet tracker "
              "still "
              "evaluates every cart (hot standby, see `docs/deploy.md`): the second tracker halves the "
              "commands and telemetry each one publishes, not the per-tick work.", ""]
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
    plotters = {
        "laws": plot_laws,
        "tracker": plot_tracker,
        "planner": plot_planner,
        "service": plot_service,
        "accuracy": plot_accuracy,
        "rest": plot_rest,
    }
    import matplotlib

    matplotlib.use("Agg")
    for name, fn in plotters.items():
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
