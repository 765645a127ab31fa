"""The MQTT side of ``refcart vda5050``: one paho client per vehicle, and the loop that drives them.

Each vehicle has its own MQTT connection, because the last will (``connection``: CONNECTIONBROKEN,
retained, QoS 1) belongs to a connection, and so that a broker's ACL can confine each vehicle to its
topics.  On every connect the client subscribes to ``order`` and ``instantActions`` (QoS 1) and publishes
``connection`` ONLINE and the ``factsheet`` (both retained, QoS 1); a clean stop publishes OFFLINE
(retained) before it disconnects.

paho's network threads only queue what arrives (:class:`Inbox`: bounded in messages and bytes, the
payload of an oversized message not kept); the one loop thread of :meth:`Adapter.run` handles the
messages, polls the REST service (``GET /v1/robots``, and each running goal) and publishes the states:
on every event, every ``state_period`` [s] while a vehicle holds an order, every ``idle_period`` [s]
otherwise.
"""

from __future__ import annotations

import json
import logging
import ssl
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

import paho.mqtt.client as mqtt

from process.ratelog import RateLimitedLog
from robots.vda5050.vehicle import MAX_PAYLOAD, Vehicle, VehicleConfig
from wire.vda5050 import messages as msgs
from wire.vda5050.topics import INTERFACE, Topics, major_of

__all__ = ["Adapter", "Broker", "Inbox", "parse_broker"]

log = logging.getLogger("refcart.vda5050")

INBOX_MESSAGES = 64  # [-] messages waiting for the loop (more are dropped, counted)
INBOX_BYTES = 8 * 1024 * 1024  # [B]
LOOP_PERIOD = 0.05  # [s]
POLL_ACTIVE = 0.2  # [s] REST poll while a vehicle holds an order
POLL_IDLE = 1.0  # [s]
KEEPALIVE = 10  # [s] MQTT keep-alive: the broker sends the last will after 1.5 x this without a packet


@dataclass(frozen=True)
class Broker:
    """Where the broker is and how to log in."""

    host: str
    port: int
    tls: bool = False
    cafile: str | None = None
    username: str | None = None
    password: str | None = None


def parse_broker(url: str) -> Broker:
    """``mqtt://HOST:PORT`` (1883 by default) or ``mqtts://HOST:PORT`` (TLS, 8883 by default)."""
    u = urlsplit(url)
    if u.scheme not in ("mqtt", "mqtts", "tcp", "ssl") or not u.hostname:
        raise ValueError(f"{url!r} is not mqtt://HOST:PORT or mqtts://HOST:PORT")
    tls = u.scheme in ("mqtts", "ssl")
    return Broker(u.hostname, u.port or (8883 if tls else 1883), tls)


class Inbox:
    """What the network threads hand the loop: ``(vehicle, leaf, payload, size)``, bounded."""

    def __init__(self, messages: int = INBOX_MESSAGES, max_bytes: int = INBOX_BYTES) -> None:
        self._q: deque[tuple[int, str, bytes, int]] = deque()
        self._lock = threading.Lock()
        self._bytes = 0
        self.messages, self.max_bytes = messages, max_bytes
        self.dropped = 0  # [-]

    def put(self, vehicle: int, leaf: str, payload: bytes) -> bool:
        size = len(payload)
        kept = payload if size <= MAX_PAYLOAD else b""
        with self._lock:
            if len(self._q) >= self.messages or self._bytes + len(kept) > self.max_bytes:
                self.dropped += 1
                return False
            self._q.append((vehicle, leaf, kept, size))
            self._bytes += len(kept)
            return True

    def take(self) -> list[tuple[int, str, bytes, int]]:
        with self._lock:
            out = list(self._q)
            self._q.clear()
            self._bytes = 0
        return out


