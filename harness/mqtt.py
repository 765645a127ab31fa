"""MQTT for the VDA 5050 tests: a mosquitto of the test's own on a free loopback port, and a paho peer
that records every message it sees (import it explicitly: ``from harness.mqtt import ...``)."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from refcart.mqtt import mosquitto_binary, write_broker
from wire.vda5050.topics import INTERFACE, MANUFACTURER

from .ports import free_port
from .procs import Proc, Procs
from .wait import wait_until

__all__ = ["Peer", "Seen", "start_mosquitto"]

BROKER_READY = 30.0  # [s]


def start_mosquitto(procs: Procs, workdir: Path, *, name: str = "mosquitto") -> tuple[Proc, int]:
    """A mosquitto bound to 127.0.0.1 on a free port, anonymous clients allowed, configured as ``refcart up
    --vda5050 --insecure`` configures its own (:func:`refcart.mqtt.write_broker`); waits until it accepts
    connections.  Returns the process and its port."""
    for _ in range(5):  # another process may take the free port first
        port = free_port()
        broker = write_broker(workdir / f"{name}-{port}", f"127.0.0.1:{port}", [], INTERFACE, MANUFACTURER,
                              insecure=True)
        proc = procs.spawn(name, [mosquitto_binary(), "-c", str(broker.config)])
        try:  # its log is block-buffered on a file: the port answering is the sign
            wait_until(
                lambda p=proc, n=port: _answers(n) or not p.alive(),
                BROKER_READY,
                0.05,
                f"mosquitto listening on {port}",
            )
        except Exception:  # noqa: BLE001 - stopped below
            pass
        if proc.alive() and _answers(port):
            return proc, port
        proc.stop()  # a lost port race: try another one
    raise RuntimeError("mosquitto did not start on any of five free ports")


def _answers(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0):
            return True
    except OSError:
        return False


@dataclass(frozen=True)
class Seen:
    """One message the peer received: its topic, JSON body (None when not JSON), retain flag, arrival."""

    topic: str
    body: Any
    retain: bool
    t: float  # [s UNIX]


class Peer:
    """A paho client on ``port`` subscribed to ``topics`` (QoS 1), keeping every message in order."""

    def __init__(
        self,
        port: int,
        topics: tuple[str, ...] = ("#",),
        username: str | None = None,
        password: str | None = None,
        client_id: str = "",
    ) -> None:
        import paho.mqtt.client as mqtt

        self._lock = threading.Lock()
        self.seen: list[Seen] = []
        self._subscribed = threading.Event()
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id)
        if username:
            c.username_pw_set(username, password)
        c.on_connect = lambda cl, *_: cl.subscribe([(t, 1) for t in topics])
        c.on_subscribe = lambda *_: self._subscribed.set()
        c.on_message = self._on_message
        self.client = c
        c.connect("127.0.0.1", port, keepalive=10)
        c.loop_start()
        if not self._subscribed.wait(BROKER_READY):
            raise RuntimeError("the MQTT peer did not subscribe")

    def _on_message(self, _c: Any, _u: Any, m: Any) -> None:
        try:
            body = json.loads(m.payload)
        except (ValueError, RecursionError):
            body = None
        with self._lock:
            self.seen.append(Seen(m.topic, body, bool(m.retain), time.time()))

    def publish(self, topic: str, payload: dict[str, Any] | bytes | str, qos: int = 1) -> None:
        data = payload if isinstance(payload, bytes | str) else json.dumps(payload)
        self.client.publish(topic, data, qos=qos).wait_for_publish(10.0)

    def messages(self, suffix: str) -> list[Seen]:
        """Every message so far on a topic ending with ``/<suffix>``."""
        with self._lock:
            return [s for s in self.seen if s.topic.endswith("/" + suffix)]

    def wait_for(
        self, suffix: str, pred: Callable[[Any], bool], timeout: float, message: str, since: float = 0.0
    ) -> Seen:
        """The first message on ``.../<suffix>`` that arrived after ``since`` [s UNIX] whose body satisfies
        ``pred``, waiting up to ``timeout`` [s]."""

        def found() -> Seen | None:
            for s in self.messages(suffix):
                if s.t >= since and s.body is not None and pred(s.body):
                    return s
            return None

        return wait_until(found, timeout, message=message)

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()
