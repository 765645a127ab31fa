"""Helpers for process-level tests over real Zenoh on loopback.

- :func:`free_port` / :func:`free_endpoint`: a TCP port picked by the OS (never a fixed 7447);
- :class:`ZenohHub`: a zenoh *router* session in the test process listening on a free endpoint,
  which every child connects to (the test process can then publish and subscribe too);
- :class:`ProcGroup`: ``refcart <command> ...`` subprocesses with logs under ``tests/artifacts/<group>/``,
  stopped (SIGTERM, then SIGKILL) when the group closes; :meth:`Proc.wait_ready` waits for a line
  in the log;
- :class:`Recorder`: a subscriber that keeps every sample of a key expression with its arrival time;
- :func:`wait_until`: poll a predicate with a timeout.

The fixtures ``zenoh_hub`` (module scope) and ``procs`` (function scope) in ``tests/conftest.py`` wrap
these.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "tests" / "artifacts"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    """``tcp/127.0.0.1:<free port>``."""
    return f"tcp/127.0.0.1:{free_port()}"


def wait_until(pred: Callable[[], Any], timeout: float, interval: float = 0.02,
               what: str = "condition") -> Any:
    """Poll ``pred`` until it returns a truthy value (returned); ``AssertionError`` after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        val = pred()
        if val:
            return val
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


class ZenohHub:
    """A zenoh router session in the test process on a free loopback endpoint."""

    def __init__(self) -> None:
        import zenoh

        from wire.zconf import build_config

        last: Exception | None = None
        for _ in range(5):  # the port could be taken between probe and bind
            self.endpoint = free_endpoint()
            try:
                self.session = zenoh.open(build_config(listen=[self.endpoint], mode="router"))
                break
            except Exception as exc:  # noqa: BLE001 - zenoh.ZError
                last = exc
        else:
            raise RuntimeError(f"cannot open the test zenoh hub: {last}")

    def zenoh_args(self) -> list[str]:
        """CLI flags that connect a child process to the hub."""
        return ["--connect", self.endpoint]

    def close(self) -> None:
        self.session.close()


@dataclass
class Sample:
    t_rx: float  # [s] UNIX time of arrival in the test process
    key: str
    data: dict


@dataclass
class Recorder:
    """Keep every sample on ``key_expr`` (JSON-decoded) with its arrival time."""

    session: Any
    key_expr: str
    samples: list[Sample] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(self.key_expr, self._on)

    def _on(self, sample) -> None:
        t = time.time()
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            data = {"_raw": sample.payload.to_bytes()}
        with self._lock:
            self.samples.append(Sample(t, str(sample.key_expr), data))

    def snapshot(self, key: str | None = None) -> list[Sample]:
        with self._lock:
            out = list(self.samples)
        return [s for s in out if key is None or s.key == key]

    def where(self, **match: Any) -> list[Sample]:
        """Samples whose payload has all the given field values."""
        return [s for s in self.snapshot() if all(s.data.get(k) == v for k, v in match.items())]

    def close(self) -> None:
        self._sub.undeclare()


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def text(self) -> str:
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, n: int = 30) -> str:
        return "\n".join(self.text().splitlines()[-n:])

    def wait_ready(self, needle: str, timeout: float = 30.0) -> None:
        """Wait until ``needle`` appears in the log (fails early if the process exits)."""
        def ready() -> bool:
            if needle in self.text():
                return True
            if not self.alive():
                raise AssertionError(f"{self.name} exited ({self.popen.returncode}):\n{self.tail()}")
            return False

        wait_until(ready, timeout, 0.05, f"{self.name}: {needle!r}\n{self.tail()}")

    def signal(self, sig: int) -> None:
        if self.alive():
            self.popen.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM (SIGCONT first, in case it was stopped), then SIGKILL after ``timeout``."""
        if self.alive():
            self.popen.send_signal(signal.SIGCONT)
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        return self.popen.returncode


def _child_env(extra: dict[str, str] | None) -> dict[str, str]:
    """The test's environment without a stray ZENOH_CONFIG (unless given), unbuffered output."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_CONFIG"}
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra or {})
    return env


class ProcGroup:
    """``refcart`` subprocesses of one test (or module), all stopped by :meth:`close`."""

    def __init__(self, group: str, hub: ZenohHub | None = None):
        self.dir = ARTIFACTS / group
        self.dir.mkdir(parents=True, exist_ok=True)
        self.hub = hub
        self.procs: list[Proc] = []

    def refcart(self, name: str, *argv: str, connect: bool = True, env: dict[str, str] | None = None) -> Proc:
        """Start ``refcart <argv> [--connect hub]``; stdout+stderr go to ``<group>/<name>.log``."""
        cmd = [sys.executable, "-m", "refcart.main", *argv]
        if connect and self.hub is not None:
            cmd += self.hub.zenoh_args()
        log = self.dir / f"{name}.log"
        out = open(log, "wb")  # noqa: SIM115 - closed with the process
        full_env = _child_env(env)
        popen = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=full_env)
        out.close()
        proc = Proc(name, popen, log)
        self.procs.append(proc)
        return proc

    def run(self, name: str, *argv: str, timeout: float = 60.0, connect: bool = True,
            env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
        """Run ``refcart <argv>`` to completion; its output is also kept in the group's directory."""
        cmd = [sys.executable, "-m", "refcart.main", *argv]
        if connect and self.hub is not None:
            cmd += self.hub.zenoh_args()
        full_env = _child_env(env)
        res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=full_env)
        (self.dir / f"{name}.log").write_text(f"$ {' '.join(cmd)}\n{res.stdout}\n{res.stderr}")
        return res

    def close(self) -> None:
        for proc in reversed(self.procs):
            proc.stop()
        self.procs.clear()
