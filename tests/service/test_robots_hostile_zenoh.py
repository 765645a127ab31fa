"""A stranger on the service's Zenoh: fake robots cannot grow the service, a forged status cannot end a
goal, and ``DELETE`` always stops the cart.

Real processes on loopback: ``refcart tracker``, ``refcart sim`` (carts h1..h3) and ``refcart serve``
(robot cap 40, robots forgotten 2 s after their token goes), all on a hub in the test process; the
stranger is a Zenoh session of its own.  The carts' motion is read from their poses over Zenoh.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from harness import Recorder, latency
from harness.service import Service, service_procs, start, start_service, wait_robots
from harness.wait import wait_until
from session import zconf
from wire.keys import Keys
from wire.payloads import Status

pytestmark = pytest.mark.process

PREFIX = "hostile"
REAL = ("h1", "h2", "h3")
MAX_ROBOTS = 40  # [-] REFCART_MAX_ROBOTS of this service
ROBOT_TTL = 2.0  # [s] REFCART_ROBOT_TTL of this service
FAKES = 5000  # [-] fake robot ids posting poses
HEALTH_P99 = 0.100  # [s] /healthz p99 bound under the flood, on a quiet machine (see harness.latency)
STOPPED = 1e-3  # [m/s, rad/s] a cart this slow has stopped
KEYS = Keys(PREFIX)
#: The flooder, a process of its own (so the test's own threads do not skew the latencies it measures):
#: one pose on each of FAKES ids, ROUNDS times (a bounded loop), on a session without credentials.  It and
#: the witness run niced, as an attacker on another machine would: the two shared cores are the test
#: rig's, the figure measured is the service's.
ROUNDS = 10
FLOODER = """
import os, sys, time
os.nice(10)
from session import zconf
from wire.keys import Keys
from wire.payloads import Pose
endpoint, prefix, fakes, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
keys = Keys(prefix)
s = zconf.open_session(zconf.ZenohSetup(connect=[endpoint], mode="client"))
t0 = time.perf_counter()
for rnd in range(rounds):
    for i in range(fakes):
        pose = Pose(t=time.time(), x=float(rnd), y=float(i % 50), theta=0.0)
        s.put(keys.pose(f"fake{i}"), pose.encode())
print(f"flooded {rounds * fakes} poses in {time.perf_counter() - t0:.2f} s", flush=True)
s.close()
"""
#: The witness, another process: counts the fake poses the router forwards to a subscriber of P/*/pose
#: (the positive control that the flood was real).
WITNESS = """
import os, sys, threading, time
os.nice(10)
from session import zconf
endpoint, prefix, target = sys.argv[1], sys.argv[2], int(sys.argv[3])
n = 0
done = threading.Event()
def on(sample):
    global n
    if "/fake" in str(sample.key_expr):
        n += 1
        if n >= target:
            done.set()
