"""The lattice planner's fast checks agree with the map's own queries, and the shared helpers behind the
fast planning (knot table, point sampling, deviation) give what direct evaluations give."""

import math

import numpy as np
import pytest

from planner.geometry import Segment, sample_path
from planner.limits import Limits
from planner.maps.map import load_map, map_from_dict
from planner.paths.cost import CostModel
from planner.paths.lattice import HybridAStar
from planner.smoothing.clothoid import Piece, sample_pieces, sample_xy, segments_to_pieces
from planner.smoothing.smooth import deviation
from planner.timing.segment import flatten_profiles, time_segment

pytestmark = pytest.mark.unit

WALL = {
    "bounds": [0.0, 0.0, 6.0, 4.0],
    "obstacles": [{"polygon": [[2.9, 0.0], [3.1, 0.0], [3.1, 2.5], [2.9, 2.5]]}],
    "footprint": {"radius": 0.3, "margin": 0.05},
}
THROUGH = [Segment(0.0, 1, 4.0)]  # from (1, 1, 0): through the wall
BESIDE = [Segment(0.0, 1, 1.0)]  # from (1, 1, 0): stops short of it


@pytest.fixture(scope="module")
def wall():
    return map_from_dict(WALL)


@pytest.mark.parametrize("extra", [0.0, 0.1])
def test_quick_clearance_is_the_least_footprint_clearance_along_the_path(wall, extra):
    planner = HybridAStar(wall, 0.5, CostModel(), extra)
    start = (1.0, 1.0, 0.0)
    got = planner.quick_clearance(start, [THROUGH, BESIDE, []])
    for segs, value in zip((THROUGH, BESIDE), got[:2], strict=True):
        poses = sample_pieces(start, segments_to_pieces(segs), 0.1)[0][1:]
        want = wall.footprint_clearance(poses[:, 0], poses[:, 1], poses[:, 2]).min() - extra
        assert value == pytest.approx(want, abs=1e-12)
    assert got[0] < 0.0 < got[1]  # through the wall / short of it
    assert got[2] == math.inf  # an empty path has nothing to collide
    assert planner.first_free(start, [THROUGH, BESIDE]) == 1
    assert planner.first_free(start, [THROUGH]) is None
    assert planner.certified(start, BESIDE) and not planner.certified(start, THROUGH)


@pytest.mark.parametrize("name", ["warehouse.json", "room.yaml"])
def test_primitive_clearance_reads_the_raster_as_the_map_does(name):
    world = load_map(f"examples/maps/{name}")  # room.yaml: a two-circle footprint
    planner = HybridAStar(world, 0.5, CostModel(), 0.05)
    rng = np.random.default_rng(3)
    xmin, ymin, xmax, ymax = world.bounds
    checked = 0
    for x, y, th in rng.uniform([xmin, ymin, -math.pi], [xmax, ymax, math.pi], size=(20, 3)):
        for pr in planner.sets:
            got = planner._primitive_clearance(pr, x, y, math.cos(th), math.sin(th))  # (P, S + 1, m)
            px = x + math.cos(th) * pr.dx - math.sin(th) * pr.dy
            py = y + math.sin(th) * pr.dx + math.cos(th) * pr.dy
            want = world.circle_clearance(px.ravel(), py.ravel(), (th + pr.dth).ravel()) - 0.05
            got2 = got.reshape(-1, got.shape[-1])
            # off the grid the map answers -1 m, the planner reads the padded occupied ring: both collide
            off = np.isclose(want, -1.0 - planner.need)
            assert np.allclose(got2[~off], want[~off], atol=1e-9) and np.all(got2[off] < 0.0)
            assert np.allclose(got[:, 0], got[0, 0])  # sample 0 is the node for every primitive
            checked += int(np.any(got < 0.0))
    assert checked > 0  # some samples were in collision: the comparison covered both signs


def test_flattened_knots_evaluate_as_each_profile():
    limits = Limits(v_max=1.0, a_max=0.5, j_max=1.0, omega_max=1.2, alpha_max=1.5)
    segs = [Segment(2.0, 1, 0.7), Segment(0.0, 1, 2.5), Segment(-2.0, -1, 1.1)]
    profiles = [time_segment(s, limits) for s in segs]
    knots = flatten_profiles(profiles, [s.length for s in segs])
    assert knots.duration == pytest.approx(sum(p.duration for p in profiles))
    assert knots.cum_len.tolist() == pytest.approx([0.0, 0.7, 3.2])
    for i, prof in enumerate(profiles):
        tau = np.linspace(0.0, prof.duration, 57)[1:-1]
        seg, s, sd, sdd = knots.state(knots.t0[i] + tau)
        assert np.all(seg == i)
        want = prof.evaluate(tau)
        for got, ref in zip((s, sd, sdd), want, strict=True):
            assert np.allclose(got, ref, atol=1e-9)
    empty = flatten_profiles([], [])
    assert empty.duration == 0.0 and empty.t.size == 0
    with pytest.raises(ValueError):
        flatten_profiles(profiles, [1.0])


def test_sample_xy_and_deviation_match_the_reference_samplers():
    start = (0.3, -0.2, 0.4)
    pieces = [
        Piece(0.0, 1.5, 1, 0.8),
        Piece(1.2, 0.0, 1, 0.9),
        Piece(1.2, -1.5, 1, 0.8),
        Piece(0.0, 0.0, -1, 1.0),
    ]
    got = sample_xy(start, pieces, 0.04)
    want = sample_pieces(start, pieces, 0.04)[0][:, :2]
    assert got.shape == want.shape and np.allclose(got, want, atol=1e-12)
    segs = [Segment(2.0, 1, 0.5), Segment(0.0, 1, 1.0), Segment(-2.0, -1, 0.7)]
    assert np.allclose(
        sample_xy(start, segments_to_pieces(segs), 0.04), sample_path(start, segs, 0.04)[:, :2]
    )
    # a path against itself: half a step; a 3 m line against its first 2 m: 1 m + half a step
    assert deviation(start, segs, segments_to_pieces(segs)) == pytest.approx(0.02, abs=1e-9)
    line = [Segment(0.0, 1, 3.0)]
    assert deviation((0.0, 0.0, 0.0), line, [Piece(0.0, 0.0, 1, 2.0)]) == pytest.approx(1.02, abs=1e-9)
