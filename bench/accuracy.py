"""Tracking accuracy (a script, not a test): RMS error along planned trajectories with pose noise, and
the final parking error of real processes.

1. *Along planned trajectories* (offline, vectorised): K trajectories planned by the real planner
   (Reeds-Shepp + Ruckig) between random poses; for each pose-noise level, M carts (one noise seed each)
   start on the reference and run law (28) (tracker default gains) sampled at 50 Hz with zero-order hold,
   the motion under each held command integrated exactly (``control.kinematics.integrate_exact``), wheel
   speeds saturated at 25 rad/s.  The law sees the true pose plus Gaussian noise (sigma_xy [m],
   sigma_theta [rad]); the error reported is the *true* distance |M - M_r| [m]: its RMS over the whole
   trajectory and its value at the end of the trajectory (before any parking).
2. *Parking* (processes on loopback): ``refcart tracker`` (50 Hz) and ``refcart sim --robots N``
   (noise-free, so the published pose is the true one); cart i gets a park goal at the offset
   ``PARK_OFFSETS[i % len(PARK_OFFSETS)]`` from where it stands (ahead, aside, turned), default tolerance
   (1 cm, 1 deg); reported: success, time to success (median, p90, max), and the final pose error measured
   on the cart's poses 0.5 s after success.

Usage: ``.venv/bin/python -m bench.accuracy [--trajectories K] [--carts M] [--out bench/accuracy.json]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from control import catalogue
from control import kinematics as kin
from harness import Procs, WaitTimeout, ZenohHub, wait_until

ROOT = Path(__file__).resolve().parents[1]

RATE = 50.0  # [Hz]
NOISE = (
    (0.0, 0.0),
    (0.002, 0.002),
    (0.005, 0.005),
    (0.01, 0.01),
    (0.02, 0.02),
)  # (sigma_xy [m], sigma_th [rad])
EQ28 = {"name": "eq28", "gains": {"g1": 1.0, "g2": 20.0, "g3": 2.0}}
WHEEL_RADIUS, HALF_AXLE, MAX_WHEEL = 0.05, 0.2, 25.0  # [m], [m], [rad/s]
#: (ahead [m], aside [m], turned [rad]) of the park goals from each cart's pose
PARK_OFFSETS = (
    (0.3, 0.2, 0.3),
    (0.3, -0.2, -0.3),
    (-0.3, 0.2, 0.3),
    (0.5, 0.0, 0.0),
    (0.0, 0.3, 0.0),
    (0.2, 0.1, 0.6),
    (0.4, 0.3, 1.0),
    (0.2, 0.05, 0.1),
)


def _trajectories(k: int, seed: int) -> list:
    from planner.api import plan

    rng = np.random.default_rng(seed)
    out = []
    while len(out) < k:
        goal = (float(rng.uniform(-4, 4)), float(rng.uniform(-4, 4)), float(rng.uniform(-math.pi, math.pi)))
        if math.hypot(goal[0], goal[1]) < 1.0:
            continue
        out.append(plan((0.0, 0.0, 0.0), goal))
    return out


def track_offline(k: int, m: int, seed: int = 3) -> dict:
    law = catalogue.make_law(EQ28, 0.0)
    trajs = _trajectories(k, seed)
    dt = 1.0 / RATE
    rows = []
    for sxy, sth in NOISE:
        rng = np.random.default_rng(seed + int(1e4 * sxy))
        rms = []
        final = []
        peak = []
        for traj in trajs:
            t_grid = np.arange(0.0, traj.duration + 1e-9, dt)
            ref = traj.sample(t_grid)
            x, y, th = np.full(m, ref.x[0]), np.full(m, ref.y[0]), np.full(m, ref.theta[0])
            err2 = np.zeros(m)
            emax = np.zeros(m)
            for j in range(t_grid.size):
                xm = x + rng.normal(0.0, sxy, m) if sxy else x
                ym = y + rng.normal(0.0, sxy, m) if sxy else y
                thm = kin.wrap_angle(th + rng.normal(0.0, sth, m)) if sth else th
                e_true = np.hypot(x - ref.x[j], y - ref.y[j])
                err2 += e_true**2
                emax = np.maximum(emax, e_true)
                ex, ey, eth = kin.tracking_error(xm, ym, thm, ref.x[j], ref.y[j], ref.theta[j], 0.0)
                v, w = law(ex, ey, eth, ref.v[j], ref.omega[j])
                v, w = kin.saturate_wheels(v, w, WHEEL_RADIUS, HALF_AXLE, MAX_WHEEL)
                x, y, th = kin.integrate_exact(x, y, th, v, w, dt)
            rms.append(np.sqrt(err2 / t_grid.size))
            final.append(np.hypot(x - ref.x[-1], y - ref.y[-1]))
            peak.append(emax)
        rms_a, fin_a, peak_a = np.concatenate(rms), np.concatenate(final), np.concatenate(peak)
        row = {
            "sigma_xy_m": sxy,
            "sigma_theta_rad": sth,
            "rms_error_m": {"median": float(np.median(rms_a)), "p95": float(np.percentile(rms_a, 95))},
            "max_error_m_p95": float(np.percentile(peak_a, 95)),
            "final_error_m": {"median": float(np.median(fin_a)), "p95": float(np.percentile(fin_a, 95))},
        }
        rows.append(row)
        print(
            f"sigma {sxy * 1e3:4.1f} mm / {sth:.3f} rad: RMS |M-M_r| median "
            f"{row['rms_error_m']['median'] * 1e3:.2f}"
            f" mm (p95 {row['rms_error_m']['p95'] * 1e3:.2f}), end-of-path error median "
            f"{row['final_error_m']['median'] * 1e3:.2f} mm",
            flush=True,
        )
    durations = [t.duration for t in trajs]
    return {
        "trajectories": k,
        "carts_per_noise_level": m,
        "rate_hz": RATE,
        "law": EQ28,
        "trajectory_duration_s": {"min": min(durations), "max": max(durations)},
        "rows": rows,
    }


# ------------------------------------------------------------------------------------ parking (processes)


def park_processes(n: int, timeout: float = 90.0) -> dict:
    from session.zconf import declare_publisher
    from wire.keys import Keys

    prefix = "bench-park"
    keys = Keys(prefix)
    hub = ZenohHub()
    session = hub.session
    procs = Procs(Path(tempfile.mkdtemp(prefix="bench-park-")), hub)
    procs.refcart("tracker", "tracker", "--id", "t-park", "--prefix", prefix)
    procs.refcart("sim", "sim", "--robots", str(n), "--prefix", prefix)
    lock = threading.Lock()
    poses: dict[str, list] = {}
    status: dict[str, list] = {}

    def on_pose(s):
        d = json.loads(s.payload.to_bytes())
        with lock:
            poses.setdefault(keys.robot_of(str(s.key_expr)), []).append((time.time(), d))

    def on_status(s):
        d = json.loads(s.payload.to_bytes())
        with lock:
            status.setdefault(d["robot"], []).append((time.time(), d))

    subs = [
        session.declare_subscriber(keys.all("pose"), on_pose),
        session.declare_subscriber(keys.all("status"), on_status),
    ]
    robots = [f"cart{i + 1}" for i in range(n)]
    try:
        wait_until(lambda: all(r in poses for r in robots), 60, 0.1, f"poses of the {n} carts")
        goals = {}
        t_sent = {}
        pubs = []
        for i, r in enumerate(robots):
            p = poses[r][-1][1]
            dx, dy, dth = PARK_OFFSETS[i % len(PARK_OFFSETS)]
            cth, sth = math.cos(p["theta"]), math.sin(p["theta"])
            g = (p["x"] + cth * dx - sth * dy, p["y"] + sth * dx + cth * dy,
                 float(kin.wrap_angle(p["theta"] + dth)))
            pub = declare_publisher(session, keys.reference(r), "reference")
            pubs.append(pub)  # kept declared until the end (an undeclared publisher may drop its last put)
            wait_until(lambda p=pub: p.matching_status.matching, 20, message="the tracker subscribed")
            msg = {
                "type": "reference",
                "goal_id": f"park-{r}",
                "robot": r,
                "mode": "park",
                "t0": time.time(),
                "goal": list(g),
                "tolerance": [0.01, math.radians(1.0)],
                "law": None,
                "trajectory": None,
                "park": None,
                "d": None,
            }
            t_sent[r] = time.time()
            pub.put(json.dumps(msg).encode())
            goals[r] = g

        def ended(r):
            return any(d["state"] in ("succeeded", "failed", "canceled") for _, d in status.get(r, []))

        try:
            wait_until(lambda: all(ended(r) for r in robots), timeout, 0.1)
        except WaitTimeout:
            pass  # reported: the carts that did not end count as "timeout"
        time.sleep(0.6)  # the final error is measured on the poses 0.5 s after success
        per = {}
        for r in robots:
            st = [(t, d) for t, d in status.get(r, []) if d["state"] in ("succeeded", "failed", "canceled")]
            if not st:
                per[r] = {"state": "timeout"}
                continue
            t_done, d = st[0]
            after = [q for t, q in poses[r] if t >= t_done + 0.5]
            q = after[0] if after else poses[r][-1][1]
            g = goals[r]
            per[r] = {
                "state": d["state"],
                "time_s": t_done - t_sent[r],
                "final_position_error_m": math.hypot(q["x"] - g[0], q["y"] - g[1]),
                "final_heading_error_rad": abs(
                    math.atan2(math.sin(q["theta"] - g[2]), math.cos(q["theta"] - g[2]))
                ),
            }
        ok = [v for v in per.values() if v["state"] == "succeeded"]
        res = {"carts": n, "succeeded": len(ok), "per_cart": per}
        if ok:
            res["time_s"] = {
                "median": float(np.median([v["time_s"] for v in ok])),
                "p90": float(np.percentile([v["time_s"] for v in ok], 90)),
                "max": float(max(v["time_s"] for v in ok)),
            }
            res["final_position_error_m_max"] = float(max(v["final_position_error_m"] for v in ok))
            res["final_heading_error_rad_max"] = float(max(v["final_heading_error_rad"] for v in ok))
        print(
            f"parking: {len(ok)}/{n} succeeded; "
            + (
                f"time median {res['time_s']['median']:.1f} s, p90 {res['time_s']['p90']:.1f} s, max "
                f"{res['time_s']['max']:.1f} s; final error max "
                f"{res['final_position_error_m_max'] * 1e3:.1f} mm, "
                f"{math.degrees(res['final_heading_error_rad_max']):.2f} deg"
                if ok
                else ""
            ),
            flush=True,
        )
        return res
    finally:
        for s in subs:
            s.undeclare()
        procs.close()
        hub.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trajectories", type=int, default=20)
    ap.add_argument("--carts", type=int, default=16, help="noise seeds per trajectory and level")
    ap.add_argument("--park-carts", type=int, default=8)
    ap.add_argument("--out", default=str(ROOT / "bench" / "accuracy.json"))
    args = ap.parse_args(argv)
    res = {
        "tracking_offline": track_offline(args.trajectories, args.carts),
        "parking_processes": park_processes(args.park_carts),
    }
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
