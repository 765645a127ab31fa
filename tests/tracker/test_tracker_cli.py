"""`refcart tracker`, `refcart send`, `refcart sim`: bad input is one clear line, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from harness import ROOT, Procs, ZenohHub, free_endpoint

pytestmark = pytest.mark.process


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
    hub = ZenohHub()
    try:
        res = refcart("send", "--robot", "c1", "--park", "0,0,0", "--timeout", "1.5",
                      "--connect", hub.endpoint)
    finally:
        hub.close()
    assert res.returncode == 1 and "no tracker alive" in res.stderr, res.stderr
    res = refcart("send", "--robot", "c1", "--park", "0,0,0", "--connect", free_endpoint())
    assert res.returncode == 1 and "cannot open zenoh session" in res.stderr, res.stderr


def tracker_parser():
    import argparse

    from tracker import cli

    parser = argparse.ArgumentParser(prog="refcart")
    cli.register(parser.add_subparsers(dest="command", required=True))
    return parser


def test_tracker_flags_take_defaults_and_help_from_the_params():
    import dataclasses

    from control.cart import DEFAULT_CART
    from tracker.cli import params_from_args
    from tracker.params import TrackerParams, numeric_fields

    parser = tracker_parser()
    params = params_from_args(parser.parse_args(["tracker", "--id", "t-cli"]))
    assert params == TrackerParams(tracker_id="t-cli")  # every default is the dataclass's
    assert (params.wheel_radius, params.half_axle, params.max_wheel_speed) == (
        DEFAULT_CART.wheel_radius, DEFAULT_CART.half_axle, DEFAULT_CART.max_wheel_speed)
    sub = parser._subparsers._group_actions[0].choices["tracker"]
    actions = {a.dest: a for a in sub._actions}
    for f in numeric_fields():
        a = actions[f.name]
        assert a.option_strings == ["--" + f.name.replace("_", "-")] and a.default == f.default, f.name
        assert f.metadata["help"] in a.help and f"(default {f.default:g})" in a.help, a.help
        if f.metadata["unit"]:
            assert f"[{f.metadata['unit']}]" in a.help, a.help
    flagged = {f.name for f in numeric_fields()} | {"predict", "tracker_id", "tracking_law", "point_law",
                                                    "robots"}
    assert flagged == {f.name for f in dataclasses.fields(TrackerParams)}  # no field without a flag


def test_tracker_flags_reach_the_params():
    from tracker.cli import params_from_args

    args = tracker_parser().parse_args([
        "tracker", "--id", "t-cli", "--pose-timeout", "0.5", "--stop-hold", "0", "--stats-window", "7",
        "--no-predict", "--law", "eq26", "--robot", "a*", "--robot", "b", "--park-amplitude", "0.1"])
    p = params_from_args(args)
    assert (p.pose_timeout, p.stop_hold, p.stats_window, p.predict) == (0.5, 0.0, 7, False)
    assert p.tracking_law == {"name": "eq26", "gains": {}} and p.robots == ("a*", "b")
    assert p.park_amplitude == 0.1 and p.rate == 50.0


@pytest.mark.parametrize(("argv", "needle"), [
    (["--stop-hold", "-1"], "expected a finite number >= 0"),
    (["--stats-window", "0"], "expected a positive integer"),
    (["--progress-eps", "0"], "expected a finite number > 0"),
])
def test_tracker_flags_refuse_out_of_range_values(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        tracker_parser().parse_args(["tracker", *argv])
    assert exc.value.code == 2 and needle in capsys.readouterr().err


def test_send_point_goal_with_eq13_runs_it_at_d_zero_end_to_end():
    """The README's `refcart send --robot cart1 --point 0.6,0.4 --law eq13 --wait` succeeds: eq13 needs
    d = 0 and runs at its own d, not the tracker's default; eq14 is the positive control.
    (13) brings the mid-axle point in slowly (the paper's §4: no smooth law stabilises M exponentially),
    hence the loose position tolerance."""
    with ZenohHub() as hub, Procs("test_tracker_cli/eq13", hub) as procs:
        procs.refcart("tracker", "tracker", "--pose-timeout", "1.0")
        procs.refcart("sim", "sim", "--robot", "cart1")
        for law in ("eq13", "eq14"):
            # --timeout covers finding the tracker (it may still be starting) and the whole goal
            res = procs.run(f"send-{law}", "send", "--robot", "cart1", "--point", "0.6,0.4", "--tolerance",
                            "0.2,3", "--law", law, "--wait", "--timeout", "120", timeout=150)
            assert res.returncode == 0, (law, res.stdout, res.stderr)
            assert "succeeded" in res.stdout, res.stdout
            assert "INVALID_REFERENCE" not in res.stdout + res.stderr
