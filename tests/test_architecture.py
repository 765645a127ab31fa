"""The layout's rules, checked: the import contract, module sizes, one home per concept."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("refcart", "clients", "service", "tracker", "robots", "wire", "planner", "control")
MAX_MODULE_LINES = 500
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
        ("wire/keys.py", "import tracker.claims  # noqa\n", "wire.keys"),
        ("tracker/claims.py", "import service.errors  # noqa\n", "tracker.claims"),
        ("robots/sim.py", "import clients.sdk  # noqa\n", "robots.sim"),
        ("service/errors.py", "import refcart.main  # noqa\n", "service.errors"),
        ("control/laws.py", "import zenoh  # noqa\n", "control.laws"),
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


def test_no_source_module_over_the_limit() -> None:
    sizes = {
        str(p.relative_to(ROOT)): len(p.read_text().splitlines())
        for pkg in (*PACKAGES, "bench")
        for p in (ROOT / pkg).rglob("*.py")
    }
    dashboard = {  # the web dashboard's ES modules follow the same rule
        str(p.relative_to(ROOT)): len(p.read_text().splitlines())
        for p in (ROOT / "clients" / "dashboard").glob("*.js")
    }
    assert len(sizes) > 50  # the walk found the tree
    assert max(sizes.values()) > 100  # and sees real modules
    assert "clients/dashboard/app.js" in dashboard and max(dashboard.values()) > 100  # and the dashboard's
    sizes.update(dashboard)
    over = {k: v for k, v in sizes.items() if v > MAX_MODULE_LINES}
    assert not over, f"modules over {MAX_MODULE_LINES} lines: {over}"


def test_goal_states_have_one_home() -> None:
    from clients.sdk.models import GoalState as SdkState
    from service.schemas import ACTIVE_STATES as SERVICE_ACTIVE
    from service.schemas import TERMINAL_STATES as SERVICE_TERMINAL
    from service.schemas import GoalState as ServiceState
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

    from service.schemas import RobotId
    from wire.errors import ProtocolError
    from wire.keys import ROBOT_ID_PATTERN, validate_robot_id

    pattern = next(m.pattern for m in RobotId.__metadata__ if getattr(m, "pattern", None))
    assert pattern == ROBOT_ID_PATTERN
    for good in ("cart1", "_x", "a.b-c", "A" * 64):
        assert validate_robot_id(good) == good and re.match(pattern, good)
    for bad in ("-cart", ".cart", "", "a/b", "a*", "A" * 65, "alive", "tracker", "claim", "fleet", "batch"):
        with pytest.raises(ProtocolError):
            validate_robot_id(bad)
