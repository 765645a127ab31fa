"""`refcart up`: the whole system as processes, two instances side by side, stopped by SIGINT/SIGTERM."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import ROOT, alive, children_of, free_port

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "refcart"  # the logs of `refcart up` of this module
UP_TIMEOUT = 120.0  # [s] service ready and carts online, on two shared cores


class Up:
    def __init__(self, name: str, carts: int, tmp: Path) -> None:
        self.port = free_port()
        self.zport = free_port()
        self.lines: list[str] = []
        self.ready = threading.Event()
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env.pop("REFCART_TOKEN", None)
        self.log = open(ARTIFACTS / f"{name}.log", "wb")  # noqa: SIM115
        self.p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "refcart.main",
                "up",
                "--carts",
                str(carts),
                "--port",
                str(self.port),
                "--zenoh-listen",
                f"tcp/127.0.0.1:{self.zport}",
                "--db",
                str(tmp / f"{name}.sqlite3"),
            ],
            cwd=tmp,
            env={**env, "PYTHONPATH": str(ROOT)},
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))
            if "Ctrl-C stops everything" in line:
                self.ready.set()

    def text(self) -> str:
        return "\n".join(self.lines)

    def stop(self, sig: int) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(30)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.log.close()
        return self.p.returncode


def test_up_two_instances_side_by_side_and_stop_everything(tmp_path: Path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    a, b = Up("up-a", 3, tmp_path), Up("up-b", 1, tmp_path)
    try:
        assert a.ready.wait(UP_TIMEOUT), a.text()
        assert b.ready.wait(UP_TIMEOUT), b.text()
        out = a.text()
        url = re.search(r"refcart is up: (http://127\.0\.0\.1:\d+)/", out).group(1)
        assert url == f"http://127.0.0.1:{a.port}"
        token = re.search(r"token:\s+(\S+)", out).group(1)
        assert len(token) >= 24
        curl = next(line.strip() for line in a.lines if line.strip().startswith("curl "))
        # each instance sees its own carts only (separate Zenoh endpoints), at distinct poses
        items = httpx.get(f"{url}/v1/robots", headers={"Authorization": f"Bearer {token}"}).json()["items"]
        assert sorted(r["id"] for r in items) == ["cart1", "cart2", "cart3"]
        poses = {(round(r["pose"]["x"], 3), round(r["pose"]["y"], 3)) for r in items}
        assert len(poses) == 3
        token_b = re.search(r"token:\s+(\S+)", b.text()).group(1)
        assert token_b != token
        items_b = httpx.get(
            f"http://127.0.0.1:{b.port}/v1/robots", headers={"Authorization": f"Bearer {token_b}"}
        ).json()["items"]
        assert [r["id"] for r in items_b] == ["cart1"]
        # the printed curl line parks cart1
        if shutil.which("curl"):
            r = subprocess.run(
                shlex.split(curl) + ["-s", "-w", "\n%{http_code}"], capture_output=True, text=True, timeout=60
            )
            assert r.stdout.strip().endswith("202"), r.stdout + r.stderr
        else:
            args = shlex.split(curl)
            body = args[args.index("-d") + 1]
            r = httpx.post(
                args[args.index("-X") + 2],
                content=body,
                timeout=60,
                headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"},
            )
            assert r.status_code == 202, r.text
        goals = httpx.get(f"{url}/v1/goals", headers={"Authorization": f"Bearer {token}"}).json()
        # the example is admitted as it is: no other cart is sent aside for it
        assert goals["total"] == 1 and goals["items"][0]["mode"] == "park", goals
        assert goals["items"][0]["state"] in ("accepted", "executing", "parking", "succeeded"), goals
        kids_a, kids_b = children_of(a.p.pid), children_of(b.p.pid)
        assert len(kids_a) == 3 and len(kids_b) == 3  # service, tracker, sim
    finally:
        rc_a = a.stop(signal.SIGINT)
        rc_b = b.stop(signal.SIGTERM)
    assert rc_a == 0 and rc_b == 0, (rc_a, rc_b)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(alive(k) for k in kids_a | kids_b):
        time.sleep(0.1)
    assert not any(alive(k) for k in kids_a | kids_b)
    for port in (a.port, b.port):
        try:
            httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1.0)
            raise AssertionError(f"port {port} still answers")
        except httpx.TransportError:
            pass


def test_up_rejects_bad_arguments(tmp_path: Path):
    for argv, needle in ((["--carts", "0"], "--carts"), (["--port", "70000"], "--port")):
        r = subprocess.run(
            [sys.executable, "-m", "refcart.main", "up", *argv],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            timeout=30,
        )
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