class _Link:
    """One vehicle's MQTT connection."""

    def __init__(
        self,
        index: int,
        vehicle: Vehicle,
        topics: Topics,
        broker: Broker,
        inbox: Inbox,
        credentials: tuple[str, str] | None,
    ) -> None:
        self.index, self.vehicle, self.topics, self.inbox = index, vehicle, topics, inbox
        self.connected = threading.Event()
        cid = f"refcart-{topics.manufacturer}-{topics.serial}"[:64]
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=cid, clean_session=True)
        user = credentials or ((broker.username, broker.password) if broker.username else None)
        if user:
            c.username_pw_set(user[0], user[1])
        if broker.tls:
            c.tls_set(ca_certs=broker.cafile, cert_reqs=ssl.CERT_REQUIRED)
        c.reconnect_delay_set(0.5, 8)
        will = vehicle.headers.stamp("connection", msgs.connection(msgs.ConnectionState.CONNECTIONBROKEN))
        c.will_set(topics.topic("connection"), json.dumps(will), qos=1, retain=True)
        c.on_connect, c.on_message, c.on_disconnect = self._on_connect, self._on_message, self._on_disconnect
        self.client = c
        self.broker = broker

    def start(self) -> None:
        self.client.connect_async(self.broker.host, self.broker.port, keepalive=KEEPALIVE)
        self.client.loop_start()

    def _on_connect(self, client: mqtt.Client, _u: Any, _f: Any, reason: Any, _p: Any) -> None:
        if reason.is_failure:
            log.warning("%s: broker refused the connection: %s", self.topics.serial, reason)
            return
        client.subscribe([(self.topics.topic("order"), 1), (self.topics.topic("instantActions"), 1)])
        self.publish(
            "connection",
            self.vehicle.headers.stamp("connection", msgs.connection(msgs.ConnectionState.ONLINE)),
            True,
        )
        self.vehicle.publish_factsheet()
        self.vehicle.dirty = True
        self.connected.set()
        log.info("%s: connected to %s:%d", self.topics.serial, self.broker.host, self.broker.port)

    def _on_disconnect(self, _c: Any, _u: Any, _f: Any, reason: Any, _p: Any) -> None:
        self.connected.clear()
        log.info("%s: disconnected (%s)", self.topics.serial, reason)

    def _on_message(self, _c: Any, _u: Any, message: mqtt.MQTTMessage) -> None:
        leaf = self.topics.leaf(message.topic)
        if leaf in ("order", "instantActions"):
            self.inbox.put(self.index, leaf, message.payload)

    def publish(self, leaf: str, message: dict[str, Any], retain: bool) -> mqtt.MQTTMessageInfo:
        qos = 1 if leaf in ("connection", "factsheet") else 0
        return self.client.publish(self.topics.topic(leaf), json.dumps(message), qos=qos, retain=retain)

    def stop(self, timeout: float) -> None:
        """OFFLINE (retained), then a clean disconnect (no last will)."""
        if self.connected.is_set():
            info = self.publish(
                "connection",
                self.vehicle.headers.stamp("connection", msgs.connection(msgs.ConnectionState.OFFLINE)),
                True,
            )
            try:
                info.wait_for_publish(timeout)
            except (RuntimeError, ValueError):
                pass
        self.client.disconnect()
        self.client.loop_stop()


class Adapter:
    """Vehicles on a broker, fed by a REST service.

    Parameters
    ----------
    configs : list of VehicleConfig
        One per robot.
    rest : robots.vda5050.rest.Rest
        The service.
    broker : Broker
    interface : str
        The topics' first level (``uagv``).
    credentials : dict, optional
        serial -> (username, password): each vehicle's own login (the broker's per-vehicle ACL).
    state_period, idle_period, visualization_period : float
        [s] state while holding an order, state otherwise, visualization (0: none).
    """

    def __init__(
        self,
        configs: list[VehicleConfig],
        rest: Any,
        broker: Broker,
        interface: str = INTERFACE,
        credentials: dict[str, tuple[str, str]] | None = None,
        state_period: float = 0.5,
        idle_period: float = 15.0,
        visualization_period: float = 1.0,
    ) -> None:
        self.rest = rest
        self.inbox = Inbox()
        self.state_period, self.idle_period, self.vis_period = state_period, idle_period, visualization_period
        self.links: list[_Link] = []
        self.vehicles: list[Vehicle] = []
        self._ratelog = RateLimitedLog(log)
        for i, cfg in enumerate(configs):
            topics = Topics(interface, major_of(cfg.version), cfg.manufacturer, cfg.serial)
            holder: dict[str, _Link] = {}
            vehicle = Vehicle(cfg, rest, lambda leaf, m, retain, h=holder: h["link"].publish(leaf, m, retain))
            link = _Link(i, vehicle, topics, broker, self.inbox, (credentials or {}).get(cfg.serial))
            holder["link"] = link
            self.links.append(link)
            self.vehicles.append(vehicle)

    def start(self) -> None:
        for link in self.links:
            link.start()

    def run(self, stop: threading.Event) -> None:
        """The loop, until ``stop`` is set; then every vehicle says OFFLINE and disconnects."""
        self.start()
        last_poll = 0.0
        sent = [0.0] * len(self.vehicles)  # [s monotonic] last state
        vis = [0.0] * len(self.vehicles)
        try:
            while not stop.is_set():
                now = time.monotonic()
                for index, leaf, payload, size in self.inbox.take():
                    try:
                        self.vehicles[index].on_message(leaf, payload, size)
                    except Exception as exc:  # noqa: BLE001 - no message may stop the adapter
                        self._ratelog.warning("message", "%s message not handled: %r", leaf, exc)
                busy = any(v.active for v in self.vehicles)
                if now - last_poll >= (POLL_ACTIVE if busy else POLL_IDLE):
                    last_poll = now
                    self._poll()
                for i, (v, link) in enumerate(zip(self.vehicles, self.links, strict=True)):
                    if not link.connected.is_set():
                        continue
                    period = self.state_period if (v.active or v.driving) else self.idle_period
                    if v.dirty or now - sent[i] >= period:
                        v.publish_state()
                        sent[i] = now
                    if self.vis_period > 0 and now - vis[i] >= self.vis_period:
                        v.publish_visualization()
                        vis[i] = now
                stop.wait(LOOP_PERIOD)
        finally:
            for link in self.links:
                link.stop(2.0)

    def _poll(self) -> None:
        status, body = self.rest.robots()
        if status != 200:
            self._ratelog.warning("rest", "GET /v1/robots answered %s: %s", status, body.get("detail"))
            return
        items = {r.get("id"): r for r in body.get("items", []) if isinstance(r, dict)}
        for v in self.vehicles:
            try:
                v.on_robot(items.get(v.cfg.robot))
                if v.active:
                    v.tick()
            except Exception as exc:  # noqa: BLE001 - a bad answer must not stop the adapter
                self._ratelog.warning("poll", "%s: poll failed: %r", v.cfg.serial, exc)
