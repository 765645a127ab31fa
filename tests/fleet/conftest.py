"""The fleet tests run their own router *process* (``harness.fleet.Stack``): ``procs`` without a hub."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness import Procs, artifact_dir_of


@pytest.fixture
def procs(request: pytest.FixtureRequest) -> Iterator[Procs]:
    """The processes of one test, logs in ``tests/artifacts/<module>/<test>/``, all stopped at teardown."""
    with Procs(artifact_dir_of(request)) as group:
        yield group
