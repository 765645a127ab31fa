"""A secure `refcart up` with a batching simulator: its pose and command batches pass the access control.

From 16 carts `refcart sim` sends its poses as one batch per tick (``P/batch/<id>/pose``) and the tracker
answers with command batches (``P/batch/<id>/cmd``).  The router's access control must let both through for
``refcart up``'s own users (the ``sim`` user is granted its batch sender ``session.zsecrets.UP_SIM_ID``): were
they dropped, the tracker would see only the sim's slow per-robot poses and hold every goal POSE_STALE.
A path goal of the last cart succeeds, the sim says it sends batches as that sender, and the tracker never
held the goal for want of poses.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import pytest
from test_up_secure import start_up

from harness import Procs, artifact_dir_of, wait_until
from robots.sim import BATCH_MIN_ROBOTS
from session.zsecrets import UP_SIM_ID

pytestmark = [pytest.mark.system, pytest.mark.slow]

GOAL_TIMEOUT = 40.0  # [s] a 1 m path goal (about 4 s of motion) on a loaded machine


@pytest.fixture
def procs(request: pytest.FixtureRequest):  # no hub: `refcart up` hosts its own endpoint
    with Procs(artifact_dir_of(request)) as group:
        yield group


def test_secure_up_with_a_batching_sim_drives_its_carts(procs: Procs, tmp_path: Path):
    carts = BATCH_MIN_ROBOTS
    up, base, _, _ = start_up(procs, tmp_path, carts)
    token = re.search(r"token:\s+(\S+)", up.text()).group(1)
    auth = {"Authorization": f"Bearer {token}"}
    robot = f"cart{carts}"  # starts at (0, carts - 1, 0)
    wait_until(lambda: f"pose batches as {UP_SIM_ID}" in up.text(), 20, message="the sim batches its poses")
    # the service reads the sim's per-robot poses (2 Hz beside the batches): wait until it has one of cart16
    def has_pose() -> bool:
        return bool(httpx.get(f"{base}/v1/robots/{robot}", headers=auth).json().get("pose"))

    wait_until(has_pose, 20, interval=0.25, message=f"the service has a pose of {robot}")
    r = httpx.post(f"{base}/v1/robots/{robot}/goals", json={"pose": [1.0, carts - 1.0, 0.0]}, headers=auth)
    assert r.status_code == 202, r.text
    gid = r.json()["id"]
    t0 = time.monotonic()
    wait_until(lambda: httpx.get(f"{base}/v1/goals/{gid}", headers=auth).json()["state"]
               in ("succeeded", "failed", "aborted"), GOAL_TIMEOUT, interval=0.25, message="the goal ended")
    goal = httpx.get(f"{base}/v1/goals/{gid}", headers=auth).json()
    assert goal["state"] == "succeeded", goal
    took = time.monotonic() - t0
    log = up.text()
    assert f"goal {gid}: held POSE_STALE" not in log, "the tracker went without the batched poses"
    assert f"goal {gid}" in log  # positive control: the tracker's lines about this goal are in the log
    print(f"\nsecure refcart up --carts {carts}: 1 m path goal of {robot} succeeded in {took:.1f} s")
