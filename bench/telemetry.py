"""Telemetry benchmark (a script, not a test): the service's CPU for N carts' telemetry, and the goal
board's step cost with ten thousand finished goals.

**Service.**  On loopback: a Zenoh router process (``python -m session.router``), ``refcart serve``, and a
stand-in tracker, a process of its own (this script with ``--publisher``): it announces N robots and
itself (liveliness) and publishes their telemetry as the tracker does, both ways at once: one
``TelemetryBatch`` per 50 Hz tick on ``P/batch/trk/telemetry`` (a fifth of the carts each tick: every cart
at 10 Hz), and per-robot JSON on ``P/<robot>/telemetry`` (10 Hz for a cart with a goal, 1 Hz for an idle
one).  Publishing both, its cost is the same whichever the service reads.  Two phases of ``--seconds``
s each: every cart idle, then every cart executing a goal (goal id, reference, error, progress).  The
figure is the service process's CPU time over the phase (``/proc/<pid>/stat``, user + system) as a share
of one core, with the telemetry messages it counted (``refcart_zenoh_messages_total{kind="telemetry"}``).
Run from another checkout (``cd <checkout> && PYTHONPATH=. python <this file>``) it measures that
checkout's service: the way the "before" rows were taken.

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
import signal
import sys
import tempfile
import time
from pathlib import Path

import httpx

from harness import Procs, free_endpoint, free_port, wait_until
from wire.keys import Keys

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "bench-tel"
TOKEN = "bench-token-0123456789"
TICK = os.sysconf("SC_CLK_TCK")  # [1/s] clock ticks of /proc/<pid>/stat
WARMUP = 3.0  # [s] after each phase starts
SETTLE = 10.0  # [s] after the service lists every robot (its per-robot subscribers being declared)


def cpu_seconds(pid: int) -> float:
    """[s] user + system CPU time of process ``pid`` so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _metric(base: str, name: str) -> float:
    text = httpx.get(base + "/metrics", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=120).text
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


def publish(endpoint: str, n: int) -> None:
    """The stand-in tracker (``--publisher``): announces N robots, then publishes their telemetry, idle
    after the first SIGUSR1, executing a goal after the second (module docstring); runs until killed."""
    import numpy as np

    from session import zconf
    from wire import batch as B

    keys = Keys(PREFIX)
    s = zconf.open_session(zconf.ZenohSetup(connect=[endpoint], mode="client", prefix=PREFIX))
    robots = [f"cart{i}" for i in range(1, n + 1)]
    tokens = [s.liveliness().declare_token(keys.alive_tracker("trk"))]
    tokens += [s.liveliness().declare_token(keys.alive_robot(r)) for r in robots]
    batch_pub = zconf.declare_publisher(s, keys.batch("trk", "telemetry"), "telemetry")
    pubs = [zconf.declare_publisher(s, keys.telemetry(r), "telemetry") for r in robots]
    k_busy, k_idle = 5, 50  # ticks between two reports of a cart: 10 Hz, 1 Hz at 50 Hz
    parts = [np.arange(j, n, k_busy) for j in range(k_busy)]
    encs = [B.TelemetryBatchEncoder("trk", [robots[i] for i in part]) for part in parts]
    phase = {"k": 0}  # 0: announced only, 1: idle telemetry, 2: active telemetry
    signal.signal(signal.SIGUSR1, lambda *_: phase.update(k=phase["k"] + 1))
    period = 1.0 / 50.0
    tick = 0
    next_t = time.monotonic()
    print("announced", flush=True)
    while True:
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
        if phase["k"] == 0:
            continue
        active = phase["k"] >= 2
        now = time.time()
        j = tick % k_busy
        part = parts[j]
        rec = np.zeros(part.size, B.TELEMETRY_DTYPE)
        rec["t"], rec["x"], rec["y"] = now, 0.3, part.astype(float)
        if active:
            rec["state"], rec["flags"] = 1, B.TEL_REFERENCE | B.TEL_PROGRESS | B.TEL_TIME_LEFT
            rec["ref_x"], rec["v"], rec["fraction"] = 0.31, 0.1, 0.5
            rec["distance_left"], rec["time_left"] = 1.0, 9.0
        goals = [f"goal{i:028x}" if active else None for i in part.tolist()]
        batch_pub.put(encs[j].encode(goals, rec))
        due = part if active else np.arange(tick % k_idle, n, k_idle)
        for i in due.tolist():
            gid = f"goal{i:028x}" if active else None
            d = {"t": now, "robot": robots[i], "tracker": "trk", "goal_id": gid,
                 "state": "executing" if active else "idle", "pose": [0.3, float(i), 0.0],
                 "reference": [0.31, float(i), 0.0] if active else None,
                 "error": [0.01, 0.0, 0.0] if active else None, "cmd": [0.1 if active else 0.0, 0.0],
                 "progress": {"fraction": 0.5, "distance_left": 1.0, "time_left": 9.0} if active else None,
                 "held": None}
            pubs[i].put(json.dumps(d).encode())
        tick += 1


