"""Property-based requests generated from the OpenAPI document (schemathesis) never get a 5xx."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from harness.service import SERVICE_ARTIFACTS as ARTIFACTS
from harness.service import start, start_service, wait_robots

pytestmark = pytest.mark.process

PREFIX = "fuzz"


def test_openapi_fuzzing_finds_no_server_error(hub: str, tmp_path: Path):
    sim = start("sim-fuzz", ["sim", "--robot", "f1", "--pose", "0,0,0", "--connect", hub, "--prefix", PREFIX])
    svc = None
    try:
        svc = start_service("service-fuzz", hub, tmp_path / "g.sqlite3", extra=["--prefix", PREFIX])
        wait_robots(svc, ["f1"])
        report = ARTIFACTS / "schemathesis"
        cmd = [
            str(Path(sys.executable).with_name("schemathesis")),
            "run",
            f"{svc.base}/openapi.json",
            "--checks",
            "not_a_server_error",
            "--max-examples",
            "8",
            "--workers",
            "1",
            "--phases",
            "examples,coverage,fuzzing",
            "--generation-deterministic",
            "--exclude-path-regex",
            "telemetry$",  # an endless event stream (tested in test_goal_flow)
            "--request-timeout",
            "30",
            "--header",
            f"Authorization: Bearer {svc.token}",
            "--report",
            "junit",
            "--report-dir",
            str(report),
            "--no-color",
        ]
        out = subprocess.run(
            cmd, capture_output=True, text=True, timeout=240, cwd=tmp_path
        )  # its caches there
        (ARTIFACTS / "schemathesis.txt").write_text(out.stdout + out.stderr)
        assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
        m = re.search(r"(\d+) generated, (\d+) passed", out.stdout)
        assert m and int(m.group(1)) == int(m.group(2)) >= 100, out.stdout[-2000:]
        # the service is still healthy and answered at least one request per operation
        assert svc.proc.popen.poll() is None
    finally:
        if svc:
            svc.proc.stop()
        sim.stop()
