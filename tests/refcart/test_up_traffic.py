"""A four-cart crossing through ``refcart up`` and REST, the carts' poses recorded over Zenoh.

cart1..cart4 start at (0, 0), (0, 1), (0, 2), (0, 3) heading +x (refcart up's layout); the goals posted at
once are (3, 3), (3, 2), (3, 1), (3, 0): every path crosses every other.  Planned alone, cart2 and cart3
passed 2 cm apart (centres) where the footprints need 0.5 m.  Through the traffic schedule every goal
succeeds, the least distance between the recorded footprints over the whole run stays above zero (printed),
and at least one reference stands still at its start for a while (a hold written into the reference).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, Recorder, free_endpoint, free_port, tracks, wait_until

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "refcart" / "up_traffic"
TOKEN = "traffic-test-token-5d2c"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
UP_TIMEOUT = 120.0  # [s] service ready and carts online, on two shared cores
RUN_TIMEOUT = 180.0  # [s] every goal ended (the paths take ~10 s, the holds a few more, load may slow it)
RADIUS = 0.25  # [m] the footprint the schedule reserves (planner.maps.footprint.DEFAULT_RADIUS)
GOALS = {f"cart{i + 1}": (3.0, float(3 - i), 0.0) for i in range(4)}
HELD_AT_START = 1.0  # [s] a reference standing still this long at its start was held


def _min_clearance(poses: dict[str, list[tuple[float, float, float]]]) -> tuple[float, str]:
    """Least footprint clearance [m] over the run from the recorded (t, x, y) of each cart (over the time
    every cart has poses for), and the pair."""
    t0 = max(p[0][0] for p in poses.values())
    t1 = min(p[-1][0] for p in poses.values())
    least, pair, _ = tracks.least_distance({r: np.array(p) for r, p in poses.items()}, t0, t1)
    return least - 2 * RADIUS, pair


def test_four_cart_crossing_through_refcart_up(tmp_path: Path):
    import zenoh

    from session.zconf import build_config

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    port, endpoint = free_port(), free_endpoint()
    url = f"http://127.0.0.1:{port}"
    with Procs(ARTIFACTS) as procs:
        up = procs.refcart(
            "up",
            "up",
            "--carts",
            "4",
            "--port",
            str(port),
            "--zenoh-listen",
            endpoint,
            "--insecure",
            "--quiet-children",
            "--pose-timeout",
            "1.0",
            cwd=tmp_path,
            env={"REFCART_TOKEN": TOKEN, "REFCART_URL": None},
        )
        up.wait_ready("refcart is up", UP_TIMEOUT)
        session = zenoh.open(build_config(connect=[endpoint], env={}))
        try:
            with (
                Recorder(session, "refcart/*/pose") as poses,
                httpx.Client(base_url=url, headers=AUTH, timeout=60) as http,
            ):

                def online():
                    items = http.get("/v1/robots").json()["items"]
                    return len([r for r in items if r["online"] and r["pose"]]) == 4

                wait_until(online, UP_TIMEOUT, message="the four carts online with poses")
                wait_until(lambda: len({s.key for s in poses.samples}) == 4, 30.0, message="poses over Zenoh")
                t_posted = time.time()
                ids = {}
                for robot, goal in GOALS.items():
                    r = http.post(f"/v1/robots/{robot}/goals", json={"pose": list(goal)})
                    assert r.status_code == 202, r.text
                    ids[robot] = r.json()["id"]
                traffic = http.get("/v1/traffic").json()
                assert {x["robot"] for x in traffic["reservations"]} == set(GOALS)

                def ended():
                    states = {r: http.get(f"/v1/goals/{g}").json()["state"] for r, g in ids.items()}
                    return (
                        states
                        if all(
                            s not in ("waiting", "accepted", "executing", "parking") for s in states.values()
                        )
                        else None
                    )

                states = wait_until(ended, RUN_TIMEOUT, interval=0.5, message="every goal ended")
                assert states == {r: "succeeded" for r in GOALS}, states
                held = []
                for gid in ids.values():
                    tr = http.get(f"/v1/goals/{gid}/trajectory", params={"dt": 0.1}).json()
                    still = np.flatnonzero(np.abs(np.array(tr["v"])) > 1e-9)
                    held.append(float(tr["t"][still[0]]) if still.size else 0.0)
                assert max(held) >= HELD_AT_START, held  # the schedule held someone
            rec: dict[str, list[tuple[float, float, float]]] = {}
            for s in poses.samples:
                robot = s.key.split("/")[-2]
                if s.t_rx >= t_posted - 1.0 and "x" in s.data:
                    rec.setdefault(robot, []).append(
                        (float(s.data.get("t", s.t_rx)), s.data["x"], s.data["y"])
                    )
        finally:
            session.close()
    for p in rec.values():
        p.sort()
    clearance, pair = _min_clearance(rec)
    moved = {r: math.hypot(p[-1][1] - p[0][1], p[-1][2] - p[0][2]) for r, p in rec.items()}
    print(
        f"refcart up crossing: least footprint clearance over the run {clearance:.3f} m ({pair}); "
        f"holds at start {[round(h, 2) for h in held]} s"
    )
    assert all(m > 2.5 for m in moved.values()), moved  # every cart crossed the floor
    assert clearance > 0.0, (clearance, pair)
