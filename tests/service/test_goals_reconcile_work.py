"""A reconciliation round does work proportional to what can change, not to every goal the boards hold.

In process (a real SQLite goal log, the in-process transport answering the boards): the boards report
hundreds of finished goals and a few running ones.  Counted, not timed: the round reads the log for
the goals it can learn something about (active in the log, or reported running), not for each report.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
from goal_rows import goal_row

from service.goals.owners import GoalOwners
from service.goals.reconcile import Reconciler
from service.goals.store import GoalStore
from service.hub import Hub
from service.robots.transport import Link, LocalTransport
from wire.payloads import Status

pytestmark = pytest.mark.unit

FINISHED = 400  # [-] goals finished long ago, on the boards and in the log
ACTIVE = 3  # [-] goals running


class Boards(LocalTransport):
    """The in-process transport, its trackers' goal boards answering ``reports``."""

    def __init__(self) -> None:
        super().__init__()
        self.reports: list[Status] = []

    def goal_reports(self) -> list[Status]:
        return list(self.reports)


def test_a_round_reads_the_log_only_for_the_goals_it_can_learn_about(tmp_path: Path):
    store = GoalStore(tmp_path / "g.sqlite3")
    t = Boards()
    t.open()
    t.announce_tracker("trk")
    now = time.time()
    for i in range(FINISHED):
        store.insert(goal_row(i, robot=f"r{i % 50}", state="succeeded"), None)
        t.reports.append(Status(t=now, robot=f"r{i % 50}", tracker="trk", goal_id=f"{i:032x}",
                                state="succeeded"))
    for j in range(ACTIVE):
        i = FINISHED + j
        store.insert(goal_row(i, robot=f"a{j}", state="executing"), None)
        t.reports.append(Status(t=now, robot=f"a{j}", tracker="trk", goal_id=f"{i:032x}", state="executing"))
    lost = FINISHED + ACTIVE  # ended by the service (canceled), yet its tracker still runs it
    store.insert(goal_row(lost, robot="x", state="canceled"), None)
    t.reports.append(Status(t=now, robot="x", tracker="trk", goal_id=f"{lost:032x}", state="executing"))
    link = Link(t)
    owners = GoalOwners(link, store)
    applied: list[tuple[str, dict]] = []
    recanceled: list[tuple[str, str]] = []
    rec = Reconciler(store, link, owners, Hub(), lambda robot, data: applied.append((robot, data)),
                     lambda robot, gid: recanceled.append((robot, gid)))
    reads = 0
    get = store.get

    def counted(gid: str):
        nonlocal reads
        reads += 1
        return get(gid)

    store.get = counted  # the work counted: log reads of the round
    chosen = asyncio.run(rec.round("period"))
    assert len(chosen) == FINISHED + ACTIVE + 1  # every report was answered and chosen
    # positive controls: the running goals were applied, the lost cancel sent again
    assert sorted(r for r, _ in applied) == [f"a{j}" for j in range(ACTIVE)]
    assert recanceled == [("x", f"{lost:032x}")]
    # the work: a few log reads per goal it could learn about, none for the finished ones
    assert reads <= 3 * (ACTIVE + 1), reads
    assert rec.counters.examined == ACTIVE + 1
