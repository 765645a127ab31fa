"""Benchmark of the fixed-rate tracker: tick time and deadline jitter versus fleet size and rate.

For every (rate, carts) pair, three processes on loopback: this script (a Zenoh router on a free
port, the goal sender and the observer), ``refcart sim --robots N`` and ``refcart tracker --rate R``.
Every cart gets a park goal 0.3 m away with a 0.1 mm tolerance, so all N carts stay active
(law (28) on a parking reference);
after a warm-up the tracker's own statistics (``<prefix>/tracker/<id>/stats``, a window covering
exactly the measured interval) give the tick time p50/p99/max [ms] and the wake-up jitter
p50/p99 [ms]; the overruns are counted over the measured interval, and the command intervals of
``cart1`` are measured here, on arrival (on its own ``cmd`` key, or in the command batches to its
sim).  The tracker's stage line (mean wall time per tick of poses, control, commands, status,
telemetry) and the CPU time of the tracker and sim processes over the measured interval
(``/proc/<pid>/stat``) give the per-stage, per-cart cost.  Then the largest fleet one tracker
holds at 50 Hz with p99 tick time below the period is searched (doubling, then bisection).

Prints a table and writes ``bench/tracker.json``.  A script, not a test::

    .venv/bin/python -m bench.tracker                    # the full run (several minutes)
    .venv/bin/python -m bench.tracker --carts 1,10 --rates 50 --no-search   # quick look
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from harness import Proc, Procs, WaitTimeout, ZenohHub, wait_until
from session.zconf import declare_publisher
from wire.batch import decode_cmd_batch
from wire.keys import Keys

ROOT = Path(__file__).resolve().parents[1]

PREFIX = "bench"
TRACKER_ID = "bench"
POSE_RATE = 50.0  # [Hz] simulated pose rate (the sims share the machine with the tracker)
POSE_TIMEOUT = 1.0  # [s] generous: a shared machine stalls processes for 200 ms at times
#: [s] generous too: on a loaded machine the start of 1000 goals at once stalls a few ticks past the pose
#: timeout; the goals stay held (zero command) for up to this long instead of failing, so that the row
#: measures the tick of N active carts (the row reports how many stayed active)
HOLD_GRACE = 30.0
STAGE_LOG_PERIOD = 2.0  # [s] the tracker's stage line period (the lines within the measured interval count)


class Run:
    """One (rate, carts) measurement."""

    def __init__(self, hub: ZenohHub, rate: float, carts: int, warmup: float, measure: float, logdir: Path):
        self.hub = hub
        self.session = hub.session
        self.rate = rate
        self.carts = carts
        self.warmup = warmup
        self.measure = measure
        self.logdir = logdir
        self.procs = Procs(logdir, hub)  # the sim and the tracker of this run
        self.pose_rate = getattr(Run, "pose_rate_default", POSE_RATE)
        self.keys = Keys(PREFIX)
        self.stats: list[dict] = []
        self.cmd_rx: list[float] = []
        self.tel_batches = 0  # [-] telemetry batches received (P/batch/<tracker>/telemetry)
        self.tel_rows = 0  # [-] telemetry records in them
        self.tel_robot = 0  # [-] per-robot telemetry messages received (--robot-telemetry)
        self.robot_telemetry = getattr(Run, "robot_telemetry_default", False)
        self.rt_priority = getattr(Run, "rt_priority_default", 0)  # [-] the tracker's --rt-priority
        self._lock = threading.Lock()

    def _spawn(self, name: str, *argv: str) -> Proc:
        return self.procs.refcart(f"{name}-{self.rate:g}Hz-{self.carts}", *argv, "--prefix", PREFIX)

    def _on_stats(self, sample) -> None:
        with self._lock:
            self.stats.append(json.loads(sample.payload.to_bytes()))

    def _on_cmd(self, sample) -> None:
        t = time.monotonic()
        with self._lock:
            self.cmd_rx.append(t)

    def _on_cmd_batch(self, sample) -> None:
        t = time.monotonic()
        try:
            robots = decode_cmd_batch(sample.payload.to_bytes()).robots
        except Exception:  # noqa: BLE001 - not ours to judge here
            return
        if "cart1" in robots:
            with self._lock:
                self.cmd_rx.append(t)

    def _on_tel_batch(self, sample) -> None:
        data = sample.payload.to_bytes()
        count = struct.unpack_from("<I", data, 8)[0] if len(data) >= 12 else 0  # the header's count
        with self._lock:
            self.tel_batches += 1
            self.tel_rows += count

    def _on_tel_robot(self, sample) -> None:
        with self._lock:
            self.tel_robot += 1

    def execute(self) -> dict:
        window = int(self.rate * self.measure)
        sim = self._spawn("sim", "sim", "--robots", str(self.carts), "--rate", str(self.pose_rate),
                          "--log-level", "WARNING")
        trk = self._spawn("tracker", "tracker", "--rate", str(self.rate), "--id", TRACKER_ID,
                          "--stats-window", str(window), "--pose-timeout", str(POSE_TIMEOUT),
                          "--hold-grace", str(HOLD_GRACE),
                          "--stats-log-period", str(STAGE_LOG_PERIOD), "--log-level", "INFO",
                          "--rt-priority", str(self.rt_priority))
        subs = [self.session.declare_subscriber(self.keys.stats(TRACKER_ID), self._on_stats),
                self.session.declare_subscriber(self.keys.cmd("cart1"), self._on_cmd),
                self.session.declare_subscriber(self.keys.all_batches("cmd"), self._on_cmd_batch),
                # a fleet consumer of telemetry: the tracker's one batch per tick
                self.session.declare_subscriber(self.keys.all_batches("telemetry"), self._on_tel_batch)]
        if self.robot_telemetry:  # and every per-robot telemetry key, as the REST service subscribes
            subs.append(self.session.declare_subscriber(self.keys.all("telemetry"), self._on_tel_robot))
        try:
            return self._measure(sim, trk)
        finally:
            for s in subs:
                s.undeclare()
            self.procs.close(timeout=20.0)

    def _wait(self, pred, timeout: float, what):
        return wait_until(pred, timeout, 0.05, what)

    def _latest(self) -> dict | None:
        with self._lock:
            return self.stats[-1] if self.stats else None

    def _measure(self, sim, trk) -> dict:
        self._wait(lambda: (self._latest() or {}).get("carts", 0) >= self.carts, 120,
                   lambda: f"tracker to see {self.carts} carts (sim running: {sim.alive()})")
        pubs = []
        t0 = time.time()
        for i in range(1, self.carts + 1):
            robot = f"cart{i}"
            pub = declare_publisher(self.session, self.keys.reference(robot), "reference")
            # a tolerance of 0.1 mm and 0.1 mrad: the parking goals stay active while measured
            msg = {"type": "reference", "goal_id": f"bench-{i}", "robot": robot, "mode": "park", "t0": t0,
                   "goal": [0.3, float(i - 1), 0.0], "tolerance": [1e-4, 1e-4], "law": None,
                   "trajectory": None, "park": None}
            pub.put(json.dumps(msg).encode())
            pubs.append(pub)
        try:
            self._wait(lambda: (self._latest() or {}).get("active", 0) >= self.carts, 20, "all carts active")
        except WaitTimeout:
            pass  # measured anyway: the result shows how many carts stayed active
        time.sleep(self.warmup)
        start = self._latest()
        n_start = len(self.stats)
        with self._lock:
            self.cmd_rx.clear()
            self.tel_batches = self.tel_rows = self.tel_robot = 0
        cpu0, wall0 = (_cpu(trk), _cpu(sim)), time.monotonic()
        load0, unix0 = os.getloadavg()[0], time.time()
        time.sleep(self.measure + 1.5)  # one more stats period: the window is then all measured ticks
        cpu1, wall1 = (_cpu(trk), _cpu(sim)), time.monotonic()
        with self._lock:
            tel = {"telemetry_batches_per_s": self.tel_batches / (wall1 - wall0),
                   "telemetry_rows_per_s": self.tel_rows / (wall1 - wall0),
                   "telemetry_robot_msgs_per_s": self.tel_robot / (wall1 - wall0)}
        end = self._latest()
        with self._lock:
            rx = np.array(self.cmd_rx)
            mid = self.stats[n_start:]
        for p in pubs:
            p.undeclare()
        intervals = np.diff(rx)
        median_ms = float(1e3 * np.median(intervals)) if intervals.size > 1 else None  # None: no commands
        p99_ms = float(1e3 * np.percentile(intervals, 99)) if intervals.size > 1 else None
        return {
            "loadavg_1min": os.getloadavg()[0], "loadavg_1min_start": load0,
            "robot_telemetry_subscriber": self.robot_telemetry, "rt_priority": self.rt_priority, **tel,
            "rate": self.rate, "carts": self.carts, "active_min": min(s["active"] for s in mid),
            "active_max": max(s["active"] for s in mid),
            "ticks": end["ticks"] - start["ticks"], "overruns": end["overruns"] - start["overruns"],
            "tick_p50_ms": 1e3 * end["tick_p50"], "tick_p99_ms": 1e3 * end["tick_p99"],
            "tick_max_ms": 1e3 * end["tick_max"], "jitter_p50_ms": 1e3 * end["jitter_p50"],
            "jitter_p99_ms": 1e3 * end["jitter_p99"],
            "cmd_interval_median_ms": median_ms,
            "cmd_interval_p99_ms": p99_ms,
            "period_ms": 1e3 / self.rate,
            "tracker_cpu": (cpu1[0] - cpu0[0]) / (wall1 - wall0),  # [-] cores used by the tracker process
            "sim_cpu": (cpu1[1] - cpu0[1]) / (wall1 - wall0),  # [-] cores used by the sim process
            "stages_ms": _stages(trk.text(), unix0 + STAGE_LOG_PERIOD, time.time()),
        }


def _cpu(proc: Proc) -> float:
    """[s] user + system CPU time of a child process so far (``/proc/<pid>/stat``; 0 if gone)."""
    try:
        fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


STAGES = ("poses", "control", "commands", "status", "telemetry+stats")


def _stages(log_text: str, t_from: float, t_to: float) -> dict | None:
    """The tracker's 'stages, mean per tick' lines logged in [t_from, t_to] [s UNIX] (each covers the
    STAGE_LOG_PERIOD before it, so the measured interval only), averaged by ticks, as {stage: ms}."""
    sums, ticks = dict.fromkeys(STAGES, 0.0), 0
    for ln in log_text.splitlines():
        if "stages, mean per tick" not in ln:
            continue
        try:
            stamp = time.mktime(time.strptime(ln[:19], "%Y-%m-%d %H:%M:%S")) + int(ln[20:23]) / 1e3
        except ValueError:
            continue
        if not t_from <= stamp <= t_to:
            continue
        k = int(ln.split(" over ", 1)[1].split(" ticks", 1)[0])
        for name in STAGES:
            sums[name] += k * float(ln.split(f" {name} ", 1)[1].split(" ms", 1)[0])
        ticks += k
    return {name: v / ticks for name, v in sums.items()} if ticks else None


def _ms(x: float | None) -> str:
    return "    n/a" if x is None else f"{x:7.2f}"


def fmt(r: dict) -> str:
    return (f"{r['rate']:>5g} Hz {r['carts']:>5d} carts (active >= {r['active_min']:>5d}): tick p50 "
            f"{r['tick_p50_ms']:7.2f} ms  p99 {r['tick_p99_ms']:7.2f} ms  max {r['tick_max_ms']:7.2f} ms | "
            f"jitter p50 {r['jitter_p50_ms']:6.2f} ms  p99 {r['jitter_p99_ms']:6.2f} ms | overruns "
            f"{r['overruns']:>4d}/{r['ticks']:<5d} | cart1 cmd interval median "
            f"{_ms(r['cmd_interval_median_ms'])} p99 {_ms(r['cmd_interval_p99_ms'])} ms | "
            f"load {r['loadavg_1min']:.1f} | cpu tracker {r['tracker_cpu']:.2f} sim {r['sim_cpu']:.2f}"
            f" | telemetry rows/s {r.get('telemetry_rows_per_s', 0):.0f} in "
            f"{r.get('telemetry_batches_per_s', 0):.0f} batches/s, per-robot "
            f"{r.get('telemetry_robot_msgs_per_s', 0):.0f} msg/s"
            + (f" | SCHED_FIFO {r['rt_priority']}" if r.get("rt_priority") else "")
            + ("" if not r.get("stages_ms") else " | stages ms " + " ".join(
                f"{k} {v:.2f}" for k, v in r["stages_ms"].items())))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", default="50,200", help="tracker rates [Hz], comma-separated")
    ap.add_argument("--carts", default="1,10,100,500,1000", help="fleet sizes, comma-separated")
    ap.add_argument("--warmup", type=float, default=3.0, help="[s] after all carts are active")
    ap.add_argument("--measure", type=float, default=8.0, help="[s] measured interval")
    ap.add_argument("--no-search", action="store_true", help="skip the largest-fleet search at 50 Hz")
    ap.add_argument("--search-max", type=int, default=8000, help="largest fleet tried by the search")
    ap.add_argument("--pose-rate", type=float, default=POSE_RATE, help="[Hz] simulated pose rate (50)")
    ap.add_argument("--robot-telemetry", action="store_true",
                    help="also subscribe to every per-robot telemetry key (as the REST service does)")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="the tracker's --rt-priority (SCHED_FIFO for its control loop thread; 0: normal)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "tracker.json"))
    args = ap.parse_args(argv)
    Run.pose_rate_default = args.pose_rate
    Run.robot_telemetry_default = args.robot_telemetry
    Run.rt_priority_default = args.rt_priority
    rates = [float(r) for r in args.rates.split(",")]
    carts = [int(n) for n in args.carts.split(",")]

    def _interrupt(signum, frame):  # noqa: ARG001 - SIGTERM stops the children too (finally blocks)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _interrupt)
    hub = ZenohHub()
    logdir = Path(tempfile.mkdtemp(prefix="refcart-bench-"))
    results: list[dict] = []
    print(f"tracker benchmark: sims at {args.pose_rate:g} Hz in another process, park goals for every cart; "
          f"logs in {logdir}", flush=True)
    try:
        for rate in rates:
            for n in carts:
                r = Run(hub, rate, n, args.warmup, args.measure, logdir).execute()
                results.append(r)
                print(fmt(r), flush=True)
        search: list[dict] = []
        largest = None
        if not args.no_search:
            def ok(r: dict) -> bool:
                return r["tick_p99_ms"] < r["period_ms"] and r["active_min"] == r["carts"]

            known = {r["carts"]: r for r in results if r["rate"] == 50.0}
            good = max((n for n, r in known.items() if ok(r)), default=None)
            bad = min((n for n, r in known.items() if not ok(r)), default=None)
            while bad is None and good is not None and good * 2 <= args.search_max:
                r = Run(hub, 50.0, good * 2, args.warmup, args.measure, logdir).execute()
                search.append(r)
                print("search:", fmt(r), flush=True)
                good, bad = (good * 2, None) if ok(r) else (good, good * 2)
            while good is not None and bad is not None and bad - good > max(50, good // 10):
                mid = (good + bad) // 2
                r = Run(hub, 50.0, mid, args.warmup, args.measure, logdir).execute()
                search.append(r)
                print("search:", fmt(r), flush=True)
                good, bad = (mid, bad) if ok(r) else (good, mid)
            largest = good
            print(f"largest fleet at 50 Hz with p99 tick < 20 ms and every cart active: {largest}"
                  + (f" (fails at {bad})" if bad else f" (search capped at {args.search_max})"), flush=True)
        doc = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                           "platform": platform.platform()},
               "pose_rate_hz": args.pose_rate, "warmup_s": args.warmup, "measure_s": args.measure,
               "results": results, "search_50hz": search, "largest_fleet_50hz": largest}
        Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.out}")
    finally:
        hub.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
