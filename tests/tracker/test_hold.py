"""Holds of the tracker core, offline: stale poses, pose jumps, a cart behind its reference, start bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tracker_offline import T0, Step, max_rates, rate_violations, ref_msg, run

from planner.api import plan
from tracker.core import TrackerCore
from tracker.params import TrackerParams
from tracker.retime import retime_remaining, warp_profile
from wire.stamps import DEFAULT_CMD_TIMEOUT

pytestmark = pytest.mark.unit

#: [m] final position error of a succeeded goal (the goal's own tolerance is tighter)
FINAL_TOL = 0.02


@pytest.fixture(scope="module")
def ref():
    return plan((0.0, 0.0, 0.0), (3.0, 0.5, 0.0))


def path_core(ref, **kw) -> TrackerCore:
    core = TrackerCore(TrackerParams(tracker_id="t", **kw))
    core.submit("c", ref_msg("c", "g", "path", ref.goal, trajectory=ref.to_json(dt=0.1)))
    return core


def final_error(r, ref) -> float:
    return math.hypot(r.state[0] - ref.goal[0], r.state[1] - ref.goal[1])


# ------------------------------------------------------------------------------------------ retime
def test_clock_ramp_goes_from_the_cart_rate_to_the_plan_within_its_bounds():
    for rate0, lam in ((0.0, 1.5), (0.3, 0.5), (1.0, 1.0), (0.9, 3.0)):
        prof = warp_profile(rate0, lam)
        _, sd, sdd = prof.evaluate(np.linspace(0.0, prof.duration, 2000))
        assert sd[0] == pytest.approx(rate0, abs=1e-12) and sd[-1] == pytest.approx(1.0, abs=1e-9)
        assert np.min(np.diff(sd)) >= -1e-12 and np.max(np.abs(sdd)) <= lam * (1 + 1e-9)


def test_retimed_remainder_starts_at_the_path_point_nearest_the_cart_at_rest(ref):
    a_max = 1.5
    for t_h in (0.5, 2.0, ref.duration / 2):
        r = ref.sample(t_h)
        cart = (float(r.x) + 0.01 * math.cos(float(r.theta)), float(r.y) + 0.01 * math.sin(float(r.theta)))
        new = retime_remaining(ref, t_h, *cart, 0.0, a_max)
        s0 = new.sample(0.0)
        assert math.hypot(s0.x - cart[0], s0.y - cart[1]) < 2e-3  # on the path, at the cart
        assert s0.v == 0.0 and new.sample(new.duration).x == pytest.approx(ref.goal[0])
        assert new.length == pytest.approx(ref.length - ref.arc_length(t_h) - 0.01, abs=3e-3)
        tau = np.linspace(0.0, new.duration, 4000)
        smp = new.sample(tau)
        assert np.max(np.abs(smp.a)) <= a_max * (1 + 1e-6)  # the ramp stays within a_max
        assert np.max(np.abs(np.diff(smp.x))) < 2 * ref.limits.v_max * (tau[1] - tau[0])  # continuous
        stops = np.flatnonzero(np.abs(smp.v[1:-1]) < 1e-6)  # no added rest: only where the plan rests
        base_rest = np.abs(ref.sample(new.clock(tau[1:-1][stops])[0]).v) < 1e-6
        assert np.all(base_rest)
        assert new.duration > ref.duration - t_h  # from rest: longer than the rest of the plan ...
        assert new.duration < ref.duration - t_h + 2.0  # ... by less than the clock ramp
    end = retime_remaining(ref, ref.duration, *ref.goal[:2], 0.0, a_max)
    assert end.duration == 0.0 and end.sample(0.0).x == pytest.approx(ref.goal[0])


# ------------------------------------------------------------------------------------- pose stale
def frozen(t_from: float, t_to: float):
    """A sim frozen (SIGSTOP) in [t_from, t_to): no pose, no motion."""
    return lambda t: Step(publish=False, moves=False) if t_from <= t < t_to else Step()


def test_a_one_second_pose_outage_holds_the_goal_and_it_succeeds_with_no_jump(ref):
    core = path_core(ref)
    p = core.p
    dt = 1.0 / p.rate
    r = run(core, "c", (0.0, 0.0, 0.0), ref.duration + 8.0, frozen(2.0, 3.0))
    assert r.ends() == [("succeeded", None)], r.events
    assert final_error(r, ref) < FINAL_TOL
    t = np.array([c[0] for c in r.cmds]) - T0
    held = [h is not None for h in r.held]
    held_t = t[held]
    # held from the first tick past the pose timeout to the first tick with a fresh pose
    assert held_t[0] == pytest.approx(2.0 + p.pose_timeout, abs=dt + 1e-9)
    assert held_t[-1] == pytest.approx(3.0 - dt, abs=dt + 1e-9)
    assert {h["reason"] for h in r.held if h} == {"POSE_STALE"}
    assert all(c[1] == 0.0 and c[2] == 0.0 and c[3] for c, h in zip(r.cmds, held, strict=True) if h)
    # the reference clock is paused while held
    t_ref = np.array(r.t_ref)[held]
    assert np.ptp(t_ref) < 1e-9
    # no jump at the hold's end; the only jump is the zero at the hold's start (pose unknown)
    after = [c for c in r.cmds if c[0] - T0 >= 3.0 - dt]
    assert rate_violations(after, dt, p.a_max, p.alpha_max) == []
    # resume latency: the first moving command follows the first fresh pose at once
    first_move = next(c[0] - T0 for c in r.cmds if c[0] - T0 >= 3.0 and abs(c[1]) > 0)
    assert first_move <= 3.0 + 2 * dt
    assert core.goal_factory is not None and r.held[-1] is None


def test_past_the_grace_the_goal_fails_pose_stale(ref):
    core = path_core(ref, hold_grace=3.0)
    r = run(core, "c", (0.0, 0.0, 0.0), 10.0, frozen(2.0, 7.0))
    assert r.ends() == [("failed", "POSE_STALE")]
    fail_t = next(e for e in r.events if e.state.value == "failed")
    assert "hold_grace" in fail_t.detail
    # control: the same outage within the grace succeeds (previous test), and here the cart stays stopped
    assert all(c[1] == 0.0 for c in r.cmds if c[0] - T0 >= 2.0 + core.p.pose_timeout)


# -------------------------------------------------------------------------------------- tick gap
def stalled(t_from: float, t_to: float):
    """The tracker stopped (SIGSTOP) in [t_from, t_to): no tick, no pose received; the cart runs on its
    last command until the command expires, then stands."""
    return lambda t: Step(ticks=False, publish=False) if t_from <= t < t_to else Step()


def _nearest(ref, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance [m], planned time [s]) of the path point nearest each point of ``xy`` (N, 2), the path
    sampled every 5 ms."""
    tt = np.linspace(0.0, ref.duration, int(ref.duration / 0.005))
    s = ref.sample(tt)
    d = np.hypot(*(xy[:, None, :] - np.column_stack([s.x, s.y])[None, :, :]).transpose(2, 0, 1))
    return d.min(axis=1), tt[d.argmin(axis=1)]


