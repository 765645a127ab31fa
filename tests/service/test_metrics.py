"""The service's Prometheus metrics carry no host name nor PID (in process, on a runtime not started)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings

pytestmark = pytest.mark.unit


def test_metrics_carry_no_host_nor_pid(tmp_path: Path):
    """The service's registry has no process/platform collector: no host name, no PID (what remains is
    each tracker's own id, which by default carries its host and PID: the tracker's to change)."""
    rt = Runtime(Settings(db_path=tmp_path / "g.sqlite3", map_store=tmp_path / "map"),
                 planner=InlinePlanner(), transport=LocalTransport())
    stats = {"tracker": "trk-a", "t": 1.0, "rate": 50.0, "carts": 1, "active": 0, "ticks": 10, "overruns": 0,
             "window": 10, "tick_p50": 0.001, "tick_p99": 0.002, "tick_max": 0.003, "jitter_p50": 0.0,
             "jitter_p99": 0.0}
    rt.events.on_event("stats", "trk-a", stats)
    text = rt.metrics_text().decode()
    assert 'refcart_tracker_ticks_total{tracker="trk-a"}' in text  # positive control: labels are there
    families = {line.split()[2] for line in text.splitlines() if line.startswith("# TYPE")}
    foreign = sorted(f for f in families if not f.startswith("refcart_"))
    assert families and not foreign, foreign
    assert socket.gethostname() not in text
    assert f'"{os.getpid()}"' not in text and f"-{os.getpid()}" not in text
    rt.store.close()
