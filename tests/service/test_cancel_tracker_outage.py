"""A cancel or a reference sent while the tracker's Zenoh session is gone is not lost (real processes on
loopback).

The tracker runs with a 500 ms lease (``examples/zenoh/fleet-client.json5``) and is stopped (SIGSTOP) until
the service has seen its liveliness token go: the router dropped its session, and every put meanwhile goes
nowhere.  ``DELETE`` then answers 202 ``cancel_pending`` (nobody confirmed the stop).  After SIGCONT the
tracker reconnects and would drive on; the service sends the cancel again until the tracker confirms it:
the tracker's status and goal board say ``canceled``, the cart stops short of its goal, and the goal's
``cancel_pending`` clears.  A goal posted during such an outage is never confirmed: it fails
``TRACKER_UNCONFIRMED`` (a 3 s deadline here) instead of staying ``accepted``, its reservation kept until the
tracker, back, answers that it does not have it.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest

from harness import ROOT, wait_until
from harness.procs import Proc
from harness.service import Service, start, start_service, wait_robots
from session import zconf
from wire.codecs import decode_pose

pytestmark = pytest.mark.process

P = "lostcancel"
ROBOT = "c1"
LEASE_CONFIG = ROOT / "examples" / "zenoh" / "fleet-client.json5"  # client mode, 500 ms lease
GOAL = (4.0, 0.0, 0.0)  # [m, m, rad] 4 m straight ahead of the cart
V_MAX = 0.4  # [m/s] ~10 s to the goal: the cancel comes early in it
TIMEOUT = 30.0  # [s] any step on two loaded cores
MOVED = 0.3  # [m] the cart has clearly started when it is this far along
AT_REST = 0.005  # [m] the cart is at rest when its poses move less than this ...
REST_SPAN = 1.0  # [s] ... over this long
SHORT_OF_GOAL = 1.0  # [m] the canceled cart stops at least this far short of its goal
CONFIRM_TIMEOUT = 3.0  # [s] REFCART_REFERENCE_CONFIRM_TIMEOUT of the service


class Poses:
    """The cart's poses over Zenoh: (arrival [s], x [m], y [m])."""

    def __init__(self, session, key: str) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[float, float, float]] = []
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        try:
            _, x, y, _, _, _ = decode_pose(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - not a pose
            return
        with self._lock:
            self.items.append((time.time(), x, y))

    def last(self) -> tuple[float, float, float]:
        with self._lock:
            return self.items[-1]

    def since(self, t: float) -> list[tuple[float, float, float]]:
        with self._lock:
            return [p for p in self.items if p[0] >= t]

    def at_rest(self) -> bool:
        now = time.time()
        recent = self.since(now - REST_SPAN)
        with self._lock:
            span_ok = bool(self.items) and self.items[0][0] <= now - REST_SPAN
        if not span_ok or len(recent) < 3:
            return False
        return max(math.hypot(x - recent[-1][1], y - recent[-1][2]) for _, x, y in recent) < AT_REST

    def close(self) -> None:
        self._sub.undeclare()


def _board(session, goal_id: str) -> list[dict]:
    """The goal's entries on every tracker's goal board (``P/tracker/*/goals``)."""
    out = []
    for reply in session.get(f"{P}/tracker/*/goals", timeout=2.0):
        if reply.ok is None:
            continue
        doc = json.loads(reply.ok.payload.to_bytes())
        out += [g for g in doc.get("goals", []) if g.get("goal_id") == goal_id]
    return out


def _trackers(c: httpx.Client) -> float:
    for row in c.get("/metrics").text.splitlines():
        if row.startswith("refcart_trackers "):
            return float(row.split()[-1])
    return -1.0


@dataclass
class Floor:
    svc: Service
    tracker: Proc
    session: object
    poses: Poses

    def stop_tracker(self, c: httpx.Client) -> None:
        """SIGSTOP the tracker until the service sees its token gone (the router dropped its session)."""
        self.tracker.signal(signal.SIGSTOP)
        wait_until(lambda: _trackers(c) == 0, TIMEOUT, 0.1, "the service seeing the tracker gone")

    def resume_tracker(self, c: httpx.Client) -> None:
        self.tracker.signal(signal.SIGCONT)


@pytest.fixture(scope="module")
def floor(hub, tmp_path_factory) -> Iterator[Floor]:
    tracker = start("tracker-lost", ["tracker", "--connect", hub, "--prefix", P, "--zenoh-config",
                                     str(LEASE_CONFIG), "--pose-timeout", "1.0"])
    sim = start("sim-lost", ["sim", "--robot", ROBOT, "--pose", "0,0,0", "--connect", hub, "--prefix", P])
    svc = None
    session = zconf.open_session(zconf.ZenohSetup(connect=[hub], mode="client"))
    poses = Poses(session, f"{P}/{ROBOT}/pose")
    try:
        svc = start_service("service-lost", hub, tmp_path_factory.mktemp("lost") / "goals.sqlite3",
                            extra=["--prefix", P],
                            env={"REFCART_REFERENCE_CONFIRM_TIMEOUT": str(CONFIRM_TIMEOUT)})
        wait_robots(svc, [ROBOT])
        yield Floor(svc, tracker, session, poses)
    finally:
        tracker.signal(signal.SIGCONT)  # were it stopped
        poses.close()
        session.close()
        for p in ([svc.proc] if svc else []) + [sim, tracker]:
            p.stop()


def test_a_cancel_sent_while_the_tracker_is_gone_is_sent_again_until_it_stops_the_cart(floor: Floor):
    svc, session, poses = floor.svc, floor.session, floor.poses
    with svc.client() as c:
        wait_until(lambda: _trackers(c) == 1, TIMEOUT, 0.2, "the tracker alive")
        x0 = poses.last()[1]
        r = c.post(f"/v1/robots/{ROBOT}/goals", json={"pose": list(GOAL), "limits": {"v_max": V_MAX}})
        assert r.status_code == 202, r.text
        gid = r.json()["id"]
        wait_until(lambda: c.get(f"/v1/goals/{gid}").json()["state"] == "executing", TIMEOUT, 0.1,
                   "the goal executing")
        wait_until(lambda: poses.last()[1] >= x0 + MOVED, TIMEOUT, 0.05, "the cart under way")

        floor.stop_tracker(c)
        t = time.monotonic()
        r = c.delete(f"/v1/goals/{gid}")
        answered = time.monotonic() - t
        assert r.status_code == 202, r.text  # nobody could confirm the stop
        assert r.json()["state"] == "canceled" and r.json()["cancel_pending"] is True, r.text
        assert c.get(f"/v1/goals/{gid}").json()["cancel_pending"] is True
        x_stop = poses.last()[1]

        t_cont = time.time()
        floor.resume_tracker(c)
        wait_until(lambda: not c.get(f"/v1/goals/{gid}").json()["cancel_pending"], TIMEOUT, 0.1,
                   "the stop confirmed")
        confirmed = time.time() - t_cont
        g = c.get(f"/v1/goals/{gid}").json()
        assert g["state"] == "canceled" and g["reason"] == "CANCELED", g
        entries = wait_until(lambda: _board(session, gid), TIMEOUT, 0.2, "the tracker's goal board")
        assert [e["state"] for e in entries] == ["canceled"], entries  # the tracker's own word
        wait_until(poses.at_rest, TIMEOUT, 0.1, "the cart at rest")
        _, x_end, _ = poses.last()
        after = poses.since(t_cont)
        moved = max(abs(x - x_stop) for _, x, _ in after) if after else 0.0
        print(f"DELETE answered 202 in {answered * 1e3:.0f} ms; stop confirmed {confirmed:.2f} s after "
              f"SIGCONT; the cart moved {moved:.3f} m after SIGCONT and rests {GOAL[0] - x_end:.2f} m "
              "short of its goal")
        assert GOAL[0] - x_end >= SHORT_OF_GOAL, (x_stop, x_end)


def test_a_goal_posted_while_the_tracker_is_gone_fails_tracker_unconfirmed_and_keeps_its_region(floor: Floor):
    svc, session, poses = floor.svc, floor.session, floor.poses
    with svc.client() as c:
        wait_until(lambda: _trackers(c) == 1, TIMEOUT, 0.2, "the tracker alive")
        wait_until(poses.at_rest, TIMEOUT, 0.1, "the cart at rest")
        floor.stop_tracker(c)
        try:
            x0 = poses.last()[1]
            r = c.post(f"/v1/robots/{ROBOT}/goals", json={"pose": [x0 + 1.0, 0.0, 0.0]})
            assert r.status_code == 202 and r.json()["state"] == "accepted", r.text
            gid = r.json()["id"]
            g = wait_until(lambda: (g := c.get(f"/v1/goals/{gid}").json())["state"] != "accepted" and g,
                           CONFIRM_TIMEOUT + TIMEOUT, 0.2, "the goal no longer accepted")
            assert g["state"] == "failed" and g["reason"] == "TRACKER_UNCONFIRMED", g
            assert g["cancel_pending"] is True, g  # its tracker may still have it: stopped, and followed
            mine = [x for x in c.get("/v1/traffic").json()["reservations"] if x.get("robot") == ROBOT]
            assert mine and mine[0].get("goal_id") == gid, mine  # its region is kept meanwhile
        finally:
            floor.resume_tracker(c)
        wait_until(lambda: not c.get(f"/v1/goals/{gid}").json()["cancel_pending"], TIMEOUT, 0.1,
                   "the tracker saying it does not have it")
        assert _board(session, gid) == []  # the tracker never had it: the reference went nowhere
        wait_until(poses.at_rest, TIMEOUT, 0.1, "the cart at rest")
        assert abs(poses.last()[1] - x0) < MOVED  # it never drove it
