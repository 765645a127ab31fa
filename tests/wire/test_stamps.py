"""The command-stamp rule (wire.stamps): stale, fresh and future stamps, one at a time and in arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wire.stamps import MAX_CLOCK_SKEW, Freshness, classify, classify_many

pytestmark = pytest.mark.unit

NOW = 1_800_000_000.0  # [s UNIX]
MAX_AGE = 0.5  # [s]


def test_a_stamp_is_fresh_within_its_age_and_the_skew_and_dropped_outside():
    assert classify(NOW - 0.49, NOW, MAX_AGE) is Freshness.FRESH
    assert classify(NOW + 0.9 * MAX_CLOCK_SKEW, NOW, MAX_AGE) is Freshness.FRESH  # a clock slightly ahead
    assert classify(NOW - 0.51, NOW, MAX_AGE) is Freshness.STALE  # made before a freeze, sent after it
    assert classify(NOW + 1.1 * MAX_CLOCK_SKEW, NOW, MAX_AGE) is Freshness.FUTURE
    assert classify(math.nan, NOW, MAX_AGE) is Freshness.STALE
    assert classify(math.inf, NOW, MAX_AGE) is Freshness.STALE


def test_an_array_of_stamps_is_classified_as_one_at_a_time():
    t = np.array([NOW - 0.49, NOW - 0.51, NOW + 0.9 * MAX_CLOCK_SKEW, NOW + 1.1 * MAX_CLOCK_SKEW, math.nan])
    assert classify_many(t, NOW, MAX_AGE).tolist() == [int(classify(x, NOW, MAX_AGE)) for x in t.tolist()]