def test_a_gap_in_the_ticks_pauses_the_reference_and_re_times_it_from_the_cart(ref):
    """The tracker is stopped for 8 s, 2 s into a 7.6 s path: its reference clock pauses for the gap (no
    jump to the path's end, no parking run straight to the goal); it resumes, re-timed, at the path point
    nearest the cart, from the cart's measured speed, and the cart follows the path to the goal."""
    core = path_core(ref)
    p = core.p
    dt = 1.0 / p.rate
    t_stop, t_cont = 2.0, 10.0
    r = run(core, "c", (0.0, 0.0, 0.0), t_cont + ref.duration + 6.0, stalled(t_stop, t_cont))
    t = np.array([c[0] for c in r.cmds]) - T0
    before = int(np.flatnonzero(t < t_stop)[-1])
    after = before + 1
    assert t[after] == pytest.approx(t_cont)
    # the reference clock did not run on through the gap (8 s on is past the path's end): its point after
    # the gap is at most the command timeout (the cart's run on its last command) further along the plan
    _, (tau_before, tau_after) = _nearest(ref, np.array([r.ref_xy[before], r.ref_xy[after]]))
    assert tau_after - tau_before < DEFAULT_CMD_TIMEOUT + 2 * dt, (tau_before, tau_after)
    assert core.tick_gaps == 1
    # re-timed from where the cart stands (it ran on its last command for the command timeout)
    cart = np.array([(x, y) for tt, x, y in r.path if tt - T0 == pytest.approx(t_cont)][0])
    moved = float(np.hypot(*(cart - np.array(r.path[int(round(t_stop / dt))][1:]))))
    assert moved > 0.05  # positive control: the cart did move on after the last tick
    ref_after = np.array(r.ref_xy[after:])
    cart_after = np.array([(x, y) for tt, x, y in r.path if tt - T0 >= t_cont - 1e-9])[: len(ref_after)]
    chase = np.hypot(*(ref_after - cart_after).T)
    assert chase[0] < 0.02, chase[0]  # the reference restarts at the cart
    assert chase.max() < p.reservation_margin, chase.max()  # and never runs away from it
    print(f"tick gap 8 s: reference advanced {tau_after - tau_before:.3f} s of plan over it, cart ran on "
          f"{moved:.3f} m, reference-cart distance after it {chase[0]:.4f} m first, {chase.max():.4f} m max")
    assert not any(e.state.value == "parking" for e in r.events)  # never a parking run to the goal
    off, _ = _nearest(ref, np.array([(x, y) for tt, x, y in r.path if tt - T0 >= t_cont]))
    assert off.max() < 0.05, off.max()  # the cart follows the path, not a straight line
    print(f"tick gap 8 s: cart at most {off.max():.4f} m off the planned path after it")
    assert r.ends() == [("succeeded", None)], r.events
    assert final_error(r, ref) < FINAL_TOL
    assert rate_violations(r.cmds[after:], dt, p.a_max, p.alpha_max) == []  # from the measured speed
    # positive control: a gap within the limit is not one; the reference runs on as the cart did
    short = path_core(ref)
    gap = short.holds.gap_limit - 2 * dt
    rs = run(short, "c", (0.0, 0.0, 0.0), t_stop + 1.0, stalled(t_stop, t_stop + gap))
    ts = np.array([c[0] for c in rs.cmds]) - T0
    b = int(np.flatnonzero(ts < t_stop)[-1])
    assert short.tick_gaps == 0 and rs.t_ref[b + 1] - rs.t_ref[b] == pytest.approx(ts[b + 1] - ts[b])


