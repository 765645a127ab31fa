"""Hostile maps over a real server: ``PUT /v1/map`` refuses each oversized or malformed map fast, with a
422 naming the field and no server path, and the largest allowed map builds in the planning
workers while ``/healthz`` keeps answering (p99 < 50 ms).

A real ``refcart serve`` (uvicorn, the planning pool, Zenoh on loopback) and one simulated cart, whose
goal after the upload proves the workers plan on the new map.
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
import struct
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from harness import latency
from harness.jobs import hanging_map_build
from harness.service import Service, start, start_service, wait_robots
from planner.maps.limits import MAX_CELLS, MAX_POLYGON_VERTICES, MAX_VERTICES, MapLimits
from service.errors import MapInvalid
from service.planning import InlinePlanner, PlanPool, map_job

pytestmark = pytest.mark.process

PREFIX = "maps"
HEALTH_P99 = 0.050  # [s] /healthz while the largest map loads, on a quiet machine (see harness.latency)
REFUSE_FAST = 1.0  # [s] a capped map is refused within this over HTTP
SIDE = math.isqrt(MAX_CELLS)  # [-] the largest allowed ROS image is SIDE x SIDE
ROS_YAML = "image: any-name.png\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n"


def noise_png(side: int = 64) -> bytes:
    """A PNG of random grey levels (incompressible, so a cut falls inside its pixel data)."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (side, side), dtype=np.uint8)).save(buf, "PNG")
    return buf.getvalue()


