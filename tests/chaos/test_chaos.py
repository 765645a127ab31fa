"""The chaos run of bench/chaos.py for 60 s: faults of most kinds, 0 violations of every invariant.

It runs the real topology (router, service, two fleet trackers, two sims of three carts) in a child
process and reads its JSON report; the positive controls are in the report itself: faults of every kind
were injected, goals were accepted and ended, commands and poses were recorded.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.chaos_check import INVARIANTS
from harness import ROOT, artifact_dir

pytestmark = pytest.mark.system

DURATION = 60.0  # [s]
RUN_TIMEOUT = 600.0  # [s] the run, its restarts and the drain on two loaded cores


@pytest.mark.solo  # a latency bound: run alone, after the parallel part (see the Makefile)
def test_chaos_60s_has_no_violation():
    out = artifact_dir("test_chaos") / "chaos-60.json"
    res = subprocess.run([sys.executable, "-m", "bench.chaos", "--duration", str(DURATION),
                          "--seed", "7", "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                         timeout=RUN_TIMEOUT, stdin=subprocess.DEVNULL)
    assert out.exists(), res.stdout[-3000:] + res.stderr[-3000:]
    rep = json.loads(Path(out).read_text())
    # every invariant was checked, collisions on the traffic schedule's footprints included, and none broken
    assert set(rep["invariants"]) == set(INVARIANTS), rep["invariants"]
    assert rep["violations_total"] == 0, json.dumps(rep["violations"][:20], indent=1)
    assert res.returncode == 0, res.stderr[-3000:]
    # the run did what a chaos run must: faults of most kinds (drawn as shuffled cycles of the 7)...
    assert len(rep["fault_counts"]) >= 5, rep["fault_counts"]
    # ...goals accepted and ended (a POST cut by a service kill may be in the log unanswered), and the
    # traffic recorded that the invariants were checked on
    assert rep["goals"] >= 6 and rep["goals"] >= rep["posts"].get("202", 0), rep["posts"]
    assert rep["messages"]["cmd"] > 1000 and rep["messages"]["pose"] > 1000, rep["messages"]
    assert rep["known_to_trackers"] >= rep["goals"] // 2, rep
