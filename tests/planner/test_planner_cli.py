"""``refcart plan`` end to end, as a real process."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples" / "maps"


def _refcart(*args):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("REFCART_DEBUG", None)
    return subprocess.run(
        [sys.executable, "-m", "refcart.main", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=120,
    )


@pytest.mark.parametrize(
    "map_name, start, goal",
    [
        ("warehouse.json", "1,1,1.57", "11,6,0"),
        ("room.yaml", "0,0.5,0", "7.9,3.0,3.14"),
    ],
)
def test_plan_on_example_maps_with_plot(tmp_path, map_name, start, goal):
    limits = tmp_path / "limits.json"
    limits.write_text(
        json.dumps({"v_max": 0.6, "a_max": 0.4, "j_max": 1.0, "omega_max": 0.8, "alpha_max": 0.6})
    )
    out, png = tmp_path / "traj.json", tmp_path / "traj.png"
    r = _refcart(
        "plan",
        "--start",
        start,
        "--goal",
        goal,
        "--map",
        str(EXAMPLES / map_name),
        "--limits",
        str(limits),
        "--turning-radius",
        "0.6",
        "--dt",
        "0.02",
        "--out",
        str(out),
        "--plot",
        str(png),
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["kind"] == "trajectory" and doc["limits"]["v_max"] == 0.6
    assert doc["samples"]["t"][1] == pytest.approx(0.02)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--start", "1,1", "--goal", "2,2,0"], "--start"),
        (
            ["--start", "3.3,1,0", "--goal", "11,6,0", "--map", str(EXAMPLES / "warehouse.json")],
            "in collision",
        ),
        (["--start", "1,1,0", "--goal", "2,2,0", "--map", "/nonexistent/map.yaml"], "does not exist"),
        (["--start", "1,1,0", "--goal", "2,2,0", "--limits", "/nonexistent/l.json"], "cannot read limits"),
        (["--start", "1,1,0", "--goal", "2,2,0", "--turning-radius", "-1"], "turning_radius"),
        (["--start", "1,1,0", "--goal", "2,2,0", "--plot", "/nonexistent/dir/p.png"], "--plot"),
        (["--start", "1,1,0", "--goal", "2,2,0", "--dt", "0"], "--dt"),
        (["--start", "1,1,0", "--goal", "2,2,0", "--planner", "Dijkstra"], "--planner"),
    ],
)
def test_errors_are_one_line(tmp_path, args, needle):
    r = _refcart("plan", *args, "--out", str(tmp_path / "t.json"))
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("refcart plan: error:"), r.stderr
    assert not (tmp_path / "t.json").exists()


def test_negative_pose_values_are_accepted(tmp_path):
    out = tmp_path / "t.json"
    r = _refcart("plan", "--start", "-1.5,2,0", "--goal", "-0.5,-2e-1,-1.57", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["start"] == [-1.5, 2.0, 0.0] and doc["goal"][1] == -0.2
