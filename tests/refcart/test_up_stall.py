"""Collisions after a cancel and after a tracker stall, through one ``refcart up --carts 4``, every cart's
poses recorded over Zenoh.

cart1..cart4 start at (0, 0), (0, 1), (0, 2), (0, 3) heading +x (refcart up's layout).

- *A cancel, then a point goal across a lane.*  cart3's goal is canceled as it starts (its tracker confirms,
  the cart hardly moved); once its braking hull has settled into its footprint and the settle time has
  passed, cart3 gets a point goal across onto cart4's lane (y = 3, 2.5 m along it) and cart4 a path goal
  along that lane, past that point.  cart3's point region must stand in the schedule (the cancel's settle
  mark once turned it into an idle footprint, and cart4 was admitted straight through it: 0.229 m and
  0.265 m between centres).
- *A stalled tracker.*  The tracker process is stopped (SIGSTOP) for :data:`STALL` s, :data:`STALL_AT` s
  into cart1's goal; meanwhile cart2 gets a goal across the rest of cart1's path; then SIGCONT.  The
  service must hold cart1 on the rest of its path while its tracker is silent (cart2 was admitted across
  it), and the tracker must resume cart1 on its path from where it stands (it once drove cart1 2.0 m
  straight to its goal in parking mode, through cart2: 0.332 m between centres); when cart2's goal then
  makes cart1 wait in place, the rest of cart1's way is planned afresh from where it stopped, and cart1
  keeps to the one path or the other.

Each asserts, from the recorded poses, that the footprints (radius :data:`RADIUS`) never overlapped: the
least centre distance stays at least 2 :data:`RADIUS` (printed, and written with the run's figures to
``tests/artifacts/refcart/up_stall/<scenario>.json``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, Recorder, children_of, tracks, wait_until
from harness.up import running_up

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "refcart" / "up_stall"
TOKEN = "stall-test-token-6b1e"
UP_TIMEOUT = 120.0  # [s] service ready and carts online, on two shared cores
RUN_TIMEOUT = 120.0  # [s] a scenario's goals ended (~10-20 s unloaded)
RADIUS = 0.25  # [m] footprint radius (planner.maps.footprint.DEFAULT_RADIUS)
ACTIVE = ("waiting", "accepted", "executing", "parking")
SETTLE_TIME = 3.0  # [s] service.traffic.admission.SETTLE_TIME: a canceled cart's hull settles after this
STALL_AT = 2.5  # [s] into cart1's goal the tracker is stopped
STALL = 8.0  # [s] it stays stopped (less than the Zenoh lease: its session survives)
POST_IN_STALL = 4.0  # [s] into the stall cart2's goal is posted (the service has found the tracker silent)
CART1_GOAL = (2.0, -1.2, -math.pi)  # east along y = 0, a loop down, back west: a straight run cuts the loop
CART2_GOAL = (1.2, -2.0, -math.pi / 2)  # from (0, 1): planned alone it crosses the rest of cart1's path
ON_PATH = 0.15  # [m] cart1's recorded positions after the stall stay this near its planned paths
STRAIGHT = 0.3  # [m] a straight run to the goal from where cart1 stopped leaves its path by more than this


@dataclass
class Floor:
    procs: Procs
    up: object  # the refcart up Proc
    http: httpx.Client
    poses: Recorder
    statuses: Recorder

    def post(self, robot: str, pose, **body) -> dict:
        r = self.http.post(f"/v1/robots/{robot}/goals", json={"pose": list(pose), **body})
        assert r.status_code == 202, r.text
        return r.json()

    def goal(self, gid: str) -> dict:
        return self.http.get(f"/v1/goals/{gid}").json()

    def reservation(self, robot: str) -> dict:
        doc = self.http.get("/v1/traffic").json()
        return next(r for r in doc["reservations"] if r["robot"] == robot)

    def track(self, robot: str, t_from: float, t_to: float = math.inf) -> np.ndarray:
        """The recorded (t, x, y) of ``robot`` with t in [t_from, t_to], sorted, shape (N, 3)."""
        rec = [(float(s.data.get("t", s.t_rx)), float(s.data["x"]), float(s.data["y"]))
               for s in self.poses.samples if s.key.split("/")[-2] == robot and "x" in s.data]
        a = np.array(sorted(p for p in rec if t_from <= p[0] <= t_to)).reshape(-1, 3)
        assert a.shape[0] > 0, f"no pose of {robot}"
        return a

    def ended(self, ids: list[str]) -> dict[str, str] | None:
        states = {g: self.goal(g)["state"] for g in ids}
        return None if any(s in ACTIVE for s in states.values()) else states

    def path(self, gid: str) -> np.ndarray:
        """The (x, y) [m] of the goal's latest reference every 20 ms, shape (N, 2)."""
        tr = self.http.get(f"/v1/goals/{gid}/trajectory", params={"dt": 0.02}).json()
        return np.column_stack([tr["x"], tr["y"]])

    def tracker_status(self, gid: str, state: str) -> bool:
        return any(s.data.get("goal_id") == gid and s.data.get("state") == state
                   for s in self.statuses.samples)

    def tracker_pid(self) -> int:
        """The pid of refcart up's ``refcart tracker`` child."""
        for pid in children_of(self.up.pid):
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            if b"tracker" in argv[:5]:
                return pid
        raise AssertionError(f"no tracker child of refcart up ({self.up.pid})")


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_factory.mktemp("stall")
    with Procs(ARTIFACTS) as procs, running_up(procs, tmp, TOKEN, ["--carts", "4", "--pose-timeout", "1.0"],
                                               ("pose", "status"), UP_TIMEOUT) as up:
        up.wait_online(4, UP_TIMEOUT)
        yield Floor(procs, up.proc, up.http, up.recorders["pose"], up.recorders["status"])


