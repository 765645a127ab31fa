"""Fleet benchmark (a script, not a test): K = 3, 2, 1 fleet trackers sharing N carts on one host.

Method: on loopback, a Zenoh router process (``python -m session.router``; the benchmark's own session is a
client: a callback of a router in this process would stall the routing), ``refcart sim --robots N`` (50 Hz
poses, sent as pose batches) and K ``refcart tracker --fleet`` processes at 50 Hz. Every cart gets a park
goal with a 0.1 mm tolerance, so all stay active throughout. Each robot has an owner and one standby (the
top two trackers by rendezvous rank, :mod:`tracker.fleet.standby`): only those two evaluate its goal. The run
starts with three trackers; after a warm-up each tracker's own statistics (``P/tracker/<id>/stats``, a
window of exactly the measured interval) give the carts it evaluates (``active``) and its tick time p50/p99;
the claim tokens ``P/claim/*/*`` give the carts it drives. Then the newest tracker is SIGKILLed: the
failover time of each of its carts is the time from the kill to the first command batch (``P/batch/*/cmd``)
of another tracker that drives it; the survivors are measured again (K = 2), and once more after the next
kill (K = 1).

Usage: ``.venv/bin/python -m bench.fleet [--carts 600] [--out bench/fleet.json]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import statistics
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from harness import Procs, free_endpoint, wait_until
from session.zconf import build_config, declare_publisher
from wire.batch import decode_cmd_batch
from wire.keys import Keys

ROOT = Path(__file__).resolve().parents[1]

PREFIX = "bench-fleet"
RATE = 50.0  # [Hz]
WARMUP, MEASURE = 3.0, 6.0  # [s]
TRACKERS = ["fa", "fb", "fc"]


class Watch:
    """Stats of every tracker, and who drives each cart (from the command batches) since when."""

    def __init__(self, session, keys: Keys):
        self.lock = threading.Lock()
        self.stats: dict[str, dict] = {}
        self.driver: dict[str, tuple[str, float]] = {}  # robot -> (tracker, UNIX time of its first batch)
        self.subs = [session.declare_subscriber(keys.all_stats(), self._on_stats),
                     session.declare_subscriber(keys.all_batches("cmd"), self._on_cmds)]

    def _on_stats(self, s) -> None:
        d = json.loads(s.payload.to_bytes())
        with self.lock:
            self.stats[d["tracker"]] = d

    def _on_cmds(self, s) -> None:
        t = time.time()
        b = decode_cmd_batch(s.payload.to_bytes())
        with self.lock:
            for r in b.robots:
                cur = self.driver.get(r)
                if cur is None or cur[0] != b.sender:
                    self.driver[r] = (b.sender, t)

    def latest(self, tid: str) -> dict:
        with self.lock:
            return dict(self.stats.get(tid, {}))

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _owners(session, keys: Keys) -> Counter:
    owners: Counter = Counter()
    for r in session.liveliness().get(keys.all_claims(), timeout=5.0):
        if r.ok is not None:
            parsed = keys.parse_claim(str(r.ok.key_expr))
            if parsed:
                owners[parsed[1]] += 1
    return owners


_STAGES = re.compile(r"stages, mean per tick over (\d+) ticks: poses ([\d.]+) ms, control ([\d.]+) ms, "
                     r"commands ([\d.]+) ms, status ([\d.]+) ms, telemetry\+stats ([\d.]+) ms")


def _stages(proc, since: float) -> dict | None:
    """The tracker's last per-stage line (``tracker.node``: mean per tick since the previous line)."""
    found = None
    for line in proc.text().splitlines():
        m = _STAGES.search(line)
        if m and time.mktime(time.strptime(line[:19], "%Y-%m-%d %H:%M:%S")) >= since:
            found = dict(zip(("ticks", "poses_ms", "control_ms", "commands_ms", "status_ms", "telemetry_ms"),
                             (float(x) for x in m.groups()), strict=True))
    return found


def _measure(session, keys: Keys, watch: Watch, tids: list[str], procs: dict | None = None) -> dict:
    t0 = time.time()
    time.sleep(WARMUP + MEASURE + 1.5)  # one more stats period: the window is all measured ticks
    owners = _owners(session, keys)
    out = {}
    for tid in tids:
        s = watch.latest(tid)
        out[tid] = {"owned": owners.get(tid, 0), "evaluated": s.get("active"), "carts_seen": s.get("carts"),
                    "tick_p50_ms": 1e3 * s.get("tick_p50", math.nan),
                    "tick_p99_ms": 1e3 * s.get("tick_p99", math.nan),
                    "jitter_p99_ms": 1e3 * s.get("jitter_p99", math.nan), "overruns": s.get("overruns"),
                    "stages": _stages(procs[tid], t0 + WARMUP) if procs else None}
    return out


