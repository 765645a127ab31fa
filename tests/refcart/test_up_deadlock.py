"""A deadlock through one ``refcart up --carts 2``: two carts swapping ends of a dead-end corridor, every
cart's poses recorded over Zenoh.

The map (:data:`BAY_AND_CORRIDOR`) is an open bay (x < 1.5 m) and a corridor 1.2 m wide along y = 1 from
it to a dead end at x = 6.5 m.  cart1 and cart2 start at (0, 0) and (0, 1) heading +x (refcart up's layout)
and are first driven into the corridor: cart2 to x = 5, cart1 behind it to x = 3.  Yielding is then
forbidden for both (``PUT /v1/robots/{robot}/yielding``), so the idle cart in the first goal's way is not
sent aside before the second goal comes.  Then the swap: cart2 out into the bay, cart1 to the dead end.
Each goal's way passes the other cart, so each waits for the other: the service must find the cycle, have
one cart step aside into the bay and the other go first, and then send the first one on; both goals
succeed.  From the recorded poses, the footprints (radius :data:`RADIUS`) never overlap: the least centre
distance stays at least 2 :data:`RADIUS` (printed, and written with the run's figures to
``tests/artifacts/refcart/up_deadlock/swap.json``).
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

ARTIFACTS = ALL_ARTIFACTS / "refcart" / "up_deadlock"
TOKEN = "deadlock-test-token-51c2"
UP_TIMEOUT = 120.0  # [s] service ready and carts online, on two shared cores
RUN_TIMEOUT = 150.0  # [s] goals ended (~40 s unloaded)
RADIUS = 0.25  # [m] footprint radius (planner.maps.footprint.DEFAULT_RADIUS)
ACTIVE = ("waiting", "accepted", "executing", "parking")
BAY_AND_CORRIDOR = {"bounds": [-2.5, -2.0, 6.5, 4.0], "obstacles": [
    {"polygon": [[1.5, -2.0], [6.5, -2.0], [6.5, 0.4], [1.5, 0.4]]},
    {"polygon": [[1.5, 1.6], [6.5, 1.6], [6.5, 4.0], [1.5, 4.0]]}]}
FAST = {"v_max": 1.0, "a_max": 1.0}  # [m/s, m/s^2] the trackers' bounds


def _track(poses, robot: str, t_from: float) -> np.ndarray:
    rec = [(float(s.data.get("t", s.t_rx)), float(s.data["x"]), float(s.data["y"]))
           for s in poses.samples if s.key.split("/")[-2] == robot and "x" in s.data]
    a = np.array(sorted(p for p in rec if p[0] >= t_from)).reshape(-1, 3)
    assert a.shape[0] > 0, f"no pose of {robot}"
    return a


@pytest.mark.solo  # resolved within 5 s of its detection: a latency bound
def test_two_carts_swap_ends_of_a_dead_end_corridor(tmp_path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    floor_map = tmp_path / "bay-and-corridor.json"
    floor_map.write_text(json.dumps(BAY_AND_CORRIDOR))
    args = ["--carts", "2", "--map", str(floor_map)]
    with Procs(ARTIFACTS) as procs, running_up(procs, tmp_path, TOKEN, args, ("pose",), UP_TIMEOUT) as up:
        up.wait_online(2, UP_TIMEOUT)
        http = up.http

        def post(robot: str, pose) -> dict:
            r = http.post(f"/v1/robots/{robot}/goals", json={"pose": list(pose), "limits": FAST})
            assert r.status_code == 202, r.text
            return r.json()

        def ended(ids: list[str]) -> dict[str, str] | None:
            states = {g: http.get(f"/v1/goals/{g}").json()["state"] for g in ids}
            return None if any(s in ACTIVE for s in states.values()) else states

        # into the corridor, one behind the other (no deadlock: cart1 waits for cart2 at most)
        ids = [post("cart2", (5.0, 1.0, 0.0))["id"], post("cart1", (3.0, 1.0, 0.0))["id"]]
        states = wait_until(lambda: ended(ids), RUN_TIMEOUT, 0.5, "both carts in the corridor")
        assert states == {g: "succeeded" for g in ids}, states
        before = http.get("/v1/traffic").json()["waitfor"]
        assert before["detected"] == 0, before  # positive control: no cycle so far

        # the carts may not make way while idle (an operator's setting, as for carts being loaded): cart1
        # would otherwise be sent aside for cart2's goal before its own came, and no cycle would form
        for robot in ("cart1", "cart2"):
            r = http.put(f"/v1/robots/{robot}/yielding", json={"allowed": False})
            assert r.status_code == 200 and r.json()["allowed"] is False, r.text
        t_from = time.time()
        out = post("cart2", (-1.0, 1.0, math.pi))  # out into the bay: past cart1
        deep = post("cart1", (5.8, 1.0, 0.0))  # to the dead end: past cart2
        assert out["state"] == "waiting" and deep["state"] == "waiting", (out, deep)
        swap = [out["id"], deep["id"]]
        states = wait_until(lambda: ended(swap), RUN_TIMEOUT, 0.5, "both goals of the swap ended")
        t_to = time.time()
        doc = http.get("/v1/traffic").json()["waitfor"]
        least, pair, when = tracks.least_distance(
            {r: _track(up.recorders["pose"], r, t_from - 1.0) for r in ("cart1", "cart2")}, t_from, t_to)
        final = {r: _track(up.recorders["pose"], r, t_from)[-1, 1:].round(3).tolist()
                 for r in ("cart1", "cart2")}
        res = {"least_centre_distance": least, "pair": pair, "at": when, "states": states,
               "deadlocks": {k: doc[k] for k in ("detected", "resolved", "attempts_failed")},
               "recent": doc["recent"], "final": final, "seconds": t_to - t_from}
        (ARTIFACTS / "swap.json").write_text(json.dumps(res, indent=2, default=float))
        print(f"swap: {json.dumps(res, default=float)}")
        assert states == {g: "succeeded" for g in swap}, states
        assert doc["detected"] >= 1 and doc["resolved"] >= 1, doc
        assert doc["recent"][0]["seconds"] < 5.0, doc["recent"]
        assert least >= 2 * RADIUS, (least, pair, when)
        assert final["cart2"][0] < 0.0 and final["cart1"][0] > 5.0, final  # they did swap ends