s = zconf.open_session(zconf.ZenohSetup(connect=[endpoint], mode="client"))
sub = s.declare_subscriber(prefix + "/*/pose", on)
print("witness ready", flush=True)
done.wait(60.0)
print(f"witness saw {n} fake poses", flush=True)
sub.undeclare()
s.close()
"""


@pytest.fixture(scope="module")
def stack(hub: str, tmp_path_factory) -> Iterator[Service]:
    argv = ["sim", "--connect", hub, "--prefix", PREFIX]
    for i, r in enumerate(REAL):
        argv += ["--robot", r, "--pose", f"0,{2.0 * i},0"]
    tracker = ["tracker", "--connect", hub, "--prefix", PREFIX, "--pose-timeout", "1.0"]
    procs = [start("tracker-hostile", tracker), start("sim-hostile", argv)]
    svc = None
    try:
        env = {"REFCART_MAX_ROBOTS": str(MAX_ROBOTS), "REFCART_ROBOT_TTL": str(ROBOT_TTL)}
        svc = start_service("service-hostile", hub, tmp_path_factory.mktemp("hostile") / "g.sqlite3",
                            env=env, extra=["--prefix", PREFIX])
        wait_robots(svc, list(REAL))
        yield svc
    finally:
        for p in ([svc.proc] if svc else []) + procs:
            p.stop()


@pytest.fixture(scope="module")
def stranger(hub: str):
    """The attacker: a Zenoh session of its own, no credentials."""
    s = zconf.open_session(zconf.ZenohSetup(connect=[hub], mode="client"))
    yield s
    s.close()


def robots(svc: Service) -> dict[str, dict]:
    items = httpx.get(svc.base + "/v1/robots", headers=svc.auth, timeout=10.0).json()["items"]
    return {r["id"]: r for r in items}


def metric(svc: Service, line: str) -> float:
    for row in httpx.get(svc.base + "/metrics", timeout=10.0).text.splitlines():
        if row.startswith(line + " "):
            return float(row.split()[-1])
    return 0.0


# ---------------------------------------------------------------------------------- fake robots


@pytest.mark.solo  # a latency bound: run alone, after the parallel part (see the Makefile)
def test_fake_pose_publishers_create_no_robots_and_do_not_slow_the_api(stack: Service):
    poses0 = metric(stack, 'refcart_zenoh_messages_total{kind="pose"}')
    t0 = time.monotonic()
    base = latency.baseline(stack.base, headers=stack.auth)
    procs = service_procs()
    witness = procs.python("witness", "-c", WITNESS, stack.endpoint, PREFIX, str((ROUNDS - 1) * FAKES))
    witness.wait_ready("witness ready")
    prober = latency.Prober(stack.base, headers=stack.auth)
    prober.start()
    flooder = procs.python("flooder", "-c", FLOODER, stack.endpoint, PREFIX, str(FAKES), str(ROUNDS))
    assert flooder.wait(60.0) == 0, flooder.tail()
    assert witness.wait(60.0) == 0, witness.tail()
    lat = prober.stop()
    p99, limit = latency.p99(lat), latency.bound(HEALTH_P99, base)
    listed = robots(stack)
    print(f"{flooder.text().strip()}; {witness.text().strip().splitlines()[-1]}; healthz n={lat.size} "
          f"p50={np.median(lat) * 1e3:.1f} ms p99={p99 * 1e3:.1f} ms (bound {limit * 1e3:.1f} ms); "
          f"{len(listed)} robots listed")
    seen = int(witness.text().split("witness saw ")[1].split()[0])
    assert seen >= (ROUNDS - 1) * FAKES  # positive control: the router carried the flood
    assert set(listed) == set(REAL), sorted(listed)[:10]
    # the service never even received them: its pose count grew by the real carts' (100 Hz each) only
    received = metric(stack, 'refcart_zenoh_messages_total{kind="pose"}') - poses0
    assert received <= 1.2 * 100 * len(REAL) * (time.monotonic() - t0) + 100, received
    assert not prober.errors, prober.errors[:3]
    assert lat.size >= 50 and p99 < limit, f"healthz p99 {p99 * 1e3:.1f} ms, bound {limit * 1e3:.1f} ms"
    # positive control: the real robots are still followed (fresh poses)
    wait_robots(stack, list(REAL))
    assert all(time.time() - robots(stack)[r]["pose"]["t"] < 5.0 for r in REAL)


def test_fake_liveliness_tokens_are_capped_and_forgotten(stack: Service, stranger):
    dropped0 = metric(stack, 'refcart_zenoh_dropped_total{reason="robots"}')
    n = 100
    tokens = [stranger.liveliness().declare_token(KEYS.alive_robot(f"tok{i}")) for i in range(n)]
    try:
        # the cap: the real robots keep their places, the fakes fill the rest, the others are dropped
        wait_until(lambda: len(robots(stack)) == MAX_ROBOTS, 20.0, 0.2, "robots at the cap")
        wait_until(lambda: metric(stack, 'refcart_zenoh_dropped_total{reason="robots"}') - dropped0
                   >= n - (MAX_ROBOTS - len(REAL)), 20.0, 0.2, "the fakes past the cap counted")
        listed = robots(stack)
        assert set(REAL) <= set(listed) and all(listed[r]["online"] for r in REAL)
        assert sum(r.startswith("tok") for r in listed) == MAX_ROBOTS - len(REAL)  # positive control
    finally:
        for t in tokens:
            t.undeclare()
    # their tokens gone, the fakes are forgotten after REFCART_ROBOT_TTL; the real robots stay
    wait_until(lambda: set(robots(stack)) == set(REAL), 10 * ROBOT_TTL, 0.2, "fakes forgotten")
    wait_robots(stack, list(REAL))


# ------------------------------------------------------------------------------- forged statuses


def start_goal(svc: Service, robot: str) -> str:
    start_pose = robots(svc)[robot]["pose"]
    r = httpx.post(svc.base + f"/v1/robots/{robot}/goals", headers=svc.auth, timeout=60.0,
                   json={"pose": [start_pose["x"] + 4.0, start_pose["y"], 0.0]})
    assert r.status_code == 202, r.text
    gid = r.json()["id"]
    wait_until(lambda: goal(svc, gid)["state"] == "executing", 15.0, 0.1, f"{robot} executing")
    wait_until(lambda: abs(robots(svc)[robot]["pose"]["v"]) >= 0.1, 10.0, 0.1, f"{robot} moving")
    return gid


def goal(svc: Service, gid: str) -> dict:
    return httpx.get(svc.base + f"/v1/goals/{gid}", headers=svc.auth, timeout=10.0).json()


def forge(stranger, robot: str, gid: str, tracker: str, state: str = "succeeded") -> None:
    st = Status(t=time.time(), robot=robot, tracker=tracker, goal_id=gid, state=state)
    for _ in range(3):
        stranger.put(KEYS.status(robot), st.encode())


def delete_stops_the_cart(svc: Service, stranger, robot: str, gid: str) -> dict:
    """DELETE answers 200 canceled and the cart's poses over Zenoh show it stopping, then at rest."""
    with Recorder(stranger, KEYS.pose(robot)) as poses:
        t_del = time.time()
        r = httpx.delete(svc.base + f"/v1/goals/{gid}", headers=svc.auth, timeout=10.0)
        assert r.status_code in (200, 202), r.text  # 202: the tracker has not confirmed the stop yet
        assert r.json()["state"] == "canceled", r.json()

        def at_rest() -> bool:
            recent = [s.data for s in poses.snapshot(since=time.time() - 0.3)]
            still = all(abs(p["v"]) < STOPPED and abs(p["omega"]) < STOPPED for p in recent)
            return len(recent) >= 5 and still

        wait_until(at_rest, 10.0, 0.1, f"{robot} at rest")
        moving = [s for s in poses.snapshot(since=t_del) if abs(s.data["v"]) >= 0.1]
        assert moving, "the cart was not moving when DELETE came"  # positive control: it really stopped
    return r.json()


