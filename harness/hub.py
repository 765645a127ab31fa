"""The Zenoh hub of a test: a router session in the test process on a free loopback endpoint.

Child processes connect to it (``hub.zenoh_args()`` = ``["--connect", endpoint]``, or a
:class:`~harness.procs.Procs` given the hub); the test itself publishes and subscribes on
``hub.session`` (as zenohd in the deployed topology, but in-process, so nothing is left behind).
"""

from __future__ import annotations

from typing import Any

from .ports import free_endpoint

BIND_ATTEMPTS = 5  # the probed port can be taken between the probe and the bind


class ZenohHub:
    """A zenoh router session listening on ``tcp/127.0.0.1:<free port>``.

    Attributes
    ----------
    endpoint : str
        ``tcp/127.0.0.1:<port>`` it listens on.
    session : zenoh.Session
        The router session itself (usable to publish and subscribe).
    """

    def __init__(self) -> None:
        import zenoh

        from session.zconf import build_config

        last: Exception | None = None
        for _ in range(BIND_ATTEMPTS):
            self.endpoint = free_endpoint()
            try:  # env={}: a ZENOH_CONFIG of the caller's shell must not reshape the hub
                self.session: Any = zenoh.open(build_config(listen=[self.endpoint], mode="router", env={}))
                break
            except Exception as exc:  # noqa: BLE001 - zenoh.ZError
                last = exc
        else:
            raise RuntimeError(f"cannot open the test zenoh hub: {last}")

    def __enter__(self) -> ZenohHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def zenoh_args(self) -> list[str]:
        """The command-line flags that connect a refcart process to the hub."""
        return ["--connect", self.endpoint]

    def client(self) -> Any:
        """A new client session connected to the hub (the caller closes it)."""
        import zenoh

        from session.zconf import build_config

        return zenoh.open(build_config(connect=[self.endpoint], mode="client", env={}))

    def close(self) -> None:
        self.session.close()