def _failover(watch: Watch, victim: str, proc, n: int, timeout: float = 20.0) -> dict:
    with watch.lock:
        carts = [r for r, (t, _) in watch.driver.items() if t == victim]
    t_kill = time.time()
    proc.signal(signal.SIGKILL)

    def moved() -> dict:
        with watch.lock:
            return {r: watch.driver[r][1] - t_kill for r in carts
                    if watch.driver[r][0] != victim and watch.driver[r][1] >= t_kill}

    try:
        wait_until(lambda: len(moved()) == len(carts), timeout, 0.05, f"the carts of {victim} driven again")
    except AssertionError:
        pass
    m = moved()
    dts = sorted(m.values())
    return {"killed": victim, "carts": len(carts), "moved": len(m),
            "failover_p50_s": statistics.median(dts) if dts else math.nan,
            "failover_max_s": dts[-1] if dts else math.nan}


def run(n: int, logdir: Path) -> dict:
    import zenoh

    keys = Keys(PREFIX)
    endpoint = free_endpoint()
    common = ["--prefix", PREFIX, "--log-level", "WARNING", "--connect", endpoint]
    window = str(int(RATE * MEASURE))
    procs = Procs(logdir)
    procs.python(f"router-{n}", "-m", "session.router", "--listen", endpoint).wait_ready("ready ", 60)
    session = zenoh.open(build_config(connect=[endpoint], env={}))
    watch = Watch(session, keys)
    # a stats line (with the per-stage means) every MEASURE s: the last one of a phase covers its ticks
    tracker = ["tracker", "--fleet", "--rate", str(RATE), "--stats-window", window, "--pose-timeout", "1.0",
               "--no-progress-timeout", "600", "--stats-log-period", str(MEASURE)]
    pubs = []
    try:
        procs.refcart(f"sim-{n}", "sim", "--robots", str(n), "--rate", "50", *common)
        started = {tid: procs.refcart(f"{tid}-{n}", *tracker, "--id", tid, *common, "--log-level", "INFO")
                   for tid in TRACKERS}
        for tid in TRACKERS:
            wait_until(lambda t=tid: watch.latest(t).get("carts", 0) >= n, 120, 0.2, f"{tid} sees every cart")
        t0 = time.time()
        for i in range(1, n + 1):
            pub = declare_publisher(session, keys.reference(f"cart{i}"), "reference")
            pub.put(json.dumps({"type": "reference", "goal_id": f"bf-{i}", "robot": f"cart{i}",
                                "mode": "park", "t0": t0, "goal": [0.3, float(i - 1), 0.0],
                                "tolerance": [1e-4, 1e-4], "law": None, "trajectory": None,
                                "park": None}).encode())
            pubs.append(pub)
        wait_until(lambda: sum(watch.latest(t).get("active", 0) for t in TRACKERS) >= 2 * n, 60, 0.2,
                   "every cart active on its owner and standby")
        phases = {}
        failovers = []
        alive = list(TRACKERS)
        while True:
            k = len(alive)
            phases[k] = _measure(session, keys, watch, alive, started)
            print(f"{n} carts, K={k}: " + "; ".join(
                f"{t} drives {v['owned']} evaluates {v['evaluated']}: p50 {v['tick_p50_ms']:.2f} ms "
                f"p99 {v['tick_p99_ms']:.2f} ms" for t, v in phases[k].items()), flush=True)
            if k == 1:
                break
            victim = alive.pop()
            failovers.append(_failover(watch, victim, started[victim], n))
            print(f"  killed {victim}: {failovers[-1]}", flush=True)
        return {"carts": n, "phases": {str(k): v for k, v in phases.items()}, "failovers": failovers,
                "loadavg_1min": os.getloadavg()[0]}
    finally:
        for p in pubs:
            p.undeclare()
        watch.close()
        session.close()
        procs.close(timeout=20.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--carts", default="600", help="fleet sizes, comma-separated")
    ap.add_argument("--out", default=str(ROOT / "bench" / "fleet.json"))
    args = ap.parse_args(argv)
    logdir = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    rows = [run(int(n), logdir) for n in args.carts.split(",")]
    Path(args.out).write_text(json.dumps({"rate_hz": RATE, "warmup_s": WARMUP, "measure_s": MEASURE,
                                          "rows": rows}, indent=2) + "\n")
    print(f"logs in {logdir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
