"""A goal's limits and the size of its reference, in process: the real app (``TestClient``) on a real runtime
(the OMPL/Ruckig planner in this process, or the real planning pool), the robots' side a
:class:`~service.robots.transport.LocalTransport`.

- a limit below its physical floor (planner.limits.FLOORS) is a 422 naming the field, never a 500 (the
  hostile values 1e-9, 1e-300, 5e-324 among them); at the floor it is accepted;
- a limit above the trackers' command bound (Settings.tracker_limits) is a 422 LIMIT_ABOVE_TRACKER naming
  the field and the bound; at the bound it is accepted;
- a path goal whose reference would last longer than the cap is a 422 REFERENCE_TOO_LONG with the numbers,
  found before it is timed or sampled: the planning worker's memory does not grow;
- a reference message over the trackers' 4 MiB cap is a 422 REFERENCE_TOO_LARGE: nothing recorded, sent or
  reserved;
- a long (allowed) reference is encoded and admitted off the event loop: ``/healthz`` answers while it is.

Every refusal comes with its positive control, and a refused goal records and sends nothing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from planner.limits import FLOORS
from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.planning import InlinePlanner, Planner, PlanPool
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from traffic.reservations import ReservationKind
from wire.fields import MAX_JSON_BYTES
from wire.payloads import Pose, Reference

pytestmark = pytest.mark.unit

TOKEN = "test-token-limits"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ROBOTS = {"b1": (1.0, 1.0, 0.0), "b2": (1.0, -3.0, 0.0), "b3": (-3.0, 1.0, 0.0)}  # [m, m, rad]
NEAR = [1.5, 1.0, 0.0]  # [m, m, rad] a goal 0.5 m ahead of b1
MIB = 1024 * 1024  # [bytes]


@dataclass
class App:
    client: TestClient
    runtime: Runtime
    transport: LocalTransport

    def post(self, robot: str, pose, **body):
        return self.client.post(f"/v1/robots/{robot}/goals", json={"pose": list(pose), **body}, headers=AUTH)

    def total(self) -> int:
        return self.client.get("/v1/goals", headers=AUTH).json()["total"]

    def references(self) -> list[Reference]:
        return [m for _, m in self.transport.sent if isinstance(m, Reference)]


@contextmanager
def in_process(tmp: Path, planner: Planner | None = None, robots: tuple[str, ...] = tuple(ROBOTS),
               **overrides) -> Iterator[App]:
    fields = {
        "token": TOKEN,
        "open_reads": False,
        "db_path": tmp / "goals.sqlite3",
        "map_store": tmp / "map",
        "pose_stale_after": 3600.0,  # [s] the announced poses stay fresh for the whole test
        "plan_time_budget": 1.0,  # [s]
    }
    settings = Settings(**{**fields, **overrides})
    transport = LocalTransport()
    runtime = Runtime(settings, planner=planner or InlinePlanner(), transport=transport)
    for robot in robots:
        x, y, th = ROBOTS[robot]
        transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:
        yield App(client, runtime, transport)


# ------------------------------------------------------------------------------------------- floors

# the report's values, and half of each floor
BELOW_FLOOR = [("v_max", 1e-300), ("v_max", 5e-324), ("omega_max", 1e-9), ("a_max", 1e-9),
               ("j_max", 1e-12)] + [(name, floor / 2) for name, floor in FLOORS.items()]


@pytest.fixture(scope="module")
def app(tmp_path_factory) -> Iterator[App]:
    with in_process(tmp_path_factory.mktemp("limits")) as a:
        yield a


@pytest.mark.parametrize(("name", "value"), BELOW_FLOOR)
def test_a_limit_below_its_floor_is_a_422_naming_it(app, name, value):
    before, sent = app.total(), len(app.transport.sent)
    r = app.post("b1", NEAR, limits={name: value})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "VALIDATION_ERROR" and [e["field"] for e in body["errors"]] == [f"limits.{name}"]
    assert f"{FLOORS[name]:g}" in body["errors"][0]["message"], body
    assert app.total() == before and len(app.transport.sent) == sent  # nothing recorded or sent


@pytest.mark.parametrize("name", sorted(FLOORS))
def test_a_limit_at_its_floor_is_accepted(app, name):
    r = app.post("b1", NEAR, limits={name: FLOORS[name]})  # positive control of the floor
    assert r.status_code == 202, r.text


# --------------------------------------------------------------------------------- trackers' bounds


@pytest.mark.parametrize(("name", "above"), [("v_max", 20.0), ("a_max", 50.0), ("omega_max", 20.0),
                                             ("alpha_max", 200.0), ("v_max", 1.01)])
def test_a_limit_above_the_trackers_bound_is_a_422_naming_it_and_the_bound(app, name, above):
    bound = app.runtime.settings.tracker_limits()[name]
    before, sent = app.total(), len(app.transport.sent)
    r = app.post("b1", NEAR, limits={name: above})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "LIMIT_ABOVE_TRACKER" and body["errors"][0]["field"] == f"limits.{name}", body
    assert f"bound of {bound:g}" in body["detail"] and f"tracker_{name}" in body["detail"], body
    assert app.total() == before and len(app.transport.sent) == sent
    r = app.post("b1", NEAR, limits={name: bound})  # positive control: at the bound
    assert r.status_code == 202, r.text


def test_the_jerk_has_no_tracker_bound_and_a_configured_bound_is_the_one_checked(tmp_path):
    with in_process(tmp_path, tracker_v_max=0.3) as a:
        assert a.post("b1", NEAR, limits={"j_max": 1000.0}).status_code == 202  # the schema's maximum
        r = a.post("b1", NEAR, limits={"v_max": 0.4})  # under the default bound, over this one
        assert (r.status_code, r.json()["code"]) == (422, "LIMIT_ABOVE_TRACKER"), r.text
        assert a.post("b1", NEAR, limits={"v_max": 0.3}).status_code == 202


def test_the_settings_know_the_trackers_default_bounds():
    from tracker.params import TrackerParams  # the tracker's own defaults (the service cannot import it)

    p = TrackerParams(tracker_id="t")
    names = ("v_max", "a_max", "omega_max", "alpha_max")
    assert Settings().tracker_limits() == {k: getattr(p, k) for k in names}


# ------------------------------------------------------------------------------ duration and size


def _peak_rss(pid: int) -> int:
    """[kB] the peak resident set of process ``pid`` (Linux VmHWM)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmHWM for {pid}")