def _latency(base: str, path: str) -> float:
    """[s] one GET of ``path`` (inf: no answer within a minute)."""
    c = time.perf_counter()
    try:
        httpx.get(base + path, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60)
    except httpx.HTTPError:
        return float("inf")
    return time.perf_counter() - c


def _phase(pub, svc, base: str, seconds: float) -> dict:
    pub.signal(signal.SIGUSR1)  # the stand-in tracker's next phase
    time.sleep(WARMUP)
    c0 = cpu_seconds(svc.pid)
    m0 = _metric(base, 'refcart_zenoh_messages_total{kind="telemetry"}')
    t0 = time.monotonic()
    lat = []
    while time.monotonic() - t0 < seconds:  # the API meanwhile: GET /healthz twice a second
        lat.append(_latency(base, "/healthz"))
        time.sleep(0.5)
    dt = time.monotonic() - t0
    c1 = cpu_seconds(svc.pid)
    m1 = _metric(base, 'refcart_zenoh_messages_total{kind="telemetry"}')
    return {"service_cpu_pct": round(100.0 * (c1 - c0) / dt, 1), "telemetry_per_s": round((m1 - m0) / dt, 1),
            "healthz_max_ms": round(1e3 * max(lat), 1)}


def service_run(n: int, seconds: float, logdir: Path) -> dict:
    endpoint = free_endpoint()
    procs = Procs(logdir)
    try:
        procs.python(f"router-{n}", "-m", "session.router", "--listen", endpoint).wait_ready("ready ", 60)
        port = free_port()
        db = logdir / f"goals-{n}.sqlite3"
        svc = procs.refcart(f"serve-{n}", "serve", "--port", str(port), "--db", str(db),
                            "--prefix", PREFIX, "--connect", endpoint, "--log-level", "warning",
                            env={"REFCART_TOKEN": TOKEN, "REFCART_MAX_ROBOTS": str(2 * n)})
        base = f"http://127.0.0.1:{port}"
        wait_until(lambda: _ready(base), 300, 0.5, "the service ready")
        pub = procs.python(f"publisher-{n}", __file__, "--publisher", endpoint, str(n),
                           env={"PYTHONPATH": str(Path.cwd())})
        pub.wait_ready("announced", 120)
        wait_until(lambda: _listed(base) >= n, 300, 1.0, f"the service lists {n} robots")
        time.sleep(SETTLE)  # its per-robot subscribers declared
        idle = _phase(pub, svc, base, seconds)
        active = _phase(pub, svc, base, seconds)
        row = {"carts": n, "idle": idle, "active": active, "loadavg_1min": round(os.getloadavg()[0], 2)}
        print(f"{n} carts: service {idle['service_cpu_pct']} % of a core idle ({idle['telemetry_per_s']} "
              f"telemetry/s, /healthz max {idle['healthz_max_ms']} ms), {active['service_cpu_pct']} % "
              f"active ({active['telemetry_per_s']} telemetry/s, /healthz max {active['healthz_max_ms']} ms)",
              flush=True)
        return row
    finally:
        procs.close(timeout=20.0)


def _listed(base: str) -> int:
    try:
        r = httpx.get(base + "/v1/robots", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60)
        return len(r.json()["items"]) if r.status_code == 200 else 0
    except httpx.HTTPError:
        return 0


def _ready(base: str) -> bool:
    try:
        return httpx.get(base + "/readyz", timeout=5).status_code == 200
    except httpx.HTTPError:
        return False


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
    ap.add_argument("--logs", default=None, help="keep the processes' logs in this folder (default: none)")
    ap.add_argument("--publisher", nargs=2, metavar=("ENDPOINT", "N"),
                    help="run as the stand-in tracker (internal)")
    args = ap.parse_args(argv)
    if args.publisher:
        publish(args.publisher[0], int(args.publisher[1]))
        return 0
    board = board_run()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-tel-") as tmp:
        logs = Path(args.logs or tmp)
        logs.mkdir(parents=True, exist_ok=True)
        for n in (int(x) for x in args.carts.split(",") if x):
            rows.append(service_run(n, args.seconds, logs))
    doc = {"label": args.label, "code": str(Path.cwd()), "python": sys.version.split()[0],
           "cpus": os.cpu_count(), "board": board, "service": rows}
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
