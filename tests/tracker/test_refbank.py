"""The reference bank (:class:`tracker.refbank.RefBank`) samples a reference as the planner does."""

from __future__ import annotations

import numpy as np
import pytest

from control import kinematics as kin
from planner.api import plan
from planner.reference.parking import ParkingReference
from tracker.refbank import RefBank

pytestmark = pytest.mark.unit


def test_reference_bank_matches_the_planner_sample():
    ref = plan((0.0, 0.0, 0.0), (2.0, 1.0, 1.57))
    park = ParkingReference.within_limits((1.0, 1.0, 3.1), amplitude=0.3)
    bank = RefBank(2)
    rng = np.random.default_rng(1)
    for slot, r, t_from in ((0, ref, 0.7), (1, park, 3.0)):
        bank.fill(slot, r, t_from)
        t = t_from + rng.uniform(0.0, (bank.width - 1) * bank.dt, 500)
        got = bank.sample(np.full(t.size, slot), t)
        want = r.sample(t)
        assert np.max(np.hypot(got[0] - want.x, got[1] - want.y)) < 1e-6
        assert np.max(np.abs(kin.wrap_angle(got[2] - want.theta))) < 1e-6
        assert np.max(np.abs(got[3] - want.v)) < 1e-4 and np.max(np.abs(got[4] - want.omega)) < 1e-4
