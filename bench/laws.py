"""Law evaluations per second, scalar and vectorised (a script, not a test).

Method: each law of :mod:`control.laws` (through ``make_law``, i.e. with its input checks) is called on
random tracking errors.  *Scalar*: one call per cart with Python floats, in a loop.  *Vectorised*: one call
on arrays of N carts.  The figure is carts evaluated per second (best of 5 repeats of >= 0.2 s each).

Usage: ``.venv/bin/python -m bench.laws [--out bench/laws.json]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from control import catalogue

ROOT = Path(__file__).resolve().parents[1]

SPECS = {
    "eq28": ({"name": "eq28", "gains": {"g1": 1.0, "g2": 20.0, "g3": 2.0}}, 0.0),
    "eq26": ({"name": "eq26", "gains": {}}, 0.0),
    "eq14": ({"name": "eq14", "gains": {"k1": 1.0, "k2": 1.0}}, 0.2),
}
SIZES = (1, 10, 100, 1000, 10_000, 100_000)
MIN_TIME = 0.2  # [s] per repeat
REPEATS = 5


def _rate(fn, n_per_call: int) -> float:
    best = 0.0
    for _ in range(REPEATS):
        calls = 0
        t0 = time.perf_counter()
        while True:
            fn()
            calls += 1
            dt = time.perf_counter() - t0
            if dt >= MIN_TIME:
                break
        best = max(best, calls * n_per_call / dt)
    return best


def run() -> dict:
    rng = np.random.default_rng(1)
    out: dict = {"sizes": list(SIZES), "laws": {}}
    for name, (spec, d) in SPECS.items():
        law = catalogue.make_law(spec, d)
        n = 1000
        ex, ey = rng.normal(0, 0.1, n), rng.normal(0, 0.1, n)
        eth = rng.normal(0, 0.2, n)
        vr, wr = rng.uniform(0.1, 0.5, n), rng.uniform(-0.5, 0.5, n)
        exl, eyl, ethl, vrl, wrl = (a.tolist() for a in (ex, ey, eth, vr, wr))

        def scalar(law=law, exl=exl, eyl=eyl, ethl=ethl, vrl=vrl, wrl=wrl):
            for i in range(100):
                law(exl[i], eyl[i], ethl[i], vrl[i], wrl[i])

        row = {"scalar": _rate(scalar, 100), "vectorised": {}}
        for size in SIZES:
            a = [
                rng.normal(0, 0.1, size),
                rng.normal(0, 0.1, size),
                rng.normal(0, 0.2, size),
                rng.uniform(0.1, 0.5, size),
                rng.uniform(-0.5, 0.5, size),
            ]
            row["vectorised"][str(size)] = _rate(lambda law=law, a=a: law(*a), size)
        out["laws"][name] = row
        print(
            f"{name}: scalar {row['scalar']:,.0f}/s; vectorised "
            + ", ".join(f"N={k}: {v:,.0f}/s" for k, v in row["vectorised"].items()),
            flush=True,
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "bench" / "laws.json"))
    args = ap.parse_args(argv)
    res = run()
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
