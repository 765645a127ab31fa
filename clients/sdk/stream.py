"""The telemetry stream of one robot over Server-Sent Events: the streaming request's arguments and the
decoding of its lines into :data:`~clients.sdk.models.LiveEvent` objects (both clients share them)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import httpx

from clients.sdk.models import LiveEvent, event_from_json
from clients.sdk.sse import SSEParser

SSE_RECONNECT_DELAY = 0.5  # [s] before re-opening a dropped telemetry stream


def _event_from_sse(event: str, data: str, robot: str) -> LiveEvent | None:
    """One SSE message as an event of ``robot``; None when its data is not a JSON object."""
    try:
        payload = json.loads(data)
    except ValueError:
        return None
    if not isinstance(payload, dict):
        return None
    return event_from_json(event if event != "message" else None, payload, robot)


def stream_kwargs(http: httpx.Client | httpx.AsyncClient, events: Sequence[str] | None) -> dict[str, Any]:
    """Arguments of the streaming GET of ``events`` (None: every kind): no read timeout (the stream is
    long-lived), the connect timeout of ``http``."""
    return {"headers": {"Accept": "text/event-stream"},
            "params": {"events": ",".join(events)} if events else None,
            "timeout": httpx.Timeout(http.timeout.connect, read=None)}


class TelemetryDecoder:
    """Lines of one telemetry stream -> :data:`LiveEvent` objects."""

    def __init__(self, robot: str) -> None:
        self.robot = robot
        self.parser = SSEParser()

    def feed(self, line: str) -> LiveEvent | None:
        """One line (without its terminator); the event it completes, if any."""
        msg = self.parser.feed_line(line)
        return None if msg is None else _event_from_sse(msg.event, msg.data, self.robot)
