"""``refcart simulate`` / ``refcart figures`` and strict scenario validation."""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from control.cart import DEFAULT_CART
from offline.figures import FIGURES, SCENARIO_DIR
from offline.scenario import ScenarioError, load_scenario, parse_scenario, run_scenario
from refcart.main import main

pytestmark = pytest.mark.process

HEADER = "t,x,y,theta,x_r,y_r,theta_r,v_r,omega_r,v,omega,e_x,e_y,e_theta"
EXAMPLE_SCENARIO = {
    "cart": {
        "pose": [0.0, -1.0, 2.5],
        "d": 0.0,
        "wheel_radius": 0.05,
        "half_axle": 0.2,
        "max_wheel_speed": None,
    },
    "law": {"name": "eq28", "gains": {"g1": 1.0, "g2": 1.0, "g3": 1.5}},
    "reference": {"kind": "constant", "pose": [0.0, 0.0, 0.0], "v": 1.0, "omega": 0.0},
    "duration": 20.0,
    "dt": 0.01,
    "control_period": None,
}


def _write(tmp_path: Path, doc, name="scenario.json") -> Path:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def _read_csv(path: Path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_simulate_issue_example_writes_csv_and_plot(tmp_path, capsys):
    sc = _write(tmp_path, EXAMPLE_SCENARIO)
    out, png = tmp_path / "run.csv", tmp_path / "run.png"
    assert main(["simulate", str(sc), "--out", str(out), "--plot", str(png)]) == 0
    header, data = _read_csv(out)
    assert ",".join(header[:14]) == HEADER
    assert data.shape[0] == 2001
    np.testing.assert_allclose(data[:, 0], np.arange(2001) * 0.01, atol=1e-9)
    np.testing.assert_allclose(data[0, 1:4], [0.0, -1.0, 2.5])
    assert np.all(np.isfinite(data))
    # converged by the end: the error columns are the law's X
    assert np.max(np.abs(data[-1, 11:14])) < 1e-4
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_point_scenario_has_nan_reference_columns(tmp_path):
    doc = {
        "cart": {"pose": [-1.0, 1.5, 0.0], "d": 0.3},
        "law": {"name": "eq14"},
        "reference": {"kind": "point", "target": [0.5, 0.0]},
        "duration": 1.0,
    }
    out = tmp_path / "p.csv"
    assert main(["simulate", str(_write(tmp_path, doc)), "--out", str(out)]) == 0
    header, data = _read_csv(out)
    assert np.all(np.isnan(data[:, 4:9]))
    assert np.all(data[:, 13] == 0.0)
    assert np.all(np.isfinite(data[:, [1, 2, 3, 9, 10, 11, 12]]))


def test_zoh_and_saturation_from_scenario(tmp_path):
    doc = copy.deepcopy(EXAMPLE_SCENARIO)
    doc["cart"]["max_wheel_speed"] = 15.0
    doc["control_period"] = 0.05
    doc["duration"] = 3.0
    out = tmp_path / "z.csv"
    assert main(["simulate", str(_write(tmp_path, doc)), "--out", str(out)]) == 0
    header, data = _read_csv(out)
    wr, wl = data[:, header.index("wheel_right")], data[:, header.index("wheel_left")]
    assert np.max(np.maximum(np.abs(wr), np.abs(wl))) <= 15.0 + 1e-6
    v = data[:-1, 9].reshape(-1, 5)
    assert np.all(v == v[:, :1])


BAD = [
    ("unknown top key", lambda d: d.update(speed=1.0), "speed: unknown key"),
    ("unknown cart key", lambda d: d["cart"].update(mass=3.0), "cart.mass: unknown key"),
    ("missing pose", lambda d: d["cart"].pop("pose"), "cart.pose: missing required key"),
    ("short pose", lambda d: d["cart"].update(pose=[0, 1]), "cart.pose: must be a list of 3 numbers"),
    ("string in pose", lambda d: d["cart"].update(pose=[0, "a", 1]), "cart.pose[1]: must be a number"),
    ("negative radius", lambda d: d["cart"].update(wheel_radius=-0.05), "cart.wheel_radius: must be > 0"),
    ("bool half axle", lambda d: d["cart"].update(half_axle=True), "cart.half_axle: must be a number"),
    ("zero wheel limit", lambda d: d["cart"].update(max_wheel_speed=0), "cart.max_wheel_speed: must be > 0"),
    ("unknown law", lambda d: d["law"].update(name="eq99"), "law.name:"),
    ("unknown gain", lambda d: d["law"]["gains"].update(g4=1.0), "law.gains: eq28"),
    ("negative gain", lambda d: d["law"]["gains"].update(g2=-1.0), "g2 > 0"),
    ("gains not object", lambda d: d["law"].update(gains=[1, 2]), "law.gains: must be an object"),
    ("eq28 with d", lambda d: d["cart"].update(d=0.2), "cart.d: eq28: condition d = 0"),
    ("eq14 with d=0", lambda d: d.update(law={"name": "eq14"}), "cart.d: eq14: condition d != 0"),
    ("eq26 k4^2 >= k5", lambda d: d.update(law={"name": "eq26", "gains": {"k4": 2, "k5": 1}}), "k4^2 < k5"),
    ("eq25 v_r = 0", lambda d: d.update(law={"name": "eq25", "gains": {"v_r": 0}}), "v_r != 0"),
    ("point law on moving ref", lambda d: d.update(law={"name": "eq13"}), "reference.kind: law eq13"),
    (
        "tracking law on point",
        lambda d: d.update(reference={"kind": "point", "target": [0, 0]}),
        "needs a moving",
    ),
    ("unknown ref kind", lambda d: d["reference"].update(kind="spiral"), "reference.kind: must be one of"),
    ("unknown ref key", lambda d: d["reference"].update(target=[0, 0]), "reference.target: unknown key"),
    ("missing v", lambda d: d["reference"].pop("v"), "reference.v: missing required key"),
    ("NaN v", lambda d: d["reference"].update(v="NaN"), "reference.v: must be a number"),
    ("negative duration", lambda d: d.update(duration=-1), "duration: must be > 0"),
    ("missing duration", lambda d: d.pop("duration"), "duration: missing required key"),
    ("dt too big", lambda d: d.update(dt=50.0), "dt: must not exceed duration"),
    ("too many steps", lambda d: d.update(dt=1e-6), "dt: duration / dt"),
    (
        "bad control period",
        lambda d: d.update(control_period=0.015),
        "control_period: must be an integer multiple",
    ),
    (
        "park amplitude",
        lambda d: d.update(reference={"kind": "park", "goal": [0, 0, 0], "amplitude": 0, "period": 8}),
        "reference.amplitude: must be > 0",
    ),
    (
        "park tolerance",
        lambda d: d.update(
            reference={"kind": "park", "goal": [0, 0, 0], "amplitude": 1, "period": 8, "tolerance": [0.1]}
        ),
        "reference.tolerance: must be a list of 2 numbers",
    ),
    (
        "missing trajectory",
        lambda d: d.update(reference={"kind": "trajectory", "file": "nope.json"}),
        "reference.file: cannot read",
    ),
    (
        "lq at rest",
        lambda d: d.update(law={"name": "lq"}, reference={"kind": "constant", "pose": [0, 0, 0], "v": 0.0}),
        "at t = 0 s: lq: condition v_r and omega_r not both zero",
    ),
]


@pytest.mark.parametrize("mutate,expected", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_scenarios_are_rejected_with_a_message_naming_the_key(tmp_path, capsys, mutate, expected):
    doc = copy.deepcopy(EXAMPLE_SCENARIO)
    mutate(doc)
    out = tmp_path / "run.csv"
    code = main(["simulate", str(_write(tmp_path, doc)), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert expected in err
    assert err.startswith("refcart simulate: error: ") and err.count("\n") == 1
    assert "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "text,expected",
    [
        ("{not json", "not valid JSON"),
        ('{"duration": NaN}', "not valid JSON"),
        ("[1, 2]", "must be an object"),
    ],
)
def test_unparsable_scenarios(tmp_path, capsys, text, expected):
    code = main(["simulate", str(_write(tmp_path, text)), "--out", str(tmp_path / "o.csv")])
    assert code == 2 and expected in capsys.readouterr().err


def test_missing_scenario_file_and_output_directory(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "none.json"), "--out", str(tmp_path / "o.csv")]) == 2
    assert "cannot read" in capsys.readouterr().err
    sc = _write(tmp_path, EXAMPLE_SCENARIO)
    assert main(["simulate", str(sc), "--out", str(tmp_path / "no" / "o.csv")]) == 2
    assert "--out: directory" in capsys.readouterr().err


def test_real_command_line_has_no_traceback(tmp_path):
    doc = copy.deepcopy(EXAMPLE_SCENARIO)
    doc["cart"]["wheel_radius"] = "big"
    env = {**os.environ, "REFCART_DEBUG": ""}
    env.pop("REFCART_DEBUG")
    exe = Path(sys.executable).with_name("refcart")
    proc = subprocess.run(
        [str(exe), "simulate", str(_write(tmp_path, doc)), "--out", str(tmp_path / "o.csv")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "cart.wheel_radius: must be a number" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_trajectory_reference_from_the_planner(tmp_path):
    planner_api = pytest.importorskip("planner.api")
    from planner.reference.codec import from_json as reference_from_json

    ref = planner_api.plan((0.0, 0.0, 0.0), (3.0, 1.0, 0.0))
    traj = tmp_path / "traj.json"
    traj.write_text(json.dumps(ref.to_json(dt=0.1)))
    doc = {
        "cart": {"pose": [0.0, -0.3, 0.3]},
        "law": {"name": "eq28"},
        "reference": {"kind": "trajectory", "file": "traj.json"},
        "duration": math.ceil(ref.duration) + 2.0,
    }
    sc = load_scenario(_write(tmp_path, doc))
    res = run_scenario(sc)
    rebuilt = reference_from_json(json.loads(traj.read_text()))
    s = rebuilt.sample(res.t)
    np.testing.assert_allclose(res["x_r"][:, 0], s.x, atol=1e-12)
    np.testing.assert_allclose(res["v_r"][:, 0], s.v, atol=1e-12)
    # the cart follows it: the along-track and heading errors shrink while the reference moves
    k = int(ref.duration / sc.dt)
    assert abs(res["e_x"][k, 0]) < 0.05 and abs(res["e_theta"][k, 0]) < 0.05
    assert abs(res["e_theta"][0, 0]) == pytest.approx(0.3)
    # a file that is JSON but not a trajectory is reported on reference.file
    (tmp_path / "traj.json").write_text(json.dumps({"kind": "trajectory", "segments": "x"}))
    with pytest.raises(ScenarioError, match="reference.file: .* is not a valid trajectory"):
        load_scenario(tmp_path / "scenario.json")


@pytest.mark.parametrize("name", list(FIGURES))
def test_shipped_figure_scenarios_are_valid(name):
    sc = load_scenario(SCENARIO_DIR / f"{name}.json")
    assert (
        sc.law.name == {"fig3": "eq13", "fig4": "eq14", "fig5": "eq25", "fig6": "eq28", "fig7": "eq28"}[name]
    )
    if name == "fig4":
        assert sc.law.d != 0.0
    if name == "fig6":
        assert sc.reference_kind == "park" and sc.stop is not None


def test_figures_command_writes_five_pngs(tmp_path, capsys):
    out = tmp_path / "figs"
    assert main(["figures", "--out", str(out)]) == 0
    for name in FIGURES:
        data = (out / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert 10_000 < len(data) < 300_000
    assert capsys.readouterr().out.count("wrote") == 5


def test_figures_command_reports_a_bad_scenario_directory(tmp_path, capsys):
    assert main(["figures", "--out", str(tmp_path), "--scenarios", str(tmp_path / "none")]) == 2
    assert "--scenarios" in capsys.readouterr().err
    (tmp_path / "s").mkdir()
    assert main(["figures", "--out", str(tmp_path), "--scenarios", str(tmp_path / "s")]) == 2
    assert re.search(r"cannot read \S*fig3\.json", capsys.readouterr().err)


def test_parse_scenario_defaults():
    sc = parse_scenario(
        {
            "cart": {"pose": [0, 0, 0]},
            "law": {"name": "eq28"},
            "reference": {"kind": "constant", "pose": [0, 0, 0], "v": 1},
            "duration": 1,
        }
    )
    assert sc.dt == 0.01 and sc.control_period is None
    assert (sc.law.d, sc.cart.wheel_radius, sc.cart.half_axle, sc.cart.max_wheel_speed) == (
        0.0,
        DEFAULT_CART.wheel_radius,
        DEFAULT_CART.half_axle,
        None,
    )
    assert sc.reference.omega == 0.0
    assert dict(sc.law.gains) == {"g1": 1.0, "g2": 1.0, "g3": 1.5}