def least_distance(floor: Floor, robots, t_from: float, t_to: float) -> tuple[float, str, float]:
    """:func:`harness.tracks.least_distance` of the robots' recorded poses over [t_from, t_to]."""
    return tracks.least_distance({r: floor.track(r, t_from - 1.0, t_to + 1.0) for r in robots}, t_from, t_to)


def write(name: str, out: dict) -> None:
    (ARTIFACTS / f"{name}.json").write_text(json.dumps(out, indent=2, default=float))
    print(f"{name}: {json.dumps(out, default=float)}")


def test_a_cancel_leaves_no_hole_for_the_next_point_region(floor: Floor):
    t_from = time.time()
    first = floor.post("cart3", (1.5, 2.0, 0.0))
    wait_until(lambda: floor.tracker_status(first["id"], "executing"), 30.0, 0.02, "cart3's goal executing")
    # canceled at once, the cart hardly moved: the old settle mark outlived a cart at rest
    assert floor.http.delete(f"/v1/goals/{first['id']}").status_code == 200
    t_cancel = time.time()
    wait_until(lambda: floor.tracker_status(first["id"], "canceled"), 30.0, 0.05, "the tracker's cancel")
    # positive control: the cancel's braking hull settles into cart3's idle footprint
    wait_until(lambda: floor.reservation("cart3")["kind"] == "idle", SETTLE_TIME + 30.0, 0.1,
               "cart3's hull settled into its footprint")
    # the next region comes once any settle mark of the cancel would be due (SETTLE_TIME after it)
    wait_until(lambda: time.time() >= t_cancel + SETTLE_TIME + 0.5, SETTLE_TIME + 5.0, 0.05, "settle time")
    across = floor.post("cart3", (2.5, 3.0, 0.0), mode="point")  # onto cart4's lane, 2.5 m along it
    lane = floor.post("cart4", (4.0, 3.0, 0.0))  # along y = 3
    region = floor.reservation("cart3")
    ids = [across["id"], lane["id"]]
    states = wait_until(lambda: floor.ended(ids), RUN_TIMEOUT, 0.5, "both goals ended")
    t_to = time.time()
    least, pair, when = least_distance(floor, ["cart3", "cart4"], t_from, t_to)
    moved = {r: float(np.ptp(floor.track(r, t_from)[:, 1])) for r in ("cart3", "cart4")}
    write("cancel_then_point", {"least_centre_distance": least, "pair": pair, "at": when, "states": states,
                                "cart3_region": region["kind"], "cart4": lane.get("state"),
                                "cart4_delay": (lane.get("trajectory") or {}).get("delay"),
                                "cart4_length": (lane.get("trajectory") or {}).get("length"),
                                "moved_x": moved})
    assert states == {g: "succeeded" for g in ids}, states
    assert moved["cart4"] > 3.0 and moved["cart3"] > 1.5, moved  # both went (control)
    assert least >= 2 * RADIUS, (least, pair, when)


