"""The tracker's receive/send path over real Zenoh: pose batches in, command batches out, per-robot
keys beside them, and robots admitted only while announced by liveliness (bounded slots)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from harness import Recorder, latency, wait_until
from wire import batch as B
from wire.keys import Keys

pytestmark = pytest.mark.process

PREFIX = "ingest"
KEYS = Keys(PREFIX)
START_TIMEOUT = 60.0
GOAL_TIMEOUT = 30.0
BASELINE_TICKS = 250  # [-] ticks (5 s at 50 Hz) measured before a flood


def park_goal(session, robot: str, goal: tuple[float, float, float], goal_id: str) -> None:
    """A park goal (tolerance 2 cm / 0.05 rad) for ``robot`` on its reference key."""
    msg = {"type": "reference", "goal_id": goal_id, "robot": robot, "mode": "park", "t0": time.time(),
           "goal": list(goal), "tolerance": [0.02, 0.05], "law": None, "trajectory": None, "park": None}
    session.put(KEYS.reference(robot), json.dumps(msg).encode())


def latest_stats(stats: Recorder) -> dict:
    s = stats.latest()
    return s.data if s else {}


def test_batched_sim_gets_command_batches_and_a_per_robot_sim_its_own_keys(procs, zenoh_hub):
    session = zenoh_hub.session
    with Recorder(session, f"{PREFIX}/batch/*/*") as batches, Recorder(session, KEYS.all("cmd")) as cmds, \
            Recorder(session, KEYS.all("status")) as status, Recorder(session, KEYS.stats("trk")) as stats:
        sim = procs.refcart("sim", "sim", "--robots", "4", "--pose-keys", "batch", "--id", "simA",
                            "--rate", "50", "--prefix", PREFIX)
        solo = procs.refcart("solo", "sim", "--robot", "solo", "--pose", "0,10,0", "--rate", "50",
                             "--prefix", PREFIX)
        trk = procs.refcart("trk", "tracker", "--id", "trk", "--prefix", PREFIX, "--pose-timeout", "1.0")
        for p in (sim, solo):
            p.wait_ready("simulating", START_TIMEOUT)
        assert "pose batches as simA" in sim.text() and "per-robot pose keys" in solo.text()
        trk.wait_ready("tracker trk at", START_TIMEOUT)
        wait_until(lambda: latest_stats(stats).get("carts", 0) == 5, 30, message="tracker sees 5 carts")
        park_goal(session, "cart3", (0.3, 2.0, 0.0), "g-batch")
        park_goal(session, "solo", (0.3, 10.0, 0.0), "g-solo")
        for g in ("g-batch", "g-solo"):
            wait_until(lambda g=g: status.where(goal_id=g, state="succeeded"), GOAL_TIMEOUT,
                       message=lambda g=g: f"{g} succeeded: {[s.data for s in status.where(goal_id=g)]}")
        # cart3's commands came as batches to simA, never on its own key; solo's on its own key only
        raw = batches.snapshot(KEYS.batch("simA", "cmd"))
        cmd_batches = [B.decode_cmd_batch(s.data["_raw"]) for s in raw]
        driven = [b for b in cmd_batches if "cart3" in b.robots]
        assert driven and all(b.sender == "trk" for b in driven)
        v = [float(b.records["v"][b.robots.index("cart3")]) for b in driven]
        assert max(abs(x) for x in v) > 0.05  # the cart was driven by the batches
        assert not cmds.snapshot(KEYS.cmd("cart3"))
        assert cmds.snapshot(KEYS.cmd("solo"))
        assert not [b for b in cmd_batches if "solo" in b.robots]
        # the batched sim also keeps each cart's own pose key, at the low per-robot rate
        pose_batches = batches.snapshot(KEYS.batch("simA", "pose"))
        assert len(pose_batches) > 50
        last = B.decode_pose_batch(pose_batches[-1].data["_raw"])
        assert last.robots == ("cart1", "cart2", "cart3", "cart4")
        for p in (sim, solo, trk):
            assert p.alive()


@pytest.mark.solo  # a latency bound: run alone, after the parallel part (see the Makefile)
def test_fake_ids_get_no_slot_and_a_real_goal_still_succeeds(procs, zenoh_hub):
    """One pose each on 5000 ids no liveliness token announces: the slot count stays the real carts',
    tick p99 stays normal, and a real goal succeeds."""
    session = zenoh_hub.session
    with Recorder(session, KEYS.all("status")) as status, Recorder(session, KEYS.stats("trk")) as stats:
        sim = procs.refcart("sim", "sim", "--robots", "2", "--rate", "50", "--prefix", PREFIX)
        trk = procs.refcart("trk", "tracker", "--id", "trk", "--prefix", PREFIX, "--pose-timeout", "1.0",
                            "--max-robots", "8")
        sim.wait_ready("simulating", START_TIMEOUT)
        trk.wait_ready("tracker trk at", START_TIMEOUT)
        wait_until(lambda: latest_stats(stats).get("carts", 0) == 2, 30, message="tracker sees the 2 carts")
        # the baseline: the same tracker's tick times over BASELINE_TICKS ticks before the flood
        wait_until(lambda: latest_stats(stats).get("ticks", 0) >= BASELINE_TICKS, 60,
                   message="a baseline of ticks")
        before = latest_stats(stats)
        t = time.time()
        for k in range(5000):
            pose = {"t": t, "x": 0.0, "y": 0.0, "theta": 0.0}
            session.put(KEYS.pose(f"fake{k}"), json.dumps(pose).encode())
        # positive control: one announced robot (a token here) beyond the sim's carts does get a slot
        token = session.liveliness().declare_token(KEYS.alive_robot("extra1"))
        try:
            def extra_seen() -> bool:
                session.put(KEYS.pose("extra1"), json.dumps({"t": time.time(), "x": 5.0, "y": 5.0,
                                                             "theta": 0.0}).encode())
                return latest_stats(stats).get("carts", 0) == 3
            wait_until(extra_seen, 20, 0.2, message="the announced extra robot gets a slot")
            park_goal(session, "cart2", (0.3, 1.0, 0.0), "g-real")
            wait_until(lambda: status.where(goal_id="g-real", state="succeeded"), GOAL_TIMEOUT,
                       message=lambda: f"real goal: {[s.data for s in status.where(goal_id='g-real')]}")
        finally:
            token.undeclare()
        after = latest_stats(stats)
        assert after["carts"] == 3, after  # 2 sim carts + the announced one; none of the 5000
        limit = latency.bound(1.0 / after["rate"], before["tick_p99"])  # [s] one period, on a quiet machine
        assert after["tick_p99"] < limit, (after, before["tick_p99"], limit)
        assert trk.alive()
        assert "dropped unannounced" in trk.text()


def test_max_robots_caps_the_slots_with_a_counted_drop(procs, zenoh_hub):
    session = zenoh_hub.session
    with Recorder(session, KEYS.stats("trk")) as stats:
        sim = procs.refcart("sim", "sim", "--robots", "6", "--rate", "20", "--prefix", PREFIX)
        trk = procs.refcart("trk", "tracker", "--id", "trk", "--prefix", PREFIX, "--max-robots", "4")
        sim.wait_ready("simulating", START_TIMEOUT)
        trk.wait_ready("tracker trk at", START_TIMEOUT)
        wait_until(lambda: latest_stats(stats).get("carts", 0) == 4, 30, message="4 slots")
        wait_until(lambda: "dropped over_cap" in trk.text(), 20, message="the over-cap drop logged")
        assert latest_stats(stats)["carts"] == 4
        assert np.isfinite(latest_stats(stats)["tick_p99"])
