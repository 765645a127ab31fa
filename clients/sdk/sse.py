"""A small incremental Server-Sent Events parser (the WHATWG event-stream format)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass


@dataclass(frozen=True)
class SSEMessage:
    """One dispatched event: ``event`` defaults to ``"message"``; ``data`` lines joined by newlines."""

    event: str
    data: str
    id: str | None = None
    retry: int | None = None  # [ms]


class SSEParser:
    """Feed it lines (without their line terminator); it returns the events they complete."""

    def __init__(self) -> None:
        self._event = ""
        self._data: list[str] = []
        self._id: str | None = None
        self._retry: int | None = None
        self.last_event_id: str | None = None

    def feed_line(self, line: str) -> SSEMessage | None:
        """Consume one line; return an :class:`SSEMessage` when a blank line ends an event."""
        if line == "":
            if not self._data:
                self._event = ""
                return None
            msg = SSEMessage(self._event or "message", "\n".join(self._data), self._id, self._retry)
            self._event = ""
            self._data = []
            self._retry = None
            return msg
        if line.startswith(":"):  # comment / keep-alive
            return None
        name, _, value = line.partition(":")
        if value.startswith(" "):
            value = value[1:]
        if name == "event":
            self._event = value
        elif name == "data":
            self._data.append(value)
        elif name == "id" and "\0" not in value:
            self._id = value
            self.last_event_id = value
        elif name == "retry" and value.isdigit():
            self._retry = int(value)
        return None


def iter_sse(lines: Iterable[str]) -> Iterator[SSEMessage]:
    """Turn an iterable of lines into the events they carry."""
    parser = SSEParser()
    for line in lines:
        msg = parser.feed_line(line.rstrip("\r\n"))
        if msg is not None:
            yield msg
