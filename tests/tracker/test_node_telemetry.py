"""The tracker's telemetry over real Zenoh (a node in this process, ticked by hand): one TelemetryBatch
per tick whose rows carry the numbers of the per-robot JSON, and per-robot telemetry on demand only."""

from __future__ import annotations

import json
import logging
import time

import numpy as np
import pytest

from harness import wait_until
from session.zconf import build_config
from tracker.node import TrackerNode
from tracker.params import TrackerParams
from wire import batch as B
from wire.keys import Keys
from wire.payloads import Reference
from wire.schema import validate_schema

pytestmark = pytest.mark.process

KEYS = Keys("teltest")
N = 30  # [-] carts
TIMEOUT = 10.0  # [s]


class Feed:
    """A node with N announced carts fed pose batches directly; goals on carts 0-9 (park), 10-14 (point)."""

    def __init__(self, hub):
        import zenoh

        self.other = zenoh.open(build_config(connect=[hub.endpoint], mode="client", env={}))
        self.records: list[str] = []
        self.handler = logging.Handler()
        self.handler.emit = lambda rec: self.records.append(rec.getMessage())
        logging.getLogger("refcart.tracker").addHandler(self.handler)
        self.node = TrackerNode(hub.session, TrackerParams(tracker_id="tel", pose_timeout=1.0), KEYS)
        self.robots = [f"c{i}" for i in range(N)]
        for r in self.robots:
            self.node.intake.on_alive(KEYS.alive_robot(r), True)
        self.enc = B.BatchEncoder("pose", "simT", self.robots)
        self.feed()
        self.node.tick()
        t0 = time.time()
        for i, r in enumerate(self.robots[:15]):
            mode = "park" if i < 10 else "point"
            ref = Reference(goal_id=f"g{i}", robot=r, mode=mode, t0=t0, goal=(0.3, float(i), 0.0))
            self.node.core.submit(r, ref)

    def feed(self) -> None:
        rec = np.zeros(N, B.POSE_DTYPE)
        rec["t"], rec["y"] = time.time(), np.arange(N, dtype=float)
        self.node.intake.ingest_batch(KEYS.batch("simT", "pose"), self.enc.encode(rec), time.monotonic())

    def ticks(self, k: int) -> None:
        for _ in range(k):
            self.feed()
            self.node.tick()

    def log_text(self) -> str:
        return "\n".join(self.records)

    def close(self) -> None:
        logging.getLogger("refcart.tracker").removeHandler(self.handler)
        self.node.close()
        self.other.close()


def test_telemetry_batch_rows_equal_the_per_robot_json_and_robot_keys_are_on_demand(zenoh_hub):
    feed = Feed(zenoh_hub)
    node = feed.node
    batches: list[B.TelemetryBatch] = []
    per_robot: list[dict] = []
    try:
        feed.ticks(10)
        assert node.telemetry.batches == 0  # nobody subscribed to the batch key: none published
        def on_batch(s) -> None:
            batches.append(B.decode_telemetry_batch(s.payload.to_bytes()))

        sub_b = feed.other.declare_subscriber(KEYS.all_batches("telemetry"), on_batch)
        wait_until(lambda: node.telemetry.batch_wanted(), TIMEOUT, message="the batch subscriber seen")
        wait_until(lambda: len(node.telemetry.pubs) == N, TIMEOUT, message="per-robot publishers declared")
        sent0 = node.telemetry.messages
        feed.ticks(20)
        assert node.telemetry.messages == sent0  # no per-robot subscriber: no per-robot JSON at all
        wait_until(lambda: len(batches) >= 20, TIMEOUT, message="20 telemetry batches")
        k = round(node.p.rate / node.p.telemetry_rate)
        rows = [r for b in batches[-k:] for r in b.robots]
        assert sorted(rows) == sorted(feed.robots)  # k ticks in a row carry every cart once
        assert all(len(b.robots) <= -(-N // k) for b in batches)
        # the per-robot key, once subscribed: the same numbers as the batch row of the same tick
        sub_r = feed.other.declare_subscriber(KEYS.all("telemetry"),
                                              lambda s: per_robot.append(json.loads(s.payload.to_bytes())))
        wait_until(lambda: all(node.telemetry.wanted(N)), TIMEOUT, message="per-robot subscribers seen")
        batches.clear()
        feed.ticks(2 * k)
        wait_until(lambda: len(per_robot) >= 15 and len(batches) >= 2 * k, TIMEOUT,
                   message="telemetry of both kinds")
        by_t = {(b.robots[j], float(b.records["t"][j])): (b, j)
                for b in batches for j in range(len(b.robots))}
        matched = 0
        for d in per_robot:
            hit = by_t.get((d["robot"], d["t"]))
            if hit is None:
                continue
            b, j = hit
            r = b.records[j]
            validate_schema("telemetry", d)
            assert d["goal_id"] == b.goal_ids[j] and d["state"] == B.TELEMETRY_STATES[r["state"]]
            assert d["pose"] == [float(r["x"]), float(r["y"]), float(r["theta"])]
            assert d["cmd"] == [float(r["v"]), float(r["omega"])]
            if d["reference"] is None:
                assert not r["flags"] & B.TEL_REFERENCE
            else:
                assert d["error"] == [float(r["err_x"]), float(r["err_y"]), float(r["err_theta"])]
            if d["progress"] is not None:
                assert d["progress"]["distance_left"] == float(r["distance_left"])
            matched += 1
        states = {d["state"] for d in per_robot}
        assert matched >= 10 and {"parking", "executing", "idle"} <= states
        # idle carts at idle_telemetry_rate on their own key, busy ones at telemetry_rate
        busy = sum(d["robot"] in feed.robots[:15] for d in per_robot)
        assert busy > len(per_robot) - busy
        for s in (sub_b, sub_r):
            s.undeclare()
    finally:
        feed.close()


def test_rt_priority_puts_the_loop_thread_alone_under_sched_fifo(zenoh_hub):
    """--rt-priority: the thread that runs the loop is SCHED_FIFO at that priority, the others are not;
    0 leaves the loop thread as it is (the control)."""
    import os
    import threading

    feed = Feed(zenoh_hub)
    seen: dict[int, tuple[int, int]] = {}
    try:
        for prio in (0, 7):
            feed.node.p = TrackerParams(tracker_id="tel", rt_priority=prio)

            def loop_thread(prio=prio) -> None:
                feed.node._realtime()
                seen[prio] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)

            t = threading.Thread(target=loop_thread)
            t.start()
            t.join(5.0)
        if seen[7][0] != os.SCHED_FIFO and "refused" in feed.log_text():
            pytest.skip("no CAP_SYS_NICE here: SCHED_FIFO refused (logged), the loop runs as it is")
        assert seen[7] == (os.SCHED_FIFO, 7)
        assert seen[0][0] == os.SCHED_OTHER and os.sched_getscheduler(0) == os.SCHED_OTHER
    finally:
        feed.close()
