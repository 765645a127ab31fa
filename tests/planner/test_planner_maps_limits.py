"""Hostile maps: every size is capped before the heavy work, bad values name their field, errors carry
no server path, and the outline-based rasteriser marks exactly the cells the brute force does."""

from __future__ import annotations

import math
import struct
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from planner.errors import InvalidInput
from planner.maps.footprint import MAX_FOOTPRINT_CIRCLES
from planner.maps.limits import MAX_CELLS, MAX_POLYGON_VERTICES, MAX_VERTICES, MapLimits, image_size
from planner.maps.map import load_map, map_from_dict

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "maps"
REFUSE_FAST = 1.0  # [s] a capped map is refused within this (an uncapped build takes minutes)


def png_bytes(width: int, height: int, value: int = 0) -> bytes:
    """A real greyscale PNG of ``width`` x ``height`` pixels all ``value``, compressed in row chunks
    (a 7000^2 image is ~50 kB, as an attacker would send it), without allocating the pixels."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    z = zlib.compressobj(9)
    row = b"\x00" + bytes([value]) * width
    rows_per = max(1, (1 << 20) // len(row))
    parts = [z.compress(row * min(rows_per, height - r)) for r in range(0, height, rows_per)]
    idat = b"".join(parts) + z.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def write_ros(tmp: Path, image: bytes, yaml_extra: str = "", name: str = "m") -> Path:
    (tmp / f"{name}.png").write_bytes(image)
    y = tmp / f"{name}.yaml"
    y.write_text(f"image: {name}.png\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n{yaml_extra}")
    return y


def refused(fn, *args, **kw) -> tuple[InvalidInput, float]:
    t0 = time.perf_counter()
    with pytest.raises(InvalidInput) as err:
        fn(*args, **kw)
    return err.value, time.perf_counter() - t0


# -------------------------------------------------------------------------------- the rasteriser


def _brute_occupancy(doc: dict) -> np.ndarray:
    """Cell centres inside an obstacle or within res / sqrt 2 of it, one centre at a time (reference)."""
    from matplotlib.path import Path as MplPath

    xmin, ymin, xmax, ymax = doc["bounds"]
    res = doc["resolution"]
    nx, ny = math.ceil((xmax - xmin) / res), math.ceil((ymax - ymin) / res)
    gx, gy = np.meshgrid(xmin + (np.arange(nx) + 0.5) * res, ymin + (np.arange(ny) + 0.5) * res)
    px, py = gx.ravel(), gy.ravel()
    touch = res / math.sqrt(2.0)
    occ = np.zeros(px.shape, dtype=bool)
    for ob in doc["obstacles"]:
        if "circle" in ob:
            cx, cy, r = ob["circle"]
            occ |= np.hypot(px - cx, py - cy) <= r + touch
            continue
        poly = np.asarray(ob["polygon"], dtype=float)
        occ |= MplPath(poly).contains_points(np.column_stack([px, py]))
        for k in range(len(poly)):
            a, b = poly[k], poly[(k + 1) % len(poly)]
            d = b - a
            t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / (d @ d), 0.0, 1.0)
            occ |= np.hypot(px - a[0] - t * d[0], py - a[1] - t * d[1]) <= touch
    return occ.reshape(ny, nx)


@pytest.mark.parametrize("seed", range(12))
def test_rasteriser_marks_exactly_the_cells_the_brute_force_does(seed: int):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, 14))
    if seed % 3 == 0:  # a self-intersecting polygon that leaves the bounds
        poly = rng.uniform(-1.0, 5.0, (k, 2))
    else:  # a star-shaped one, with short and long edges
        ang = np.sort(rng.uniform(0.0, 2 * math.pi, k))
        r = rng.uniform(0.05, 1.8, k)
        poly = np.column_stack([2.0 + r * np.cos(ang), 1.5 + r * np.sin(ang)])
    doc = {
        "bounds": [0.0, 0.0, 4.0, 3.0],
        "resolution": float(rng.choice([0.02, 0.05, 0.13])),
        "obstacles": [{"polygon": poly.tolist()}, {"circle": [1.0, 1.0, float(rng.uniform(0.01, 0.8))]}],
        "footprint": {"radius": 0.3},
    }
    m = map_from_dict(doc)
    expected = _brute_occupancy(doc)
    assert expected.any() and not expected.all()  # positive control: the case has both kinds of cells
    assert np.array_equal(m.occupied, expected)


# ------------------------------------------------------------------------------------ JSON caps


def _ring(n: int, cx: float = 5.0, cy: float = 5.0, r: float = 3.0) -> list[list[float]]:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)]).round(4).tolist()


def test_a_100k_vertex_polygon_is_refused_at_once_naming_it():
    doc = {"bounds": [0, 0, 10, 10], "obstacles": [{"circle": [1, 1, 0.2]}, {"polygon": _ring(100_000)}]}
    err, took = refused(map_from_dict, doc)
    assert err.field == "obstacles[1]" and "100000 vertices" in str(err)
    assert took < 0.05, took
    # positive control: the same outline at the cap builds (in well under a second)
    doc["obstacles"][1]["polygon"] = _ring(MAX_POLYGON_VERTICES)
    t0 = time.perf_counter()
    m = map_from_dict(doc)
    assert time.perf_counter() - t0 < 5.0 and m.occupied[int(5 / m.resolution), int(8 / m.resolution)]


def test_total_vertices_obstacles_and_cells_are_capped():
    per = MAX_VERTICES // 8 + 1  # under the per-polygon cap, over the total with 8 of them
    polys = [{"polygon": _ring(per, 1.0 + i, 5.0, 0.4)} for i in range(8)]
    err, took = refused(map_from_dict, {"bounds": [0, 0, 10, 10], "obstacles": polys})
    assert err.field == "obstacles" and "polygon vertices" in str(err) and took < 0.05
    many = [{"circle": [1.0, 1.0, 0.1]}] * 10_001
    err, _ = refused(map_from_dict, {"bounds": [0, 0, 10, 10], "obstacles": many})
    assert err.field == "obstacles" and "10001 obstacles" in str(err)
    side = math.ceil(math.sqrt(MAX_CELLS)) + 1  # cells over the cap
    err, took = refused(map_from_dict, {"bounds": [0, 0, side * 0.02, side * 0.02]})
    assert err.field == "resolution" and took < 0.05
    # positive controls: at the caps, a map builds
    assert map_from_dict({"bounds": [0, 0, 10, 10], "obstacles": polys[:7]}).occupied.any()
    assert map_from_dict({"bounds": [0, 0, 10, 10], "obstacles": many[:10_000]}).occupied.any()


def test_outline_and_overlap_work_are_capped():
    # few vertices (1000), but edges across a 60 m map at 2 cm: 3000 cells each, 3M cells together
    zig = [[0.0 if k % 2 else 60.0, 60.0 * k / 1000] for k in range(1000)] + [[0.0, 60.0]]
    err, took = refused(map_from_dict, {"bounds": [0, 0, 60, 60], "obstacles": [{"polygon": zig}]})
    assert err.field == "obstacles" and "outline" in str(err) and took < 0.5
    # small outlines, but 200 copies of a map-wide disc: 200 x 9M cells of windows to fill
    big = [{"circle": [30.0, 30.0, 29.0]}] * 200
    err, took = refused(map_from_dict, {"bounds": [0, 0, 60, 60], "obstacles": big})
    assert err.field == "obstacles" and "bounding boxes" in str(err) and took < 0.5
    assert map_from_dict({"bounds": [0, 0, 6, 6], "obstacles": big[:3], "footprint": {"radius": 0.2}})


def test_the_time_budget_refuses_a_slow_build_and_names_the_map():
    doc = {"bounds": [0, 0, 20, 20], "obstacles": [{"polygon": _ring(5000, 10, 10, 8)}] * 9}
    err, _ = refused(map_from_dict, doc, limits=MapLimits(time_budget=1e-6))
    assert err.field == "map" and "budget" in str(err)
    assert map_from_dict(doc, limits=MapLimits(time_budget=None)).occupied.any()  # positive control


# ------------------------------------------------------------------------------------ footprints


@pytest.mark.parametrize(
    "fp, field",
    [
        ({"front": 0.35, "rear": 0.15, "width": 1e-7}, "footprint.width"),  # the 76 GiB footprint
        ({"radius": 1e-7}, "footprint.radius"),
        ({"radius": 0.015}, "footprint.radius"),  # diameter 0.03 m < 2 cells of 0.02 m
        ({"length": 0.03, "width": 0.4}, "footprint.length"),
        ({"radius": 1e4}, "footprint.radius"),
        ({"radius": 0.3, "margin": 1e4}, "footprint.margin"),
        ({"front": 1e4, "rear": -1e4 + 1.0, "width": 0.4}, "footprint.front"),
        # more covering circles than allowed
        ({"length": 0.05 * (MAX_FOOTPRINT_CIRCLES + 1), "width": 0.05}, "footprint.width"),
    ],
)
def test_footprints_out_of_scale_with_the_grid_are_refused(fp: dict, field: str):
    err, took = refused(map_from_dict, {"bounds": [0, 0, 4, 4], "footprint": fp})
    assert err.field == field, err
    assert took < 0.05


def test_footprint_within_scale_builds_and_covers_with_few_circles():
    m = map_from_dict({"bounds": [0, 0, 4, 4], "footprint": {"length": 0.05 * 64, "width": 0.05}})
    assert len(m.footprint.circles()[0]) == 64
    assert map_from_dict({"bounds": [0, 0, 4, 4], "footprint": {"radius": 0.02}})  # 2 cells across
    assert load_map(EXAMPLES / "room.yaml").footprint.width == 0.4  # the ROS example's footprint


def test_ros_footprint_is_checked_against_the_ros_resolution(tmp_path: Path):
    y = write_ros(tmp_path, png_bytes(20, 20, 254), "footprint: {radius: 0.04}\n")  # 0.08 m < 2 x 0.05
    err, _ = refused(load_map, y)
    assert err.field == "footprint.radius"
    y.write_text(y.read_text().replace("0.04", "0.05"))
    assert load_map(y).footprint.radius == 0.05


# --------------------------------------------------------------------------------------- ROS caps


@pytest.mark.parametrize("side", [7000, 14000])
def test_huge_ros_images_are_refused_from_their_header(tmp_path: Path, side: int):
    data = png_bytes(side, side)
    assert len(data) < 300_000  # tiny on the wire, 49 M or 196 M pixels once decoded
    if side == 7000:
        assert image_size(data) == (side, side)  # the header alone gives the size
    else:  # beyond twice PIL's own guard its header is refused: a field error, not DecompressionBombError
        assert refused(image_size, data)[0].field == "image"
    y = write_ros(tmp_path, data)
    err, took = refused(load_map, y)
    assert err.field == "image" and "cells" in str(err), err
    assert took < REFUSE_FAST, took  # decoding alone would take seconds and gigabytes
    # positive control: the same kind of image at the cap's side loads
    small = write_ros(tmp_path, png_bytes(300, 200, 254), name="ok")
    m = load_map(small, limits=MapLimits(max_cells=300 * 200))
    assert m.occupied.shape == (200, 300) and not m.occupied.any()
    err, _ = refused(load_map, small, limits=MapLimits(max_cells=300 * 200 - 1))
    assert err.field == "image"


@pytest.mark.parametrize(
    "extra, field",
    [
        ("negate: abc\n", "negate"),
        ("negate: 2\n", "negate"),
        ("negate: 0.5\n", "negate"),
        ("negate: [1]\n", "negate"),
        ("mode: 7\n", "mode"),
        ("mode: [trinary]\n", "mode"),
        ("occupied_thresh: high\n", "occupied_thresh"),
        ("free_thresh: .nan\n", "free_thresh"),
        ("footprint: 3\n", "footprint"),
    ],
)
def test_bad_ros_yaml_values_name_their_key(tmp_path: Path, extra: str, field: str):
    err, _ = refused(load_map, write_ros(tmp_path, png_bytes(10, 10, 254), extra))
    assert err.field == field, err


@pytest.mark.parametrize("negate", ["0", "1", "true", "false"])
def test_valid_negate_values_load(tmp_path: Path, negate: str):
    m = load_map(write_ros(tmp_path, png_bytes(10, 10, 254), f"negate: {negate}\n"))
    assert m.occupied.all() == (negate in ("1", "true"))  # white is free, or occupied when negated


@pytest.mark.parametrize(
    "data",
    [
        b"\x89PNG\r\n\x1a\n" + b"\x00" * 40,  # a PNG signature and garbage
        None,  # a real PNG cut inside its pixel data
        b"P5\n10 10\n255\n" + b"\x00" * 5,  # a PGM with too few pixels
        b"GIF89a",
    ],
)
def test_undecodable_images_are_a_field_error_without_a_path(tmp_path: Path, data: bytes | None):
    if data is None:
        import io

        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(np.random.default_rng(0).integers(0, 256, (64, 64), dtype=np.uint8)).save(buf, "PNG")
        assert len(buf.getvalue()) > 4000  # incompressible: the cut below falls in the pixels
        data = buf.getvalue()[:2000]
    err, _ = refused(load_map, write_ros(tmp_path, data))
    assert err.field == "image", err
    assert str(tmp_path) not in str(err) and "/" not in str(err), err


def test_no_error_message_carries_a_server_path(tmp_path: Path):
    cases = [
        tmp_path / "missing.yaml",
        write_ros(tmp_path, b"", name="empty"),
    ]
    (tmp_path / "noimg.yaml").write_text("image: gone.png\nresolution: 0.05\norigin: [0, 0, 0]\n")
    (tmp_path / "bad.json").write_text("{nope")
    (tmp_path / "bad.yaml").write_text("image: [unclosed\n")
    (tmp_path / "map.txt").write_text("{}")
    cases += [tmp_path / n for n in ("noimg.yaml", "bad.json", "bad.yaml", "map.txt")]
    for path in cases:
        err, _ = refused(load_map, path)
        assert str(tmp_path) not in str(err) and "/tmp" not in str(err), (path.name, str(err))
        assert path.name in str(err) or err.field in ("image", "yaml"), str(err)


@pytest.mark.parametrize(
    "doc, field",
    [
        ({"bounds": [0, 0, 1e308, 1]}, "bounds"),  # the grid's size overflowed math.ceil (a 500)
        ({"bounds": [-1e308, 0, 1e308, 1]}, "bounds"),
        ({"bounds": [0, 0, 1, 1], "resolution": 1e-320}, "resolution"),
        ({"bounds": [0, 0, 1, 1], "resolution": 0}, "resolution"),
        ({"bounds": [0, 0, 4, 4], "obstacles": [{"circle": [1e308, 1, 0.5]}]}, "obstacles[0].circle"),
        ({"bounds": [0, 0, 4, 4], "obstacles": [{"circle": [1, 1, 1e300]}]}, "obstacles[0].circle"),
        ({"bounds": [0, 0, 4, 4], "obstacles": [{"polygon": [[0, 0], [1e300, 0], [0, 1e300]]}]},
         "obstacles[0]"),
    ],
)
def test_huge_numbers_in_a_map_are_field_errors(doc: dict, field: str):
    err, took = refused(map_from_dict, doc)
    assert err.field == field, err
    assert took < 0.05


@pytest.mark.parametrize("extra, field", [("origin: [1.0e+308, 0.0, 0.0]\n", "origin"),
                                          ("resolution: 1.0e-300\n", "resolution")])
def test_huge_numbers_in_a_ros_yaml_are_field_errors(tmp_path: Path, extra: str, field: str):
    y = write_ros(tmp_path, png_bytes(10, 10, 254))
    key = extra.split(":")[0]
    kept = [line for line in y.read_text().splitlines() if not line.startswith(key)]
    y.write_text("\n".join(kept) + "\n" + extra)
    err, _ = refused(load_map, y)
    assert err.field == field, err
