"""A reference sent while the tracker restarts still reaches the new tracker (real Zenoh on loopback).

Zenoh delivers a put only to the subscribers matching at that moment.  ``refcart up`` restarts a crashed
tracker after a backoff, and the new one subscribes to ``P/*/reference`` a few seconds later; a goal
posted in between was published to nobody and stayed ``accepted`` forever.  ``ZenohBridge.send_reference``
now waits (bounded) for a subscriber once a tracker has been seen.
"""

from __future__ import annotations

import asyncio
import threading

import pytest

from harness import Recorder, ZenohHub, wait_until
from service.robots.bridge import REFERENCE_MATCH_WAIT, ZenohBridge
from session.zconf import ZenohSetup
from wire.keys import Keys

pytestmark = pytest.mark.process

P = "restartref"
TIMEOUT = 15.0  # [s] discovery on two loaded cores
LATE_SUBSCRIBER = 1.0  # [s] the new tracker subscribes this long after the reference is sent


def test_a_reference_sent_while_the_tracker_restarts_reaches_the_new_tracker():
    assert LATE_SUBSCRIBER < REFERENCE_MATCH_WAIT
    keys = Keys(P)
    loop = asyncio.new_event_loop()
    with ZenohHub() as hub:
        bridge = ZenohBridge(ZenohSetup(connect=[hub.endpoint], mode="client", prefix=P), loop,
                             lambda *a: None)
        bridge.open()
        old, new = hub.client(), hub.client()
        probe = bridge.session.declare_publisher(keys.reference("cart1"))  # sees the bridge's matching
        late: list[Recorder] = []
        try:
            token = old.liveliness().declare_token(keys.alive_tracker("t-old"))
            wait_until(lambda: bridge.tracker_alive("t-old"), TIMEOUT, message="the old tracker's token")
            with Recorder(old, keys.all("reference")) as rec:  # control: the old tracker gets references
                wait_until(lambda: probe.matching_status.matching, TIMEOUT, message="the old subscriber")
                bridge.send_reference("cart1", b'{"n": 1}')
                wait_until(lambda: any(s.data == {"n": 1} for s in rec.samples), TIMEOUT,
                           message="the reference at the old tracker")
            token.undeclare()  # the tracker crashed: its subscriber and its token are gone
            wait_until(lambda: not probe.matching_status.matching, TIMEOUT, message="no subscriber left")

            timer = threading.Timer(LATE_SUBSCRIBER,
                                    lambda: late.append(Recorder(new, keys.all("reference"))))
            timer.start()
            bridge.send_reference("cart1", b'{"n": 2}')  # the restarted tracker subscribes 1 s later
            timer.join()
            wait_until(lambda: any(s.data == {"n": 2} for s in late[0].samples), TIMEOUT,
                       message="the reference at the restarted tracker")
        finally:
            for r in late:
                r.close()
            probe.undeclare()
            bridge.close()
            old.close()
            new.close()
            loop.close()
