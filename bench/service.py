"""Service benchmark (a script, not a test): prints figures and writes bench/service.json.

Starts, on loopback with free ports, a Zenoh router (in this process), `refcart tracker`,
`refcart sim --robots 4` and `refcart serve`, then measures:

1. POST-goal -> first command: the wall time from sending ``POST /v1/robots/<cart>/goals`` (path mode,
   planned in the pool) to the arrival, on a Zenoh subscription of ``P/<cart>/cmd``, of the first
   command carrying the new goal id.  Also the HTTP response time of the POST and the plan time.
   Consecutive goals go to the carts in turn (each goal preempts that cart's previous one).
2. ``/healthz`` latency while ten plans that exhaust a 1.5 s budget run in the pool.

Usage: ``.venv/bin/python -m bench.service [--trials N] [--out FILE]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np

from harness import Procs, ZenohHub, free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]

TOKEN = "bench-token"
CARTS = 4
BOXED = {
    "bounds": [-20.0, -20.0, 20.0, 20.0],
    "obstacles": [
        {"polygon": [[7, 2], [11, 2], [11, 2.3], [7, 2.3]]},
        {"polygon": [[7, 5.7], [11, 5.7], [11, 6], [7, 6]]},
        {"polygon": [[7, 2], [7.3, 2], [7.3, 6], [7, 6]]},
        {"polygon": [[10.7, 2], [11, 2], [11, 6], [10.7, 6]]},
    ],
}


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a), q))


def summary(a) -> dict:
    a = np.asarray(a) * 1e3
    return {
        "n": int(a.size),
        "p50_ms": pct(a, 50),
        "p99_ms": pct(a, 99),
        "max_ms": float(a.max()),
        "mean_ms": float(a.mean()),
    }


class Stack:
    def __init__(self, tmp: Path) -> None:
        self.hub = ZenohHub()
        self.router = self.hub.session
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        env = {"REFCART_TOKEN": TOKEN, "REFCART_PLAN_TIME_BUDGET": "1.5"}
        (tmp / "boxed.json").write_text(json.dumps(BOXED))
        self.procs = Procs(tmp, self.hub)
        self.procs.refcart("tracker", "tracker", env=env)
        self.procs.refcart("sim", "sim", "--robots", str(CARTS), env=env)
        self.procs.refcart("serve", "serve", "--port", str(self.port), "--db", str(tmp / "g.sqlite3"),
                           "--log-level", "warning", "--map", str(tmp / "boxed.json"), env=env)

        def ready() -> bool:
            try:
                if httpx.get(self.base + "/readyz").status_code == 200:
                    items = httpx.get(self.base + "/v1/robots", headers=self.auth).json()["items"]
                    return sum(r["online"] and r["pose"] is not None for r in items) >= CARTS
            except httpx.HTTPError:
                pass
            return False

        try:
            wait_until(ready, 90, 0.2, f"the service and {CARTS} carts online; logs in {tmp}")
        except BaseException:
            self.close()
            raise

    @property
    def auth(self) -> dict:
        return {"Authorization": f"Bearer {TOKEN}"}

    def close(self) -> None:
        self.procs.close()
        self.hub.close()


def bench_first_command(st: Stack, trials: int) -> dict:
    first: dict[str, float] = {}
    lock = threading.Lock()

    def on_cmd(sample) -> None:
        t = time.time()
        gid = json.loads(sample.payload.to_bytes()).get("goal_id")
        if gid:
            with lock:
                first.setdefault(gid, t)

    sub = st.router.declare_subscriber("refcart/*/cmd", on_cmd)
    lat = []
    http = []
    plan = []
    with httpx.Client(base_url=st.base, headers=st.auth, timeout=60) as c:
        poses = {r["id"]: r["pose"] for r in c.get("/v1/robots").json()["items"]}
        for i in range(trials):
            cart = f"cart{i % CARTS + 1}"
            p = poses[cart]
            goal = [p["x"] + 0.4 + 0.1 * (i % 3), p["y"] + 0.1 * ((i % 5) - 2), 0.2 * ((i % 7) - 3)]
            t0 = time.time()
            r = c.post(f"/v1/robots/{cart}/goals", json={"pose": goal})
            t1 = time.time()
            r.raise_for_status()
            g = r.json()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                with lock:
                    if g["id"] in first:
                        break
                time.sleep(0.001)
            with lock:
                if g["id"] not in first:
                    raise RuntimeError(f"no command for goal {g['id']} within 5 s")
                lat.append(first[g["id"]] - t0)
            http.append(t1 - t0)
            plan.append(g["trajectory"]["plan_time"])
            time.sleep(0.15)
        for cart in poses:  # leave the carts idle
            active = c.get(f"/v1/robots/{cart}").json()["current_goal"]
            if active:
                c.delete(f"/v1/goals/{active}")
    sub.undeclare()
    return {"post_to_first_cmd": summary(lat), "post_response": summary(http), "plan_time": summary(plan)}


def bench_healthz_under_plans(st: Stack) -> dict:
    lat: list[float] = []
    stop = threading.Event()

    def probe() -> None:
        with httpx.Client(base_url=st.base, timeout=5) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                c.get("/healthz")
                lat.append(time.perf_counter() - t0)
                time.sleep(0.02)

    def post(i: int) -> int:
        with httpx.Client(base_url=st.base, headers=st.auth, timeout=120) as c:
            return c.post(f"/v1/robots/cart{i % CARTS + 1}/goals", json={"pose": [9.0, 4.0, 0.0]}).status_code

    th = threading.Thread(target=probe, daemon=True)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(10) as ex:
        futs = [ex.submit(post, i) for i in range(10)]
        time.sleep(0.2)
        th.start()
        codes = [f.result() for f in futs]
    stop.set()
    th.join()
    return {
        "healthz_under_10_plans": summary(lat),
        "plans_wall_s": time.perf_counter() - t0,
        "plan_status_codes": sorted(set(codes)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=60, help="goals sent (default 60)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "service.json"))
    args = ap.parse_args(argv)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        st = Stack(Path(tmp))
        try:
            res = bench_first_command(st, args.trials)
            res.update(bench_healthz_under_plans(st))
        finally:
            st.close()
    res["machine"] = {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "carts": CARTS,
        "tracker_rate_hz": 50,
    }
    for k in ("post_to_first_cmd", "post_response", "plan_time", "healthz_under_10_plans"):
        s = res[k]
        print(
            f"{k:<24} n={s['n']:<4d} p50 {s['p50_ms']:7.1f} ms  p99 {s['p99_ms']:7.1f} ms  "
            f"max {s['max_ms']:7.1f} ms"
        )
    print(
        f"10 plans exhausting a 1.5 s budget: {res['plans_wall_s']:.1f} s wall, "
        f"HTTP {res['plan_status_codes']}"
    )
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
