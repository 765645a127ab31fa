"""Fixtures of the whole suite: a Zenoh hub on a free loopback port and the processes of one test.

The harness itself is the installed ``harness`` package; import from it, never from a ``conftest``
module.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness import Procs, ZenohHub, artifact_dir_of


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
