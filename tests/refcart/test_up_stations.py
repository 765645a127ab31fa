"""``refcart up --stations`` refuses a floor it cannot start on with one line, before starting anything.

(Carts started at stations, on the stations file's map: the lifelong test, tests/refcart/test_lifelong.py.)
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from harness import ROOT, child_env, free_port

pytestmark = pytest.mark.process

STATIONS = ROOT / "examples" / "maps" / "warehouse-aisles.stations.json"
TIMEOUT = 60.0  # [s] a refusal takes an import and a file read, on two loaded cores


def _up(tmp_path, *args: str) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-m", "refcart.main", "up", "--port", str(free_port()), "--insecure", *args]
    return subprocess.run(argv, cwd=tmp_path, env=child_env(), capture_output=True, text=True,
                          timeout=TIMEOUT, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize(("args", "message"), [
    (("--carts", "127", "--stations", str(STATIONS)), "127 carts but only 126 stations to start them at"),
    (("--stations", "missing.json"), "missing.json: cannot be read"),
])
def test_a_floor_up_cannot_start_on_is_one_line_and_nothing_runs(tmp_path, args, message):
    res = _up(tmp_path, *args)
    assert res.returncode == 1, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"refcart up: error: {message}"), res.stderr
    assert not (tmp_path / "var").exists()  # refused before its state directory, endpoint or children
