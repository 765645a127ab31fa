"""`refcart tracker`, `refcart send`, `refcart sim`: bad input is one clear line, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from fleet_helpers import ROOT, free_endpoint


def refcart(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "refcart.main", *argv], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize(("argv", "needle", "code"), [
    (["send", "--robot", "c1", "--trajectory", "/nonexistent/traj.json"], "no such file", 1),
    (["send", "--robot", "c1", "--park", "1,2"], "--park must be 3 comma-separated", 2),
    (["send", "--robot", "bad id", "--cancel"], "not a valid id", 1),
    (["send", "--robot", "c1", "--park", "0,0,0", "--tolerance", "0,0.1"], "tolerance[0]", 1),
    (["send", "--robot", "c1", "--point", "1,1", "--law", "{bad"], "law must be", 2),
    (["tracker", "--rate", "-5"], "expected a finite number > 0", 2),
    (["tracker", "--law", "eq14", "--connect", "tcp/127.0.0.1:1"], "not a tracking law", 1),
    (["tracker", "--connect", "127.0.0.1:7447"], "invalid zenoh endpoint", 1),
    (["sim", "--robot", "a", "--pose", "1,2,3", "--pose", "4,5,6"], "2 --pose for 1 --robot", 1),
    (["sim", "--robots", "0"], "expected a positive integer", 2),
])
def test_bad_input_is_one_clear_line(argv, needle, code):
    res = refcart(*argv)
    assert res.returncode == code, res.stderr
    assert needle in res.stderr, res.stderr
    assert "Traceback" not in res.stderr


def test_send_rejects_a_file_that_is_not_a_planned_trajectory(tmp_path):
    f = tmp_path / "park.json"
    f.write_text(json.dumps({"kind": "park", "goal": [0, 0, 0]}))
    res = refcart("send", "--robot", "c1", "--trajectory", str(f))
    assert res.returncode == 1 and "not a planned trajectory" in res.stderr


def test_send_without_a_tracker_says_so(tmp_path):
    from fleet_helpers import ZenohHub

    hub = ZenohHub()
    try:
        res = refcart("send", "--robot", "c1", "--park", "0,0,0", "--timeout", "1.5",
                      "--connect", hub.endpoint)
    finally:
        hub.close()
    assert res.returncode == 1 and "no tracker alive" in res.stderr, res.stderr
    res = refcart("send", "--robot", "c1", "--park", "0,0,0", "--connect", free_endpoint())
    assert res.returncode == 1 and "cannot open zenoh session" in res.stderr, res.stderr
