"""tracker.goals: the goal factory (laws and d from the catalogue, law cache, parking, path tables)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control import catalogue
from planner.api import plan
from planner.reference.parking import ParkingReference
from tracker.goals import PARK_MIN_AMPLITUDE, PARK_SHRINK_GAIN, GoalFactory
from tracker.params import DEFAULT_POINT_LAW, DEFAULT_TRACKING_LAW
from tracker.refbank import RefBank
from wire.errors import ProtocolError
from wire.payloads import DEFAULT_PARK, Reference
from wire.states import Mode

pytestmark = pytest.mark.unit

T0 = 1_000_000.0  # [s]


def factory(park_amplitude: float = 0.3) -> GoalFactory:
    return GoalFactory(dict(DEFAULT_TRACKING_LAW), dict(DEFAULT_POINT_LAW), park_amplitude, RefBank(4),
                       clock=lambda: T0 + 2.0)


def ref(mode: str, goal=(1.0, 0.0, 0.0), robot: str = "c", **kw) -> Reference:
    return Reference(goal_id=f"g-{mode}", robot=robot, mode=mode, t0=T0, goal=tuple(goal), **kw)


@pytest.mark.parametrize(("mode", "law", "d"), [
    ("point", None, catalogue.default_d("eq14")),  # the tracker's default point law at its default d
    ("park", None, 0.0),
    ("point", {"name": "eq13", "gains": {}}, 0.0),  # eq13's own d (it needs d = 0)
    ("point", {"name": "eq14", "gains": {}}, catalogue.DEFAULT_POINT_D),
    ("park", {"name": "eq26", "gains": {}}, catalogue.DEFAULT_TRACKING_D),
])
def test_law_and_d_come_from_the_params_and_the_catalogue(mode, law, d):
    g = factory().make("c", ref(mode, law=law))
    want = law["name"] if law else (DEFAULT_POINT_LAW if mode == "point" else DEFAULT_TRACKING_LAW)["name"]
    assert g.law.name == want and g.d == d and g.law.d == d
    if law is None:
        defaults = DEFAULT_POINT_LAW if mode == "point" else DEFAULT_TRACKING_LAW
        assert all(g.law.gains[k] == v for k, v in defaults["gains"].items())


def test_an_explicit_d_wins_and_the_law_cache_shares_equal_laws():
    f = factory()
    a = f.make("c", ref("point", d=0.35))
    b = f.make("c", ref("point", d=0.35))
    c = f.make("c", ref("point", d=0.1))
    e = f.make("c", ref("point", d=0.35, law={"name": "eq14", "gains": {"k1": 2.0}}))
    assert a.d == 0.35 and c.d == 0.1
    assert a.law_id == b.law_id and a.law is b.law  # one object: one law call for both carts
    assert len({a.law_id, c.law_id, e.law_id}) == 3
    assert [f.law_by_id[g.law_id] for g in (a, c, e)] == [a.law, c.law, e.law]


def test_bad_references_raise_the_errors_the_core_turns_into_invalid_reference():
    f = factory()
    with pytest.raises(ProtocolError, match="robot"):
        f.make("other", ref("point"))
    with pytest.raises(ProtocolError, match="law.name"):
        f.make("c", ref("park", law={"name": "eq14", "gains": {}}))  # a point law for a park goal
    with pytest.raises(ValueError, match="d != 0"):  # LawConditionError is a ValueError
        f.make("c", ref("point", d=0.0, law={"name": "eq14", "gains": {}}))
    assert f.make("c", ref("point", d=0.0, law={"name": "eq13", "gains": {}})).d == 0.0  # positive control


def test_park_parameters_merge_defaults_params_and_the_reference():
    f = factory(park_amplitude=0.2)
    g = f.make("c", ref("park"))
    assert g.park == {**DEFAULT_PARK, "amplitude": 0.2}
    assert isinstance(g.ref, ParkingReference) and g.ref.amplitude == 0.2 and g.ref.shrink
    assert g.ref.shrink_gain == PARK_SHRINK_GAIN and g.ref.min_amplitude == PARK_MIN_AMPLITUDE
    h = f.make("c", ref("park", park={"amplitude": 0.25, "period": 8.0, "shrink": False}))
    assert (h.ref.amplitude, h.ref.period, h.ref.shrink) == (0.25, 8.0, False)
    assert h.duration == math.inf and h.s_t is None


def test_a_path_goal_has_its_planner_reference_arc_table_and_first_window():
    p = plan((0.0, 0.0, 0.0), (2.0, 1.0, 1.57))
    f = factory()
    g = f.make("c", ref("path", p.goal, trajectory=p.to_json(dt=0.1)))
    assert g.mode == Mode.PATH and g.duration == pytest.approx(p.duration, rel=1e-6)
    assert g.s_t[0] == 0.0 and g.s_t[-1] == pytest.approx(g.duration)
    assert np.all(np.diff(g.s_s) >= 0) and g.s_s[-1] == pytest.approx(g.length, rel=0.02)
    t_from, window = g.window
    assert t_from < 2.0  # the clock says 2 s after t0: the window starts before now
    want = g.ref.sample(t_from + f.bank.offsets)
    assert np.array_equal(window.x, want.x) and np.array_equal(window.v, want.v)
    assert f.make("c", ref("point")).window is None  # a point goal has no reference to sample
