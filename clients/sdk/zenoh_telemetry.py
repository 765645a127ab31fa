"""Telemetry straight from Zenoh, without the REST service in the path.

Subscribes to ``P/<robot>/telemetry`` and ``P/<robot>/status`` (``*`` for every robot), decodes
them with :mod:`wire.payloads` and yields the same :class:`Telemetry` / :class:`Status`
models as the SSE iterator.  The session is configured by :func:`session.zconf.build_config`,
like every other refcart process.
"""

from __future__ import annotations

import asyncio
import queue
import threading
from collections.abc import AsyncIterator, Iterator, Sequence
from pathlib import Path
from typing import Any

from clients.sdk.errors import ConnectionFailed
from clients.sdk.models import Status, Telemetry
from wire import payloads
from wire.errors import ProtocolError
from wire.keys import DEFAULT_PREFIX, Keys, validate_robot_id

DEFAULT_QUEUE = 512  # messages buffered before the oldest is dropped
POLL_PERIOD = 0.2  # [s] how often a blocked iterator checks whether it was closed


class ZenohTelemetry:
    """Iterate over live telemetry and status messages received over Zenoh.

    Parameters
    ----------
    robot : str, optional
        Robot id; None subscribes to every robot under ``prefix``.
    connect, listen : sequence of str
        Zenoh endpoints (``tcp/127.0.0.1:7447``), as the ``--connect`` / ``--listen`` flags.
    config_file : path, optional
        A Zenoh JSON5 configuration (``--zenoh-config``).
    prefix : str
        Key prefix (``--prefix``).
    status : bool
        Also yield :class:`Status` messages.
    maxsize : int
        Buffered messages; when full the oldest is dropped (newest wins, like the wire QoS).

    Examples
    --------
    >>> with ZenohTelemetry("cart1", connect=["tcp/127.0.0.1:7447"]) as tel:  # doctest: +SKIP
    ...     for msg in tel:
    ...         print(msg.error)
    """

    def __init__(
        self,
        robot: str | None = None,
        *,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        config_file: str | Path | None = None,
        prefix: str = DEFAULT_PREFIX,
        status: bool = True,
        maxsize: int = DEFAULT_QUEUE,
    ) -> None:
        self.keys = Keys(prefix)
        if robot is not None:
            validate_robot_id(robot)
        self.robot = robot
        self.dropped = 0  # messages dropped because the consumer was slow
        self.invalid = 0  # messages that failed protocol validation
        self._queue: queue.Queue[Telemetry | Status] = queue.Queue(maxsize=max(1, maxsize))
        self._lock = threading.Lock()
        self._closed = threading.Event()
        try:
            from session import zconf

            self._session = zconf.open_session(connect=list(connect), listen=list(listen),
                                               config_file=None if config_file is None else str(config_file))
        except Exception as exc:  # noqa: BLE001 - any failure to open is a connection problem
            raise ConnectionFailed(f"cannot open a Zenoh session: {exc}") from exc
        leaves = [("telemetry", payloads.Telemetry, Telemetry)]
        if status:
            leaves.append(("status", payloads.Status, Status))
        self._subs = []
        for leaf, wire, model in leaves:
            key = self.keys.all(leaf) if robot is None else getattr(self.keys, leaf)(robot)
            self._subs.append(self._session.declare_subscriber(key, self._handler(wire, model)))

    def _handler(self, wire: Any, model: Any):
        def on_sample(sample: Any) -> None:
            try:
                msg = model.from_json(wire.decode(sample.payload.to_bytes()).to_dict())
            except (ProtocolError, ValueError):
                self.invalid += 1
                return
            self._put(msg)

        return on_sample

    def _put(self, msg: Telemetry | Status) -> None:
        with self._lock:
            while True:
                try:
                    self._queue.put_nowait(msg)
                    return
                except queue.Full:
                    try:
                        self._queue.get_nowait()
                        self.dropped += 1
                    except queue.Empty:
                        pass

    def get(self, timeout: float | None = None) -> Telemetry | Status | None:
        """The next message, or None after ``timeout`` [s] or once closed."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def __iter__(self) -> Iterator[Telemetry | Status]:
        while not self._closed.is_set():
            msg = self.get(POLL_PERIOD)
            if msg is not None:
                yield msg

    async def __aiter__(self) -> AsyncIterator[Telemetry | Status]:
        while not self._closed.is_set():
            msg = await asyncio.to_thread(self.get, POLL_PERIOD)
            if msg is not None:
                yield msg

    def close(self) -> None:
        """Undeclare the subscribers and close the session (idempotent)."""
        if self._closed.is_set():
            return
        self._closed.set()
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001,S110 - closing anyway
                pass
        self._session.close()

    def __enter__(self) -> ZenohTelemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
