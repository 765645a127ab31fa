"""``refcart up --vda5050``: the embedded mosquitto with users, generated passwords and a per-vehicle ACL,
the adapter for every cart, the master's printed login; a master drives cart1 through it.

The ACL is checked on the broker itself: anonymous is refused (the printed login is the positive
control); cart1's own login cannot publish on cart2's topics, while the same connection's publication on
its own topic, sent after it, arrives (a broker keeps one connection's order).
"""

from __future__ import annotations

import json
import math
import re
import time

import paho.mqtt.client as mqtt
import pytest
import vdamsg as vda

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, free_endpoint, free_port, wait_until
from harness.mqtt import Peer
from wire.vda5050.schemas import validate

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "vda5050" / "up"
TOKEN = "vda5050-up-test-token-93d2"
UP_TIMEOUT = 120.0  # [s] on two shared cores
DRIVE_TIMEOUT = 120.0  # [s]


def test_up_vda5050_broker_acl_and_a_master_driving_cart1(tmp_path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    port, mqtt_port = free_port(), free_port()
    with Procs(ARTIFACTS) as procs:
        up = procs.refcart(
            "up",
            "up",
            "--carts",
            "2",
            "--vda5050",
            "--mqtt-listen",
            f"127.0.0.1:{mqtt_port}",
            "--port",
            str(port),
            "--zenoh-listen",
            free_endpoint(),
            "--quiet-children",
            cwd=tmp_path,
            env={"REFCART_TOKEN": TOKEN, "REFCART_URL": None},
        )
        up.wait_ready("Ctrl-C stops everything", UP_TIMEOUT)
        m = re.search(r"vda5050:\s+mqtt://127\.0\.0\.1:(\d+), master user (\S+), password (\S+) ", up.text())
        assert m, up.tail()
        assert int(m.group(1)) == mqtt_port
        user, password = m.group(2), m.group(3)
        # anonymous is refused by the broker
        answer: dict = {}
        anon = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
        anon.on_connect = lambda _c, _u, _f, rc, _p: answer.setdefault("rc", rc)
        anon.connect("127.0.0.1", mqtt_port)
        anon.loop_start()
        try:
            wait_until(lambda: "rc" in answer, 30.0, message="the broker's answer to an anonymous client")
        finally:
            anon.loop_stop()
        assert answer["rc"].is_failure, answer
        master = Peer(mqtt_port, ("uagv/v2/refcart/#",), user, password)
        try:
            for cart in ("cart1", "cart2"):
                master.wait_for(
                    "connection",
                    lambda b, c=cart: b.get("serialNumber") == c and b["connectionState"] == "ONLINE",
                    UP_TIMEOUT,
                    f"{cart} ONLINE",
                )
            # the per-vehicle ACL: cart1's login cannot speak for cart2
            logins = json.loads((tmp_path / "var" / f"up-{port}" / "mqtt" / "vehicles.json").read_text())
            assert set(logins) == {"cart1", "cart2"}
            intruder = Peer(
                mqtt_port, ("uagv/v2/refcart/cart1/order",), *logins["cart1"], client_id="intruder"
            )
            try:
                intruder.publish("uagv/v2/refcart/cart2/state", {"forged": True})
                intruder.publish("uagv/v2/refcart/cart2/order", {"forged": True})
                intruder.publish("uagv/v2/refcart/cart1/state", {"control": True})
                master.wait_for("state", lambda b: b.get("control") is True, 30.0, "the control publication")
                assert not any(
                    s.body.get("forged")
                    for leaf in ("state", "order")
                    for s in master.messages(leaf)
                    if s.body
                ), "cart1's login spoke for cart2"
            finally:
                intruder.close()
            # the master drives cart1 1 m along +x to a stop at the decision point
            state = master.wait_for(
                "state",
                lambda b: b.get("serialNumber") == "cart1" and "agvPosition" in b,
                60.0,
                "cart1's state",
            ).body
            here = (state["agvPosition"]["x"], state["agvPosition"]["y"])
            t0 = time.time()
            master.publish(
                "uagv/v2/refcart/cart1/order", vda.order("cart1", "u1", 0, [here, (here[0] + 1.0, here[1])])
            )
            done = master.wait_for(
                "state",
                lambda b: (
                    b.get("serialNumber") == "cart1"
                    and b["orderId"] == "u1"
                    and b["lastNodeId"] == "n2"
                    and not b["driving"]
                ),
                DRIVE_TIMEOUT,
                "u1 done",
                since=t0,
            ).body
            assert done["errors"] == []
            assert (
                math.hypot(done["agvPosition"]["x"] - here[0] - 1.0, done["agvPosition"]["y"] - here[1]) < 0.1
            )
            for leaf in ("state", "connection", "factsheet", "visualization"):
                for s in master.messages(leaf):
                    if s.body and "headerId" in s.body:
                        assert validate(leaf, s.body, "2.0.0") == [], (leaf, s.body)
        finally:
            master.close()
