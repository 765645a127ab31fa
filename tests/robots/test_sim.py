"""The simulated carts over real Zenoh: exact held-twist motion, wheel limit, command timeout,
liveliness, and the seeded imperfections (drop, noise, latency, wheel-radius error)."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from control.cart import DEFAULT_CART
from harness import Procs, Recorder, wait_until
from session.zconf import declare_publisher
from wire.keys import Keys
from wire.stamps import DEFAULT_CMD_TIMEOUT, MAX_CLOCK_SKEW

pytestmark = pytest.mark.process

KEYS = Keys("simtest")
R_WHEEL, HALF_AXLE = DEFAULT_CART.wheel_radius, DEFAULT_CART.half_axle  # the sims run the defaults [m]
WHEEL_LIMIT = DEFAULT_CART.max_wheel_speed  # [rad/s]
START_TIMEOUT = 60.0
#: exact held-twist motion: poses agree with the closed form to this [m, rad]
EXACT_TOL = 1e-9
#: the sim turns a stamp into its monotonic clock and a step back into wall time at two instants [s]
CLOCK_TOL = 1e-3


def cmd_payload(seq: int, wr: float, wl: float, t: float | None = None) -> bytes:
    v, w = R_WHEEL * (wr + wl) / 2, R_WHEEL * (wr - wl) / (2 * HALF_AXLE)
    return json.dumps({"t": time.time() if t is None else t, "seq": seq, "tracker": "test", "goal_id": None,
                       "v": v, "omega": w, "wheel_right": wr, "wheel_left": wl}).encode()


@pytest.fixture(scope="module")
def sims(zenoh_hub):
    group = Procs("test_sim/shared", zenoh_hub)
    poses = Recorder(zenoh_hub.session, KEYS.all("pose"))
    ideal = group.refcart("sim-ideal", "sim", "--robots", "3", "--prefix", "simtest")
    rough = group.refcart("sim-rough", "sim", "--robot", "rough1", "--robot", "rough2", "--pose", "5,0,0",
                          "--pose", "5,1,0", "--rate", "50", "--drop", "0.5", "--noise-xy", "0.01",
                          "--latency", "0.1", "--radius-error", "0.05", "--seed", "7", "--prefix", "simtest")
    ideal.wait_ready("simulating 3 cart(s)", START_TIMEOUT)
    rough.wait_ready("simulating 2 cart(s)", START_TIMEOUT)
    wait_until(lambda: len({s.key for s in poses.snapshot()}) == 5, 20, message="poses of the 5 carts")
    pubs = {}

    def publish(robot: str, payload: bytes) -> None:
        if robot not in pubs:
            pubs[robot] = declare_publisher(zenoh_hub.session, KEYS.cmd(robot), "cmd")
            wait_until(lambda: pubs[robot].matching_status.matching, 10, message="sim subscribed to commands")
        pubs[robot].put(payload)

    yield {"poses": poses, "publish": publish, "session": zenoh_hub.session, "ideal": ideal}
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
    wait_until(lambda: any(s.data["t"] > t_last + 0.7 for s in sims["poses"].snapshot(KEYS.pose(robot))), 10,
               message="poses well after the timeout")
    poses = [s.data for s in sims["poses"].snapshot(KEYS.pose(robot))]
    moving = [p for p in poses if p["v"] != 0.0]
    assert len(moving) > 50
    for p in moving:
        assert p["v"] == pytest.approx(0.2, abs=1e-12) and p["omega"] == pytest.approx(0.5, abs=1e-12)
    for p in poses:
        assert math.hypot(p["x"], p["y"] - 0.4) == pytest.approx(0.4, abs=1e-9)
        assert p["x"] == pytest.approx(0.4 * math.sin(p["theta"]), abs=1e-9)
    stop = max(p["t"] for p in moving)
    assert stop - t_last <= DEFAULT_CMD_TIMEOUT + 0.05, stop - t_last  # timeout, one pose period, scheduling
    still = [p for p in poses if p["t"] > t_last + 0.6]
    assert still and len({(p["x"], p["y"], p["theta"]) for p in still}) == 1


def test_wheel_speed_limit_keeps_the_curvature(sims):
    robot = "cart2"
    wr, wl = 4.0 * WHEEL_LIMIT, 2.0 * WHEEL_LIMIT  # both wheels scaled by 1/4 to the limit
    drive(sims, robot, wr, wl, 0.4)
    p = [s.data for s in sims["poses"].snapshot(KEYS.pose(robot)) if s.data["v"] != 0.0][-1]
    assert p["v"] == pytest.approx(R_WHEEL * (wr + wl) / 8, rel=1e-12)
    assert p["omega"] == pytest.approx(R_WHEEL * (wr - wl) / (8 * HALF_AXLE), rel=1e-12)


def test_invalid_commands_are_ignored_and_the_valid_one_after_them_is_obeyed_alone(sims):
    robot = "cart3"  # at (0, 2, 0); no other test drives it
    key = KEYS.pose(robot)
    start = (0.0, 2.0, 0.0)
    last = sims["poses"].snapshot(key)[-1].data
    assert (last["x"], last["y"], last["theta"], last["v"]) == (*start, 0.0)
    t = time.time()
    base = {"t": t, "seq": 0, "tracker": "test", "goal_id": None, "v": 0.3, "omega": 0.0}
    no_t = {k: v for k, v in base.items() if k != "t"}
    invalid = [  # each would move the cart if it were obeyed
        b'{"t": 1, "seq": 0, "tracker": "x", "v": NaN, "omega": 0, "wheel_right": NaN, "wheel_left": 6}',
        b"not json",
        json.dumps([6.0, 6.0]).encode(),
        json.dumps({**base, "wheel_right": "6", "wheel_left": "6"}).encode(),  # strings
        json.dumps({**base, "wheel_right": True, "wheel_left": True}).encode(),  # booleans
        json.dumps({**no_t, "wheel_right": 6.0, "wheel_left": 6.0}).encode(),  # no stamp
        b'{"t": Infinity, "seq": 0, "tracker": "x", "v": 0.3, "omega": 0, "wheel_right": 6, "wheel_left": 6}',
    ]
    for payload in invalid:
        sims["publish"](robot, payload)
    time.sleep(0.2)  # had any of them been obeyed, the cart would move during these 0.2 s
    # positive control, on the same publisher (delivered in order, after the invalid ones): one valid
    # command is obeyed, alone: the cart runs straight at v = r wr for exactly the command timeout, then stops
    wr = wl = 4.0
    t_valid = time.time()
    valid = cmd_payload(1, wr, wl)
    stamp = json.loads(valid)["t"]  # [s UNIX]
    sims["publish"](robot, valid)

    def moved_and_stopped():
        ps = [s.data for s in sims["poses"].snapshot(key)]
        return any(p["v"] != 0.0 for p in ps) and ps[-1]["v"] == 0.0 and ps

    poses = wait_until(moved_and_stopped, 10, message=f"{robot} to move and stop again")
    before = [p for p in poses if t < p["t"] < t_valid]  # measured while the invalid ones came in
    assert len(before) > 10 and all((p["x"], p["y"], p["theta"], p["v"]) == (*start, 0.0) for p in before)
    end = poses[-1]
    # it runs from its arrival to cmd_timeout after its stamp.  The sim places the arrival at the stamp,
    # clamped to the steps it was drained between: not before the last step that did not see it (the last
    # pose still standing, or a later step whose pose was lost), not after the first that did (the first
    # pose moving).  So the run is cmd_timeout less the part of the delivery that crossed a step, however
    # late the steps come on a loaded machine.
    first = next(k for k, p in enumerate(poses) if p["v"] != 0.0)
    t_still, t_moving = poses[first - 1]["t"], poses[first]["t"]  # [s UNIX] the steps around the arrival
    run = (end["x"] - start[0]) / (R_WHEEL * wr)  # [s]
    longest = DEFAULT_CMD_TIMEOUT - max(0.0, t_still - stamp)  # [s] arrival at or after the last still step
    shortest = DEFAULT_CMD_TIMEOUT - max(0.0, t_moving - stamp)  # [s] arrival by the first moving step
    assert shortest - CLOCK_TOL <= run <= longest + CLOCK_TOL, (run, shortest, longest)
    assert longest <= DEFAULT_CMD_TIMEOUT  # never longer than the timeout
    assert (end["y"], end["theta"]) == pytest.approx(start[1:], abs=EXACT_TOL)


def test_a_late_or_future_stamped_command_is_dropped_a_fresh_one_is_obeyed(sims):
    """A command is timed out from its stamp: one made more than cmd_timeout ago (a tracker resumed from
    SIGSTOP publishing what it computed before the freeze) is not obeyed at all, nor one stamped further
    ahead than the clock skew allowed; positive control: the same command freshly stamped moves the cart."""
    robot = "cart2"  # after the wheel-limit test: wait for it to stand still
    key = KEYS.pose(robot)
    rest = wait_until(lambda: (ps := sims["poses"].snapshot(key)) and ps[-1].data["v"] == 0.0 and ps[-1].data,
                      10, message=f"{robot} standing still")
    t_sent = time.time()
    late = t_sent - DEFAULT_CMD_TIMEOUT - 0.1
    for _ in range(5):  # a burst, as a resumed tracker's backlog
        sims["publish"](robot, cmd_payload(0, 4.0, 4.0, t=late))
    sims["publish"](robot, cmd_payload(0, 4.0, 4.0, t=t_sent + MAX_CLOCK_SKEW + 0.3))
    ideal = sims["ideal"]
    wait_until(lambda: "1 future so far" in ideal.text(), 10, message="the future command logged as dropped")
    assert "command from test dropped: stamp 0.6" in ideal.text() and "stale, " in ideal.text()
    poses = wait_until(lambda: (ps := [s.data for s in sims["poses"].snapshot(key) if s.data["t"] > t_sent])
                       and ps[-1]["t"] > t_sent + 0.3 and ps, 10, message="poses after the dropped commands")
    still = (rest["x"], rest["y"], rest["theta"], 0.0)
    assert all((p["x"], p["y"], p["theta"], p["v"]) == still for p in poses)
    t_fresh = time.time()
    sims["publish"](robot, cmd_payload(1, 4.0, 4.0))
    moving = wait_until(lambda: [s.data for s in sims["poses"].snapshot(key)
                                 if s.data["t"] > t_fresh and s.data["v"] != 0.0], 10,
                        message="the fresh command obeyed")
    assert moving[0]["v"] == pytest.approx(R_WHEEL * 4.0, abs=1e-12)


def test_seeded_imperfections_show_in_the_published_poses(sims):
    t0 = time.time()
    drive(sims, "rough2", 4.0, 4.0, 1.0)  # nominal v = 0.2 m/s
    t1 = time.time()
    wait_until(lambda: [s for s in sims["poses"].snapshot(KEYS.pose("rough1")) if s.t_rx > t1 + 0.3], 10,
               message="rough1 poses after the drive")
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
