"""A parked cart keeps its at-rest margin, offline through the real tracker core: pushed or jumped beyond it,
it is held ``DRIFT`` (zero commands) and reported in its telemetry; within it, nothing happens."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from tracker_offline import T0, Step, ref_msg, run

from control.loop import STAND_STILL_BOUND, rest_margin
from planner.api import plan
from tracker.core import TrackerCore
from tracker.params import TrackerParams
from tracker.payloads import telemetry_frame, telemetry_payload
from wire.batch import TelemetryBatchEncoder, decode_telemetry_batch
from wire.payloads import Telemetry
from wire.states import HOLD_REASONS

pytestmark = pytest.mark.unit

TOL = 0.01  # [m] the goals' position tolerance (the default)


@pytest.fixture(scope="module")
def ref():
    return plan((0.0, 0.0, 0.0), (1.5, 0.3, 0.0))


def parked_run(ref, push):
    """A path goal to its end, then ``push(t)`` [m] (t [s] since T0) added to the published x: the held
    info, the commands and the events of every tick, and the core."""
    core = TrackerCore(TrackerParams(tracker_id="t"))
    msg = ref_msg("c", "g", "path", ref.goal, tolerance=(TOL, 0.05), trajectory=ref.to_json(dt=0.1))
    core.submit("c", msg)
    r = run(core, "c", (0.0, 0.0, 0.0), ref.duration + 12.0, lambda t: Step(offset=(push(t), 0.0)))
    return r, core


def test_the_at_rest_margin_is_the_tolerance_plus_the_stand_still_bound():
    assert rest_margin(TOL) == pytest.approx(TOL + STAND_STILL_BOUND) and 0.0 < STAND_STILL_BOUND <= 0.02


def test_a_parked_cart_pushed_beyond_its_at_rest_margin_is_held_and_reported(ref):
    t_push = ref.duration + 4.0  # [s] well after the goal succeeded and the stop hold ended

    def push(t):  # pushed along x at 2 cm/s from t_push
        return max(0.0, t - t_push) * 0.02

    r, core = parked_run(ref, push)
    ends = r.ends()
    assert ends == [("succeeded", None)], ends
    dt = 1.0 / core.p.rate
    times = T0 + dt * np.arange(len(r.held))
    xs = np.array([x for _, x, _ in r.path])[: len(r.held)] + np.array([push(t - T0) for t in times])
    off = np.hypot(xs - ref.goal[0], np.array([y for _, _, y in r.path])[: len(r.held)] - ref.goal[1])
    held = np.array([h is not None and h["reason"] == "DRIFT" for h in r.held])
    first = int(np.argmax(held))
    assert held.any() and held[first:].all(), "held once beyond the margin, and until a new goal"
    margin = rest_margin(TOL)
    # held at the first tick whose pose is beyond the margin, never before (the positive control: parked
    # and pushed within the margin, nothing happens)
    assert off[first] > margin and off[first - 1] <= margin, (off[first - 1], off[first])
    assert times[first] > T0 + t_push
    # before: after the stop hold the parked cart is sent nothing; once held: zero commands every tick
    sent = np.array([c[3] for c in r.cmds])
    quiet = (times > T0 + ref.duration + 2.0) & (times < T0 + t_push)
    assert quiet.any() and not sent[quiet].any()
    assert sent[first:].all() and all(c[1] == 0.0 and c[2] == 0.0 for c in r.cmds[first:])
    assert core.parked.drifts == 1
    # reported: its telemetry says idle, no goal, held DRIFT since then (JSON and the batch)
    i, now = core.index["c"], float(times[-1])
    tel = Telemetry.from_dict(json.loads(telemetry_payload(core, i, now, "t")))
    assert tel.state == "idle" and tel.goal_id is None and tel.held["reason"] == "DRIFT"
    assert tel.held["since"] == pytest.approx(times[first]) and tel.held["duration"] > 0.0
    rec, gids, ok = telemetry_frame(core, np.array([i]), now)
    assert ok.all() and gids == [None]
    batch = decode_telemetry_batch(TelemetryBatchEncoder("t", ["c"]).encode(gids, rec))
    assert HOLD_REASONS[int(batch.records["held"][0]) - 1] == "DRIFT" and batch.goal_ids == (None,)
    # a new goal ends the hold
    core.submit("c", ref_msg("c", "g2", "park", (float(xs[-1]) + 0.2, 0.3, 0.0), t0=now))
    core.set_pose("c", now + dt, xs[-1], 0.3, 0.0, 0.0, 0.0)
    core.tick(now + dt)
    assert core.hold_info(i, now + dt) is None and core.telemetry_state(i) == ("parking", "g2")


def test_a_parked_cart_whose_pose_jumps_is_held_and_one_within_its_margin_is_not(ref):
    t_jump = ref.duration + 4.0
    r, core = parked_run(ref, lambda t: 0.3 if t >= t_jump else 0.0)
    held = [h for h in r.held if h is not None]
    assert held and all(h["reason"] == "DRIFT" for h in held)
    dt = 1.0 / core.p.rate
    first = next(k for k, h in enumerate(r.held) if h is not None)
    assert T0 + first * dt == pytest.approx(T0 + t_jump, abs=1.5 * dt)  # the first tick that sees it
    # the positive control: a cart parked and moved less than its margin (tolerance and stand-still bound
    # less the error it parked with) is never held
    r2, core2 = parked_run(ref, lambda t: 0.005 if t >= t_jump else 0.0)
    assert r2.ends() == [("succeeded", None)]
    assert all(h is None for h in r2.held) and core2.parked.drifts == 0
    final = math.hypot(r2.state[0] - ref.goal[0], r2.state[1] - ref.goal[1])
    assert final + 0.005 < rest_margin(TOL)


def test_a_point_goal_is_not_parked(ref):
    core = TrackerCore(TrackerParams(tracker_id="t"))
    core.submit("c", ref_msg("c", "p", "point", (1.0, 0.2, 0.0), tolerance=(TOL, 0.05)))
    r = run(core, "c", (0.0, 0.0, 0.0), 25.0, lambda t: Step(offset=(0.3 if t > 20.0 else 0.0, 0.0)))
    assert r.ends() == [("succeeded", None)] and all(h is None for h in r.held)
