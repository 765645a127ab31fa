"""tracker.params: every default in one dataclass, each field validated with its unit and bound."""

from __future__ import annotations

import math

import pytest

from control.cart import DEFAULT_CART
from tracker.params import TrackerParams, numeric_fields

pytestmark = pytest.mark.unit


def test_cart_defaults_come_from_the_cart_and_every_numeric_field_is_documented():
    p = TrackerParams(tracker_id="t")
    assert (p.wheel_radius, p.half_axle, p.max_wheel_speed) == (
        DEFAULT_CART.wheel_radius, DEFAULT_CART.half_axle, DEFAULT_CART.max_wheel_speed)
    names = [f.name for f in numeric_fields()]
    assert {"rate", "pose_timeout", "stop_hold", "stats_window", "max_wheel_speed"} <= set(names)
    assert "predict" not in names and "tracker_id" not in names
    assert all(f.metadata["help"] for f in numeric_fields())


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("rate", 0.0, "rate must be a finite number > 0"),
    ("v_max", math.inf, "v_max must be a finite number > 0"),
    ("pose_timeout", True, "pose_timeout must be"),
    ("stop_hold", -0.1, "stop_hold must be a finite number >= 0"),
    ("stats_window", 0, "stats_window must be an integer >= 1"),
    ("stats_window", 10.0, "stats_window must be an integer >= 1"),
    ("tracking_law", {"name": "eq14", "gains": {}}, "not a tracking law"),
    ("point_law", {"name": "eq28", "gains": {}}, "not a point law"),
    ("rt_priority", -1, "rt_priority must be an integer >= 0"),
    ("rt_priority", 100, "rt_priority must be at most 99"),
])
def test_bad_values_are_refused_naming_the_field(field, value, needle):
    with pytest.raises(ValueError, match=needle):
        TrackerParams(tracker_id="t", **{field: value})


def test_bounds_are_inclusive_where_documented():
    p = TrackerParams(tracker_id="t", stop_hold=0.0, stats_window=1, rt_priority=99)
    assert p.stop_hold == 0.0 and p.stats_window == 1 and p.rt_priority == 99


def test_default_tracker_id_names_neither_the_host_nor_the_process():
    import os
    import socket

    from tracker.params import TrackerParams, default_tracker_id

    ids = {default_tracker_id() for _ in range(50)}
    assert len(ids) == 50  # distinct per call (per process in practice)
    host = "".join(c if c.isalnum() or c in "_.-" else "-" for c in socket.gethostname())
    for tid in ids:
        assert tid.startswith("tracker-") and len(tid) == 16 and int(tid[8:], 16) >= 0, tid
        assert tid != f"tracker-{host[:24]}-{os.getpid()}"  # the old form
    assert TrackerParams().tracker_id.startswith("tracker-")  # the params use it
