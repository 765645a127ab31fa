"""Sharding benchmark (a script, not a test): what a second fleet tracker takes off the first.

Method: on loopback, a Zenoh router (this process), ``refcart sim --robots N`` (50 Hz poses) and
``refcart tracker --fleet`` processes at 50 Hz.  Every cart gets a park goal with a 0.1 mm tolerance, so
all stay active.  Phase 1: one fleet tracker drives all N carts.  Phase 2: a second fleet tracker joins;
the robots split by rendezvous hashing (counted from the claim tokens ``P/claim/*/*``).  In each phase,
after a warm-up, each tracker's own statistics (``P/tracker/<id>/stats``, a window of the measured
interval) give its tick time p50/p99.  Both trackers still evaluate the laws for every cart (hot standby);
each publishes only its own carts' commands and telemetry.

Usage: ``.venv/bin/python bench/fleet.py [--carts 100] [--out bench/fleet.json]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support import Procs, ZenohHub, wait_until  # noqa: E402
from wire.protocol import Keys  # noqa: E402
from wire.zconf import declare_publisher  # noqa: E402

PREFIX = "bench-fleet"
RATE = 50.0  # [Hz]
WARMUP, MEASURE = 3.0, 6.0  # [s]


def run(n: int, hub: ZenohHub, logdir: Path) -> dict:
    session = hub.session
    keys = Keys(PREFIX)
    stats: dict[str, list[dict]] = {}
    lock = threading.Lock()

    def on_stats(s) -> None:
        d = json.loads(s.payload.to_bytes())
        with lock:
            stats.setdefault(d["tracker"], []).append(d)

    common = ["--prefix", PREFIX, "--log-level", "WARNING"]
    window = str(int(RATE * MEASURE))
    procs = Procs(logdir, hub)

    def spawn(name: str, *argv: str) -> None:
        procs.refcart(f"{name}-{n}", *argv, *common)

    sub = session.declare_subscriber(keys.all_stats(), on_stats)
    spawn("sim", "sim", "--robots", str(n), "--rate", "50")
    # pose timeout 1 s (shared machine), no-progress timeout 600 s: the park goals must stay active throughout
    tracker = ["tracker", "--fleet", "--rate", str(RATE), "--stats-window", window, "--pose-timeout", "1.0",
               "--no-progress-timeout", "600", "--stats-log-period", "60"]
    try:
        spawn("fa", *tracker, "--id", "fa")

        def wait(pred, timeout, what):
            wait_until(pred, timeout, 0.1, what)

        def latest(tid: str) -> dict:
            with lock:
                return (stats.get(tid) or [{}])[-1]

        wait(lambda: latest("fa").get("carts", 0) >= n, 90, "tracker fa to see every cart")
        pubs = []
        t0 = time.time()
        for i in range(1, n + 1):
            pub = declare_publisher(session, keys.reference(f"cart{i}"), "reference")
            pub.put(json.dumps({"type": "reference", "goal_id": f"bf-{i}", "robot": f"cart{i}",
                                "mode": "park",
                                "t0": t0, "goal": [0.3, float(i - 1), 0.0], "tolerance": [1e-4, 1e-4],
                                "law": None, "trajectory": None, "park": None}).encode())
            pubs.append(pub)
        wait(lambda: latest("fa").get("active", 0) >= n, 30, "every cart active")

        def measure(tids: list[str]) -> dict:
            time.sleep(WARMUP + MEASURE + 1.5)  # one more stats period: the window is all measured ticks
            owners = Counter()
            for r in session.liveliness().get(keys.all_claims(), timeout=5.0):
                if r.ok is not None:
                    parsed = keys.parse_claim(str(r.ok.key_expr))
                    if parsed:
                        owners[parsed[1]] += 1
            out = {}
            for tid in tids:
                s = latest(tid)
                out[tid] = {"owned": owners.get(tid, 0), "active_goals_in_core": s.get("active"),
                            "tick_p50_ms": 1e3 * s.get("tick_p50", math.nan),
                            "tick_p99_ms": 1e3 * s.get("tick_p99", math.nan),
                            "jitter_p99_ms": 1e3 * s.get("jitter_p99", math.nan),
                            "overruns": s.get("overruns")}
            return out

        one = measure(["fa"])
        spawn("fb", *tracker, "--id", "fb")
        wait(lambda: latest("fb").get("carts", 0) >= n, 90, "tracker fb to see every cart")
        two = measure(["fa", "fb"])
        for p in pubs:
            p.undeclare()
        res = {"carts": n, "one_tracker": one, "two_trackers": two, "loadavg_1min": os.getloadavg()[0]}
        print(f"{n} carts: 1 tracker: tick p50 {one['fa']['tick_p50_ms']:.2f} ms p99 "
              f"{one['fa']['tick_p99_ms']:.2f}"
              f" ms (owns {one['fa']['owned']}) | 2 trackers: " + "; ".join(
                  f"{t} owns {v['owned']}: p50 {v['tick_p50_ms']:.2f} ms p99 {v['tick_p99_ms']:.2f} ms"
                  for t, v in two.items()), flush=True)
        return res
    finally:
        sub.undeclare()
        procs.close(timeout=20.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--carts", default="100", help="fleet sizes, comma-separated")
    ap.add_argument("--out", default=str(ROOT / "bench" / "fleet.json"))
    args = ap.parse_args(argv)
    logdir = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    with ZenohHub() as hub:
        rows = [run(int(n), hub, logdir) for n in args.carts.split(",")]
    Path(args.out).write_text(json.dumps({"rate_hz": RATE, "warmup_s": WARMUP, "measure_s": MEASURE,
                                          "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
