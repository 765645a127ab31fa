"""Process helpers for the fleet tests: free ports, refcart processes with logs, clean shutdown."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Procs:
    """Processes started by one test: stderr/stdout to files, all killed at teardown."""

    def __init__(self, logdir: Path):
        self.logdir = logdir
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, args: list[str], cwd: Path | None = None,
              env: dict[str, str] | None = None) -> subprocess.Popen:
        out = open(self.logdir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        full_env["PYTHONPATH"] = str(ROOT) + os.pathsep + full_env.get("PYTHONPATH", "")
        p = subprocess.Popen([sys.executable, *args], cwd=str(cwd or ROOT), stdout=out,
                             stderr=subprocess.STDOUT, env=full_env, start_new_session=True)
        p._log = out  # type: ignore[attr-defined]
        self.procs.append((name, p))
        return p

    def log(self, name: str) -> str:
        path = self.logdir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def wait_log(self, name: str, text: str, timeout: float = 20.0) -> None:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if text in self.log(name):
                return
            time.sleep(0.05)
        raise AssertionError(f"{name}: {text!r} not in its log after {timeout} s:\n{self.log(name)[-3000:]}")

    def kill(self, p: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
        if p.poll() is None:
            p.send_signal(sig)
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)

    def stop_all(self) -> None:
        for _, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        t_end = time.monotonic() + 5
        for _, p in reversed(self.procs):
            try:
                p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
            p._log.close()  # type: ignore[attr-defined]


@pytest.fixture
def procs(tmp_path: Path):
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.stop_all()
