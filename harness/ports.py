"""Free loopback ports and Zenoh endpoints, picked by the OS (never a fixed 7447 or 8000)."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago.

    Returns
    -------
    int
        The port; another process may take it before it is bound, so binders retry (see ``ZenohHub``).
    """
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    """``tcp/127.0.0.1:<free port>``, a Zenoh endpoint for a router or a listening process."""
    return f"tcp/127.0.0.1:{free_port()}"
