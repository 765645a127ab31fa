"""The shipped warehouse floor and its stations file (refcart.stations), in process.

- the stations file reads, names the map, and the generator (scripts/warehouse_map.py) writes exactly
  the shipped files;
- every station is a collision-free footprint on the map, and two carts resting at any two stations keep
  their reservations apart (footprint radius plus the schedule's tracking margin each), so a full floor of
  resting carts is not a collision;
- the start stations of N carts are distinct, spread over the floor for a few carts, every station for as
  many carts as stations; more carts than stations is refused;
- malformed files are refused with a one-line message naming the field.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from harness import ROOT
from planner.maps.map import load_map
from refcart.stations import StationsInvalid, load_stations, start_stations
from traffic.reservations import TRACKING_MARGIN

pytestmark = pytest.mark.unit

STATIONS = ROOT / "examples" / "maps" / "warehouse-aisles.stations.json"
RADIUS = 0.25  # [m] the floor's footprint


def test_shipped_floor_is_what_the_generator_writes(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("warehouse_map", ROOT / "scripts" / "warehouse_map.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--out-dir", str(tmp_path)]) == 0
    for name in ("warehouse-aisles.json", "warehouse-aisles.stations.json"):
        assert (tmp_path / name).read_text() == (ROOT / "examples" / "maps" / name).read_text(), name


def test_every_station_is_free_and_resting_carts_stay_apart():
    floor = load_stations(STATIONS)
    assert floor.map_path == STATIONS.parent / "warehouse-aisles.json" and len(floor.stations) >= 100
    m = load_map(floor.map_path)
    poses = np.array([s.pose for s in floor.stations])
    assert m.is_valid(poses[:, 0], poses[:, 1], poses[:, 2]).all()
    gaps = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
    np.fill_diagonal(gaps, np.inf)
    assert gaps.min() >= 2 * (RADIUS + TRACKING_MARGIN), gaps.min()
    # positive control of the map check: a pose inside a rack is not free
    assert not m.is_valid(np.array([6.0]), np.array([3.1]), np.array([0.0])).any()
    assert all(-math.pi < s.pose[2] <= math.pi for s in floor.stations)


def test_start_stations_are_distinct_and_spread():
    stations = load_stations(STATIONS).stations
    for n in (1, 10, 100, len(stations)):
        starts = start_stations(stations, n)
        assert len({s.name for s in starts}) == n
    ys = [s.pose[1] for s in start_stations(stations, 10)]
    assert max(ys) - min(ys) > 15.0  # ten carts over the whole floor, not in one aisle
    with pytest.raises(StationsInvalid, match="127 carts but only 126 stations"):
        start_stations(stations, len(stations) + 1)


@pytest.mark.parametrize(("doc", "message"), [
    ("not json", "not JSON"),
    ([], "must be an object"),
    ({"stations": []}, "stations must be a list of 1"),
    ({"stations": [{"name": "a", "pose": [0, 0]}]}, r"stations\[0\].pose"),
    ({"stations": [{"name": "a", "pose": [0, 0, float("nan")]}]}, r"stations\[0\].pose"),
    ({"stations": [{"name": "", "pose": [0, 0, 0]}]}, r"stations\[0\].name"),
    ({"stations": [{"name": "a", "pose": [0, 0, 0], "x": 1}]}, r"stations\[0\] must be"),
    ({"stations": [{"name": "a", "pose": [0, 0, 0]}, {"name": "a", "pose": [1, 0, 0]}]}, "'a' appears twice"),
    ({"stations": [{"name": "a", "pose": [0, 0, 0]}], "map": 3}, "map must be a file name"),
    ({"stations": [{"name": "a", "pose": [0, 0, 0]}], "extra": 1}, "must be an object with stations"),
])
def test_malformed_stations_files_are_refused_naming_the_field(tmp_path, doc, message):
    path = tmp_path / "s.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(StationsInvalid, match=message) as info:
        load_stations(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_a_missing_file_is_refused(tmp_path):
    with pytest.raises(StationsInvalid, match="cannot be read"):
        load_stations(tmp_path / "none.json")
