"""An idle cart parked on another cart's goal moves aside, through one ``refcart up --carts 2``, every cart's
poses recorded over Zenoh.

cart1 and cart2 start at (0, 0) and (0, 1) heading +x (refcart up's layout).  cart2 drives to
:data:`SPOT` and parks there (its goal succeeds: it is idle on the spot).  cart1 is then sent to the same
spot: without yielding that is a 409 ``GOAL_OCCUPIED``.  Now cart1's goal waits, cart2 gets a YIELD goal
of its own (``yield_for`` cart1's goal) to a pose aside, and cart1's goal is admitted behind it.  Both
succeed, cart1 ends on the spot, and the recorded footprints (radius :data:`RADIUS`) never overlap: the
least centre distance stays at least 2 :data:`RADIUS` (printed, and written with the run's figures to
``tests/artifacts/refcart/up_yield/yield.json``).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, tracks, wait_until
from harness.up import running_up

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "refcart" / "up_yield"
TOKEN = "yield-test-token-41c2"
UP_TIMEOUT = 120.0  # [s] service ready and carts online, on two shared cores
RUN_TIMEOUT = 120.0  # [s] the goals ended (~15 s unloaded)
RADIUS = 0.25  # [m] footprint radius (planner.maps.footprint.DEFAULT_RADIUS)
ACTIVE = ("waiting", "accepted", "executing", "parking")
SPOT = (2.5, 0.5, 0.0)  # cart2 parks here, then cart1 is sent here
ON_SPOT = 0.05  # [m] a goal that succeeded ends this near its pose (the default tolerance is 0.01 m)


def test_a_cart_parked_on_another_carts_goal_moves_aside_and_the_goal_succeeds(tmp_path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with Procs(ARTIFACTS) as procs, running_up(procs, tmp_path, TOKEN, ["--carts", "2"], ("pose",),
                                               UP_TIMEOUT) as up:
        up.wait_online(2, UP_TIMEOUT)
        http, poses = up.http, up.recorders["pose"]

        def goal(gid: str) -> dict:
            return http.get(f"/v1/goals/{gid}").json()

        def ended(ids: list[str]) -> dict[str, str] | None:
            states = {g: goal(g)["state"] for g in ids}
            return None if any(s in ACTIVE for s in states.values()) else states

        def track(robot: str, t_from: float) -> np.ndarray:
            rec = [(float(s.data.get("t", s.t_rx)), float(s.data["x"]), float(s.data["y"]))
                   for s in poses.samples if s.key.split("/")[-2] == robot and "x" in s.data]
            a = np.array(sorted(p for p in rec if p[0] >= t_from)).reshape(-1, 3)
            assert a.shape[0] > 0, f"no pose of {robot}"
            return a

        t_from = time.time()
        park = http.post("/v1/robots/cart2/goals", json={"pose": list(SPOT)})
        assert park.status_code == 202, park.text
        assert wait_until(lambda: ended([park.json()["id"]]), RUN_TIMEOUT, 0.25, "cart2 parked") == {
            park.json()["id"]: "succeeded"}
        r = http.post("/v1/robots/cart1/goals", json={"pose": list(SPOT)})
        assert r.status_code == 202, r.text  # not 409 GOAL_OCCUPIED: cart2 makes way
        served = r.json()
        assert served["state"] == "waiting", served

        def yield_goal() -> dict | None:
            items = http.get("/v1/goals", params={"robot": "cart2"}).json()["items"]
            return next((g for g in items if g["reason"] == "YIELD"), None)

        y = wait_until(yield_goal, RUN_TIMEOUT, 0.1, "cart2's YIELD goal")
        ids = [served["id"], y["id"]]
        states = wait_until(lambda: ended(ids), RUN_TIMEOUT, 0.5, "both goals ended")
        t_to = time.time()
        recorded = {r: track(r, t_from - 1.0) for r in ("cart1", "cart2")}
        least, pair, when = tracks.least_distance(recorded, t_from, t_to)
        c1, c2 = recorded["cart1"][-1, 1:], recorded["cart2"][-1, 1:]
        aside = float(math.hypot(c2[0] - SPOT[0], c2[1] - SPOT[1]))
        y = goal(y["id"])
        out = {"least_centre_distance": least, "pair": pair, "at": when, "states": states,
               "yield_pose": y["pose"], "yield_for": y["yield_for"], "cart2_aside": aside,
               "cart1_end": c1.tolist(),
               "served_waited": (goal(served["id"])["trajectory"] or {}).get("waited")}
        (ARTIFACTS / "yield.json").write_text(json.dumps(out, indent=2, default=float))
        print(f"yield: {json.dumps(out, default=float)}")
        assert states == {g: "succeeded" for g in ids}, states
        assert y["yield_for"] == served["id"] and y["reason"] == "YIELD", y
        assert float(math.hypot(c1[0] - SPOT[0], c1[1] - SPOT[1])) < ON_SPOT, c1  # cart1 on the spot
        assert aside > 2 * RADIUS, aside  # cart2 moved out of it (control)
        assert least >= 2 * RADIUS, (least, pair, when)
