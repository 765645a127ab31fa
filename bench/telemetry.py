"""Telemetry benchmark (a script, not a test): the service's CPU for N carts' telemetry, and the goal
board's step cost with ten thousand finished goals.

**Service.**  On loopback: a Zenoh router process (``python -m session.router``), ``refcart sim --robots N``
(50 Hz pose batches), one ``refcart tracker`` at 50 Hz and ``refcart serve``.  Once the service lists every
cart, the service process's CPU time (``/proc/<pid>/stat``, user + system) is read over ``--seconds`` s with
the carts idle, then again with every cart given a park goal (0.1 mm tolerance: active throughout, sent
straight to the tracker's reference keys).  The figure is the share of one core the service spends
[% of a core], with the telemetry messages it counted (``refcart_zenoh_messages_total``).  The tracker's
CPU is read the same way.  Run from another checkout (``cd <checkout> && python <this file>``) it measures
that checkout's code: the way the "before" rows were taken.

**Goal board.**  In process: a :class:`tracker.goalboard.GoalBoard` that recorded 10 000 goals, each run
and finished (1024 kept as history), and 5 running ones; the mean cost of one ``due()`` call per control
tick (50 Hz) over 20 s of its clock, and of one ``record()``, in microseconds; plus, where the board
counts it (``examined``), the entries a step looked at.

Usage: ``.venv/bin/python -m bench.telemetry [--carts 100,300,1000] [--seconds 10]
[--out bench/telemetry.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import httpx

from harness import Procs, free_endpoint, free_port, wait_until
from session.zconf import build_config, declare_publisher
from wire.keys import Keys

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "bench-tel"
TOKEN = "bench-token-0123456789"
TICK = os.sysconf("SC_CLK_TCK")  # [1/s] clock ticks of /proc/<pid>/stat
WARMUP = 3.0  # [s] after each phase starts


def cpu_seconds(pid: int) -> float:
    """[s] user + system CPU time of process ``pid`` so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _metric(base: str, name: str) -> float:
    text = httpx.get(base + "/metrics", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10).text
    m = re.search(rf"^{re.escape(name)} ([0-9.e+]+)$", text, re.M)
    return float(m.group(1)) if m else float("nan")


def _phase(procs: dict, base: str, seconds: float) -> dict:
    time.sleep(WARMUP)
    c0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
    m0 = _metric(base, 'refcart_zenoh_messages_total{kind="telemetry"}')
    t0 = time.monotonic()
    time.sleep(seconds)
    dt = time.monotonic() - t0
    c1 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
    m1 = _metric(base, 'refcart_zenoh_messages_total{kind="telemetry"}')
    return {**{f"{k}_cpu_pct": round(100.0 * (c1[k] - c0[k]) / dt, 1) for k in procs},
            "telemetry_per_s": round((m1 - m0) / dt, 1)}


def service_run(n: int, seconds: float, logdir: Path) -> dict:
    import zenoh

    keys = Keys(PREFIX)
    endpoint = free_endpoint()
    common = ["--prefix", PREFIX, "--connect", endpoint]
    procs = Procs(logdir)
    pubs = []
    session = None
    try:
        procs.python(f"router-{n}", "-m", "session.router", "--listen", endpoint).wait_ready("ready ", 60)
        session = zenoh.open(build_config(connect=[endpoint], env={}))
        procs.refcart(f"sim-{n}", "sim", "--robots", str(n), "--rate", "50", "--pose-keys", "batch",
                      "--id", "simb", *common, "--log-level", "WARNING")
        trk = procs.refcart(f"tracker-{n}", "tracker", "--id", "trk", "--rate", "50", "--pose-timeout", "1.0",
                            "--no-progress-timeout", "600", *common, "--log-level", "WARNING")
        port = free_port()
        db = logdir / f"goals-{n}.sqlite3"
        svc = procs.refcart(f"serve-{n}", "serve", "--port", str(port), "--db", str(db), *common,
                            "--log-level", "warning",
                            env={"REFCART_TOKEN": TOKEN, "REFCART_MAX_ROBOTS": str(2 * n)})
        base = f"http://127.0.0.1:{port}"
        auth = {"Authorization": f"Bearer {TOKEN}"}

        def listed() -> int:
            try:
                r = httpx.get(base + "/v1/robots", headers=auth, timeout=5)
                items = r.json()["items"] if r.status_code == 200 else []
                return sum(1 for x in items if x["online"] and x["pose"] is not None)
            except httpx.HTTPError:
                return 0

        wait_until(lambda: listed() >= n, 180, 0.5, f"the service lists {n} carts")
        watched = {"service": svc, "tracker": trk}
        idle = _phase(watched, base, seconds)
        t0 = time.time()
        for i in range(1, n + 1):
            pub = declare_publisher(session, keys.reference(f"cart{i}"), "reference")
            pub.put(json.dumps({"type": "reference", "goal_id": f"bt-{i}", "robot": f"cart{i}",
                                "mode": "park", "t0": t0, "goal": [0.3, float(i - 1), 0.0],
                                "tolerance": [1e-4, 1e-4], "law": None, "trajectory": None,
                                "park": None}).encode())
            pubs.append(pub)
        active = _phase(watched, base, seconds)
        row = {"carts": n, "idle": idle, "active": active, "loadavg_1min": round(os.getloadavg()[0], 2)}
        print(f"{n} carts: idle service {idle['service_cpu_pct']} % ({idle['telemetry_per_s']} telemetry/s), "
              f"active service {active['service_cpu_pct']} % ({active['telemetry_per_s']} telemetry/s); "
              f"tracker {idle['tracker_cpu_pct']} / {active['tracker_cpu_pct']} %", flush=True)
        return row
    finally:
        for p in pubs:
            p.undeclare()
        if session is not None:
            session.close()
        procs.close(timeout=20.0)


