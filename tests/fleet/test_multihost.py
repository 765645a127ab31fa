"""Several hosts for real: three network namespaces on a private subnet, a router on each, linked.

Topology (made and removed by the test, :class:`netns.Hosts`; root is needed and present here)::

    h1 10.213.x.1: router r1, refcart sim (cart1..cart4)
    h2 10.213.x.2: router r2 -> r1, fleet tracker A
    h3 10.213.x.3: router r3 -> r1, fleet tracker B, refcart serve (REST on 10.213.x.3)
    root namespace 10.213.x.254 (the switch): the test, recording every command through r1

Plain Zenoh (no TLS, no user-password, no ACL: the routers run ``python -m session.router`` with a config
file that only shortens the lease, the other processes connect with no credentials), which keeps the test
about placement and partitions; ``tests/fleet/test_security.py`` covers two routers over TLS.

1. Goals posted to the service on h3 succeed for the carts on h1, driven by trackers on h2 and h3;
   SIGKILL of tracker A (h2) hands its carts to B (h3) within 1 s and the goals still succeed.
2. ``ip link set <h2's port> down`` cuts A off: B takes A's carts over with a newer claim epoch; a
   command of A's (its own bytes, replayed on h1's side: A sends nothing while it cannot reach them)
   is dropped by the sim and counted; when the link is mended A takes its carts back with a newer
   epoch still.  Over every recorded command no cart is ever driven by two.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import httpx
import pytest
import zenoh
from netns import Hosts, available

from harness import ARTIFACTS, Recorder, wait_until
from harness.fleet import MIN_HANDOVER_GAP, START_TIMEOUT, assert_exclusive, tracker_ids_splitting
from robots.sim import default_poses
from session.zconf import build_config
from tracker.fleet.claims import rendezvous_owner
from wire.keys import Keys

pytestmark = [pytest.mark.system, pytest.mark.slow]

ROBOTS = ["cart1", "cart2", "cart3", "cart4"]
TAKEOVER_BOUND = 1.0  # [s] SIGKILL of a tracker -> first command of the tracker on the other host
LEASE_MS = 2000  # [ms] Zenoh lease of the routers: a pulled cable is noticed after about this long
POSE_TIMEOUT = 0.5  # [s] trackers' pose timeout (the carts' command timeout)
TOKEN = "multihost-token-0123456789"


@pytest.fixture(scope="module")
def hosts():
    why = available()
    if why:  # pragma: no cover - this machine has root
        pytest.fail(why)
    h = Hosts(3)
    try:
        yield h
    finally:
        h.close()
        assert h.leftovers() == [], h.leftovers()


def _lease_config(tmp: Path) -> str:
    path = tmp / "router-lease.json5"
    path.write_text(json.dumps({"transport": {"link": {"tx": {"lease": LEASE_MS, "keep_alive": 4}}}}))
    return str(path)


class Topology:
    def __init__(self, procs, hosts: Hosts, prefix: str, tmp: Path):
        self.procs, self.h, self.prefix, self.keys = procs, hosts, prefix, Keys(prefix)
        conf = _lease_config(tmp)
        for i in (1, 2, 3):
            extra = [] if i == 1 else ["--connect", hosts.endpoint(1)]
            p = procs.spawn(f"router{i}", hosts.argv(i, sys.executable, "-m", "session.router", "--listen",
                                                     hosts.endpoint(i), "--zenoh-config", conf, *extra))
            p.wait_ready("ready ", START_TIMEOUT)
        self.session = zenoh.open(build_config(connect=[hosts.endpoint(1)], env={}))
        self.cmds = Recorder(self.session, self.keys.all("cmd"))
        self.trackers: dict[str, object] = {}

    def refcart(self, name: str, host: int, *argv: str, env=None):
        argv = (*argv, "--connect", self.h.endpoint(host), "--prefix", self.prefix)
        return self.procs.spawn(name, self.h.argv(host, sys.executable, "-m", "refcart.main", *argv), env=env)

    def sim(self):
        p = self.refcart("sim", 1, "sim", "--robots", str(len(ROBOTS)), "--rate", "50")
        p.wait_ready("simulating", START_TIMEOUT)
        return p

    def tracker(self, tid: str, host: int):
        p = self.refcart(tid, host, "tracker", "--fleet", "--id", tid, "--pose-timeout", str(POSE_TIMEOUT),
                         "--stats-log-period", "5")
        self.trackers[tid] = p
        return p

    def by(self, robot: str, tracker: str, since: float = 0.0) -> list:
        cmds = self.cmds.snapshot(self.keys.cmd(robot), since)
        return [c for c in cmds if c.data.get("tracker") == tracker]

    def close(self) -> None:
        self.cmds.close()
        self.session.close()


def _record(name: str, data: dict) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / f"multihost_{name}.json").write_text(json.dumps(data, indent=2))
    print(f"multihost_{name}", json.dumps(data))


def _fencing_view(cmds: list) -> tuple[list, list]:
    """(accepted, fenced) commands, as a robot applying the epoch rule sees them, in arrival order."""
    newest, accepted, fenced = -1, [], []
    for c in cmds:
        e = c.data.get("epoch")
        if e is not None and e < newest:
            fenced.append(c)
            continue
        newest = max(newest, -1 if e is None else e)
        accepted.append(c)
    return accepted, fenced


def _runs(cmds: list) -> list[tuple[str, float, float, int]]:
    out: list[list] = []
    for c in cmds:
        tid = c.data["tracker"]
        if out and out[-1][0] == tid:
            out[-1][2], out[-1][3] = c.t_rx, out[-1][3] + 1
        else:
            out.append([tid, c.t_rx, c.t_rx, 1])
    return [tuple(r) for r in out]


def _check_never_two(topo: Topology, robot: str) -> dict:
    """Over every recorded command of ``robot``: one tracker per epoch, epochs grow at every change of
    driver, and the commands the robot obeys never interleave two trackers."""
    cmds = topo.cmds.snapshot(topo.keys.cmd(robot))
    accepted, fenced = _fencing_view(cmds)
    owner_of: dict[int, str] = {}
    for c in cmds:
        e = c.data.get("epoch")
        assert e is not None, c.data  # fleet commands always carry their claim's epoch
        assert owner_of.setdefault(e, c.data["tracker"]) == c.data["tracker"], (robot, e)
    runs = _runs(accepted)
    assert_exclusive(runs, robot)
    epochs = [accepted[0].data["epoch"]] if accepted else []
    for prev, nxt in zip(accepted, accepted[1:], strict=False):
        if nxt.data["tracker"] != prev.data["tracker"]:
            assert nxt.data["epoch"] > prev.data["epoch"], (robot, prev.data, nxt.data)
            epochs.append(nxt.data["epoch"])
    return {"commands": len(cmds), "fenced": len(fenced), "runs": [(r[0], r[3]) for r in runs],
            "epochs": epochs}


def test_goals_across_hosts_and_failover_to_another_host(procs, hosts, tmp_path) -> None:
    a, b = tracker_ids_splitting(ROBOTS, base="mh")
    topo = Topology(procs, hosts, "mh1", tmp_path)
    try:
        topo.sim()
        for tid, host in ((a, 2), (b, 3)):
            topo.tracker(tid, host)
        port = 18080
        svc = topo.refcart("serve", 3, "serve", "--host", hosts.addr(3), "--port", str(port), "--db",
                           str(tmp_path / "goals.sqlite3"), "--log-level", "warning",
                           env={"REFCART_TOKEN": TOKEN})
        for tid in (a, b):
            topo.trackers[tid].wait_ready(f"tracker {tid} at", START_TIMEOUT)
        base = f"http://{hosts.addr(3)}:{port}"
        http = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0,
                            trust_env=False)

        def online() -> bool:
            assert svc.alive(), svc.tail()
            try:
                items = http.get("/v1/robots").json()["items"]
            except (httpx.HTTPError, ValueError, KeyError):
                return False
            return {r["id"] for r in items if r["online"] and r["pose"] is not None} >= set(ROBOTS)

        wait_until(online, 90, 0.5, "the service on h3 sees the 4 carts of h1")
        goals = {}
        for robot, start in zip(ROBOTS, default_poses(len(ROBOTS)), strict=True):
            pose = [float(start[0] + 2.5), float(start[1] + 0.5), 0.0]
            r = http.post(f"/v1/robots/{robot}/goals", json={"pose": pose})
            assert r.status_code == 202, r.text
            goals[robot] = r.json()["id"]
        owner = {r: rendezvous_owner(r, [a, b]) for r in ROBOTS}
        mine = [r for r in ROBOTS if owner[r] == a]
        wait_until(lambda: all(topo.by(r, owner[r]) for r in ROBOTS), 30, 0.1,
                   "every cart commanded by its owner (A on h2, B on h3)")
        time.sleep(1.0)  # mid-goal
        t_kill = time.time()
        topo.trackers[a].signal(signal.SIGKILL)
        wait_until(lambda: all(topo.by(r, b, since=t_kill) for r in mine), 10, 0.05,
                   "B (h3) drives A's carts")
        takeover = {r: topo.by(r, b, since=t_kill)[0].t_rx - t_kill for r in mine}

        def ended() -> dict:
            return {r: http.get(f"/v1/goals/{g}").json()["state"] for r, g in goals.items()}

        wait_until(lambda: all(s in ("succeeded", "failed", "aborted", "canceled", "preempted")
                               for s in ended().values()), 90, 0.5, lambda: f"goals ended: {ended()}")
        states = ended()
        checks = {r: _check_never_two(topo, r) for r in ROBOTS}
        _record("failover", {"tracker_a_h2": a, "tracker_b_h3": b, "a_carts": mine, "takeover_s": takeover,
                             "states": states, "commands": checks})
        assert states == {r: "succeeded" for r in ROBOTS}, states
        assert mine and all(t <= TAKEOVER_BOUND for t in takeover.values()), takeover
        for r in mine:
            assert [x[0] for x in checks[r]["runs"]] == [a, b], checks[r]
        http.close()
    finally:
        topo.close()


def _park(robot: str, start, goal_id: str) -> dict:
    return {"type": "reference", "goal_id": goal_id, "robot": robot, "mode": "park", "t0": time.time(),
            "goal": [float(start[0] + 0.3), float(start[1]), 0.0], "tolerance": [1e-4, 1e-4], "law": None,
            "trajectory": None, "park": None, "d": None}


def test_pulled_cable_is_fenced_on_the_robot_side(procs, hosts, tmp_path) -> None:
    a, b = tracker_ids_splitting(ROBOTS, base="mp")
    topo = Topology(procs, hosts, "mh2", tmp_path)
    try:
        sim = topo.sim()
        for tid, host in ((a, 2), (b, 3)):
            topo.tracker(tid, host).wait_ready(f"tracker {tid} at", START_TIMEOUT)
        pubs = {}
        for robot, start in zip(ROBOTS, default_poses(len(ROBOTS)), strict=True):
            pub = pubs[robot] = topo.session.declare_publisher(topo.keys.reference(robot))
            wait_until(lambda p=pub: p.matching_status.matching, 30, 0.1, "trackers subscribed")
            pub.put(json.dumps(_park(robot, start, f"park-{robot}")).encode())
        owner = {r: rendezvous_owner(r, [a, b]) for r in ROBOTS}
        victims = [r for r in ROBOTS if owner[r] == a]
        wait_until(lambda: all(topo.by(r, owner[r]) for r in ROBOTS), 30, 0.1, "every cart driven")
        time.sleep(1.0)
        stale = {r: topo.by(r, a)[-1] for r in victims}  # A's latest command of each of its carts
        t_cut = time.time()
        hosts.cut(2)  # pull h2's cable: A keeps its router (r2) and thinks it is still in the fleet

        def b_drives() -> bool:
            return all(any(c.data["epoch"] > stale[r].data["epoch"] for c in topo.by(r, b, since=t_cut))
                       for r in victims)

        wait_until(b_drives, 30, 0.1, "B drives A's carts with a newer epoch")
        t_b = min(topo.by(r, b, since=t_cut)[0].t_rx for r in victims)
        # A's own commands with its old epoch, freshly stamped (a stale tracker on h1's side still driving:
        # a stamp-stale command would be dropped by the sim's stamp rule before the epoch is looked at)
        t_replay = time.time()
        for r in victims:
            for _ in range(5):
                topo.session.put(topo.keys.cmd(r), json.dumps({**stale[r].data, "t": time.time()}).encode())
        wait_until(lambda: f"fenced command from {a}" in sim.text(), 10, 0.1, "the sim fences A's commands")
        time.sleep(1.0)
        t_mend = time.time()
        hosts.mend(2)
        b_max = {r: max(c.data["epoch"] for c in topo.by(r, b)) for r in victims}

        def a_back() -> bool:
            return all(any(c.data["epoch"] > b_max[r] for c in topo.by(r, a, since=t_mend)) for r in victims)

        wait_until(a_back, 60, 0.2, "A takes its carts back with a newer epoch still")
        t_back = min(topo.by(r, a, since=t_mend)[0].t_rx for r in victims)
        time.sleep(1.0)
        checks = {r: _check_never_two(topo, r) for r in ROBOTS}
        replayed = {r: sum(1 for c in topo.by(r, a, since=t_replay) if c.t_rx < t_mend) for r in victims}
        log = sim.text()
        _record("partition", {"tracker_a_h2": a, "tracker_b_h3": b, "victims": victims,
                              "b_took_over_after_cut_s": t_b - t_cut, "a_back_after_mend_s": t_back - t_mend,
                              "replayed": replayed, "commands": checks,
                              "sim_fenced_lines": log.count("fenced command from"),
                              "min_handover_gap_s": MIN_HANDOVER_GAP})
        for r in victims:
            assert checks[r]["fenced"] >= 5 and replayed[r] >= 5, (r, checks[r], replayed)
            assert [x[0] for x in checks[r]["runs"]][:3] == [a, b, a], checks[r]
            assert len(checks[r]["epochs"]) >= 3, checks[r]
        for r in set(ROBOTS) - set(victims):
            assert checks[r]["fenced"] == 0 and {x[0] for x in checks[r]["runs"]} == {b}, checks[r]
        assert f"fenced command from {a}" in log and f"fenced command from {b}" not in log
        for p in pubs.values():
            p.undeclare()
    finally:
        topo.close()
