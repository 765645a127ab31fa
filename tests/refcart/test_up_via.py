"""A path goal through three vias on a map, through ``refcart up --carts 1 --map``, the cart's poses
recorded over Zenoh: it passes each via within its tolerance, moving (it never comes to rest at one), and
its progress counts the vias as it passes them.

cart1 starts at (0, 0) heading +x; a wall stands at x = 3.0 .. 3.4 from the floor's bottom edge up to
y = 2.5.  The vias take it up the wall's near side, over its top and down the far side to the goal; the
same goal without vias goes round the wall by the shortest way and misses them.  The
figures (each via's least distance, heading error and speed there) go to
``tests/artifacts/refcart/up_via/via.json``.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, wait_until
from harness.up import running_up

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "refcart" / "up_via"
TOKEN = "via-test-token-51aa"
UP_TIMEOUT = 120.0  # [s] service ready and the cart online, on two shared cores
RUN_TIMEOUT = 150.0  # [s] the goal ended (~45 s unloaded)
FLOOR = {"bounds": [-1.5, -2.0, 10.0, 6.0],
         "obstacles": [{"polygon": [[3.0, -2.0], [3.4, -2.0], [3.4, 2.5], [3.0, 2.5]]}]}
GOAL = [8.0, 0.0, 0.0]
VIAS = [[1.5, 2.0, math.pi / 2], [3.2, 3.8, 0.0], {"pose": [5.5, 1.5], "tolerance": [0.08]}]
#: [m/s] a speed above this at a via: the cart passes it moving (the goal's v_max is 0.5 m/s)
MOVING = 0.05
ACTIVE = ("waiting", "accepted", "executing", "parking")


def _via(v) -> tuple[list[float], float, float | None]:
    """(pose, distance tolerance [m], heading tolerance [rad] or None) of a via of the request."""
    pose, tol = (v["pose"], v["tolerance"]) if isinstance(v, dict) else (v, None)
    if tol is None:
        tol = [0.05, math.radians(5.0)]  # planner.via.DEFAULT_VIA_TOLERANCE
    return pose, tol[0], (tol[1] if len(pose) == 3 else None)


def test_a_goal_through_three_vias_passes_each_moving(tmp_path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    floor = tmp_path / "floor.json"
    floor.write_text(json.dumps(FLOOR))
    with Procs(ARTIFACTS) as procs, running_up(procs, tmp_path, TOKEN, ["--carts", "1", "--map", str(floor)],
                                               ("pose",), UP_TIMEOUT) as up:
        up.wait_online(1, UP_TIMEOUT)
        http = up.http
        # positive control: without the vias the plan misses them (at least one by far)
        r = http.post("/v1/robots/cart1/goals", json={"pose": GOAL})
        assert r.status_code == 202, r.text
        plain = http.get(f"/v1/goals/{r.json()['id']}/trajectory", params={"dt": 0.05}).json()
        assert http.delete(f"/v1/goals/{r.json()['id']}").status_code in (200, 202)  # stopped or pending
        missed = []  # [-] how far, in tolerances, the plain plan misses each via (its path varies with load)
        for v in VIAS:
            pose, tol, _ = _via(v)
            d = np.hypot(np.array(plain["x"]) - pose[0], np.array(plain["y"]) - pose[1])
            missed.append(float(d.min()) / tol)
        assert max(missed) > 5.0, missed
        wait_until(lambda: http.get("/v1/robots/cart1").json()["current_goal"] is None, 30.0, 0.2,
                   "the first goal canceled")
        t_from = time.time()
        r = http.post("/v1/robots/cart1/goals", json={"pose": GOAL, "via": VIAS})
        assert r.status_code == 202, r.text
        gid = r.json()["id"]
        passes = r.json()["trajectory"]["via"]
        assert len(passes) == 3
        seen: list[int] = []

        def ended():
            g = http.get(f"/v1/goals/{gid}").json()
            passed = (g.get("progress") or {}).get("via_passed")
            if passed is not None:
                seen.append(passed)
            return None if g["state"] in ACTIVE else g

        final = wait_until(ended, RUN_TIMEOUT, 0.2, "the goal through the vias ended")
        t_to = time.time()
        assert final["state"] == "succeeded", final
        rec = sorted((float(s.data["t"]), float(s.data["x"]), float(s.data["y"]), float(s.data["theta"]),
                      float(s.data.get("v", math.nan)))
                     for s in up.recorders["pose"].samples
                     if s.key.split("/")[-2] == "cart1" and "x" in s.data and t_from <= s.data["t"] <= t_to)
        track = np.array(rec)
        assert track.shape[0] > 100, track.shape
        t, x, y, th, v = track.T
        out = []
        i0 = 0
        for via in VIAS:
            pose, tol, tol_th = _via(via)
            d = np.hypot(x[i0:] - pose[0], y[i0:] - pose[1])
            i = i0 + int(np.argmin(d))
            # the speed there, from the poses themselves (finite differences over +-0.1 s)
            near = (t >= t[i] - 0.1) & (t <= t[i] + 0.1)
            span = max(float(t[near][-1] - t[near][0]), 1e-9)
            speed = float(np.hypot(x[near][-1] - x[near][0], y[near][-1] - y[near][0])) / span
            heading = abs(math.remainder(float(th[i]) - pose[2], 2 * math.pi)) if len(pose) == 3 else None
            out.append({"via": pose, "distance": float(d.min()), "tolerance": tol, "heading_error": heading,
                        "speed": speed, "t": float(t[i] - t_from)})
            assert float(d.min()) <= tol, out[-1]
            if tol_th is not None:
                assert heading <= tol_th, out[-1]
            assert speed > MOVING, out[-1]  # moving: no rest at a via
            i0 = i
        (ARTIFACTS / "via.json").write_text(json.dumps({"vias": out, "progress_seen": sorted(set(seen))},
                                                       indent=2))
        assert all(a <= b for a, b in zip(seen[:-1], seen[1:], strict=False)), seen  # counted in order
        assert seen and max(seen) >= 2, seen  # the progress counted the vias as the cart passed them