def test_a_strangers_succeeded_is_ignored_and_delete_stops_the_cart(stack: Service, stranger):
    rejected0 = metric(stack, 'refcart_status_rejected_total{reason="not_owner"}')
    gid = start_goal(stack, "h1")
    forge(stranger, "h1", gid, "evil-tracker")
    wait_until(lambda: metric(stack, 'refcart_status_rejected_total{reason="not_owner"}') - rejected0 >= 3,
               10.0, 0.1, "the forged statuses counted")
    until = time.monotonic() + 1.0  # the goal stays executing (and the cart driving) meanwhile
    while time.monotonic() < until:
        assert goal(stack, gid)["state"] == "executing"
        time.sleep(0.1)
    assert abs(robots(stack)["h1"]["pose"]["v"]) >= 0.1
    delete_stops_the_cart(stack, stranger, "h1", gid)


def _owner_of(stranger, robot: str) -> str:
    with Recorder(stranger, KEYS.telemetry(robot)) as tel:
        wait_until(lambda: tel.latest(), 5.0, 0.05, f"telemetry of {robot}")
        return tel.latest().data["tracker"]


def _forged_taken(stack: Service, gid: str, reopened0: float) -> None:
    """Wait until the forged ``succeeded`` was taken: the goal shows it, or its owner has reopened it already
    (the only way a goal leaves an end; on a loaded machine the forged state may last less than one poll)."""
    wait_until(lambda: goal(stack, gid)["state"] == "succeeded"
               or metric(stack, "refcart_goals_reopened_total") > reopened0, 20.0, 0.05,
               "the forged status taken")


def test_a_forged_succeeded_in_the_owners_name_cannot_keep_delete_from_stopping_it(stack: Service, stranger):
    """The forger uses the real tracker's id (read off the wire): its status is taken, but DELETE still
    cancels (the owner's telemetry shows the goal running) and stops the cart."""
    gid = start_goal(stack, "h2")
    reopened0 = metric(stack, "refcart_goals_reopened_total")
    forge(stranger, "h2", gid, _owner_of(stranger, "h2"))
    _forged_taken(stack, gid, reopened0)
    body = delete_stops_the_cart(stack, stranger, "h2", gid)
    print(f"DELETE of a goal forged 'succeeded': {body['state']} ({body['detail']})")


def test_the_owner_reopens_a_goal_ended_by_a_forged_status_in_its_name(stack: Service, stranger):
    reopened0 = metric(stack, "refcart_goals_reopened_total")
    gid = start_goal(stack, "h3")
    forge(stranger, "h3", gid, _owner_of(stranger, "h3"))
    _forged_taken(stack, gid, reopened0)
    wait_until(lambda: goal(stack, gid)["state"] == "executing", 10.0, 0.1, "the goal reopened")
    assert metric(stack, "refcart_goals_reopened_total") == reopened0 + 1
    assert goal(stack, gid)["finished_at"] is None
    delete_stops_the_cart(stack, stranger, "h3", gid)
