"""The tracker's outgoing payloads built for many carts at once equal the one-cart builders."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tracker.core import TrackerCore
from tracker.params import TrackerParams
from tracker.payloads import telemetry_payload, telemetry_payloads
from wire.payloads import Reference, Telemetry

pytestmark = pytest.mark.unit


def _point_park_and_idle(core: TrackerCore, prefix: str, n: int, y: float, t0: float, ticks: int) -> None:
    """``n`` carts ``prefix0..`` at (k, y) [m]: ``prefix1`` given a point goal and ``prefix2`` a park goal
    at ``t0`` [s UNIX], the rest idle; then ``ticks`` ticks of 20 ms from ``t0``."""
    for k in range(n):
        core.set_pose(f"{prefix}{k}", t0, float(k), y, 0.0, 0.0, 0.0)
    core.submit(f"{prefix}1", Reference(goal_id="g-point", robot=f"{prefix}1", mode="point", t0=t0,
                                         goal=(3.0, 1.0, 0.5)))
    core.submit(f"{prefix}2", Reference(goal_id="g-park", robot=f"{prefix}2", mode="park", t0=t0,
                                         goal=(2.3, y, 0.0)))
    for j in range(ticks):
        core.tick(t0 + 0.02 * j)


def test_telemetry_payloads_equal_the_one_cart_payloads_and_skip_non_finite():
    t0 = 1_000_000.0
    core = TrackerCore(TrackerParams(tracker_id="t-pay"))
    _point_park_and_idle(core, "c", 6, 0.0, t0, 5)
    now = t0 + 0.1
    idx = np.arange(6)
    many = telemetry_payloads(core, idx, now, "t-pay")
    one = [telemetry_payload(core, i, now, "t-pay") for i in range(6)]
    assert [json.loads(m) for m in many] == [json.loads(o) for o in one]
    states = {Telemetry.decode(m).state for m in many}
    assert {"executing", "parking", "idle"} <= states  # the three kinds were compared
    core.slots.px[3] = np.nan  # a non-finite pose: nothing encoded for that cart only
    again = telemetry_payloads(core, idx, now, "t-pay")
    assert again[3] is None and all(again[i] is not None for i in (0, 1, 2, 4, 5))


def test_the_frame_of_path_goals_and_holds_equals_the_one_cart_payloads():
    """Path goals (progress along the path, time left) and holds come out of the frame as the one-cart
    reference writes them, held or not."""
    from tracker_offline import T0, Step, ref_msg, run

    from planner.api import plan

    ref = plan((0.0, 0.0, 0.0), (3.0, 0.5, 0.0))
    for frozen in (False, True):
        core = TrackerCore(TrackerParams(tracker_id="t-pay"))
        core.submit("c", ref_msg("c", "g", "path", ref.goal, trajectory=ref.to_json(dt=0.1)))
        script = (lambda t: Step(publish=False, moves=False) if t >= 0.5 else Step()) if frozen else None
        run(core, "c", (0.0, 0.0, 0.0), 1.0, script)
        now = T0 + 1.0
        many = telemetry_payloads(core, np.arange(1), now, "t-pay")
        one = telemetry_payload(core, 0, now, "t-pay")
        assert json.loads(many[0]) == json.loads(one)
        tel = Telemetry.decode(many[0])
        assert tel.state == "executing" and tel.progress["time_left"] > 0 and tel.progress["fraction"] > 0
        assert (tel.held is not None) == frozen  # the held case and its control
        if frozen:
            assert tel.held["reason"] == "POSE_STALE"


def test_a_telemetry_batch_row_reads_as_the_per_robot_message_of_the_same_cart():
    """wire.batch.telemetry_dicts of a batch row equals the decoded per-robot JSON of that cart: a reader
    of the batch (the service) applies the same telemetry as a reader of ``P/<robot>/telemetry``."""
    from tracker_offline import T0, Step, ref_msg, run

    from planner.api import plan
    from tracker.payloads import telemetry_frame, telemetry_rows
    from wire.batch import decode_telemetry_batch, encode_telemetry_batch, telemetry_dicts

    ref = plan((0.0, 0.0, 0.0), (3.0, 0.5, 0.0))
    core = TrackerCore(TrackerParams(tracker_id="t-pay"))
    core.submit("c", ref_msg("c", "g", "path", ref.goal, trajectory=ref.to_json(dt=0.1)))
    run(core, "c", (0.0, 0.0, 0.0), 1.0, lambda t: Step(publish=False, moves=False) if t >= 0.5 else Step())
    now = T0 + 1.0
    _point_park_and_idle(core, "o", 4, 1.0, now, 3)
    now += 0.06
    idx = np.arange(len(core.robots))
    rec, goals, ok = telemetry_frame(core, idx, now)
    assert ok.all()
    per_robot = [Telemetry.decode(m).to_dict() for m in telemetry_rows(core, idx, rec, goals, ok, "t-pay")]
    batch = decode_telemetry_batch(encode_telemetry_batch("t-pay", core.robots, goals, rec))
    assert telemetry_dicts(batch) == per_robot
    rows = np.array([3, 0])
    assert telemetry_dicts(batch, rows) == [per_robot[3], per_robot[0]]
    kinds = {(d["state"], d["held"] is not None, d["progress"] is not None) for d in per_robot}
    assert {("executing", True, True), ("executing", False, True), ("parking", False, True),
            ("idle", False, False)} <= kinds  # held, path or point, park and idle rows were compared
