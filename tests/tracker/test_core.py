"""The vectorised core (:class:`tracker.core.TrackerCore`) offline: limits, one cart equal to many, goal
logic, holds, numeric and law failures, shutdown."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from control import kinematics as kin
from planner.api import plan
from planner.reference.parking import ParkingReference
from planner.reference.trajectory import RefSample
from tracker.core import TrackerCore
from tracker.params import TrackerParams
from tracker.slots import Phase
from wire.payloads import Reference
from wire.schema import EXAMPLES_DIR

pytestmark = pytest.mark.unit

T0 = 1_000_000.0  # [s] a UNIX-like time origin for the offline runs


def run_closed_loop(core: TrackerCore, poses: dict[str, list[float]], seconds: float, move: bool = True):
    """Offline loop: ideal carts integrating the commands exactly, fresh poses every tick."""
    dt = 1.0 / core.p.rate
    events, cmds = [], []
    state = {r: [*p, 0.0, 0.0] for r, p in poses.items()}  # x, y, theta, v, omega
    for k in range(int(seconds / dt)):
        now = T0 + k * dt
        for r, s in state.items():
            core.set_pose(r, now, *s)
        send, ev = core.tick(now)
        events += ev
        sent = {core.robots[i] for i in send.tolist()}
        for r, s in state.items():
            i = core.index[r]
            v, w = (float(core.slots.cmd_v[i]), float(core.slots.cmd_w[i])) if r in sent else (0.0, 0.0)
            if r in sent:
                cmds.append((now, r, v, w))
            if move:
                s[0], s[1], s[2] = (float(a) for a in kin.integrate_exact(s[0], s[1], s[2], v, w, dt))
                s[3], s[4] = v, w
    return state, events, cmds


def ref_msg(robot, goal_id, mode, goal, **kw):
    return Reference(goal_id=goal_id, robot=robot, mode=mode, t0=T0, goal=tuple(goal), **kw)


def test_limits_hold_on_every_command():
    p = TrackerParams(tracker_id="t", v_max=0.4, omega_max=0.8, a_max=0.5, alpha_max=2.0, max_wheel_speed=9.0)
    core = TrackerCore(p)
    ref = plan((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))
    core.submit("c1", ref_msg("c1", "g", "path", ref.goal, trajectory=ref.to_json(dt=0.1)))
    core.submit("c2", ref_msg("c2", "h", "point", (0.0, 3.0, 0.0)))  # far: the point law saturates
    _, _, cmds = run_closed_loop(core, {"c1": [0.0, 0.5, 1.0], "c2": [0.0, 0.0, 0.0]}, 4.0)
    dt = 1.0 / p.rate
    for r in ("c1", "c2"):
        v = np.array([c[2] for c in cmds if c[1] == r])
        w = np.array([c[3] for c in cmds if c[1] == r])
        assert np.abs(v).max() <= p.v_max + 1e-12 and np.abs(w).max() <= p.omega_max + 1e-12
        assert np.abs(np.diff(v)).max() <= p.a_max * dt + 1e-12
        assert np.abs(np.diff(w)).max() <= p.alpha_max * dt + 1e-12
        q_r, q_l = kin.wheels_from_twist(v, w, p.wheel_radius, p.half_axle)
        assert max(np.abs(q_r).max(), np.abs(q_l).max()) <= p.max_wheel_speed + 1e-9
    assert max(abs(c[2]) for c in cmds if c[1] == "c2") == pytest.approx(p.v_max, rel=0.05)


def test_vectorised_fleet_equals_one_cart_at_a_time():
    ref = plan((0.0, 0.0, 0.0), (2.0, 1.0, 1.0))
    traj = ref.to_json(dt=0.1)
    starts = {f"c{i}": [0.05 * math.cos(i), 0.05 * math.sin(i), 0.1 * math.sin(3 * i)] for i in range(40)}
    fleet = TrackerCore(TrackerParams(tracker_id="t"))
    for r in starts:
        fleet.submit(r, ref_msg(r, "g", "path", ref.goal, trajectory=traj))
    together, _, _ = run_closed_loop(fleet, starts, 3.0)
    for r in ("c0", "c17", "c39"):
        single = TrackerCore(TrackerParams(tracker_id="t"))
        single.submit(r, ref_msg(r, "g", "path", ref.goal, trajectory=traj))
        alone, _, _ = run_closed_loop(single, {r: starts[r]}, 3.0)
        assert np.allclose(together[r], alone[r], atol=1e-12, rtol=0)


def test_path_converges_and_park_ends_within_tolerance_offline():
    core = TrackerCore(TrackerParams(tracker_id="t"))
    ref = plan((0.0, 0.0, 0.0), (2.0, 1.0, 1.57))
    core.submit("a", ref_msg("a", "p", "path", ref.goal, trajectory=ref.to_json(dt=0.1)))
    core.submit("b", ref_msg("b", "k", "park", (0.3, 0.1, 0.2)))
    state, events, _ = run_closed_loop(core, {"a": [0.05, -0.05, 0.1], "b": [0.0, 0.0, 0.0]}, 60.0)
    states = {(e.robot, e.state.value) for e in events}
    assert ("a", "succeeded") in states and ("b", "succeeded") in states
    for r, g in (("a", ref.goal), ("b", (0.3, 0.1, 0.2))):
        x, y, th = state[r][:3]
        assert math.hypot(x - g[0], y - g[1]) <= 0.01 and abs(kin.wrap_angle(th - g[2])) <= math.radians(1)


def test_pose_stale_zeroes_at_once_holds_and_fails_the_goal_after_the_grace():
    core = TrackerCore(TrackerParams(tracker_id="t", pose_timeout=0.2, hold_grace=3.0))
    core.set_pose("c", T0, 0.0, 0.0, 0.0, 0.3, 0.0)
    core.submit("c", ref_msg("c", "g", "park", (1.0, 0.0, 0.0)))
    dt = 1.0 / core.p.rate
    i = core.index["c"]
    k = 0
    held_at = None
    while True:
        now = T0 + k * dt
        send, events = core.tick(now)
        if held_at is None and core.hold_info(i, now) is not None:
            held_at = now
            assert core.hold_info(i, now)["reason"] == "POSE_STALE"
            assert i in send.tolist() and core.slots.cmd_v[i] == 0.0 and core.slots.cmd_w[i] == 0.0
        if any(e.reason == "POSE_STALE" for e in events):
            break
        k += 1
    assert held_at is not None and 0.2 < held_at - T0 <= 0.2 + dt + 1e-9  # zero at once
    assert 3.2 < now - T0 <= 3.2 + 2 * dt + 1e-9  # failed past the grace
    assert i in send.tolist() and core.slots.cmd_v[i] == 0.0 and core.slots.cmd_w[i] == 0.0
    assert core.slots.phase[i] == Phase.HOLD


def test_no_progress_fails_a_blocked_cart():
    core = TrackerCore(TrackerParams(tracker_id="t", no_progress_timeout=2.0))
    core.submit("c", ref_msg("c", "g", "point", (2.0, 0.0, 0.0)))
    _, events, _ = run_closed_loop(core, {"c": [0.0, 0.0, 0.0]}, 3.0, move=False)
    failed = [e for e in events if e.state.value == "failed"]
    assert failed and failed[0].reason == "NO_PROGRESS"


class NaNReference:
    """A reference that turns non-finite after 0.3 s (a broken planner output)."""

    duration = 5.0
    length = 1.0

    def sample(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        bad = np.where(t > 0.3, np.nan, 0.0)
        return RefSample(0.1 * t + bad, bad, bad, 0.1 + bad, bad, bad, bad)


def test_non_finite_values_never_reach_a_command():
    core = TrackerCore(TrackerParams(tracker_id="t"), reference_from_json=lambda d: NaNReference(),
                       parking_factory=ParkingReference.within_limits)
    core.submit("c", ref_msg("c", "g", "path", (0.5, 0.0, 0.0), trajectory={"kind": "trajectory"}))
    _, events, cmds = run_closed_loop(core, {"c": [0.0, 0.0, 0.0]}, 1.5)
    assert [e.reason for e in events if e.state.value == "failed"] == ["NUMERIC_ERROR"]
    assert cmds and all(math.isfinite(v) and math.isfinite(w) for _, _, v, w in cmds)
    assert cmds[-1][2:] == (0.0, 0.0)


def test_preempt_and_cancel_events():
    core = TrackerCore(TrackerParams(tracker_id="t"))
    core.set_pose("c", T0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.submit("c", ref_msg("c", "a", "park", (1.0, 0.0, 0.0)))
    _, ev1 = core.tick(T0)
    core.submit("c", ref_msg("c", "b", "point", (1.0, 1.0, 0.0)))
    _, ev2 = core.tick(T0 + 0.02)
    from wire.payloads import Cancel

    core.submit("c", Cancel(goal_id="other", t=T0))
    _, ev3 = core.tick(T0 + 0.04)
    core.submit("c", Cancel(goal_id=None, t=T0))
    _, ev4 = core.tick(T0 + 0.06)
    seq = [(e.goal_id, e.state.value) for e in ev1 + ev2 + ev3 + ev4]
    assert seq == [("a", "accepted"), ("a", "parking"), ("a", "preempted"), ("b", "accepted"),
                   ("b", "executing"), ("b", "canceled")]
    assert core.slots.phase[core.index["c"]] in (Phase.STOPPING, Phase.HOLD)


def test_a_cancel_naming_the_goal_that_replaces_it_ends_the_goal_preempted():
    """The service preempts a goal by one that waits for traffic: its cancel names the new goal, and the
    goal ends ``preempted`` (reason PREEMPTED) with a smooth stop, as the log records it."""
    from wire.payloads import Cancel

    core = TrackerCore(TrackerParams(tracker_id="t"))
    core.set_pose("c", T0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.submit("c", ref_msg("c", "a", "point", (1.0, 1.0, 0.0)))
    core.tick(T0)
    core.submit("c", Cancel.decode(Cancel(goal_id="a", t=T0, preempted_by="b").encode()))
    _, events = core.tick(T0 + 0.02)
    assert [(e.goal_id, e.state.value, e.reason) for e in events] == [("a", "preempted", "PREEMPTED")]
    assert "b" in events[0].detail
    assert core.slots.phase[core.index["c"]] in (Phase.STOPPING, Phase.HOLD)


def test_a_cancel_naming_the_services_failure_ends_the_goal_failed_with_that_reason():
    """The service fails a goal itself (a deadlock it gave up on): its cancel names the reason, and the goal
    ends ``failed`` with it, a smooth stop, as the log records it; a reason outside the service's own is
    refused (positive control: without ``failed`` the same cancel ends it ``canceled``)."""
    from wire.errors import ProtocolError
    from wire.payloads import Cancel

    core = TrackerCore(TrackerParams(tracker_id="t"))
    for robot in ("c", "d"):
        core.set_pose(robot, T0, 0.0, 0.0, 0.0, 0.0, 0.0)
        core.submit(robot, ref_msg(robot, f"a-{robot}", "point", (1.0, 1.0, 0.0)))
    core.tick(T0)
    core.submit("c", Cancel.decode(Cancel(goal_id="a-c", t=T0, failed="DEADLOCK").encode()))
    core.submit("d", Cancel.decode(Cancel(goal_id="a-d", t=T0).encode()))
    _, events = core.tick(T0 + 0.02)
    ended = sorted((e.goal_id, e.state.value, e.reason) for e in events)
    assert ended == [("a-c", "failed", "DEADLOCK"), ("a-d", "canceled", "CANCELED")]
    assert core.slots.phase[core.index["c"]] in (Phase.STOPPING, Phase.HOLD)
    with pytest.raises(ProtocolError) as e:
        Cancel.decode(b'{"type": "cancel", "goal_id": "a", "t": 1.0, "failed": "NO_PROGRESS"}')
    assert e.value.field == "failed"


def test_every_reference_example_is_accepted_and_bad_laws_are_invalid_references():
    core = TrackerCore(TrackerParams(tracker_id="t"))
    examples = json.loads((EXAMPLES_DIR / "reference.valid.json").read_text())
    for ex in examples:
        core.submit(ex["robot"], Reference.from_dict(ex))
    _, events = core.tick(max(ex["t0"] for ex in examples))  # start times within the tracker's bounds
    assert {e.state.value for e in events} <= {"accepted", "executing", "parking"}
    assert len([e for e in events if e.state.value == "accepted"]) == len(examples) == 4
    core.submit("x", ref_msg("x", "bad1", "park", (0, 0, 0), law={"name": "eq14", "gains": {}}))
    core.submit("x", ref_msg("x", "bad2", "park", (0, 0, 0), law={"name": "eq28", "gains": {"g1": -1.0}}))
    core.submit("x", ref_msg("x", "bad3", "point", (0, 0, 0), law={"name": "nope", "gains": {}}))
    q_bad = {  # wire-valid gains that the lq law refuses: wrong size, not symmetric, R not definite
        "bad4": ({"Q": [[1.0, 0.0], [0.0, 1.0]]}, "Q is 3x3"),
        "bad5": ({"Q": [[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "Q symmetric"),
        "bad6": ({"R": [[1.0, 0.0], [0.0, -1.0]]}, "R positive definite"),
    }
    for gid, (gains, _) in q_bad.items():
        msg = Reference.from_dict({**ref_msg("x", gid, "park", (0, 0, 0)).to_dict(),
                                   "law": {"name": "lq", "gains": gains}})
        core.submit("x", msg)
    _, events = core.tick(T0 + 0.02)
    assert [(e.goal_id, e.reason) for e in events] == [(f"bad{i}", "INVALID_REFERENCE") for i in range(1, 7)]
    assert all(e.detail for e in events)
    for e in events[3:]:
        assert q_bad[e.goal_id][1] in e.detail, e.detail


def test_lq_goal_with_explicit_q_and_r_is_tracked_to_the_goal():
    Q = [[4.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 1.0]]
    R = [[1.0, 0.0], [0.0, 0.5]]
    core = TrackerCore(TrackerParams(tracker_id="t"))
    ref = plan((0.0, 0.0, 0.0), (2.0, 0.5, 0.3))
    wire = ref_msg("a", "lq", "path", ref.goal, trajectory=ref.to_json(dt=0.1),
                   law={"name": "lq", "gains": {"Q": Q, "R": R, "v_r": 0.3, "omega_r": 0.0}})
    msg = Reference.decode(wire.encode())  # through the wire format
    assert msg.law["gains"]["Q"] == Q
    core.submit("a", msg)
    state, events, _ = run_closed_loop(core, {"a": [0.05, -0.05, 0.1]}, 60.0)
    assert [e.state.value for e in events][0] == "accepted"
    assert ("a", "succeeded") in {(e.robot, e.state.value) for e in events}, events
    assert "failed" not in {e.state.value for e in events}
    used = [law for law in core.goal_factory.law_by_id if law.name == "lq"]  # the law the goal ran with
    assert len(used) == 1 and used[0].gains["Q"] == Q and used[0].gains["R"] == R
    x, y, th = state["a"][:3]
    g = ref.goal
    assert math.hypot(x - g[0], y - g[1]) <= 0.01 and abs(kin.wrap_angle(th - g[2])) <= math.radians(1)


def test_shutdown_fails_active_goals_and_zeroes_their_commands():
    core = TrackerCore(TrackerParams(tracker_id="t"))
    core.set_pose("c", T0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.submit("c", ref_msg("c", "a", "park", (1.0, 0.0, 0.0)))
    core.tick(T0)
    send, events = core.shutdown(T0 + 0.02)
    assert [(e.goal_id, e.reason) for e in events] == [("a", "TRACKER_SHUTDOWN")]
    assert send.tolist() == [0] and core.slots.cmd_v[0] == 0.0


class LineReference:
    """Along y = y0 at v0 [m/s] until t_stop, then braking to rest over t_brake [s] (a reference that
    comes to rest, where a gain-scheduled linear law is undefined)."""

    def __init__(self, y0: float, v0: float = 0.3, t_stop: float = 0.4, t_brake: float = 0.5):
        self.y0, self.v0, self.t_stop, self.t_brake = y0, v0, t_stop, t_brake
        self.duration = t_stop + t_brake
        self.length = v0 * (t_stop + 0.5 * t_brake)

    def sample(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tau = np.clip(t - self.t_stop, 0.0, self.t_brake)
        v = np.where(t <= self.t_stop, self.v0, self.v0 * (1.0 - tau / self.t_brake))
        x = self.v0 * (np.minimum(t, self.t_stop) + tau - tau * tau / (2.0 * self.t_brake))
        a = np.where((t > self.t_stop) & (t < self.duration), -self.v0 / self.t_brake, 0.0)
        z = np.zeros_like(t)
        return RefSample(x, z + self.y0, z, v, z, a, z)


def test_a_scheduled_law_meeting_rest_fails_law_condition_for_that_cart_only():
    refs = {"stops": LineReference(0.0), "runs": LineReference(1.0, t_stop=100.0)}
    eq25 = {"name": "eq25", "gains": {}}  # no design point: the gain is scheduled on v_r

    def core_for(robots):
        core = TrackerCore(TrackerParams(tracker_id="t"), reference_from_json=lambda d: refs[d["which"]],
                           parking_factory=ParkingReference.within_limits)
        for r, which in robots:
            core.submit(r, ref_msg(r, f"g-{r}", "path", (1.0, refs[which].y0, 0.0), law=eq25,
                                   trajectory={"kind": "trajectory", "which": which}))
        return core

    both = core_for([("a", "stops"), ("b", "runs")])
    _, events, cmds = run_closed_loop(both, {"a": [0.0, 0.0, 0.0], "b": [0.0, 1.0, 0.0]}, 1.5)
    assert both.slots.law_id[0] == both.slots.law_id[1]  # one law, one call for both carts
    failed = [e for e in events if e.state.value == "failed"]
    assert [(e.robot, e.reason) for e in failed] == [("a", "LAW_CONDITION")]
    assert "v_r != 0" in failed[0].detail
    t_fail = max(t for t, r, v, _ in cmds if r == "a" and v != 0.0)  # a's last moving command
    assert 0.4 < t_fail - T0 <= 0.9 + 0.02  # during the braking, before the reference is at rest
    alone = core_for([("b", "runs")])
    _, _, cmds_b = run_closed_loop(alone, {"b": [0.0, 1.0, 0.0]}, 1.5)
    assert [c for c in cmds if c[1] == "b"] == cmds_b  # b's commands are those it gets alone


def test_a_planned_reference_from_rest_with_scheduled_eq25_fails_law_condition():
    ref = plan((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))  # starts at rest: v_r = 0 at t = 0
    core = TrackerCore(TrackerParams(tracker_id="t"))
    core.submit("c", ref_msg("c", "g", "path", ref.goal, trajectory=ref.to_json(dt=0.1),
                             law={"name": "eq25", "gains": {}}))
    core.submit("d", ref_msg("d", "h", "path", ref.goal, trajectory=ref.to_json(dt=0.1),
                             law={"name": "eq25", "gains": {"v_r": 0.3}}))  # design point: defined at rest
    _, events, _ = run_closed_loop(core, {"c": [0.0, 0.0, 0.0], "d": [0.0, 0.0, 0.0]}, 0.5)
    assert [(e.goal_id, e.reason) for e in events if e.state.value == "failed"] == [("g", "LAW_CONDITION")]
