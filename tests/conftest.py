"""Shared fixtures: a Zenoh hub on a free loopback port and a group of ``refcart`` processes.

See ``tests/fleet_helpers.py``.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fleet_helpers import ProcGroup, ZenohHub  # noqa: E402


@pytest.fixture(scope="module")
def zenoh_hub() -> Iterator[ZenohHub]:
    """A zenoh router in the test process (module scope); children connect with ``hub.zenoh_args()``."""
    hub = ZenohHub()
    yield hub
    hub.close()


@pytest.fixture
def procs(request, zenoh_hub: ZenohHub) -> Iterator[ProcGroup]:
    """``refcart`` subprocesses of one test, connected to ``zenoh_hub``, stopped at teardown."""
    group = ProcGroup(f"{request.module.__name__.rsplit('.', 1)[-1]}/{request.node.name}", zenoh_hub)
    yield group
    group.close()
