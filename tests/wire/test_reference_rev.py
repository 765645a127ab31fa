"""``Reference.rev``: the revision of a goal's reference, decoded and validated like the JSON Schema says."""

from __future__ import annotations

import json

import pytest

from wire.errors import ProtocolError
from wire.payloads import MAX_REV, Reference
from wire.schema import validate_schema

pytestmark = pytest.mark.unit

BASE = {"type": "reference", "goal_id": "g", "robot": "cart1", "mode": "park", "t0": 1.0, "goal": [0, 0, 0]}


def test_rev_defaults_to_zero_and_round_trips():
    assert Reference.from_dict(BASE).rev == 0
    ref = Reference.from_dict({**BASE, "rev": 7})
    assert ref.rev == 7 and Reference.decode(ref.encode()).rev == 7
    assert json.loads(ref.encode())["rev"] == 7
    validate_schema("reference", json.loads(ref.encode()))
    assert Reference.from_dict({**BASE, "rev": 3.0}).rev == 3  # an integer to JSON Schema too
    validate_schema("reference", {**BASE, "rev": 3.0})


@pytest.mark.parametrize("rev", [-1, 1.5, True, "2", None, MAX_REV + 1])
def test_bad_revisions_are_refused_by_decoder_and_schema(rev):
    with pytest.raises(ProtocolError) as exc:
        Reference.from_dict({**BASE, "rev": rev})
    assert exc.value.field == "rev"
    with pytest.raises(ProtocolError):
        validate_schema("reference", {**BASE, "rev": rev})
