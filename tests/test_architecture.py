"""The layout's rules, checked: the import contract, no import cycle, one home per concept."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from harness.imports import SOURCE_PACKAGES, cycles, graph

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = SOURCE_PACKAGES
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=cwd, capture_output=True, text=True,
                          timeout=120, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(cwd)})


def test_import_contract_is_kept() -> None:
    res = _lint_imports(ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout


@pytest.mark.parametrize(
    ("module", "line", "broken"),
    [
        # positive controls: each arrow climbs a layer, and the contract must name it
        ("control/kinematics.py", "import planner.limits  # noqa\n", "control.kinematics"),
        ("planner/limits.py", "import wire.keys  # noqa\n", "planner.limits"),
        ("wire/keys.py", "import tracker.fleet.claims  # noqa\n", "wire.keys"),
        ("tracker/fleet/claims.py", "import service.errors  # noqa\n", "tracker.fleet.claims"),
        ("robots/sim.py", "import clients.sdk  # noqa\n", "robots.sim"),
        ("service/errors.py", "import refcart.main  # noqa\n", "service.errors"),
        ("control/laws.py", "import zenoh  # noqa\n", "control.laws"),
        ("control/laws.py", "import control.catalogue  # noqa\n", "control.laws"),
        ("planner/api.py", "import traffic.schedule  # noqa\n", "planner.api"),
        ("traffic/schedule.py", "import service.errors  # noqa\n", "traffic.schedule"),
        ("traffic/schedule.py", "import tracker.params  # noqa\n", "traffic.schedule"),
        ("wire/keys.py", "import session.zconf  # noqa\n", "wire.keys"),
        ("wire/keys.py", "import control.kinematics  # noqa\n", "wire.keys"),
        ("process/loop.py", "import wire.keys  # noqa\n", "process.loop"),
        ("session/zconf.py", "import offline.cli  # noqa\n", "session.zconf"),
        ("service/planning.py", "import traffic.testing.sim  # noqa\n", "service.planning"),
        ("tracker/params.py", "import harness.wait  # noqa\n", "tracker.params"),
    ],
)
def test_import_contract_catches_a_climbing_arrow(
    tmp_path: Path, module: str, line: str, broken: str
) -> None:
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.json",
                                                                                   "*.png", "*.html", "*.js"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    assert _lint_imports(tmp_path).returncode == 0  # the copy keeps the contract before the edit
    target = tmp_path / module
    target.write_text(target.read_text() + "\n" + line)
    res = _lint_imports(tmp_path)
    assert res.returncode != 0
    assert broken in res.stdout


def test_no_module_level_import_cycle() -> None:
    """No cycle among the source modules' module-level imports, ``TYPE_CHECKING`` blocks included."""
    g = graph()
    assert len(g) > 100 and "control.kinematics" in g["control.laws"]  # the walk sees the tree and its edges
    assert not cycles(g), cycles(g)


def test_the_cycle_finder_sees_type_checking_and_relative_imports(tmp_path: Path) -> None:
    # positive control: a cycle closed only under TYPE_CHECKING, and one through a relative import
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    lazy_type = "from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from pkg.b import B\n"
    (pkg / "a.py").write_text(lazy_type)
    (pkg / "b.py").write_text("import pkg.a\n")
    (pkg / "c.py").write_text("from . import d\n")
    (pkg / "d.py").write_text("from .c import x\n")
    (pkg / "e.py").write_text("def f():\n    import pkg.a\n")  # lazy: not a module-level edge
    (pkg / "f.py").write_text("import pkg.e\n")
    g = graph(tmp_path, ["pkg"])
    assert cycles(g) == [["pkg.a", "pkg.b"], ["pkg.c", "pkg.d"]]
    assert "pkg.a" in graph(tmp_path, ["pkg"], depth="any")["pkg.e"] and "pkg.a" not in g["pkg.e"]


def test_goal_states_have_one_home() -> None:
    from clients.sdk.models import GoalState as SdkState
    from service.goals.states import ACTIVE_STATES as SERVICE_ACTIVE
    from service.goals.states import TERMINAL_STATES as SERVICE_TERMINAL
    from service.goals.states import GoalState as ServiceState
    from wire import states

    wire_states = {s.value for s in states.GoalState} - {"idle"}  # idle is telemetry only
    # the service's own states: aborted (no tracker finished it), waiting (for traffic, before publication)
    assert {s.value for s in ServiceState} == wire_states | {"aborted", "waiting"}
    assert {s.value for s in SdkState} == {s.value for s in ServiceState}  # the SDK's mirror matches
    assert {s.value for s in SERVICE_ACTIVE} == {s.value for s in states.ACTIVE_STATES} | {"waiting"}
    assert {s.value for s in SERVICE_TERMINAL} == {s.value for s in states.TERMINAL_STATES} | {"aborted"}
    assert {s.value for s in SdkState if s.terminal} == {s.value for s in SERVICE_TERMINAL}
    assert not states.ACTIVE_STATES & states.TERMINAL_STATES


def test_robot_id_rule_is_shared() -> None:
    import re

    from service.api.schemas import RobotId
    from wire.errors import ProtocolError
    from wire.keys import ROBOT_ID_PATTERN, validate_robot_id

    pattern = next(m.pattern for m in RobotId.__metadata__ if getattr(m, "pattern", None))
    assert pattern == ROBOT_ID_PATTERN
    for good in ("cart1", "_x", "a.b-c", "A" * 64):
        assert validate_robot_id(good) == good and re.match(pattern, good)
    for bad in ("-cart", ".cart", "", "a/b", "a*", "A" * 65, "alive", "tracker", "claim", "fleet", "batch"):
        with pytest.raises(ProtocolError):
            validate_robot_id(bad)


def test_every_traffic_module_is_under_the_harness_contract() -> None:
    """The contract that production code imports no test code names each production module of traffic/."""
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    guard = next(c for c in contracts if "traffic.testing" in c.get("forbidden_modules", []))
    production = {f"traffic.{p.stem}" for p in (ROOT / "traffic").glob("*.py") if p.stem != "__init__"}
    assert production and "traffic.schedule" in production  # positive control: the walk finds the schedule
    assert production <= set(guard["source_modules"]), production - set(guard["source_modules"])
