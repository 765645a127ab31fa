"""``refcart goal | goals | robots | cancel | watch`` against the real system; this module drives cart2
(around y = 1 m, below the path the browser test gives cart3)."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time

import pytest

from clients.cli import progress_line, watch_line
from clients.sdk import Goal, Telemetry
from refcart.main import main

pytestmark = pytest.mark.system

TOL = ["--tolerance", "0.05", "0.1"]
GOAL_ID = re.compile(r"goal ([0-9a-f]{32}) ")


@pytest.fixture
def env(system, monkeypatch):
    monkeypatch.setenv("REFCART_URL", system.url)
    monkeypatch.setenv("REFCART_TOKEN", system.token)
    return system


def run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse errors
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_robots_table(env, capsys):
    code, out, err = run(capsys, "robots")
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert lines[0].split()[:4] == ["ROBOT", "STATUS", "X[m]", "Y[m]"]
    rows = {ln.split()[0]: ln.split() for ln in lines[1:]}
    assert {"cart1", "cart2", "cart3", "cart4"} <= set(rows)
    assert rows["cart2"][1] == "online"
    assert abs(float(rows["cart2"][3]) - 1.0) < 1.5  # cart2 lives around y = 1 m


def test_goal_wait_shows_progress_and_ends_succeeded(env, capsys):
    # cart2's goals keep more than 0.7 m (two footprints with their traffic margins) from the other carts,
    # else the traffic schedule answers 409 GOAL_OCCUPIED
    code, out, err = run(capsys, "goal", "cart2", "0.8", "1.3", "0.3", "--mode", "park", "--wait",
                         "--timeout", "90", *TOL)
    assert code == 0, (out, err)
    lines = out.splitlines()
    assert re.match(r"goal [0-9a-f]{32} accepted for cart2 \(park", lines[0])
    bars = [ln for ln in lines if ln.startswith("[")]
    assert len(bars) >= 2
    assert any(re.search(r"\d+%\s+\d+\.\d\d m to go", ln) for ln in bars)
    assert bars[-1].startswith("[" + "#" * 24 + "] 100%") and bars[-1].endswith("succeeded")
    goal_id = GOAL_ID.match(lines[0]).group(1)
    assert lines[-1].startswith(f"goal {goal_id} succeeded")

    code, out, _ = run(capsys, "goals", "--robot", "cart2")
    assert code == 0
    row = next(ln for ln in out.splitlines() if ln.startswith(goal_id))
    assert row.split()[1:3] == ["cart2", "park"] and "succeeded" in row


def test_goal_then_cancel(env, capsys):
    code, out, err = run(capsys, "goal", "cart2", "-1.0", "1.2", "90", "--deg", *TOL)
    assert code == 0, err
    goal_id = GOAL_ID.match(out).group(1)
    with env.api() as api:
        assert abs(api.get_goal(goal_id).pose[2] - math.pi / 2) < 1e-9
    code, out, err = run(capsys, "cancel", goal_id)
    assert code == 0, err
    assert out.strip().startswith(f"goal {goal_id} ")
    # A second cancel still reaches the tracker until the tracker itself reports the goal ended; then it
    # is refused (409 GOAL_NOT_ACTIVE) in one line.
    deadline = time.monotonic() + 20
    while True:
        code, _, err = run(capsys, "cancel", goal_id)
        if code != 0 or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert code == 1 and "GOAL_NOT_ACTIVE" in err and len(err.splitlines()) == 1, err


def test_watch_prints_live_error_and_speeds(env, capsys):
    code, out, err = run(capsys, "goal", "cart2", "0.3", "1.2", "0.0", "--mode", "point", *TOL)
    assert code == 0, err
    goal_id = GOAL_ID.match(out).group(1)
    code, out, err = run(capsys, "watch", "cart2", "--count", "4")
    assert code == 0, err
    tel = [ln for ln in out.splitlines() if not ln.startswith("status")]
    assert len(tel) == 4
    pattern = re.compile(r"e_x=\S+ m\s+e_y=\S+ m\s+e_theta=\S+ rad\s+"
                         r"v=[+-]\d\.\d{3} m/s\s+omega=[+-]\d\.\d{3}")
    assert all(pattern.search(ln) for ln in tel), tel
    assert any(re.search(r"e_x=[+-]\d\.\d{3} m", ln) for ln in tel), tel  # the goal's live error
    run(capsys, "cancel", goal_id)


def test_watch_over_zenoh(env, capsys):
    code, out, err = run(capsys, "watch", "cart2", "--zenoh", "--connect", env.zenoh, "--count", "2")
    assert code == 0, err
    lines = [ln for ln in out.splitlines() if not ln.startswith("status")]
    assert len(lines) == 2 and all("omega=" in ln for ln in lines)


def test_wait_timeout_exit_code(env, capsys):
    code, out, _ = run(capsys, "goal", "cart2", "0.3", "1.3", "0.0", "--mode", "park", "--wait",
                       "--timeout", "0.5", "--tolerance", "0.002", "0.005")
    assert code == 4
    run(capsys, "cancel", GOAL_ID.match(out).group(1))


@pytest.mark.parametrize(
    ("argv", "code", "needle"),
    [
        (["goal", "no_such_cart", "0", "0", "0"], 1, "ROBOT_UNKNOWN"),
        (["goal", "cart2", "5000", "0", "0"], 1, "pose.0"),
        (["goal", "cart2", "abc", "0", "0"], 2, "argument x: expected a number, got 'abc'"),
        (["goal", "cart2", "0", "nan", "0"], 2, "argument y: expected a finite number, got 'nan'"),
        (["goal", "cart2", "0", "0", "0", "--mode", "fly"], 2, "invalid choice: 'fly'"),
        (["goal", "cart2", "0", "0", "0", "--token", "wrong"], 1, "HTTP 401"),
        (["cancel", "not-an-id"], 1, "goal_id"),
        (["goal", "cart2", "0", "1", "0", "--reverse", "backwards"], 2, "argument --reverse: invalid choice"),
        (["goal", "cart2", "0", "1", "0", "--timing", "fast"], 2, "argument --timing: invalid choice"),
        (["goal", "cart2", "0", "1", "0", "--reverse-penalty", "inf"], 2,
         "argument --reverse-penalty: expected a finite number, got 'inf'"),
        (["goal", "cart2", "0", "1", "0", "--cusp-penalty", "x"], 2,
         "argument --cusp-penalty: expected a number"),
        (["goal", "cart2", "0", "1", "0", "--reverse-penalty", "0.5"], 1, "reverse_penalty"),  # the service's
        (["goal", "cart2", "0", "1", "0", "--reverse", "forbidden", "--cusp-penalty", "2"], 1,
         "cusp_penalty"),
        (["goal", "cart2", "0", "1", "0", "--mode", "park", "--timing", "cc"], 1, "timing"),
        (["goal", "cart2", "0", "1", "0", "--via", "1"], 2, "argument --via: expected X,Y or X,Y,TH"),
        (["goal", "cart2", "0", "1", "0", "--via", "1,nan"], 2, "argument --via: expected X,Y or X,Y,TH"),
        (["goal", "cart2", "0", "1", "0", "--via", "3000,1"], 1, "via.0.pose"),  # the service's
        (["goal", "cart2", "0", "1", "0", "--mode", "park", "--via", "1,1"], 1, "via"),
        (["goal", "cart2", "0", "1", "0", "--leg-v-max", "0.3,x"], 2, "argument --leg-v-max: expected"),
        (["goal", "cart2", "0", "1", "0", "--leg-v-max", "-1"], 2, "argument --leg-v-max: expected"),
        (["goal", "cart2", "0", "1", "0", "--leg-v-max", "0.3,0.3"], 1, "leg_v_max"),  # the service's
        (["robots", "--url", "http://127.0.0.1:9"], 1, "cannot reach the refcart service at http://127.0.0.1:9"),
    ],
)
def test_errors_are_one_line_naming_the_problem(env, capsys, argv, code, needle):
    got, out, err = run(capsys, *argv)
    assert got == code
    assert needle in err
    if code == 1:
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_missing_token_says_how_to_set_it(env, capsys, monkeypatch):
    monkeypatch.delenv("REFCART_TOKEN")
    code, _, err = run(capsys, "goal", "cart2", "0", "1", "0")
    assert code == 1 and "HTTP 401" in err and "REFCART_TOKEN" in err


def test_installed_entry_point(system):
    env = {**os.environ, "REFCART_URL": system.url, "REFCART_TOKEN": system.token}
    proc = subprocess.run([sys.executable, "-m", "refcart.main", "robots", "--json"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert '"id": "cart3"' in proc.stdout


def test_goal_planning_options_reach_the_service(env, capsys):
    for flags, planning in (
        (["--reverse", "forbidden", "--timing", "rs_exact"],
         {"timing": "rs_exact", "reversing": "forbidden", "reverse_penalty": None, "cusp_penalty": None}),
        (["--reverse", "penalised", "--reverse-penalty", "3", "--cusp-penalty", "0.5"],
         {"timing": "cc", "reversing": "penalised", "reverse_penalty": 3.0, "cusp_penalty": 0.5}),
    ):
        code, out, err = run(capsys, "goal", "cart2", "1.2", "0.9", "0.0", *flags, *TOL)
        assert code == 0, err
        assert f"timing {planning['timing']}, reversing {planning['reversing']}" in out  # the summary line
        goal_id = GOAL_ID.match(out).group(1)
        with env.api() as api:
            g = api.get_goal(goal_id)
        assert g.planning == planning, g.trajectory
        if planning["reversing"] == "forbidden":
            assert g.trajectory["reverse_length"] == 0.0
        run(capsys, "cancel", goal_id)


def test_goal_through_vias_reaches_the_service(env, capsys):
    vias = ["--via", "0.5,1.15", "--via", "1.0,1.0,-10"]
    code, out, err = run(capsys, "goal", "cart2", "1.3", "1.0", "0", *vias, "--deg", *TOL)
    assert code == 0, err
    goal_id = GOAL_ID.match(out).group(1)
    with env.api() as api:
        g = api.get_goal(goal_id)
    assert [v["pose"] for v in g.via] == [[0.5, 1.15], [1.0, 1.0, pytest.approx(math.radians(-10))]]
    assert all(v["error"] <= v["tolerance"][0] for v in g.via)  # the reference passes each
    run(capsys, "cancel", goal_id)


def test_goal_with_a_speed_cap_per_leg_reaches_the_service(env, capsys):
    code, out, err = run(capsys, "goal", "cart2", "1.3", "1.0", "0", "--via", "0.5,1.15", "--leg-v-max",
                         "0.15,-", *TOL)
    assert code == 0, err
    goal_id = GOAL_ID.match(out).group(1)
    with env.api() as api:
        t_via = api.get_goal(goal_id).via[0]["t"]
        tr = api.trajectory(goal_id, dt=0.01)
    v = [abs(vk) for tk, vk in zip(tr.t, tr.v, strict=True) if tk < t_via]
    assert max(v) <= 0.15 * (1.0 + 1e-3), max(v)  # the first leg's cap
    assert max(abs(vk) for vk in tr.v) > 0.15  # positive control: the second leg is faster
    run(capsys, "cancel", goal_id)


def test_progress_and_watch_lines_format():
    base = {"id": "a" * 32, "robot": "cart2", "state": "executing"}
    g = Goal.from_json({**base, "progress": {"fraction": 0.5, "distance_left": 1.234, "time_left": 3.21}})
    assert progress_line(g, width=10) == "[#####-----]  50%  1.23 m to go  ETA 3.2 s  executing"
    g = Goal.from_json({**base, "state": "parking", "progress": {"fraction": 0.25, "distance_left": 0.5,
                                                                  "time_left": None}})
    assert progress_line(g, width=4) == "[#---]  25%  0.50 m to go  parking"
    assert progress_line(Goal.from_json({**base, "state": "accepted"}), width=4) == "[----]   0%  accepted"
    g = Goal.from_json({**base, "trajectory": {"via": [{"pose": [1, 2]}, {"pose": [2, 2]}]},
                        "progress": {"fraction": 0.5, "distance_left": 1.0, "via_passed": 1}})
    assert progress_line(g, width=2) == "[#-]  50%  1.00 m to go  via 1/2  executing"
    t = Telemetry.from_json({"t": 1.0, "robot": "cart2", "state": "executing", "pose": [0, 0, 0],
                             "error": [0.01, -0.02, 0.003], "cmd": [0.25, -0.5],
                             "progress": {"fraction": 0.4, "distance_left": 1.0}})
    assert watch_line(t) == ("executing e_x=+0.010 m  e_y=-0.020 m  e_theta=+0.003 rad  v=+0.250 m/s  "
                             "omega=-0.500 rad/s   40%")


def test_pause_then_resume_holds_a_goal_and_drives_it_on(env, capsys):
    from clients.sdk import GoalMode, GoalState
    from harness import wait_until

    code, out, err = run(capsys, "pause", "cart2")
    assert code == 0 and out.strip() == "cart2 paused", (out, err)
    with env.api() as api:
        assert api.robot("cart2").paused
        here = api.robot("cart2").pose
        g = api.send_goal("cart2", (here[0] + 0.3, here[1], here[2]), GoalMode.PATH)
        assert g.state is GoalState.WAITING and g.reason == "PAUSED", g  # recorded, not driven
        code, out, err = run(capsys, "resume", "cart2")
        assert code == 0 and out.startswith(f"cart2 resumed; goal {g.id} "), (out, err)
        assert not api.robot("cart2").paused
        wait_until(lambda: api.get_goal(g.id).state is GoalState.SUCCEEDED, 90.0, 0.2,
                   lambda: f"the goal driven once resumed: {api.get_goal(g.id)}")
    code, _, err = run(capsys, "pause", "nobody")
    assert code == 1 and "ROBOT_UNKNOWN" in err and len(err.splitlines()) == 1, err
