"""Three carts park in a row at 0.6 m centre to centre through one ``refcart up --carts 4``, every cart's
poses and telemetry recorded over Zenoh.

cart1..cart4 start at (0, 0), (0, 1), (0, 2), (0, 3) heading +x (refcart up's layout).  cart3, cart2 and
cart1 are sent at once to (2.5, 1.6), (2.5, 1.0) and (2.5, 0.4): 0.25 m footprints, 0.1 m between them.
Every goal must be accepted (none 409 ``GOAL_OCCUPIED``, as when a resting cart kept the 0.1 m moving margin
around its final pose) and succeed; the recorded footprints never overlap (least centre distance at least
2 :data:`RADIUS`); once parked each reserves its footprint plus the at-rest margin about its goal, no
two reservations meet, and no parked cart is reported drifted.  The figures (least distance, how far each
cart moved after its goal succeeded) are written to ``tests/artifacts/refcart/up_parking/row.json``.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from control.loop import rest_margin
from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, tracks, wait_until
from harness.up import running_up
from wire.payloads import DEFAULT_TOLERANCE

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "refcart" / "up_parking"
TOKEN = "parking-test-token-3c7d"
UP_TIMEOUT = 120.0  # [s] service ready and carts online, on two shared cores
RUN_TIMEOUT = 120.0  # [s] the three goals ended (~10 s unloaded)
RADIUS = 0.25  # [m] footprint radius (planner.maps.footprint.DEFAULT_RADIUS)
ROW = {"cart3": (2.5, 1.6, 0.0), "cart2": (2.5, 1.0, 0.0), "cart1": (2.5, 0.4, 0.0)}  # 0.6 m apart
ACTIVE = ("waiting", "accepted", "executing", "parking")
PARKED = 3.0  # [s] the row is watched this long after the last goal succeeded


def test_three_carts_park_in_a_row_at_0_6_m(tmp_path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with Procs(ARTIFACTS) as procs, running_up(procs, tmp_path, TOKEN, ["--carts", "4"],
                                               ("pose", "telemetry"), UP_TIMEOUT) as up:
        up.wait_online(4, UP_TIMEOUT)
        http = up.http
        t_from = time.time()
        ids = {}
        for robot, goal in ROW.items():  # at once: none has moved when the next is posted
            r = http.post(f"/v1/robots/{robot}/goals", json={"pose": list(goal)})
            assert r.status_code == 202, r.text
            ids[robot] = r.json()["id"]

        def ended():
            states = {r: http.get(f"/v1/goals/{g}").json() for r, g in ids.items()}
            return None if any(s["state"] in ACTIVE for s in states.values()) else states

        goals = wait_until(ended, RUN_TIMEOUT, 0.5, "the three goals ended")
        done = max(float(g["finished_at"]) for g in goals.values())
        wait_until(lambda: time.time() >= done + PARKED, PARKED + 10.0, 0.1, "the row parked a while")
        t_to = time.time()
        doc = http.get("/v1/traffic").json()
        poses = up.recorders["pose"].samples
        tel = up.recorders["telemetry"].samples

        def track(robot: str, lo: float, hi: float = math.inf) -> np.ndarray:
            rec = sorted((float(s.data.get("t", s.t_rx)), float(s.data["x"]), float(s.data["y"]))
                         for s in poses if s.key.split("/")[-2] == robot and "x" in s.data)
            a = np.array([p for p in rec if lo <= p[0] <= hi]).reshape(-1, 3)
            assert a.shape[0] > 0, f"no pose of {robot}"
            return a

        least, pair, when = tracks.least_distance({r: track(r, t_from - 1.0, t_to + 1.0) for r in ROW},
                                                  t_from, t_to)
        after = {}  # [m] how far each cart stood from its goal after it succeeded (the at-rest error)
        for robot, goal in ROW.items():
            a = track(robot, float(goals[robot]["finished_at"]))
            after[robot] = float(np.hypot(a[:, 1] - goal[0], a[:, 2] - goal[1]).max())
        drifts = [s.data for s in tel if (s.data.get("held") or {}).get("reason") == "DRIFT"]
        res = {r["robot"]: r for r in doc["reservations"]}
        out = {"least_centre_distance": least, "pair": pair, "at": when,
               "states": {r: g["state"] for r, g in goals.items()},
               "delays": {r: (g.get("trajectory") or {}).get("delay") for r, g in goals.items()},
               "parked_error_max": after, "reserved_radius": {r: res[r]["radius"] for r in ROW},
               "drift_reports": len(drifts)}
        (ARTIFACTS / "row.json").write_text(json.dumps(out, indent=2, default=float))
        print(f"parking row: {json.dumps(out, default=float)}")
        assert out["states"] == {r: "succeeded" for r in ROW}, out
        assert least >= 2 * RADIUS, (least, pair, when)
        # positive control of the distance: the carts did end up 0.6 m apart, in a row
        assert least < 0.6 + 0.05, least
        margin = rest_margin(DEFAULT_TOLERANCE[0])
        assert all(e <= margin for e in after.values()), after  # what the tracker guarantees at rest
        for robot in ROW:
            assert res[robot]["kind"] == "idle" and res[robot]["radius"] == pytest.approx(RADIUS + margin)
        assert res["cart4"]["radius"] == pytest.approx(RADIUS + doc["margin"])  # undriven: moving margin
        assert drifts == [] and len(tel) > 0
