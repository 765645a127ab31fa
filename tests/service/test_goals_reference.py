"""The service never sends a reference that starts far from now (the trackers refuse one starting more than
``ref_past_max`` before or ``ref_future_max`` after their clock).

In process: the goal pipeline's record and publish steps on a real goal log and a
:class:`~service.robots.transport.LocalTransport`.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import pytest

from service import errors
from service.api.schemas import GoalIn, TrajectorySummary
from service.goals.checks import CheckedGoal, check_goal
from service.goals.plan import Plan
from service.goals.reference import T0_FUTURE_MAX, T0_PAST_MAX
from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from wire.payloads import Reference

pytestmark = pytest.mark.unit


def _goal() -> CheckedGoal:
    return check_goal("b1", GoalIn(pose=(1.0, 1.0, 0.0), mode="point"), (0.05, 0.1))


def _plan() -> Plan:
    summary = TrajectorySummary(kind="point", plan_time=0.0, start=(0, 0, 0))
    return Plan((0.0, 0.0, 0.0), None, summary)


def _runtime(tmp_path: Path) -> Runtime:
    """A runtime not started: its goal pipeline on a real goal log, an open in-process transport."""
    transport = LocalTransport()
    transport.open()
    return Runtime(Settings(db_path=tmp_path / "g.sqlite3", map_store=tmp_path / "map"),
                   planner=InlinePlanner(), transport=transport)


# (offset from now [s], or None for the absolute start 1e12 s): ids fixed at collection (xdist compares them)
@pytest.mark.parametrize("offset", [-T0_PAST_MAX - 1.0, T0_FUTURE_MAX + 1.0, -1e9, None],
                         ids=["past", "future", "epoch", "t0=1e12"])
def test_a_reference_far_from_now_is_never_recorded(tmp_path: Path, offset: float | None):
    rt = _runtime(tmp_path)
    with pytest.raises(errors.InvalidRequest) as err:
        rt.goals.record(_goal(), _plan(), 1e12 if offset is None else time.time() + offset)
    assert err.value.field == "t0"
    assert rt.store.list()[1] == 0
    # positive control: at the bounds (a little inside) the goal is recorded with that start
    for ok in (-T0_PAST_MAX + 0.5, 0.0, T0_FUTURE_MAX - 0.5):
        rec = rt.goals.record(_goal(), _plan(), time.time() + ok)
        assert Reference.decode(rec.payload).t0 == pytest.approx(time.time() + ok, abs=0.1)
    rt.store.close()


def test_a_reference_built_earlier_is_checked_again_before_it_is_sent(tmp_path: Path):
    """A reference recorded with a fine start that is published too late (a goal that waited) is not sent:
    the goal is failed INVALID_REFERENCE and the request refused naming t0."""
    rt = _runtime(tmp_path)
    transport = rt.transport
    t_built = time.time() - T0_PAST_MAX + 0.2
    rec = rt.goals.record(_goal(), _plan(), t_built)
    time.sleep(0.4)  # now the start lies more than T0_PAST_MAX in the past
    with pytest.raises(errors.InvalidRequest) as err:
        asyncio.run(rt.goals.publish(rec))
    assert err.value.field == "t0" and transport.sent == []
    row = rt.store.get(rec.goal_id)
    assert (row["state"], row["reason"]) == ("failed", "INVALID_REFERENCE")
    # positive control: a fresh one is sent
    rec2 = rt.goals.record(_goal(), _plan(), time.time())
    asyncio.run(rt.goals.publish(rec2))
    assert [m.goal_id for _, m in transport.sent] == [rec2.goal_id]
    assert json.loads(rec2.payload)["t0"] == pytest.approx(time.time(), abs=1.0)
    rt.store.close()
