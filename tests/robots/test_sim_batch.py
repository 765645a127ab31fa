"""The sim's batch paths over real Zenoh: one pose batch per tick (auto from BATCH_MIN_ROBOTS carts),
command batches obeyed per cart, bad batches counted and dropped."""

from __future__ import annotations

import time

import numpy as np
import pytest

from harness import Recorder, wait_until
from robots.sim import BATCH_MIN_ROBOTS, SimFleet, SimParams, default_poses
from wire import batch as B
from wire.keys import Keys

pytestmark = pytest.mark.process

KEYS = Keys("simbatch")


@pytest.fixture
def client(zenoh_hub):
    s = zenoh_hub.client()
    yield s
    s.close()


def fleet(session, n: int, **kw) -> SimFleet:
    robots = [f"c{i}" for i in range(n)]
    return SimFleet(session, robots, default_poses(n), SimParams(**kw), KEYS, sim_id="simX")


@pytest.mark.parametrize(("n", "keys", "batching"), [(BATCH_MIN_ROBOTS, "auto", True),
                                                      (BATCH_MIN_ROBOTS - 1, "auto", False),
                                                      (2, "batch", True), (BATCH_MIN_ROBOTS, "robot", False)])
def test_pose_keys_choice(client, n, keys, batching):
    f = fleet(client, n, pose_keys=keys)
    try:
        assert f.batching is batching
    finally:
        f.close()


def test_one_pose_batch_per_tick_and_command_batches_drive_their_carts(client, zenoh_hub):
    f = fleet(client, 3, pose_keys="batch", robot_pose_rate=0.0)
    try:
        with Recorder(zenoh_hub.session, KEYS.batch("simX", "pose")) as batches, \
                Recorder(zenoh_hub.session, KEYS.all("pose")) as per_robot:
            pub = zenoh_hub.session.declare_publisher(KEYS.batch("simX", "cmd"))
            wait_until(lambda: pub.matching_status.matching, 10, message="sim subscribed to its cmd batches")
            wait_until(lambda: (f.tick(), batches.samples)[1], 10, 0.02, message="a pose batch")
            b = B.decode_pose_batch(batches.samples[-1].data["_raw"])
            assert b.sender == "simX" and b.robots == ("c0", "c1", "c2")
            np.testing.assert_allclose(b.records["y"], [0.0, 1.0, 2.0])
            rec = np.zeros(2, B.CMD_DTYPE)
            rec["t"] = time.time()
            rec["wheel_right"] = 4.0
            rec["wheel_left"] = 2.0
            pub.put(B.encode_cmd_batch("trk", ["c1", "ghost"], rec))  # ghost: not this sim's cart
            pub.put(b"RCB1 garbage")  # counted, dropped
            wait_until(lambda: (f.tick(), f.cmds_rejected >= 1 and f.q_right[1] != 0.0)[1], 10, 0.02,
                       message="the batch applied and the garbage counted")
            assert f.q_right[0] == 0.0 and f.q_right[2] == 0.0  # only c1 was commanded
            assert f.q_right[1] == pytest.approx(4.0) and f.q_left[1] == pytest.approx(2.0)
            assert f.batches_received == 1 and f.cmds_received == 1
            assert not per_robot.samples  # robot_pose_rate 0: no per-robot pose keys beside the batches
            pub.undeclare()
    finally:
        f.close()
