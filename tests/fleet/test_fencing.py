"""The robot side of fencing: the ``epoch`` of a command, and a sim that obeys only the newest claim.

The encoder's epoch round-trips through the dataclass, the schema and the robot's decoder; a
:class:`robots.sim.SimFleet` on a real Zenoh session (the test's hub) drops a command of an older epoch
than it has seen (counted), obeys the same and newer epochs, and commands without an epoch (a tracker
outside a fleet).
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from harness import ZenohHub, wait_until
from robots.sim import SimFleet, SimParams
from wire.codecs import CmdEncoder, decode_cmd
from wire.errors import ProtocolError
from wire.keys import Keys
from wire.payloads import Cmd
from wire.schema import validate_schema

pytestmark = pytest.mark.system

KEYS = Keys("fence")


@pytest.mark.parametrize("epoch", [None, 0, 1797322289744, 2**63 - 1])
def test_epoch_round_trips(epoch) -> None:
    raw = CmdEncoder("trk").encode(1.0, 3, "g", 0.1, 0.0, 1.0, 1.0, epoch)
    assert json.loads(raw)["epoch"] == epoch
    assert Cmd.decode(raw).epoch == epoch
    assert decode_cmd(raw).epoch == epoch
    validate_schema("cmd", json.loads(raw))
    cmd = Cmd(t=1.0, seq=3, tracker="trk", goal_id="g", v=0.1, omega=0.0, wheel_right=1.0, wheel_left=1.0,
                epoch=epoch)
    assert cmd.encode() == raw  # the hot-path encoder writes what the dataclass writes


def test_batch_of_epochs_with_none_as_null() -> None:
    zeros = [0.0, 0.0]
    out = CmdEncoder("trk").encode_many(1.0, [1, 2], ["null", "null"], zeros, zeros, zeros, zeros, [7, -1])
    assert [json.loads(b)["epoch"] for b in out] == [7, None]
    with pytest.raises(ProtocolError, match="epoch"):
        Cmd.from_dict({**json.loads(out[0]), "epoch": -1})
    with pytest.raises(ProtocolError, match="epoch"):
        Cmd.from_dict({**json.loads(out[0]), "epoch": True})


def test_sim_obeys_only_the_newest_epoch() -> None:
    with ZenohHub() as hub:
        sim = SimFleet(hub.session, ["c1"], [[0.0, 0.0, 0.0]], SimParams(cmd_timeout=30.0), KEYS)
        pub = hub.session.declare_publisher(KEYS.cmd("c1"))
        enc = {t: CmdEncoder(t) for t in ("old", "new", "plain")}
        seen = 0

        def send(tracker: str, epoch, wheel: float) -> None:
            nonlocal seen
            pub.put(enc[tracker].encode(time.time(), 1, None, 0.0, 0.0, wheel, wheel, epoch))  # fresh stamp
            seen += 1

            def arrived() -> bool:
                sim.step()
                return sim.cmds_received + sim.cmds_fenced == seen

            wait_until(arrived, 5.0, message="the command reached the sim")

        try:
            send("old", 100, 1.0)
            assert sim.q_right[0] == pytest.approx(1.0) and sim.epoch[0] == 100  # positive control
            send("new", 200, 2.0)
            assert sim.q_right[0] == pytest.approx(2.0) and sim.epoch[0] == 200
            send("old", 100, 5.0)  # the stale tracker: dropped, counted
            assert sim.q_right[0] == pytest.approx(2.0) and sim.cmds_fenced == 1
            send("new", 200, 3.0)  # the same epoch goes on
            assert sim.q_right[0] == pytest.approx(3.0) and sim.cmds_fenced == 1
            send("plain", None, 0.5)  # not a fleet command: obeyed
            assert sim.q_right[0] == pytest.approx(0.5) and sim.epoch[0] == 200
            send("old", 150, 4.0)
            assert sim.q_right[0] == pytest.approx(0.5) and sim.cmds_fenced == 2
            assert np.isfinite(sim.x).all()
        finally:
            pub.undeclare()
            sim.close()
