"""One-time tickets for the live streams, so that no bearer token is ever put in a URL (or a log).

A client with read access asks ``POST /v1/telemetry/ticket`` (token in the ``Authorization`` header)
and opens the WebSocket or the SSE stream with ``?ticket=<ticket>``.  A ticket is random (192 bits),
valid once and for :data:`TICKET_TTL` seconds; the book holds at most :data:`MAX_TICKETS` (the oldest
are forgotten first), so a flood of requests cannot grow memory.
"""

from __future__ import annotations

import secrets
import time
from collections import OrderedDict
from collections.abc import Callable

TICKET_TTL = 30.0  # [s] a ticket not used by then is void
MAX_TICKETS = 4096  # [-] outstanding tickets kept


class TicketBook:
    """Issue and redeem one-time tickets.

    Parameters
    ----------
    ttl : float
        [s] lifetime of a ticket.
    capacity : int
        [-] outstanding tickets kept (oldest dropped).
    clock : callable
        Monotonic clock [s].
    """

    def __init__(self, ttl: float = TICKET_TTL, capacity: int = MAX_TICKETS,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.ttl = float(ttl)
        self.capacity = int(capacity)
        self.clock = clock
        self._book: OrderedDict[str, float] = OrderedDict()  # ticket -> expiry [s, monotonic]

    def issue(self) -> str:
        """A new ticket, valid once for :attr:`ttl` seconds."""
        now = self.clock()
        while self._book and next(iter(self._book.values())) <= now:
            self._book.popitem(last=False)
        ticket = secrets.token_urlsafe(24)
        self._book[ticket] = now + self.ttl
        while len(self._book) > self.capacity:
            self._book.popitem(last=False)
        return ticket

    def redeem(self, ticket: str | None) -> bool:
        """True, once, for a ticket issued here and not expired; it is void afterwards."""
        if not ticket or len(ticket) > 64:
            return False
        expiry = self._book.pop(ticket, None)
        return expiry is not None and expiry > self.clock()

    def __len__(self) -> int:
        return len(self._book)
