"""tracker.slots: the per-cart arrays (declared columns, fill values, growth that keeps the slots)."""

from __future__ import annotations

import math
import typing

import numpy as np
import pytest

from tracker.slots import Phase, SlotTable

pytestmark = pytest.mark.unit


def test_every_column_is_declared_with_its_dtype_and_fill():
    t = SlotTable(4)
    cols = SlotTable.columns()
    assert {"px", "pt", "phase", "cmd_v", "seq", "goals", "goal_json"} <= set(cols)
    hints = typing.get_type_hints(SlotTable)
    for name in cols:
        a = getattr(t, name)
        assert isinstance(a, np.ndarray) and a.shape == (4,), name
        # the annotation says the dtype the column has: NDArray[np.float64] etc.
        (annotated,) = typing.get_args(typing.get_args(hints[name])[1])
        assert np.dtype(annotated) == a.dtype, name
    assert t.pt.dtype == np.float64 and np.all(t.pt == -math.inf)
    assert t.phase.dtype == np.int8 and np.all(t.phase == Phase.IDLE)
    assert t.seq.dtype == np.int64 and t.law_id.dtype == np.int32 and np.all(t.law_id == -1)
    assert np.all(np.isnan(t.g0)) and np.all(t.best_g == math.inf)
    assert t.goals.dtype == object and all(g is None for g in t.goals)
    assert list(t.goal_json) == ["null"] * 4


def test_add_gives_stable_slots_and_growth_keeps_every_value():
    t = SlotTable(2)
    assert [t.add(r) for r in ("a", "b", "a")] == [0, 1, 0]
    t.px[:2] = [1.5, -2.5]
    t.phase[1] = Phase.TRACK
    t.goals[0] = "goal-of-a"
    t.seq[:2] = [7, 9]
    assert t.size == 2
    assert t.add("c") == 2  # full: every column doubles
    assert t.size == 4 and all(getattr(t, c).shape == (4,) for c in SlotTable.columns())
    assert t.px[:2].tolist() == [1.5, -2.5] and t.seq[:2].tolist() == [7, 9]
    assert t.phase[1] == Phase.TRACK and t.goals[0] == "goal-of-a"
    assert t.px[2] == 0.0 and t.pt[2] == -math.inf and t.goals[2] is None  # new slots at their fill
    assert t.robots == ["a", "b", "c"] and t.index == {"a": 0, "b": 1, "c": 2}
    t.grow(3)  # never shrinks
    assert t.size == 4


def test_capacity_must_be_positive():
    with pytest.raises(ValueError, match="capacity"):
        SlotTable(0)
    assert SlotTable(1).size == 1


def test_a_freed_slot_is_reset_reused_lowest_first_and_trailing_ones_trimmed():
    t = SlotTable(4)
    for r in ("a", "b", "c", "d"):
        t.add(r)
    t.px[1], t.pt[1], t.phase[1], t.goals[1], t.seq[1] = 3.0, 10.0, Phase.TRACK, "goal-of-b", 5
    v0 = t.version
    assert t.free("b") == 1 and t.free("b") == -1 and t.free("zz") == -1
    assert t.version > v0 and t.robots == ["a", "", "c", "d"] and "b" not in t.index and t.live == 3
    assert t.px[1] == 0.0 and t.pt[1] == -math.inf and t.phase[1] == Phase.IDLE  # every column at its fill
    assert t.goals[1] is None and t.seq[1] == 0 and t.goal_json[1] == "null"
    t.free("c")
    assert t.add("e") == 1 and t.add("f") == 2  # the lowest free slot first
    assert t.add("g") == 4 and t.size == 8  # no free slot left: appended (grown)
    for r in ("d", "g"):
        t.free(r)
    assert t.robots == ["a", "e", "f"] and t.add("h") == 3  # trailing free slots trimmed off
    for k in range(100):  # robots come and go: the table stays as large as the most present at once
        t.add(f"x{k}")
        t.free(f"x{k}")
    assert len(t.robots) == 4 and t.size == 8 and t.live == 4
