"""Fixtures of the whole suite: a Zenoh hub on a free loopback port and the processes of one test.

The harness itself is the installed ``harness`` package; import from it, never from a ``conftest``
module.

Every test module declares its level with ``pytestmark`` (collection fails on a module with none or two):

- ``unit``: in the test process only (pure calculators, ``TestClient``, the schedule in simulated time);
- ``process``: real child processes or sessions of one or two components (a ``refcart serve``, a sim and a
  tracker, a planning pool, Zenoh on loopback, rclpy in a loopback-only network namespace);
- ``system``: the whole topology (``refcart up``, a fleet of trackers, several hosts, ROS 2 end to end,
  the dashboard in Chromium, the chaos run).

``pytest -m unit`` runs in about a minute; ``make test`` runs all three.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness import Procs, ZenohHub, artifact_dir_of

LEVELS = ("unit", "process", "system")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Refuse a test module that does not say its level (exactly one of :data:`LEVELS`)."""
    bad = sorted({str(item.path.relative_to(config.rootpath)) for item in items
                  if len({m.name for m in item.iter_markers()} & set(LEVELS)) != 1})
    if bad:
        raise pytest.UsageError(f"test modules without exactly one of the markers {LEVELS}: {bad}")


@pytest.fixture(scope="module")
def zenoh_hub() -> Iterator[ZenohHub]:
    """A zenoh router in the test process (module scope); children connect with ``hub.zenoh_args()``."""
    with ZenohHub() as hub:
        yield hub


@pytest.fixture
def procs(request: pytest.FixtureRequest, zenoh_hub: ZenohHub) -> Iterator[Procs]:
    """``refcart`` subprocesses of one test, connected to ``zenoh_hub``, all stopped at teardown; logs in
    ``tests/artifacts/<test module>/<test name>/``."""
    with Procs(artifact_dir_of(request), zenoh_hub) as group:
        yield group
