"""``refcart up`` on a free port and Zenoh endpoint, watched the way the system tests watch it: a Zenoh
client session recording some leaves of every robot (``refcart/*/<leaf>``) and an HTTP client holding the
token.  Import it explicitly (``from harness.up import running_up``)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from .ports import free_endpoint, free_port
from .procs import Proc, Procs
from .recorders import Recorder
from .wait import wait_until

__all__ = ["Up", "running_up"]

UP_READY = 120.0  # [s] refcart up says it is up, on two shared cores


@dataclass
class Up:
    """A running ``refcart up``: its process, endpoint, HTTP client, ``leaf -> Recorder`` and the Zenoh
    client session they record on (more subscribers may be declared on it)."""

    proc: Proc
    endpoint: str
    http: httpx.Client
    recorders: dict[str, Recorder]
    session: Any = None

    def wait_online(self, carts: int, timeout: float) -> None:
        """Until ``carts`` robots are online with a pose (REST) and their poses arrive over Zenoh."""

        def online() -> bool:
            items = self.http.get("/v1/robots").json()["items"]
            return len([r for r in items if r["online"] and r["pose"]]) == carts

        wait_until(online, timeout, message=f"the {carts} carts online with poses")
        poses = self.recorders["pose"]
        wait_until(lambda: len({s.key for s in poses.samples}) == carts, 30.0, message="poses over Zenoh")


@contextmanager
def running_up(procs: Procs, cwd: Path, token: str, args: Sequence[str], leaves: Sequence[str] = ("pose",),
               ready_timeout: float = UP_READY, env: Mapping[str, str | None] | None = None,
               keys: Sequence[str] = ()) -> Iterator[Up]:
    """Start ``refcart up ARGS --port P --zenoh-listen E --insecure --quiet-children`` in ``cwd`` with
    ``REFCART_TOKEN=token`` (and ``env`` on top, e.g. ``REFCART_TRAFFIC=false`` for its service), wait
    until it is up, and record ``leaves`` of every robot (``refcart/*/<leaf>``) and every key expression
    of ``keys`` (``refcart/batch/*/pose``...) until the end, each under its leaf or key."""
    import zenoh

    from session.zconf import build_config

    port, endpoint = free_port(), free_endpoint()
    argv = [*args, "--port", str(port), "--zenoh-listen", endpoint, "--insecure", "--quiet-children"]
    proc = procs.refcart("up", "up", *argv, cwd=cwd,
                         env={"REFCART_TOKEN": token, "REFCART_URL": None, **(env or {})})
    proc.wait_ready("refcart is up", ready_timeout)
    session = zenoh.open(build_config(connect=[endpoint], env={}))
    try:
        with ExitStack() as stack:
            recorders = {leaf: stack.enter_context(Recorder(session, f"refcart/*/{leaf}")) for leaf in leaves}
            recorders |= {key: stack.enter_context(Recorder(session, key)) for key in keys}
            http = stack.enter_context(httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60,
                                                    headers={"Authorization": f"Bearer {token}"}))
            yield Up(proc, endpoint, http, recorders, session)
    finally:
        session.close()