def test_a_reference_over_the_duration_cap_is_refused_before_the_worker_samples_it(tmp_path):
    """At the floors, a 60 m path lasts over 6000 s (verified every 10 ms: hundreds of MB in the worker
    before): refused with the numbers, and the planning worker's peak memory stays where the same path at
    the default limits (the positive control, accepted: 2 minutes) left it.  b1 alone on the floor: no
    keepouts, so the worker builds no obstacle map."""
    far = [61.0, 1.0, 0.0]  # [m, m, rad] 60 m ahead of b1
    pool = PlanPool(workers=1, nice=0, grace=30.0)
    with in_process(tmp_path, planner=pool, robots=("b1",)) as a:
        r = a.post("b1", far)  # positive control: the same path at the default limits
        assert r.status_code == 202, r.text
        assert a.client.delete(f"/v1/goals/{r.json()['id']}", headers=AUTH).status_code == 202  # unconfirmed
        (pid,) = pool.worker_pids()
        peak = _peak_rss(pid)  # [kB]
        r = a.post("b1", far, limits=dict(FLOORS))
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["code"] == "REFERENCE_TOO_LONG", body
        cap = a.runtime.settings.reference_duration_cap()
        assert "at least" in body["detail"] and f"cap of {cap:g} s" in body["detail"], body
        assert "20000 samples" in body["detail"], body  # the service's caps named
        assert a.total() == 1 and len(a.references()) == 1  # nothing recorded or sent
        grew = _peak_rss(pid) - peak  # [kB]
        assert grew < 20 * 1024, f"the planning worker's peak memory grew by {grew / 1024:.0f} MB"


def test_a_reference_over_the_trackers_message_cap_is_refused_and_nothing_is_reserved(tmp_path):
    """Samples every 20 ms of a 2000 s reference: a message of several MiB, over the trackers' 4 MiB cap
    (within the duration and sample caps raised here).  Positive control: the same goal with samples every
    0.25 s fits and is accepted."""
    caps = {"max_reference_duration": 86_400.0, "max_reference_samples": 1_000_000}
    slow = {"v_max": 0.01}  # [m/s] 20 m: 2000 s
    with in_process(tmp_path, trajectory_dt=0.02, **caps) as a:
        r = a.post("b1", [21.0, 1.0, 0.0], limits=slow)
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["code"] == "REFERENCE_TOO_LARGE" and str(MAX_JSON_BYTES) in body["detail"], body
        assert a.total() == 0 and a.references() == []
        res = a.runtime.traffic.schedule.get("b1")
        assert res is not None and res.kind == ReservationKind.IDLE  # its admission was undone
    with in_process(tmp_path / "control", trajectory_dt=0.25, **caps) as a:
        r = a.post("b1", [21.0, 1.0, 0.0], limits=slow)
        assert r.status_code == 202, r.text
        (msg,) = a.references()
        assert len(msg.encode()) <= MAX_JSON_BYTES


# ---------------------------------------------------------------------------------- the event loop

HEALTHZ_SHARE = 0.5  # [-] /healthz answers within this share of the long goal's own time


def test_the_api_answers_while_a_long_reference_is_encoded_and_admitted(tmp_path):
    """A 4000 s reference (the largest that fits the trackers' cap at 0.25 s, the caps raised) takes a while
    to time through the schedule, sample and encode.  While its POST runs, /healthz is asked again and
    again: the slowest answer must be a small share of the POST's own time (the loop was never blocked for
    the POST's work).  The POST itself is the positive control: it takes long enough to measure against
    (before the fix, the loop did all that work and /healthz waited for it)."""
    caps = {"max_reference_duration": 86_400.0, "max_reference_samples": 1_000_000}
    with in_process(tmp_path, **caps) as a:
        assert a.client.get("/healthz").status_code == 200
        done: dict[str, float | int] = {}

        def post() -> None:
            t = time.perf_counter()
            r = a.post("b1", [41.0, 1.0, 0.0], limits={"v_max": 0.01})  # [m/s] 40 m: 4000 s
            done["status"], done["seconds"] = r.status_code, time.perf_counter() - t

        worker = threading.Thread(target=post, name="long-goal")
        worker.start()
        slowest, answers = 0.0, 0
        while worker.is_alive():
            t = time.perf_counter()
            assert a.client.get("/healthz").status_code == 200
            slowest, answers = max(slowest, time.perf_counter() - t), answers + 1
        worker.join()
        assert done["status"] == 202, done
        msg = a.references()[-1]
        assert len(msg.encode()) > MIB, len(msg.encode())  # a large reference indeed
        print(f"long goal: POST {done['seconds']:.2f} s, /healthz slowest {slowest * 1e3:.0f} ms of "
              f"{answers}")
        assert answers >= 3, answers
        assert slowest < HEALTHZ_SHARE * done["seconds"], (slowest, done)