def test_a_goal_received_during_a_gap_in_the_ticks_starts_from_its_start(ref):
    """A path goal is sent (t0 = then) while the tracker is stopped; taken 6 s later, after the gap, it is
    not refused as started too long ago (ref_past_max, 5 s: the gap does not count) and its reference starts
    at its start, where the cart stands, not 6 s along the path."""
    core = TrackerCore(TrackerParams(tracker_id="t"))
    p = core.p
    dt = 1.0 / p.rate
    sent, t_cont = 2.0, 8.0
    assert t_cont - sent > p.ref_past_max
    msg = ref_msg("c", "g", "path", ref.goal, t0=T0 + sent, trajectory=ref.to_json(dt=0.1))
    r = run(core, "c", (0.0, 0.0, 0.0), t_cont + ref.duration + 5.0, stalled(1.0, t_cont),
            at={sent: lambda: core.submit("c", msg)})
    t = np.array([c[0] for c in r.cmds]) - T0
    first = int(np.flatnonzero(t >= t_cont)[0])
    assert t[first] == pytest.approx(t_cont)
    assert r.ends() != [("failed", "INVALID_REFERENCE")], r.events
    assert r.t_ref[first] < 2 * dt, r.t_ref[first]  # 6 s along its path (the gap after t0) on the old code
    off, _ = _nearest(ref, np.array([(x, y) for tt, x, y in r.path if tt - T0 >= t_cont]))
    print(f"goal sent in a tick gap: reference time {r.t_ref[first]:.3f} s when taken, cart at most "
          f"{off.max():.4f} m off its path")
    assert off.max() < 0.05, off.max()
    assert r.ends() == [("succeeded", None)], r.events