def png_bytes(width: int, height: int, value: int = 0) -> bytes:
    """A real greyscale PNG of ``width`` x ``height`` pixels all ``value``, compressed row chunk by row
    chunk without allocating the pixels (a 7000^2 image is ~50 kB; as in tests/planner)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    z = zlib.compressobj(9)
    row = b"\x00" + bytes([value]) * width
    rows_per = max(1, (1 << 20) // len(row))
    idat = b"".join(z.compress(row * min(rows_per, height - r)) for r in range(0, height, rows_per))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat + z.flush())
            + chunk(b"IEND", b""))


@pytest.fixture(scope="module")
def svc(hub: str, tmp_path_factory) -> Iterator[Service]:
    sim = start("sim-maps", ["sim", "--robot", "m1", "--pose", "1.5,1.5,0", "--connect", hub,
                             "--prefix", PREFIX])
    s = None
    try:
        s = start_service("service-maps", hub, tmp_path_factory.mktemp("maps") / "g.sqlite3",
                          extra=["--prefix", PREFIX])
        wait_robots(s, ["m1"])
        yield s
    finally:
        if s:
            s.proc.stop()
        sim.stop()


def ros_body(image: bytes, yaml_text: str = ROS_YAML) -> dict:
    return {"format": "ros", "yaml": yaml_text, "image": base64.b64encode(image).decode()}


def put(svc: Service, body: dict | bytes, timeout: float = 120.0) -> tuple[httpx.Response, float]:
    content = body if isinstance(body, bytes) else json.dumps(body, separators=(",", ":")).encode()
    headers = {**svc.auth, "Content-Type": "application/json"}
    t0 = time.perf_counter()
    r = httpx.put(svc.base + "/v1/map", content=content, headers=headers, timeout=timeout)
    return r, time.perf_counter() - t0


def assert_refused(r: httpx.Response, field: str, svc: Service) -> None:
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "MAP_INVALID", body
    assert [e["field"] for e in body["errors"]] == [field], body
    # no server path: not the store, not the goal log's folder, no absolute path at all
    assert str(svc.db.parent) not in r.text and "/tmp" not in r.text and "/v" not in body["detail"], body


def _ring(n: int, cx: float, cy: float, r: float) -> list[list[float]]:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    rr = r + 0.3 * np.sin(7 * a)
    return np.column_stack([cx + rr * np.cos(a), cy + rr * np.sin(a)]).round(3).tolist()


def largest_json_map() -> dict:
    """At every JSON cap: MAX_CELLS cells (60 m x 60 m at 2 cm), MAX_VERTICES vertices in polygons of
    MAX_POLYGON_VERTICES / 2, a free corner around the cart at (1.5, 1.5)."""
    side = math.isqrt(MAX_CELLS) * 0.02  # [m]
    n = MAX_POLYGON_VERTICES // 2
    k = MAX_VERTICES // n
    polys = [{"polygon": _ring(n, 10.0 + 12.0 * (i % 4), 12.0 + 14.0 * (i // 4), 4.0)} for i in range(k)]
    return {"bounds": [0.0, 0.0, side, side], "obstacles": polys, "footprint": {"radius": 0.25}}


# ------------------------------------------------------------------------------------ refusals


def test_a_100k_vertex_polygon_is_refused_at_once(svc: Service):
    a = np.linspace(0.0, 2 * math.pi, 100_000, endpoint=False)
    # integer vertices (a 100x100 m square at 1 m), so the body passes the 1 MiB limit of the guard
    ring = np.column_stack([50 + 40 * np.cos(a), 50 + 40 * np.sin(a)]).round().astype(int).tolist()
    doc = {"bounds": [0, 0, 100, 100], "obstacles": [{"polygon": ring}], "resolution": 0.1}
    r, took = put(svc, {"format": "json", "map": doc})
    assert_refused(r, "map.obstacles[0]", svc)
    assert "100000 vertices" in r.json()["detail"]
    assert took < REFUSE_FAST, took
    print(f"100k-vertex polygon refused in {took * 1e3:.0f} ms")


@pytest.mark.parametrize("side", [7000, 14000])
def test_huge_ros_images_are_refused_from_their_header(svc: Service, side: int):
    image = png_bytes(side, side)
    r, took = put(svc, ros_body(image))
    assert_refused(r, "map.image", svc)
    assert took < REFUSE_FAST, took  # decoding 49 M / 196 M pixels takes far longer
    print(f"{side}^2 PNG ({len(image)} bytes) refused in {took * 1e3:.0f} ms")


@pytest.mark.parametrize(
    "body, field",
    [
        (ros_body(png_bytes(20, 20, 254), ROS_YAML + "negate: abc\n"), "map.negate"),
        (ros_body(png_bytes(20, 20, 254), ROS_YAML + "mode: 3\n"), "map.mode"),
        (ros_body(png_bytes(20, 20, 254), ROS_YAML + "footprint: {front: 0.3, rear: 0.1, width: 1.0e-7}\n"),
         "map.footprint.width"),
        ({"format": "json", "map": {"bounds": [0, 0, 4, 4], "footprint": {"front": 0.3, "rear": 0.1,
                                                                           "width": 1e-7}}},
         "map.footprint.width"),
        ({"format": "json", "map": {"bounds": [0, 0, 4, 4], "footprint": {"radius": 1e-7}}},
         "map.footprint.radius"),
        (ros_body(noise_png()[:2000]), "map.image"),  # a PNG cut inside its pixels: found by a worker
        (ros_body(b"\x89PNG\r\n\x1a\n" + b"\x00" * 30), "map.image"),  # a PNG signature and garbage
    ],
    ids=["negate-abc", "mode-3", "ros-width-1e-7", "json-width-1e-7", "radius-1e-7", "cut-png",
         "garbage-png"],
)
def test_bad_values_are_a_422_naming_the_field_without_a_path(svc: Service, body: dict, field: str):
    r, took = put(svc, body)
    assert_refused(r, field, svc)
    print(f"{field} refused in {took * 1e3:.0f} ms: {r.json()['detail']}")


def test_refusals_leave_the_map_and_goals_working(svc: Service):
    before = httpx.get(svc.base + "/v1/map", headers=svc.auth).json()
    r, _ = put(svc, {"format": "json", "map": {"bounds": [0, 0, 4, 4],
                                                "footprint": {"width": 1e-7, "length": 1}}})
    assert r.status_code == 422
    assert httpx.get(svc.base + "/v1/map", headers=svc.auth).json() == before
    # positive control: a sane footprint on the same map is accepted, and a goal plans on it
    ok, _ = put(svc, {"format": "json", "map": {"bounds": [0, 0, 4, 4],
                                                 "footprint": {"width": 0.4, "length": 0.5}}})
    assert ok.status_code == 200, ok.text
    assert ok.json()["summary"]["footprint"] == {"front": 0.25, "rear": 0.25, "width": 0.4, "margin": 0.05}
    g = httpx.post(svc.base + "/v1/robots/m1/goals", json={"pose": [2.5, 1.5, 0.0]}, headers=svc.auth,
                   timeout=60.0)
    assert g.status_code == 202, g.text


# ----------------------------------------------------------------------------- the largest map


@pytest.mark.solo  # a latency bound: run alone, after the parallel part (see the Makefile)
@pytest.mark.parametrize("kind", ["json", "ros"])
def test_healthz_stays_fast_while_the_largest_allowed_map_loads(svc: Service, kind: str):
    if kind == "json":
        doc = largest_json_map()
        body = {"format": "json", "map": doc}
    else:
        body = ros_body(png_bytes(SIDE, SIDE, 254))
    body = json.dumps(body, separators=(",", ":")).encode()  # encoded before the probe runs
    assert len(body) < 1 << 20  # under the default body limit
    version = httpx.get(svc.base + "/v1/map", headers=svc.auth).json()["version"]
    base = latency.baseline(svc.base)
    prober = latency.Prober(svc.base)
    prober.start()
    try:
        r, took = put(svc, body)
    finally:
        lat = prober.stop()
    assert r.status_code == 200, r.text
    assert not prober.errors, prober.errors[:3]
    assert lat.size >= 50, (lat.size, took)  # the probe measured throughout a load of some length
    p99, limit = latency.p99(lat), latency.bound(HEALTH_P99, base)
    print(f"largest {kind} map ({len(body)} bytes) loaded in {took:.2f} s; healthz n={lat.size} "
          f"p50={np.median(lat) * 1e3:.1f} ms p99={p99 * 1e3:.1f} ms max={lat.max() * 1e3:.1f} ms; "
          f"baseline p99 {latency.p99(base) * 1e3:.1f} ms, bound {limit * 1e3:.1f} ms")
    assert p99 < limit, f"healthz p99 {p99 * 1e3:.1f} ms, bound {limit * 1e3:.1f} ms"
    # positive control: the map really is the one in use, built by a worker, and goals plan on it
    m = httpx.get(svc.base + "/v1/map", headers=svc.auth).json()
    assert m["version"] > version and m["format"] == kind
    s = m["summary"]
    if kind == "json":
        assert s["polygons"] == len(doc["obstacles"]) and s["bounds"] == doc["bounds"]
        assert s["occupied_cells"] > 0.05 * MAX_CELLS
    else:
        assert s["bounds"] == [0.0, 0.0, SIDE * 0.05, SIDE * 0.05] and s["occupied_cells"] == 0
    g = httpx.post(svc.base + "/v1/robots/m1/goals", json={"pose": [3.0, 1.5, 0.0]}, headers=svc.auth,
                   timeout=60.0)
    assert g.status_code == 202, g.text


# ------------------------------------------------------------------------------ the time budget


def _write_ros(folder: Path, side: int) -> tuple[str, int]:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "m.png").write_bytes(png_bytes(side, side, 254))
    (folder / "m.yaml").write_text(ROS_YAML.replace("any-name.png", "m.png"))
    return (str(folder / "m.yaml"), 1)


def test_a_build_that_hangs_replaces_the_worker_and_is_a_422(tmp_path: Path):
    """The hard limit: a worker still building after budget + grace (code that cannot be interrupted,
    here a build that never returns) is killed with its pool, the map is refused, the pool works on."""

    async def scenario() -> None:
        pool = PlanPool(workers=1, nice=5, grace=0.05, map_limits=MapLimits(time_budget=0.05),
                        map_builder=hanging_map_build)
        await pool.start()
        try:
            first = pool.replacements
            t0 = time.perf_counter()
            with pytest.raises(MapInvalid) as err:
                await pool.validate_map(_write_ros(tmp_path / "big", 40))
            took = time.perf_counter() - t0
            assert err.value.field == "map" and "did not build within 0.1 s" in err.value.detail, err.value
            assert took < 2.0 and pool.replacements > first  # refused on time, the hung pool replaced
            # positive control: the new pool builds a map (its worker's start-up counts against the limit)
            pool.map_builder = map_job
            pool.map_limits = MapLimits()
            s = await pool.validate_map(_write_ros(tmp_path / "small", 40))
            assert s["bounds"] == [0.0, 0.0, 2.0, 2.0] and s["occupied_cells"] == 0
        finally:
            pool.close()

    asyncio.run(scenario())


def test_a_build_past_its_cooperative_budget_in_a_worker_is_a_422(tmp_path: Path):
    """The cooperative limit: the builder checks its own budget between steps and refuses; the worker
    survives (the pool is not replaced) and builds the same map under the default budget."""

    async def scenario() -> None:
        pool = PlanPool(workers=1, nice=5, grace=120.0, map_limits=MapLimits(time_budget=1e-6))
        await pool.start()
        try:
            first = pool.replacements
            doc = {"bounds": [0, 0, 20, 20], "obstacles": [{"polygon": _ring(4000, 10, 10, 6)}] * 8}
            p = tmp_path / "slow.json"
            p.write_text(json.dumps(doc))
            with pytest.raises(MapInvalid) as err:
                await pool.validate_map((str(p), 1))
            assert err.value.field == "map" and "takes longer than its budget" in err.value.detail, err.value
            assert pool.replacements == first  # refused by the worker itself: nothing to kill
            pool.map_limits = MapLimits()  # positive control: the default budget builds it in the same pool
            s = await pool.validate_map((str(p), 2))
            assert s["polygons"] == 8 and s["occupied_cells"] > 0
        finally:
            pool.close()

    asyncio.run(scenario())


def test_the_cooperative_budget_refuses_in_process_too(tmp_path: Path):
    """InlinePlanner (in-process tests, embedded services) builds in a thread within the same budget."""

    async def scenario() -> None:
        planner = InlinePlanner(map_limits=MapLimits(time_budget=1e-6))
        await planner.start()
        doc = {"bounds": [0, 0, 20, 20], "obstacles": [{"polygon": _ring(4000, 10, 10, 6)}] * 8}
        p = tmp_path / "slow.json"
        p.write_text(json.dumps(doc))
        with pytest.raises(MapInvalid) as err:
            await planner.validate_map((str(p), 1))
        assert err.value.field == "map" and "budget" in err.value.detail
        planner.map_limits = MapLimits()  # positive control: the default budget builds it
        s = await planner.validate_map((str(p), 2))
        assert s["polygons"] == 8 and s["occupied_cells"] > 0

    asyncio.run(scenario())
