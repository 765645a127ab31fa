"""REST throughput at p99 < 100 ms (a script, not a test): prints figures and writes bench/rest.json.

Method: on loopback with free ports, a Zenoh router (in this process), ``refcart tracker``,
``refcart sim --robots 4`` and ``refcart serve`` (one uvicorn worker).  For each route and each
concurrency c in CONCURRENCY, c asyncio clients (one ``httpx.AsyncClient``, keep-alive) send requests
back to back for ``--seconds``; every response is checked (2xx), latency is measured per request.
Reported per (route, c): requests/s, p50/p99 latency.  The figure is the highest throughput whose p99
stays below 100 ms.  Routes: ``GET /healthz``, ``GET /v1/robots``, ``GET /v1/goals?limit=20`` and
``POST /v1/robots/<cart>/goals`` in point mode (validated, logged in SQLite and sent to the tracker;
no planning), the carts taken in turn.

Usage: ``.venv/bin/python -m bench.rest [--seconds S] [--out bench/rest.json]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from harness import Procs, ZenohHub, free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]

TOKEN = "bench-rest-token-0123456789"
CONCURRENCY = (1, 2, 4, 8, 16, 32, 64)
P99_BOUND = 0.100  # [s]
CARTS = 4


async def _load(base: str, route: str, c: int, seconds: float) -> dict:
    headers = {"Authorization": f"Bearer {TOKEN}"}
    lat: list[float] = []
    errors = 0
    counter = 0
    limits = httpx.Limits(max_connections=c, max_keepalive_connections=c)
    async with httpx.AsyncClient(base_url=base, headers=headers, limits=limits, timeout=10.0) as client:
        t_end = time.perf_counter() + seconds

        async def worker() -> None:
            nonlocal errors, counter
            while time.perf_counter() < t_end:
                counter += 1
                t0 = time.perf_counter()
                if route == "POST goal (point)":
                    cart = f"cart{counter % CARTS + 1}"
                    r = await client.post(
                        f"/v1/robots/{cart}/goals",
                        json={"pose": [float(counter % 3), 0.5, 0.0], "mode": "point"},
                    )
                else:
                    r = await client.get(route)
                lat.append(time.perf_counter() - t0)
                if not 200 <= r.status_code < 300:
                    errors += 1

        t_start = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(c)))
        wall = time.perf_counter() - t_start
    a = np.asarray(lat)
    return {
        "concurrency": c,
        "requests": int(a.size),
        "rps": a.size / wall,
        "errors": errors,
        "p50_ms": float(np.percentile(a, 50) * 1e3),
        "p99_ms": float(np.percentile(a, 99) * 1e3),
    }


def run(seconds: float) -> dict:
    hub = ZenohHub()
    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="bench-rest-"))
    procs = Procs(tmp, hub)
    common = ["--prefix", "bench-rest"]
    procs.refcart("tracker", "tracker", "--id", "t-rest", *common)
    procs.refcart("sim", "sim", "--robots", str(CARTS), *common)
    procs.refcart("serve", "serve", "--port", str(port), "--db", str(tmp / "goals.sqlite3"), *common,
                  env={"REFCART_TOKEN": TOKEN})
    base = f"http://127.0.0.1:{port}"

    def ready() -> bool:
        try:
            r = httpx.get(f"{base}/v1/robots", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=2)
            return r.status_code == 200 and sum(1 for x in r.json()["items"] if x.get("online")) >= CARTS
        except (httpx.HTTPError, KeyError, ValueError):
            return False

    try:
        wait_until(ready, 90, 0.3, f"the service and {CARTS} carts online; logs in {tmp}")
        out: dict = {"routes": {}}
        for route in ("/healthz", "/v1/robots", "/v1/goals?limit=20", "POST goal (point)"):
            rows = []
            for c in CONCURRENCY:
                row = asyncio.run(_load(base, route, c, seconds))
                rows.append(row)
                print(
                    f"{route:22s} c={c:3d}: {row['rps']:8.1f} req/s  p50 {row['p50_ms']:6.1f} ms  "
                    f"p99 {row['p99_ms']:6.1f} ms  errors {row['errors']}",
                    flush=True,
                )
            ok = [r for r in rows if r["p99_ms"] < P99_BOUND * 1e3 and r["errors"] == 0]
            best = max(ok, key=lambda r: r["rps"]) if ok else None
            out["routes"][route] = {"rows": rows, "best_under_p99_100ms": best}
        return out
    finally:
        procs.close(timeout=15.0)
        hub.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=3.0, help="[s] per route and concurrency")
    ap.add_argument("--out", default=str(ROOT / "bench" / "rest.json"))
    args = ap.parse_args(argv)
    res = run(args.seconds)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