def _path_distance(path: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """[m] distance of each point of ``xy`` (N, 2) to the polyline ``path`` (M, 2) (densely sampled)."""
    return np.min(np.hypot(xy[:, None, 0] - path[None, :, 0], xy[:, None, 1] - path[None, :, 1]), axis=1)


def test_a_stalled_tracker_neither_lets_a_cart_across_nor_drives_straight_through(floor: Floor):
    t_from = time.time()
    g1 = floor.post("cart1", CART1_GOAL)
    t0 = float(floor.goal(g1["id"])["started_at"])  # the reference's start
    tracker = floor.tracker_pid()
    wait_until(lambda: time.time() >= t0 + STALL_AT, STALL_AT + 30.0, 0.01, "cart1 under way")
    os.kill(tracker, signal.SIGSTOP)
    t_stop = time.time()
    try:
        wait_until(lambda: time.time() >= t_stop + POST_IN_STALL, POST_IN_STALL + 5.0, 0.01, "the silence")
        cart1_held = floor.reservation("cart1")
        planned = floor.path(g1["id"])  # cart1's path as first planned (a wait in place may replan the rest)
        g2 = floor.post("cart2", CART2_GOAL)  # across the rest of cart1's path
        traffic = {r["robot"]: r["kind"] for r in floor.http.get("/v1/traffic").json()["reservations"]}
        wait_until(lambda: time.time() >= t_stop + STALL, STALL + 5.0, 0.01, "the stall's end")
    finally:
        os.kill(tracker, signal.SIGCONT)
    t_cont = time.time()
    ids = [g1["id"], g2["id"]]
    states = wait_until(lambda: floor.ended(ids), RUN_TIMEOUT, 0.5, "both goals ended")
    t_to = time.time()
    least, pair, when = least_distance(floor, ["cart1", "cart2"], t_from, t_to)
    # cart1's paths: as first planned, and the last revision's (cart2's goal, posted in the silence, may
    # make cart1 wait in place once its tracker speaks again, and its rest is then planned afresh from
    # where it stopped); what it did after the stall
    latest = floor.path(g1["id"])
    path = np.vstack([planned, latest])
    still = floor.track("cart1", t_stop + 1.0, t_cont)  # the stall (its last command expired)
    after = floor.track("cart1", t_cont, t_to)
    stood = float(np.hypot(*(still[-1, 1:] - still[0, 1:])))
    off = float(_path_distance(path, after[:, 1:]).max())
    # control: a straight run from where cart1 stood to its goal leaves the path by more than STRAIGHT
    chord = still[-1, 1:] + np.linspace(0.0, 1.0, 200)[:, None] * (planned[-1] - still[-1, 1:])
    straight = float(_path_distance(planned, chord).max())
    # control: cart2's goal as planned alone crosses the rest of cart1's path (where cart1 stood on)
    from planner.api import plan

    alone = plan((0.0, 1.0, 0.0), CART2_GOAL)
    a = alone.sample(np.linspace(0.0, alone.duration, 400))
    rest = planned[int(np.argmin(np.hypot(*(planned - still[-1, 1:]).T))):]
    crossing = float(_path_distance(rest, np.column_stack([a.x, a.y])).min())
    write("tracker_stall", {"least_centre_distance": least, "pair": pair, "at": when, "states": states,
                            "cart1_during_stall": cart1_held["kind"], "cart2": g2["state"],
                            "reservations_after_post": traffic, "cart1_moved_in_stall": stood,
                            "cart1_off_path_after": off, "straight_run_off_path": straight,
                            "cart2_alone_to_cart1_rest": crossing,
                            "cart1_replanned": bool(len(latest) != len(planned) or
                                                    not np.allclose(latest, planned)),
                            "stall": t_cont - t_stop})
    assert stood < 0.05, stood  # the stall stopped cart1 (control)
    assert straight > STRAIGHT, straight
    assert crossing < 2 * RADIUS, crossing
    assert off < ON_PATH, off  # resumed on its path, not straight to the goal
    assert states[g1["id"]] == "succeeded", states
    assert states[g2["id"]] in ("succeeded",), states
    assert least >= 2 * RADIUS, (least, pair, when)
