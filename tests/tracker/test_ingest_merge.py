"""Pose batches reach the core as array blocks; the merge keeps the newest stamp of each slot across
blocks and per-robot poses, and an older stamp never replaces a newer pose already merged."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.core import TrackerCore
from tracker.ingest import store_poses
from tracker.params import TrackerParams

pytestmark = pytest.mark.unit

T0 = 1_000_000.0  # [s]


def _vals(t: float, x: float, n: int) -> np.ndarray:
    v = np.zeros((n, 6))
    v[:, 0], v[:, 1] = t, x
    return v


def test_newest_stamp_of_each_slot_wins_across_blocks_and_per_robot_poses():
    core = TrackerCore(TrackerParams(tracker_id="t-merge"))
    for k in range(4):
        core.slot(f"c{k}")
    store_poses(core, np.array([0, 1, 2]), _vals(T0 + 1.0, 1.0, 3))
    store_poses(core, np.array([2, 1]), np.array([[T0 + 2.0, 2.0, 0, 0, 0, 0], [T0 + 0.5, 0.5, 0, 0, 0, 0]]))
    core.set_pose("c1", T0 + 0.8, 0.8, 0.0, 0.0, 0.0, 0.0)  # per-robot, older than the first batch's
    core.set_pose("c3", T0 + 3.0, 3.0, 0.0, 0.0, 0.0, 0.0)
    core.tick(T0 + 3.0)
    s = core.slots
    assert s.pt[:4].tolist() == [T0 + 1.0, T0 + 1.0, T0 + 2.0, T0 + 3.0]
    assert s.px[:4].tolist() == [1.0, 1.0, 2.0, 3.0]
    # one block alone goes straight in; an older stamp than the merged pose is ignored
    store_poses(core, np.array([0, 2]), np.array([[T0 + 4.0, 4.0, 0, 0, 0, 0], [T0 + 1.5, 1.5, 0, 0, 0, 0]]))
    core.tick(T0 + 4.0)
    assert s.px[:3].tolist() == [4.0, 1.0, 2.0] and s.pt[0] == T0 + 4.0
