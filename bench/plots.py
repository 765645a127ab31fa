"""The figures of ``bench/run_all.py``: one PNG per benchmark in docs/img/ from its JSON.

Used by ``bench/run_all.py``; on its own it redraws the figures from ``bench/results.json``::

    .venv/bin/python -m bench.plots [--results bench/results.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"


def machine_line(m: dict) -> str:
    return (
        f"{m['nproc']} x {m['cpu']}, Python {m['python']}, numpy {m['numpy']}; "
        f"load average at start {m['loadavg_at_start'][0]:.1f}"
    )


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


PLOTTERS = {
    "laws": plot_laws,
    "tracker": plot_tracker,
    "planner": plot_planner,
    "service": plot_service,
    "accuracy": plot_accuracy,
    "rest": plot_rest,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", default=str(ROOT / "bench" / "results.json"))
    args = ap.parse_args(argv)
    results = json.loads(Path(args.results).read_text())
    import matplotlib

    matplotlib.use("Agg")
    for name, fn in PLOTTERS.items():
        b = results["benchmarks"].get(name)
        if b and b.get("ok"):
            print(fn(b["data"], results["machine"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
