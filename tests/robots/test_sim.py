"""The simulated carts over real Zenoh: exact held-twist motion, wheel limit, command timeout,
liveliness, and the seeded imperfections (drop, noise, latency, wheel-radius error)."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from fleet_helpers import ProcGroup, Recorder, wait_until

from wire.protocol import Keys
from wire.zconf import declare_publisher

KEYS = Keys("simtest")
R_WHEEL, HALF_AXLE = 0.05, 0.2  # sim defaults [m]
START_TIMEOUT = 60.0


def cmd_payload(seq: int, wr: float, wl: float) -> bytes:
    v, w = R_WHEEL * (wr + wl) / 2, R_WHEEL * (wr - wl) / (2 * HALF_AXLE)
    return json.dumps({"t": time.time(), "seq": seq, "tracker": "test", "goal_id": None, "v": v, "omega": w,
                       "wheel_right": wr, "wheel_left": wl}).encode()


@pytest.fixture(scope="module")
def sims(zenoh_hub):
    group = ProcGroup("test_sim/shared", zenoh_hub)
    poses = Recorder(zenoh_hub.session, KEYS.all("pose"))
    ideal = group.refcart("sim-ideal", "sim", "--robots", "3", "--prefix", "simtest")
    rough = group.refcart("sim-rough", "sim", "--robot", "rough1", "--robot", "rough2", "--pose", "5,0,0",
                          "--pose", "5,1,0", "--rate", "50", "--drop", "0.5", "--noise-xy", "0.01",
                          "--latency", "0.1", "--radius-error", "0.05", "--seed", "7", "--prefix", "simtest")
    ideal.wait_ready("simulating 3 cart(s)", START_TIMEOUT)
    rough.wait_ready("simulating 2 cart(s)", START_TIMEOUT)
    wait_until(lambda: len({s.key for s in poses.snapshot()}) == 5, 20, what="poses of the 5 carts")
    pubs = {}

    def publish(robot: str, payload: bytes) -> None:
        if robot not in pubs:
            pubs[robot] = declare_publisher(zenoh_hub.session, KEYS.cmd(robot), "cmd")
            wait_until(lambda: pubs[robot].matching_status, 10, what="sim subscribed to commands")
        pubs[robot].put(payload)

    yield {"poses": poses, "publish": publish, "session": zenoh_hub.session}
    poses.close()
    for p in pubs.values():
        p.undeclare()
    group.close()


def drive(sims, robot: str, wr: float, wl: float, duration: float, rate: float = 20.0) -> float:
    """Send constant wheel speeds for ``duration``; return the UNIX time of the last command."""
    t_end = time.monotonic() + duration
    seq = 0
    while time.monotonic() < t_end:
        sims["publish"](robot, cmd_payload(seq, wr, wl))
        seq += 1
        time.sleep(1.0 / rate)
    return time.time()


def test_default_poses_are_distinct_and_liveliness_tokens_exist(sims):
    first = {s.key: s.data for s in sims["poses"].snapshot()}
    ys = sorted(first[KEYS.pose(f"cart{i}")]["y"] for i in (1, 2, 3))
    assert ys == [0.0, 1.0, 2.0]
    replies = sims["session"].liveliness().get(KEYS.all_alive_robots(), timeout=2.0)
    alive = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None}
    assert {"cart1", "cart2", "cart3", "rough1", "rough2"} <= alive


def test_held_twist_is_integrated_exactly_then_the_cart_stops_after_the_timeout(sims):
    robot = "cart1"  # at (0, 0, 0)
    wr, wl = 6.0, 2.0  # v = 0.2 m/s, omega = 0.5 rad/s: a circle of radius 0.4 about (0, 0.4)
    t_last = drive(sims, robot, wr, wl, 1.5)
    time.sleep(1.0)
    poses = [s.data for s in sims["poses"].snapshot(KEYS.pose(robot))]
    moving = [p for p in poses if p["v"] != 0.0]
    assert len(moving) > 50
    for p in moving:
        assert p["v"] == pytest.approx(0.2, abs=1e-12) and p["omega"] == pytest.approx(0.5, abs=1e-12)
    for p in poses:
        assert math.hypot(p["x"], p["y"] - 0.4) == pytest.approx(0.4, abs=1e-9)
        assert p["x"] == pytest.approx(0.4 * math.sin(p["theta"]), abs=1e-9)
    stop = max(p["t"] for p in moving)
    assert stop - t_last <= 0.5 + 0.05, stop - t_last  # 0.5 s timeout, one pose period, scheduling
    still = [p for p in poses if p["t"] > t_last + 0.6]
    assert still and len({(p["x"], p["y"], p["theta"]) for p in still}) == 1


def test_wheel_speed_limit_keeps_the_curvature(sims):
    robot = "cart2"
    drive(sims, robot, 100.0, 50.0, 0.4)  # limit 25 rad/s: both wheels scaled by 1/4
    p = [s.data for s in sims["poses"].snapshot(KEYS.pose(robot)) if s.data["v"] != 0.0][-1]
    assert p["v"] == pytest.approx(R_WHEEL * (25.0 + 12.5) / 2, rel=1e-12)
    assert p["omega"] == pytest.approx(R_WHEEL * (25.0 - 12.5) / (2 * HALF_AXLE), rel=1e-12)


def test_invalid_commands_are_ignored(sims):
    robot = "cart3"
    for _ in range(5):
        sims["publish"](robot, b'{"t": 1, "seq": 0, "tracker": "x", "v": NaN, "omega": 0, '
                               b'"wheel_right": NaN, "wheel_left": 0}')
        sims["publish"](robot, b"not json")
    time.sleep(0.3)
    p = sims["poses"].snapshot(KEYS.pose(robot))[-1].data
    assert (p["x"], p["y"], p["theta"], p["v"]) == (0.0, 2.0, 0.0, 0.0)


def test_seeded_imperfections_show_in_the_published_poses(sims):
    t0 = time.time()
    drive(sims, "rough2", 4.0, 4.0, 1.0)  # nominal v = 0.2 m/s
    time.sleep(0.3)
    rec = [s for s in sims["poses"].snapshot(KEYS.pose("rough1")) if s.t_rx > t0]
    span = rec[-1].t_rx - rec[0].t_rx
    rate = (len(rec) - 1) / span
    assert 15.0 < rate < 35.0, rate  # 50 Hz with half of the samples dropped
    xs = np.array([s.data["x"] for s in rec])  # the cart does not move: spread is the noise
    assert 0.006 < xs.std() < 0.014, xs.std()
    lag = np.median([s.t_rx - s.data["t"] for s in rec])
    assert 0.09 < lag < 0.2, lag
    v = [s.data["v"] for s in sims["poses"].snapshot(KEYS.pose("rough2")) if s.data["v"] != 0.0]
    assert v and all(0.19 < abs(x) < 0.21 for x in v) and v[-1] != pytest.approx(0.2, abs=1e-6)
