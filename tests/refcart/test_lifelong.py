"""Ten carts for 90 s through ``refcart up`` on the shipped warehouse floor, sent from station to station.

:func:`bench.lifelong.run_row` starts ``refcart up --carts 10 --stations
examples/maps/warehouse-aisles.stations.json``, gives every cart whose goal ended a new random free
station over REST for 90 s, then waits for every goal to end, recording the carts' poses and commands
over Zenoh.  Every pair of recorded footprints stays apart over the whole run, no goal stays unfinished
longer than its own motion (its reference's duration less the holds written into it) plus 120 s from its
POST, and at least 95 % of the goals succeed.  The positive controls: every
cart was recorded, goals were posted for every cart and most ended (the figures are not those of an idle
floor), and the overlap check itself counts the overlaps of crafted tracks
(``tests/test_harness_tracks.py``).
"""

from __future__ import annotations

import json

import pytest

from bench import lifelong
from harness import artifact_dir

pytestmark = pytest.mark.system

CARTS = 10  # [-]
RUN = 90.0  # [s] of posting
UNFINISHED = 120.0  # [s] no goal stays unfinished longer than its own motion plus this, from its POST
#: [s] after the posting stops, for every goal to end: a trip across the floor posted last (up to about
#: 140 s at 0.5 m/s with its holds) and the overtime (a late one shows as stuck); it ends with the last goal
DRAIN = 140.0 + UNFINISHED
SUCCESS = 0.95  # [-] share of the goals that succeed


@pytest.mark.solo  # ten carts moving for minutes, bounded in time: run alone, after the parallel part
def test_ten_carts_station_to_station_for_90_s():
    logs = artifact_dir("test_lifelong")
    row = lifelong.run_row(CARTS, RUN / 60.0, 5, "traffic", logs, drain=DRAIN)
    (logs / "row.json").write_text(json.dumps(row, indent=1))
    summary = {k: row[k] for k in ("posted", "outcomes", "answers", "longest_unfinished_s",
                                   "longest_overtime_s", "least_clearance_m", "least_pair", "collisions",
                                   "decision_p50_s", "decision_p99_s", "answer_p99_s", "plan_p99_s",
                                   "loadavg")}
    print(f"lifelong, {CARTS} carts for {RUN:g} s: {summary}")
    # positive controls: every cart was recorded and sent somewhere, and the goals were not all still open
    assert row["carts_recorded"] == CARTS, row
    assert row["posted"] >= CARTS and row["decision_n"] >= CARTS, summary
    # every pair of recorded footprints stays apart
    assert row["collisions"] == 0, json.dumps(row["collision_episodes"], indent=1)
    assert row["least_clearance_m"] > 0.0, summary
    # no goal is unfinished 120 s beyond its own motion (a long trip is no stuck goal)
    assert row["active_after_drain"] == 0, summary
    assert row["longest_overtime_s"] <= UNFINISHED, summary
    assert row["longest_overtime_s"] > 0.0, summary  # positive control: it counts what is not motion
    # at least 95 % of the goals succeed
    assert row["succeeded"] >= SUCCESS * row["posted"], summary
