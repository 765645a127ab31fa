"""The service reads the trackers' telemetry batches (real Zenoh sessions on loopback).

A :class:`service.robots.bridge.ZenohBridge` on a hub; two "trackers" and a "sim" are client sessions of
the test.  The bridge subscribes to ``P/batch/*/telemetry`` and to no per-robot telemetry key; a batch
reaches the loop as per-robot rows only for the robots its tracker may speak for (announced, and it
holds the claim or no live tracker does); idle rows at most once per ``IDLE_TELEMETRY_PERIOD``; hostile
batches (wrong sender, garbage, oversized, NaN rows) are dropped and counted and the bridge goes on.
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import numpy as np
import pytest
import zenoh

from harness import ZenohHub, wait_until
from service.robots.bridge import IDLE_TELEMETRY_PERIOD, MAX_TABLES, ZenohBridge
from session.zconf import ZenohSetup
from wire import batch as B
from wire.keys import Keys

pytestmark = pytest.mark.process

P = "telbatch"
KEYS = Keys(P)
TIMEOUT = 15.0  # [s] discovery on two loaded cores


class Rows:
    """What the bridge hands the loop: (tracker, row dict) in arrival order."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rows: list[tuple[str, dict[str, Any]]] = []

    def __call__(self, kind: str, who: str, data: dict[str, Any]) -> None:
        if kind == "telemetry_batch":
            with self.lock:
                self.rows += [(who, r) for r in data["rows"]]

    def of(self, robot: str, tracker: str | None = None) -> list[dict[str, Any]]:
        with self.lock:
            return [r for t, r in self.rows if r["robot"] == robot and tracker in (None, t)]


def _records(states: list[int], t: float) -> np.ndarray:
    rec = np.zeros(len(states), B.TELEMETRY_DTYPE)
    rec["t"] = t
    rec["x"] = np.arange(len(states), dtype=float)
    rec["state"] = states
    return rec


@pytest.fixture
def rig():
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    rows = Rows()
    with ZenohHub() as hub:
        bridge = ZenohBridge(ZenohSetup(connect=[hub.endpoint], mode="client", prefix=P), loop, rows)
        bridge.open()
        sessions = [hub.client() for _ in range(3)]
        try:
            yield bridge, rows, sessions
        finally:
            bridge.close()
            for s in sessions:
                s.close()
            loop.call_soon_threadsafe(loop.stop)
            thread.join(5.0)
            loop.close()


def test_batches_reach_the_service_only_for_the_robots_their_tracker_speaks_for(rig):
    bridge, rows, (ta, tb, sim) = rig
    tokens = [sim.liveliness().declare_token(KEYS.alive_robot(r)) for r in ("r1", "r2", "r3")]
    tokens += [ta.liveliness().declare_token(KEYS.alive_tracker("ta")),
               tb.liveliness().declare_token(KEYS.alive_tracker("tb")),
               tb.liveliness().declare_token(KEYS.claim("r3", "tb"))]  # r3 is tb's
    wait_until(lambda: len(bridge.robots()) == 3 and bridge.trackers() == ["ta", "tb"]
               and bridge.holds_claim("r3", "tb"), TIMEOUT, message="robots, trackers and the claim")
    pub_a = ta.declare_publisher(KEYS.batch("ta", "telemetry"))
    pub_b = tb.declare_publisher(KEYS.batch("tb", "telemetry"))
    per_robot = ta.declare_publisher(KEYS.telemetry("r1"))
    wait_until(lambda: pub_a.matching_status.matching, TIMEOUT, message="the bridge subscribes to batches")
    assert not per_robot.matching_status.matching  # no per-robot telemetry subscriber (only batches)
    assert bridge.subscribed() == ["r1", "r2", "r3"]  # its per-robot subscribers: poses only

    robots = ["r1", "r2", "r3", "r9"]  # r3: tb's claim; r9: never announced
    enc = B.TelemetryBatchEncoder("ta", robots)
    pub_a.put(enc.encode(["g1", None, "g3", "g9"], _records([1, 0, 1, 1], time.time())))
    wait_until(lambda: rows.of("r1") and rows.of("r2"), TIMEOUT, message="ta's rows")
    r1 = rows.of("r1")[0]
    assert r1 == {"t": r1["t"], "robot": "r1", "tracker": "ta", "goal_id": "g1", "state": "executing",
                  "pose": [0.0, 0.0, 0.0], "reference": None, "error": None, "cmd": [0.0, 0.0],
                  "progress": None, "held": None}
    assert rows.of("r2")[0]["state"] == "idle" and rows.of("r2")[0]["goal_id"] is None
    assert not rows.of("r3") and not rows.of("r9")  # not ta's to speak for / not announced
    assert bridge.dropped["not_speaker"] >= 1 and bridge.dropped["unannounced"] >= 1
    # positive control: tb holds r3's claim
    pub_b.put(B.encode_telemetry_batch("tb", ["r3"], ["g3"], _records([1], time.time())))
    wait_until(lambda: rows.of("r3", "tb"), TIMEOUT, message="tb's row of r3")
    assert not rows.of("r3", "ta")

    # idle rows at most once a period, rows with a goal every batch
    t0 = time.monotonic()
    for k in range(5):
        pub_a.put(enc.encode([f"g1-{k}", None, "g3", "g9"], _records([1, 0, 1, 1], time.time())))
    wait_until(lambda: any(r["goal_id"] == "g1-4" for r in rows.of("r1")), TIMEOUT, message="five batches")
    elapsed = time.monotonic() - t0
    assert len(rows.of("r1")) == 6
    assert len(rows.of("r2")) <= 1 + int(elapsed / IDLE_TELEMETRY_PERIOD) + 1
    if elapsed < IDLE_TELEMETRY_PERIOD:
        assert len(rows.of("r2")) == 1
    # a state change is taken at once: r2 starts a goal
    pub_a.put(enc.encode(["g1", "g2", "g3", "g9"], _records([1, 2, 1, 1], time.time())))
    wait_until(lambda: any(r["state"] == "parking" for r in rows.of("r2")), TIMEOUT, message="r2 parking")
    for t in tokens:
        t.undeclare()