# -------------------------------------------------------------------------------------- pose jump
def test_poses_100_m_off_for_1_5_s_hold_the_cart_and_it_resumes_on_plausible_poses(ref):
    core = path_core(ref)
    p = core.p
    dt = 1.0 / p.rate

    def script(t):
        return Step(offset=(100.0, 0.0)) if 2.0 <= t < 3.5 else Step()

    r = run(core, "c", (0.0, 0.0, 0.0), ref.duration + 8.0, script)
    assert r.ends() == [("succeeded", None)], r.events
    assert final_error(r, ref) < FINAL_TOL
    reasons = [h["reason"] if h else None for h in r.held]
    t = np.array([c[0] for c in r.cmds]) - T0
    jump = np.array([x == "POSE_JUMP" for x in reasons])
    assert jump.any() and t[jump][0] == pytest.approx(2.0, abs=1e-9)
    # resumes after pose_jump_resume plausible poses
    assert t[jump][-1] == pytest.approx(3.5 + (p.pose_jump_resume - 1) * dt, abs=dt + 1e-9)
    assert all(c[1] == 0.0 for c, j in zip(r.cmds, jump, strict=True) if j)
    assert max(abs(c[1]) for c in r.cmds if 2.0 <= c[0] - T0 < 3.5) == 0.0  # never v_max on junk
    assert core.poses_implausible == 75
    assert rate_violations([c for c in r.cmds if c[0] - T0 >= 3.5], dt, p.a_max, p.alpha_max) == []
    # positive control: with a margin wider than the jump the junk is taken and the cart is driven
    wide = path_core(ref, pose_jump_margin=1000.0)
    rw = run(wide, "c", (0.0, 0.0, 0.0), 4.0, script)
    junk = [c for c in rw.cmds if 2.0 <= c[0] - T0 < 3.5]
    assert max(max(abs(c[1]) / p.v_max, abs(c[2]) / p.omega_max) for c in junk) >= 0.9  # saturated


def test_an_out_of_bounds_pose_is_not_used_and_jumping_too_long_fails_pose_jump(ref):
    core = path_core(ref, hold_grace=1.0)
    r = run(core, "c", (0.0, 0.0, 0.0), 5.0, lambda t: Step(offset=(1e308, 0.0)) if t >= 1.0 else Step())
    assert r.ends() == [("failed", "POSE_JUMP")]
    assert all(math.isfinite(c[1]) for c in r.cmds)
    assert abs(float(core.slots.px[core.index["c"]])) < 10.0  # 1e308 never stored