def board_run() -> dict:
    """The goal board's step (``due``) and ``record`` cost with 10 000 finished goals, 5 running."""
    from tracker.goalboard import DUE_SCAN_PERIOD, REPEAT_LINGER, GoalBoard
    from wire.payloads import Status

    b = GoalBoard(None, Keys("bench"), "trk")
    finished = 10_000
    msgs = [(st, st.encode()) for k in range(finished) for state in ("executing", "succeeded")
            for st in [Status(t=k, robot=f"c{k % 200}", tracker="trk", goal_id=f"g{k}", state=state)]]
    c = time.perf_counter()
    for j, (st, raw) in enumerate(msgs):
        b.record(st, raw, now=(j // 2) * 1e-3)
    record_us = 1e6 * (time.perf_counter() - c) / (2 * finished)
    t = finished * 1e-3 + REPEAT_LINGER + 2 * DUE_SCAN_PERIOD
    b.due(now=t)
    for j in range(5):
        st = Status(t=t, robot=f"a{j}", tracker="trk", goal_id=f"live{j}", state="executing")
        b.record(st, st.encode(), now=t)
    examined0 = getattr(b, "examined", None)
    steps, repeats = 0, 0
    c = time.perf_counter()
    now = t
    while now < t + 20.0:
        now += 0.02
        repeats += len(b.due(now=now))
        steps += 1
    due_us = 1e6 * (time.perf_counter() - c) / steps
    scans = int(20.0 / DUE_SCAN_PERIOD)
    out = {"finished_recorded": finished, "kept": len(b.snapshot(now=now)), "steps": steps,
           "repeats": repeats,
           "due_us_per_step": round(due_us, 2), "due_us_per_scan": round(due_us * steps / scans, 1),
           "record_us": round(record_us, 2)}
    if examined0 is not None:
        out["examined_per_scan"] = round((b.examined - examined0) / scans, 2)
    print(f"goal board, {finished} goals finished: due() {out['due_us_per_step']} us per tick "
          f"({out['due_us_per_scan']} us per scan), record() {out['record_us']} us, "
          f"{repeats} repeats" + (f", {out['examined_per_scan']} entries examined per scan"
                                  if "examined_per_scan" in out else ""), flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--carts", default="100,300,1000", help="fleet sizes, comma-separated")
    ap.add_argument("--seconds", type=float, default=10.0, help="[s] measured per phase")
    ap.add_argument("--out", default=str(ROOT / "bench" / "telemetry.json"))
    ap.add_argument("--label", default="", help="a name for this run (e.g. before / after)")
    args = ap.parse_args(argv)
    board = board_run()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-tel-") as tmp:
        for n in (int(x) for x in args.carts.split(",") if x):
            rows.append(service_run(n, args.seconds, Path(tmp)))
    doc = {"label": args.label, "code": str(Path.cwd()), "python": sys.version.split()[0],
           "cpus": os.cpu_count(), "board": board, "service": rows}
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
