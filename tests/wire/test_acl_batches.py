"""Batch keys in the access-control tables: a simulator's user may send its own pose batches only."""

from __future__ import annotations

import pytest

from session import acl
from session.acl import Role, User

pytestmark = pytest.mark.unit


def _keys(grants: list[acl.Grant], message: str, flow: str) -> set[str]:
    out: set[str] = set()
    for g in grants:
        if message in (g.ingress if flow == "ingress" else g.egress):
            out |= set(g.key_exprs)
    return out


def test_a_robot_user_with_a_batch_sender_puts_its_pose_batches_and_reads_its_command_batches():
    grants = acl.role_grants(Role.ROBOT, "refcart", ("cart1",), batch_senders=("sim-up",))
    assert "refcart/batch/sim-up/pose" in _keys(grants, "put", "ingress")
    assert "refcart/batch/sim-up/cmd" in _keys(grants, "put", "egress")
    assert not any("batch/*" in k for k in _keys(grants, "put", "ingress"))  # no other sender's batches
    plain = acl.role_grants(Role.ROBOT, "refcart", ("cart1",))  # control: no batch sender, no batch key
    assert not any("/batch/" in k for g in plain for k in g.key_exprs)


def test_tracker_and_viewer_batch_grants():
    tracker = acl.role_grants(Role.TRACKER, "refcart", ("t1",))
    assert {"refcart/batch/*/cmd", "refcart/batch/t1/telemetry"} <= _keys(tracker, "put", "ingress")
    assert "refcart/batch/*/pose" in _keys(tracker, "put", "egress")
    viewer = acl.role_grants(Role.VIEWER, "refcart")
    assert "refcart/batch/*/telemetry" in _keys(viewer, "put", "egress")
    assert not any("/batch/" in k for k in _keys(viewer, "put", "ingress"))
    service = acl.role_grants(Role.SERVICE, "refcart")  # reads the trackers' telemetry batches, writes none
    assert "refcart/batch/*/telemetry" in _keys(service, "put", "egress")
    assert not any("/batch/" in k for k in _keys(service, "put", "ingress"))


def test_batch_senders_are_for_robot_users_only_and_valid_ids():
    with pytest.raises(ValueError, match="batch sender"):
        User("svc", Role.SERVICE, "pw", batch_senders=("sim-up",))
    with pytest.raises(ValueError):
        User("sim", Role.ROBOT, "pw", ("cart1",), batch_senders=("bad id",))
    with pytest.raises(ValueError, match="batch senders"):
        acl.role_grants(Role.TRACKER, "refcart", batch_senders=("sim-up",))
    assert User("sim", Role.ROBOT, "pw", ("cart1",), batch_senders=("sim-up",)).batch_senders == ("sim-up",)
