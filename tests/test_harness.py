"""The harness itself: deadline waits, process stop and escalation, parent-death signal, recorders."""

from __future__ import annotations

import json
import os
import signal
import textwrap
import time
from pathlib import Path

import pytest

from harness import ROOT, Procs, Recorder, WaitTimeout, ZenohHub, child_env, wait_until

pytestmark = pytest.mark.process

SLEEPER = ["-c", "import time\nprint('up', flush=True)\ntime.sleep(600)\n"]
DEAF = [
    "-c",
    "import signal\nimport time\n"
    "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
    "print('deaf', flush=True)\n"
    "time.sleep(600)\n",
]


def _gone(pid: int) -> bool:
    """True when ``pid`` is no process any more or a zombie (killed, not yet reaped by its parent)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


def test_wait_until_returns_the_value_or_fails_at_the_deadline_with_the_latest_message():
    calls = []
    assert wait_until(lambda: calls.append(1) or (len(calls) >= 3 and "done"), 5, 0.001) == "done"
    assert len(calls) == 3
    t0 = time.monotonic()
    with pytest.raises(WaitTimeout, match="timed out after 0.2 s waiting for n = [1-9]"):
        wait_until(lambda: calls.append(1) and False, 0.2, 0.01, lambda: f"n = {len(calls)}")
    assert 0.2 <= time.monotonic() - t0 < 2.0
    assert isinstance(WaitTimeout("x"), AssertionError)


def test_child_env_sets_removes_and_drops_a_stray_zenoh_config(monkeypatch):
    monkeypatch.setenv("ZENOH_CONFIG", "/nonexistent.json5")
    monkeypatch.setenv("REFCART_URL", "http://example")
    env = child_env({"REFCART_URL": None, "X_TEST": "1"})
    assert "ZENOH_CONFIG" not in env and "REFCART_URL" not in env and env["X_TEST"] == "1"
    assert env["PYTHONUNBUFFERED"] == "1" and env["PYTHONPATH"].split(os.pathsep)[0] == str(ROOT)
    assert child_env()["REFCART_URL"] == "http://example"  # positive control: kept unless removed


def test_procs_log_ready_stop_and_escalate(tmp_path: Path):
    with Procs(tmp_path) as procs:
        calm = procs.python("calm", *SLEEPER)
        deaf = procs.python("deaf", *DEAF)
        calm.wait_ready("up", 30)
        deaf.wait_ready("deaf", 30)
        assert calm.log == tmp_path / "calm.log" and "up" in calm.text() and calm.alive()
        assert calm.stop() == -signal.SIGTERM and not calm.alive()
        t0 = time.monotonic()
        assert deaf.stop(timeout=0.5) == -signal.SIGKILL  # SIGTERM ignored: SIGKILL after the timeout
        assert time.monotonic() - t0 < 5.0
        again = procs.python("calm", *SLEEPER)  # a reused name gets a log of its own
        assert again.log == tmp_path / "calm-2.log" and procs.get("calm") is again
        again.wait_ready("up", 30)
    assert not again.alive() and again.returncode == -signal.SIGTERM  # closed with the group


def test_wait_ready_fails_at_once_when_the_process_exits(tmp_path: Path):
    with Procs(tmp_path) as procs:
        p = procs.python("dies", "-c", "print('bye')\nraise SystemExit(3)\n")
        t0 = time.monotonic()
        with pytest.raises(AssertionError, match=r"exited \(3\) before 'never'.*bye"):
            p.wait_ready("never", 30)
        assert time.monotonic() - t0 < 20


def test_children_die_with_the_process_that_started_them(tmp_path: Path):
    """A parent holding a Procs is SIGKILLed (no teardown runs): its child gets PR_SET_PDEATHSIG."""
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})
        from harness import Procs
        procs = Procs({str(tmp_path / "inner")!r})
        child = procs.python("child", "-c", "import time\\ntime.sleep(600)\\n")
        print(child.pid, flush=True)
        time.sleep(600)
    """))
    with Procs(tmp_path) as procs:
        parent = procs.python("parent", str(script))
        pid = int(wait_until(lambda: parent.text().strip(), 30, message=lambda: parent.tail()))
        assert not _gone(pid)  # positive control: the grandchild runs while its parent does
        parent.kill()
        wait_until(lambda: _gone(pid), 10, message=f"child {pid} gone after its parent was killed")


def test_recorder_keeps_samples_with_arrival_times():
    with ZenohHub() as hub, Recorder(hub.session, "harness/*/pose") as rec:
        assert hub.zenoh_args() == ["--connect", hub.endpoint]
        client = hub.client()
        try:
            pub = client.declare_publisher("harness/c1/pose")
            t0 = time.time()
            wait_until(lambda: pub.put(json.dumps({"x": 1.0})) or rec.snapshot(), 10, 0.05, "a sample")
            pub.put(b"not json")
            wait_until(lambda: rec.where(_raw=b"not json"), 10, message="the raw sample")
            client.put("harness/c2/pose", json.dumps({"x": 2.0}))
            wait_until(lambda: rec.snapshot("harness/c2/pose"), 10, message="the sample of c2")
        finally:
            client.close()
    first = rec.snapshot("harness/c1/pose")[0]
    assert first.data == {"x": 1.0} and t0 <= first.t_rx <= time.time()
    assert rec.where(x=2.0)[0].key == "harness/c2/pose" and not rec.where(x=3.0)
    assert rec.latest().key == "harness/c2/pose" and rec.snapshot(since=time.time() + 1) == []