def test_hostile_batches_are_dropped_counted_and_the_bridge_goes_on(rig):
    bridge, rows, (ta, _tb, sim) = rig
    tokens = [sim.liveliness().declare_token(KEYS.alive_robot(r)) for r in ("r1", "r2")]
    tokens.append(ta.liveliness().declare_token(KEYS.alive_tracker("ta")))
    wait_until(lambda: len(bridge.robots()) == 2 and bridge.trackers() == ["ta"], TIMEOUT,
               message="robots and tracker")
    # reliable and blocking, as the oversized one below: a put behind that megabyte must not be dropped by
    # congestion on a loaded machine (the NaN batch's good row is awaited)
    pub = ta.declare_publisher(KEYS.batch("ta", "telemetry"), reliability=zenoh.Reliability.RELIABLE,
                               congestion_control=zenoh.CongestionControl.BLOCK)
    wait_until(lambda: pub.matching_status.matching, TIMEOUT, message="the bridge subscribes to batches")
    good = B.encode_telemetry_batch("ta", ["r1", "r2"], ["g1", "g2"], _records([1, 1], time.time()))
    forged = B.encode_telemetry_batch("tb", ["r1"], ["g1"], _records([1], time.time()))  # another's sender
    pub.put(forged)
    pub.put(b"RCB1 garbage")
    pub.put(good[:-8])  # truncated
    big = ta.declare_publisher(KEYS.batch("ta", "telemetry"), reliability=zenoh.Reliability.RELIABLE,
                               congestion_control=zenoh.CongestionControl.BLOCK)
    big.put(b"\0" * (B.MAX_TELEMETRY_BATCH_BYTES + 1))  # oversized: refused before anything is read
    bad = bytearray(good)  # r1's x is NaN: that row dropped, r2's kept
    off = len(good) - 2 * B.TELEMETRY_DTYPE.itemsize + B.TELEMETRY_DTYPE.fields["x"][1]
    bad[off:off + 8] = np.array([np.nan]).tobytes()
    pub.put(bytes(bad))
    wait_until(lambda: rows.of("r2"), TIMEOUT, message="the NaN batch's good row")
    wait_until(lambda: bridge.dropped["batch"] >= 3 and bridge.dropped["mismatch"] >= 1
               and bridge.dropped["records"] >= 1, TIMEOUT,
               message=lambda: f"the drops counted: {bridge.dropped}")
    assert bridge.decode_errors >= 3
    assert not rows.of("r1")  # neither the forged, nor the broken, nor the NaN row reached the loop
    for k in range(2 * MAX_TABLES):  # a flood of made-up id tables: the state kept is bounded
        big.put(B.encode_telemetry_batch("ta", [f"made{k}-{j}" for j in range(50)], [None] * 50,
                                         _records([0] * 50, time.time())))  # (reliable: none lost)
    wait_until(lambda: bridge.dropped["unannounced"] >= 50 * 2 * MAX_TABLES, TIMEOUT,
               message=lambda: f"the made-up rows dropped: {bridge.dropped}")
    assert len(bridge._tables) <= MAX_TABLES
    pub.put(good)  # positive control: the bridge goes on
    wait_until(lambda: rows.of("r1"), TIMEOUT, message="a good batch after the hostile ones")
    assert rows.of("r1")[0]["goal_id"] == "g1"
    for t in tokens:
        t.undeclare()