def test_an_idle_cart_is_relocalised_at_once():
    core = TrackerCore(TrackerParams(tracker_id="t"))
    core.set_pose("c", T0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.tick(T0)
    core.set_pose("c", T0 + 0.02, 50.0, 0.0, 0.0, 0.0, 0.0)
    core.tick(T0 + 0.02)
    assert float(core.slots.px[core.index["c"]]) == 50.0 and core.poses_implausible == 0


# ----------------------------------------------------------------------------------------- behind
def test_a_blocked_cart_is_held_behind_then_catches_up_resumes_and_succeeds(ref):
    core = path_core(ref)
    p = core.p
    dt = 1.0 / p.rate
    r = run(core, "c", (0.0, 0.0, 0.0), ref.duration + 10.0,
            lambda t: Step(moves=False) if 2.0 <= t < 3.0 else Step())
    assert r.ends() == [("succeeded", None)], r.events
    assert final_error(r, ref) < FINAL_TOL
    behind = [h for h in r.held if h and h["reason"] == "BEHIND"]
    assert behind, "never held BEHIND"
    t_hold = next(c[0] - T0 for c, h in zip(r.cmds, r.held, strict=True) if h)
    assert 2.0 < t_hold < 2.5  # at ~0.5 m/s the lag passes 0.10 m within 0.25 s
    held = np.array([h is not None for h in r.held])
    assert np.ptp(np.array(r.t_ref)[held]) < 1e-9  # the reference clock paused
    assert behind[-1]["duration"] > 0.5 and behind[-1]["total"] >= behind[-1]["duration"]
    assert rate_violations(r.cmds, dt, p.a_max, p.alpha_max) == []  # catch-up and resume: no jump


def test_a_cart_on_its_reference_is_never_held_behind(ref):
    core = path_core(ref)
    r = run(core, "c", (0.0, 0.0, 0.0), ref.duration + 5.0)
    assert r.ends() == [("succeeded", None)] and all(h is None for h in r.held)
    # positive control: a cart doing 60 % of its command falls behind and is held
    slow = path_core(ref)
    rs = run(slow, "c", (0.0, 0.0, 0.0), ref.duration, lambda t: Step(speed=0.6))
    assert any(h and h["reason"] == "BEHIND" for h in rs.held)


# ----------------------------------------------------------------------------------- start bounds
@pytest.mark.parametrize(("dt0", "ok"), [(-6.0, False), (-4.0, True), (59.0, True), (61.0, False),
                                         (1e12, False)])
def test_references_starting_too_far_from_now_are_invalid_naming_t0(ref, dt0, ok):
    core = TrackerCore(TrackerParams(tracker_id="t"))
    core.set_pose("c", T0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.submit("c", ref_msg("c", "run", "point", (1.0, 0.0, 0.0)))
    core.tick(T0)
    core.submit("c", ref_msg("c", "g", "path", ref.goal, t0=T0 + dt0, trajectory=ref.to_json(dt=0.1)))
    _, events = core.tick(T0 + 0.02)
    got = [(e.goal_id, e.state.value, e.reason) for e in events]
    if ok:
        assert ("g", "accepted", None) in got and ("run", "preempted", "PREEMPTED") in got
    else:
        assert got == [("g", "failed", "INVALID_REFERENCE")]
        assert "t0 = " in events[0].detail
        assert core.telemetry_state(core.index["c"]) == ("executing", "run")  # the running goal goes on


def test_max_rates_helper_sees_a_jump():
    """Positive control of the pair check used above: a jump from 0.5 m/s to rest in one tick is caught."""
    cmds = [(0.0, 0.502, 0.0, True), (0.02, -0.018, 0.0, True)]
    assert rate_violations(cmds, 0.02, 1.5, 6.0) and max_rates(cmds, 0.02)[0] == pytest.approx(26.0)


def test_telemetry_carries_the_hold_and_refuses_an_unknown_hold_reason(ref):
    import json

    from tracker.payloads import telemetry_payload
    from wire.errors import ProtocolError
    from wire.payloads import Telemetry
    from wire.schema import validate_schema

    core = path_core(ref)
    run(core, "c", (0.0, 0.0, 0.0), 1.0, frozen(0.5, 2.0))
    now = T0 + 1.0
    tel = Telemetry.decode(telemetry_payload(core, core.index["c"], now, "t"))
    assert tel.state == "executing" and tel.held["reason"] == "POSE_STALE"
    assert tel.held["duration"] == pytest.approx(1.0 - 0.5 - core.p.pose_timeout, abs=0.03)
    validate_schema("telemetry", json.loads(tel.encode()))
    bad = {**tel.to_dict(), "held": {**tel.held, "reason": "NAPPING"}}
    with pytest.raises(ProtocolError):
        Telemetry.from_dict(bad)
    with pytest.raises(ProtocolError):
        validate_schema("telemetry", bad)
    # control: a cart that is not held has no hold in its telemetry
    free = path_core(ref)
    run(free, "c", (0.0, 0.0, 0.0), 1.0)
    assert Telemetry.decode(telemetry_payload(free, 0, now, "t")).held is None
