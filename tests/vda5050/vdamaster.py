"""The vda-5050-lib master of the tests (``master/master.js``) as a Python object: commands in on its stdin,
the MasterController's callbacks out as JSON lines, collected by a thread."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from pathlib import Path

from harness import wait_until

MASTER_DIR = Path(__file__).parent / "master"
NOT_INSTALLED = (
    "the vda-5050-lib master is not installed: make vda5050-master (npm ci in tests/vda5050/master)"
)


def installed() -> bool:
    return (MASTER_DIR / "node_modules" / "vda-5050-lib").is_dir() and shutil.which("node") is not None


class Master:
    """``node master.js``: commands in on stdin, the callbacks' events out, collected by a thread."""

    def __init__(self, port: int, log: Path, ready_timeout: float = 30.0) -> None:
        self.proc = subprocess.Popen(
            ["node", str(MASTER_DIR / "master.js"), f"mqtt://127.0.0.1:{port}"],
            cwd=MASTER_DIR,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=open(log, "wb"),
            text=True,
            start_new_session=True,
        )  # noqa: SIM115
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.wait(lambda e: e["ev"] == "started", ready_timeout, "the master started")

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                ev = {"ev": "unparsed", "line": line}
            with self._lock:
                self.events.append(ev)

    def send(self, **cmd) -> float:
        t = time.time()
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        return t

    def seen(self, pred) -> list[dict]:
        with self._lock:
            return [e for e in self.events if pred(e)]

    def wait(self, pred, timeout: float, what: str) -> dict:
        def found():
            if self.proc.poll() is not None:
                raise AssertionError(f"the master exited ({self.proc.returncode}) waiting for {what}")
            hits = self.seen(pred)
            return hits[0] if hits else None

        return wait_until(found, timeout, 0.05, what)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send(op="quit")
                self.proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


def headerless(o: dict) -> dict:
    return {
        k: v
        for k, v in o.items()
        if k not in ("headerId", "timestamp", "version", "manufacturer", "serialNumber")
    }
