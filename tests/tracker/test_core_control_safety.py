"""Every goal change starts from the last command: preempt, cancel, park switch within a_max, alpha_max."""

from __future__ import annotations

import pytest
from tracker_offline import T0, max_rates, rate_violations, ref_msg, run

from planner.api import plan
from tracker.core import TrackerCore
from tracker.params import TrackerParams
from wire.payloads import Cancel

pytestmark = pytest.mark.unit

#: relative slack on the rate bounds (floating point only)
EPS = 1e-9


@pytest.fixture(scope="module")
def ref():
    return plan((0.0, 0.0, 0.0), (4.0, 0.0, 0.0))


def cruising(ref) -> TrackerCore:
    core = TrackerCore(TrackerParams(tracker_id="t"))
    core.submit("c", ref_msg("c", "g1", "path", ref.goal, trajectory=ref.to_json(dt=0.1)))
    return core


def speed_at(r, t: float) -> float:
    return next(c[1] for c in r.cmds if c[0] - T0 >= t)


@pytest.mark.parametrize("second", ["point-behind", "park-behind", "path-back", "path-left"])
def test_a_preemption_at_cruise_speed_is_rate_limited_from_the_last_command(ref, second):
    core = cruising(ref)
    p = core.p
    dt = 1.0 / p.rate
    back = plan((2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    left = plan((2.0, 0.0, 0.0), (2.5, 1.5, 1.57))
    msgs = {"point-behind": ref_msg("c", "g2", "point", (-1.0, 0.5, 0.0)),
            "park-behind": ref_msg("c", "g2", "park", (0.5, 0.0, 0.0)),
            "path-back": ref_msg("c", "g2", "path", back.goal, trajectory=back.to_json(dt=0.1)),
            "path-left": ref_msg("c", "g2", "path", left.goal, trajectory=left.to_json(dt=0.1))}

    def preempt():
        msg = msgs[second]
        core.submit("c", ref_msg("c", "g2", msg.mode, msg.goal, t0=T0 + 3.0, trajectory=msg.trajectory))

    r = run(core, "c", (0.0, 0.0, 0.0), 6.0, at={3.0: preempt})
    assert speed_at(r, 2.98) > 0.3  # really at cruise speed when the new goal arrives
    assert ("preempted", "PREEMPTED") in r.ends()
    assert rate_violations(r.cmds, dt, p.a_max, p.alpha_max, EPS) == []
    av, aw = max_rates(r.cmds, dt)
    assert av <= p.a_max * (1 + EPS) and aw <= p.alpha_max * (1 + EPS)


def test_a_cancel_at_cruise_speed_stops_within_the_limits(ref):
    core = cruising(ref)
    p = core.p
    dt = 1.0 / p.rate
    r = run(core, "c", (0.0, 0.0, 0.0), 5.0, at={3.0: lambda: core.submit("c", Cancel(goal_id=None, t=T0))})
    assert speed_at(r, 2.98) > 0.3 and ("canceled", "CANCELED") in r.ends()
    assert rate_violations(r.cmds, dt, p.a_max, p.alpha_max, EPS) == []
    assert r.cmds[-1][1] == 0.0  # at rest at the end
    stop = [c for c in r.cmds if c[0] - T0 >= 3.0 and c[1] == 0.0]
    assert stop and stop[0][0] - T0 <= 3.0 + speed_at(r, 2.98) / p.a_max + 2 * dt  # as fast as a_max allows


def test_the_switch_from_path_to_parking_is_rate_limited(ref):
    core = TrackerCore(TrackerParams(tracker_id="t"))
    tight = plan((0.0, 0.0, 0.0), (2.0, 0.5, 0.3))
    core.submit("c", ref_msg("c", "g", "path", tight.goal, trajectory=tight.to_json(dt=0.1),
                             tolerance=(0.002, 0.005)))
    p = core.p
    dt = 1.0 / p.rate
    r = run(core, "c", (0.03, -0.04, 0.1), tight.duration + 20.0)
    states = [e.state.value for e in r.events]
    assert "parking" in states[2:], states  # the path ended out of tolerance: the park switch happened
    assert ("succeeded", None) in r.ends()
    switch = next(e for e in r.events[2:] if e.state.value == "parking")
    assert "end of path" in switch.detail
    assert rate_violations(r.cmds, dt, p.a_max, p.alpha_max, EPS) == []


def test_positive_control_zeroing_on_preempt_would_be_caught(ref):
    """The same run with the command zeroed when a goal is preempted violates a_max (the check can fail)."""
    core = cruising(ref)
    p = core.p
    dt = 1.0 / p.rate
    old = core._finish

    def zeroing_finish(*a, keep_cmd=False, **kw):
        return old(*a, keep_cmd=False, **kw)

    core._finish = zeroing_finish
    r = run(core, "c", (0.0, 0.0, 0.0), 4.0,
            at={3.0: lambda: core.submit("c", ref_msg("c", "g2", "point", (-1.0, 0.5, 0.0), t0=T0 + 3.0))})
    assert rate_violations(r.cmds, dt, p.a_max, p.alpha_max, EPS)
    assert max_rates(r.cmds, dt)[0] > 10 * p.a_max
