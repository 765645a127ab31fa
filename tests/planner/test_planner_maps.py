"""Maps: JSON and ROS map_server loading, footprints, conservative clearance field."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from planner.errors import InvalidInput
from planner.maps.footprint import Footprint
from planner.maps.map import load_map, map_from_dict

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "maps"


def _exact_distance(px, py, polygons, circles):
    """Exact distance from points to the obstacles (0 inside), brute force for the test."""
    from matplotlib.path import Path as MplPath

    d = np.full(px.shape, np.inf)
    pts = np.column_stack([px, py])
    for poly in polygons:
        inside = MplPath(poly).contains_points(pts)
        for k in range(len(poly)):
            a, b = poly[k], poly[(k + 1) % len(poly)]
            ab = b - a
            t = np.clip(((px - a[0]) * ab[0] + (py - a[1]) * ab[1]) / (ab @ ab), 0, 1)
            d = np.minimum(d, np.hypot(px - a[0] - t * ab[0], py - a[1] - t * ab[1]))
        d = np.where(inside, 0.0, d)
    for cx, cy, r in circles:
        d = np.minimum(d, np.maximum(np.hypot(px - cx, py - cy) - r, 0.0))
    return d


def test_clearance_is_a_lower_bound_of_the_true_distance():
    m = load_map(EXAMPLES / "warehouse.json")
    rng = np.random.default_rng(0)
    x = rng.uniform(m.bounds[0], m.bounds[2], 20000)
    y = rng.uniform(m.bounds[1], m.bounds[3], 20000)
    exact = _exact_distance(x, y, m.polygons, m.circles)
    xmin, ymin, xmax, ymax = m.bounds
    exact = np.minimum(exact, np.minimum.reduce([x - xmin, xmax - x, y - ymin, ymax - y]))
    c = m.clearance_at(x, y)
    assert np.all(c <= exact + 1e-12)
    # and not uselessly conservative: within 2 cell diagonals
    assert np.all(c >= exact - 2 * math.sqrt(2) * m.resolution - 1e-12)


def test_validity_and_bounds():
    m = map_from_dict(
        {"bounds": [0, 0, 4, 4], "obstacles": [{"circle": [2, 2, 0.5]}], "footprint": {"radius": 0.2}}
    )
    assert m.is_valid(1.0, 1.0, 0.0)[0]
    assert not m.is_valid(2.0, 2.0, 0.0)[0]
    assert not m.is_valid(2.0, 2.75, 0.0)[0]  # 0.25 from the circle < 0.2 + 0.05 margin
    assert m.is_valid(2.0, 2.85, 0.0)[0]
    assert not m.is_valid(0.1, 1.0, 0.0)[0]  # footprint leaves the bounds
    assert not m.is_valid(-3.0, 1.0, 0.0)[0]
    assert not m.in_bounds(4.1, 1.0) and m.in_bounds(4.0, 4.0)
    v = m.is_valid(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 3.0]), np.zeros(3))
    assert v.tolist() == [True, False, True]


def test_rectangle_footprint_circles_cover_the_rectangle():
    fp = Footprint.from_dict({"front": 0.6, "rear": 0.2, "width": 0.4})
    offsets, r = fp.circles()
    rng = np.random.default_rng(1)
    px = rng.uniform(-0.2, 0.6, 5000)
    py = rng.uniform(-0.2, 0.2, 5000)
    d = np.hypot(px[:, None] - offsets[None, :], py[:, None]).min(axis=1)
    assert np.all(d <= r + 1e-12)
    # a rectangle is checked with its heading: long side along x
    m = map_from_dict(
        {
            "bounds": [0, 0, 4, 4],
            "obstacles": [{"circle": [2.8, 2.0, 0.1]}],
            "footprint": {"front": 0.6, "rear": 0.2, "width": 0.4, "margin": 0.0},
        }
    )
    assert not m.is_valid(2.0, 2.0, 0.0)[0]
    assert m.is_valid(2.0, 2.0, math.pi / 2)[0]


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"bounds": [0, 0, 1]}, "bounds"),
        ({"bounds": [0, 0, -1, 1]}, "bounds"),
        ({"bounds": [0, 0, 1, 1], "obstacles": [{"polygon": [[0, 0], [1, 1]]}]}, "obstacles[0]"),
        ({"bounds": [0, 0, 1, 1], "obstacles": [{"circle": [0, 0, -1]}]}, "obstacles[0]"),
        ({"bounds": [0, 0, 1, 1], "obstacles": [{"square": 1}]}, "obstacles[0]"),
        ({"bounds": [0, 0, 1, 1], "footprint": {"radius": 0}}, "footprint.radius"),
        ({"bounds": [0, 0, 1, 1], "walls": []}, "walls"),
        ({"bounds": [0, 0, "a", 1]}, "bounds"),
    ],
)
def test_bad_json_maps_name_the_field(bad, field):
    with pytest.raises(InvalidInput) as err:
        map_from_dict(bad)
    assert err.value.field == field
    assert "\n" not in str(err.value)


def test_ros_example_map():
    m = load_map(EXAMPLES / "room.yaml")
    assert m.resolution == 0.05 and m.bounds == (-1.0, -0.5, 9.0, 5.5)
    assert m.footprint.width == 0.4
    # the shelf at image x in [2.5, 2.8] (world x + 1) is occupied, the room centre is free
    assert m.occupied[int(2.0 / 0.05), int(2.6 / 0.05)]
    assert not m.occupied[int(3.0 / 0.05), int(4.0 / 0.05)]
    # the unknown corner (value 205) blocks
    assert m.occupied[int(5.0 / 0.05), int(9.0 / 0.05)]


@pytest.mark.parametrize("negate", [0, 1])
def test_ros_thresholds_and_negate(tmp_path, negate):
    img = np.array([[0, 100, 205, 254]] * 2, dtype=np.uint8)
    if negate:
        img = 255 - img
    Image.fromarray(img, mode="L").save(tmp_path / "m.pgm")
    (tmp_path / "m.yaml").write_text(
        f"image: m.pgm\nresolution: 0.1\norigin: [1.0, 2.0, 0.0]\nnegate: {negate}\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    m = load_map(tmp_path / "m.yaml")
    assert m.bounds == (1.0, 2.0, 1.4, 2.2)
    assert m.occupied[0].tolist() == [True, True, True, False]


def test_ros_errors(tmp_path):
    (tmp_path / "a.yaml").write_text("image: nope.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(InvalidInput, match="cannot read map image"):
        load_map(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text("resolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(InvalidInput, match="lacks 'image'"):
        load_map(tmp_path / "b.yaml")
    (tmp_path / "c.txt").write_text("{}")
    with pytest.raises(InvalidInput, match=r"\.json or \.yaml"):
        load_map(tmp_path / "c.txt")
    (tmp_path / "d.json").write_text("{not json")
    with pytest.raises(InvalidInput, match="cannot parse"):
        load_map(tmp_path / "d.json")


def test_json_roundtrip_of_vector_map():
    d = json.loads((EXAMPLES / "warehouse.json").read_text())
    m = map_from_dict(d)
    again = map_from_dict(m.to_dict())
    assert np.array_equal(m.occupied, again.occupied)


def test_swept_check_catches_a_thin_wall_between_samples():
    from planner.api import path_is_free
    from planner.geometry import Segment

    wall = {"polygon": [[2.0, 0.0], [2.05, 0.0], [2.05, 4.0], [2.0, 4.0]]}
    m = map_from_dict(
        {"bounds": [0, 0, 6, 4], "obstacles": [wall], "footprint": {"radius": 0.2, "margin": 0.0}}
    )
    through = [Segment(0.0, 1, 3.6)]  # from x = 0.5 to 4.1 straight through the wall
    assert m.is_valid(0.5, 1.0, 0.0)[0] and m.is_valid(4.1, 1.0, 0.0)[0]
    assert not path_is_free(m, (0.5, 1.0, 0.0), through, step=3.6)  # two valid samples, one interval
    assert not path_is_free(m, (0.5, 1.0, 0.0), through)
    beside = [Segment(0.0, 1, 1.0)]
    assert path_is_free(m, (0.5, 1.0, 0.0), beside, step=1.0)
    # a pose that is barely valid can still be left by moving away from the obstacle
    x0 = 2.05 + 0.2 + 2 * math.sqrt(2) * m.resolution
    assert m.is_valid(x0, 1.0, 0.0)[0]
    assert path_is_free(m, (x0, 1.0, 0.0), [Segment(0.0, 1, 1.0)])
