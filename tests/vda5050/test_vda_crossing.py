"""Two carts, one master: vda-5050-lib's MasterController sends cart1 and cart2 crossing orders at once
through ``refcart up --vda5050``.  The master does no traffic control; refcart's traffic schedule holds
one of them, and their recorded poses never come closer than two footprints.

cart1 starts at (0, 0), cart2 at (0, 1), both heading +x.  cart1 is sent through (1.5, 0) and
(3.0, 1.0) to (4.5, 1.0), cart2 through (1.5, 1.0) and (3.0, 0) to (4.5, 0): their ways cross about
(2.25, 0.5) at the same time if neither waits.  The positive control of the premise: the two plans, as
first planned, meet (the schedule had to change one of them: its ``delay`` or ``waited``).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import vdamsg as vda
from vdamaster import NOT_INSTALLED, Master, headerless, installed

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, free_port
from harness.tracks import least_distance
from harness.up import running_up

pytestmark = pytest.mark.system

if not installed():
    pytest.skip(NOT_INSTALLED, allow_module_level=True)

ARTIFACTS = ALL_ARTIFACTS / "vda5050" / "crossing"
TOKEN = "vda5050-crossing-test-token-51c0"
UP_TIMEOUT = 120.0  # [s] on two shared cores
DRIVE_TIMEOUT = 180.0  # [s] both orders processed (one waits for the other)
#: [m] centre distance of two default footprints touching (planner.maps.footprint.DEFAULT_RADIUS = 0.25)
FOOTPRINTS = 0.5


def test_two_carts_one_master_crossing_orders_never_collide(tmp_path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    mqtt_port = free_port()
    args = ["--carts", "2", "--vda5050", "--mqtt-listen", f"127.0.0.1:{mqtt_port}"]
    with Procs(ARTIFACTS) as procs, running_up(procs, tmp_path, TOKEN, args, ("pose",), UP_TIMEOUT) as up:
        up.wait_online(2, UP_TIMEOUT)
        master = Master(mqtt_port, ARTIFACTS / "master-stderr.log", UP_TIMEOUT)
        try:
            ways = {
                "cart1": [(0.0, 0.0), (1.5, 0.0), (3.0, 1.0), (4.5, 1.0)],
                "cart2": [(0.0, 1.0), (1.5, 1.0), (3.0, 0.0), (4.5, 0.0)],
            }
            t0 = None
            for cart, pts in ways.items():
                t = master.send(
                    op="order", serial=cart, order=headerless(vda.order(cart, f"x-{cart}", 0, pts))
                )
                t0 = t0 or t
            done = {}
            for cart in ways:
                done[cart] = master.wait(
                    lambda e, c=cart: e["ev"] == "orderProcessed" and e["serial"] == c,
                    DRIVE_TIMEOUT,
                    f"{cart}'s order processed",
                )
                assert done[cart]["error"] is None and not done[cart]["byCancelation"], done[cart]
                assert done[cart]["lastNodeId"] == "n6", done[cart]
            t1 = max(e["t"] for e in done.values())
            log = {}
            for cart in ways:
                items = up.http.get("/v1/goals", params={"robot": cart, "limit": 5}).json()["items"]
                (g,) = [g for g in items if g["created_at"] >= t0 - 1.0]
                assert g["state"] == "succeeded", g
                log[cart] = g
            held = {
                c: (g["trajectory"].get("delay") or 0.0) + (g["trajectory"].get("waited") or 0.0)
                for c, g in log.items()
            }
            assert max(held.values()) > 0.1, held  # the schedule held one of them [s]
            tracks = {}
            for cart in ways:
                rows = sorted(
                    (float(s.data["t"]), float(s.data["x"]), float(s.data["y"]))
                    for s in up.recorders["pose"].samples
                    if s.key.split("/")[-2] == cart and "x" in s.data and t0 <= s.data["t"] <= t1
                )
                tracks[cart] = np.array(rows)
                assert tracks[cart].shape[0] > 100, (cart, tracks[cart].shape)
            # positive control: the ways do cross (the carts' paths come within a footprint of each other)
            a, b = tracks["cart1"][:, 1:], tracks["cart2"][:, 1:]
            path_gap = float(np.min(np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])))
            assert path_gap < FOOTPRINTS, path_gap
            least, pair, when = least_distance(tracks, t0, t1)
            (ARTIFACTS / "crossing.json").write_text(
                json.dumps(
                    {"least_distance": least, "pair": pair, "when": when, "path_gap": path_gap, "held": held},
                    indent=2,
                )
            )
            assert least >= FOOTPRINTS, (least, pair, when)
        finally:
            master.close()
