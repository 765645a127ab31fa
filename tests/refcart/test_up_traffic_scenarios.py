"""Floor scenarios through one ``refcart up`` and REST, every cart's poses recorded over Zenoh.

One ``refcart up --carts 1 --map`` serves the module; each scenario has its own part of the map (walls
between them) and its own simulated carts (``refcart sim`` processes connected to the same router):

- the corridor: six carts swapping ends of a 1.5 m wide, 1 m long corridor between two rooms;
- random goals: eight carts, :data:`RANDOM_GOALS` seeded random goals dealt round-robin (each cart posts
  its next goal when the previous one succeeded; a next goal refused 409 ``GOAL_OCCUPIED``, a cart waiting
  for traffic in place standing on it, is posted again on the next poll);
- a frozen sim: f1 (a sim process of its own) is frozen by SIGSTOP mid-path; its tracker holds the goal
  (POSE_STALE), the service keeps f1 reserved where it stands and re-times p1, whose scheduled crossing
  would now meet it, in place: p1's goal itself waits (its tracker gets a revision that holds the cart,
  then the rescheduled one, statuses "re-timed (rev N)"), is never preempted and ends ``succeeded`` under
  its own id; p2 is posted after the freeze and planned around f1.  f1's own goal may fail.

Each: the least footprint distance over the run (recorded poses on a 10 ms grid, a frozen cart held at its
last pose) stays above zero, printed and written to ``tests/artifacts/refcart/traffic/<scenario>.json``;
every goal ends ``succeeded`` (a goal the fallback re-times by a successor ends ``preempted`` by it, which
must succeed; the frozen scenario requires the in-place re-timing: p1's own id succeeds).
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import httpx
import numpy as np
import pytest

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, Recorder, wait_until
from harness.up import running_up

pytestmark = [pytest.mark.system, pytest.mark.slow]

ARTIFACTS = ALL_ARTIFACTS / "refcart" / "up_traffic_scenarios"
TOKEN = "traffic-scenarios-token-83f1"
UP_TIMEOUT = 120.0  # [s] service ready on two shared cores
RUN_TIMEOUT = 150.0  # [s] a scenario's goals ended (20-40 s; twenty random goals 50-87 s, 106 s loaded)
RADIUS = 0.25  # [m] footprint radius (planner.maps.footprint.DEFAULT_RADIUS)
ACTIVE = ("waiting", "accepted", "executing", "parking")
#: Goals of the random scenario: eight carts, twenty goals (REFCART_TEST_RANDOM_GOALS overrides).  Twenty
#: once collided (-0.446 m, r3-r4, its logs not kept); chasing it, a goal started beside a passing cart was
#: found to leave that cart out (traffic.schedule now holds it at its start until the cart has gone); since,
#: seven runs passed at 0.204-0.229 m.
RANDOM_GOALS = int(os.environ.get("REFCART_TEST_RANDOM_GOALS", "20"))
RANDOM_SEED = 11
#: Limits of the corridor and random goals (brisker than the defaults, to keep the runs short).
BRISK = {"v_max": 0.8, "a_max": 0.8, "omega_max": 1.6}
FREEZE_X = 23.8  # [m] f1 is frozen once its pose passes this: 0.4 m before p1's crossing
#: f1 and p1 drive slowly, and p1's goal is posted as soon as f1's is accepted: p1 cannot cross f1's way
#: before f1 comes (it needs 14 s to clear it, f1 is there in 10 s), so it is held until f1 has passed,
#: and its POST (a plan on a loaded machine, seconds when the other scenarios post theirs) has 11 s before
#: f1 reaches FREEZE_X and 16 s before f1 leaves p1's path
F1_LIMITS = {"v_max": 0.15}
P1_LIMITS = {"v_max": 0.1}
FROZEN_ON_P1_PATH_X = 24.5  # [m] the farthest f1 may be frozen and still stand on p1's first path


def _wall(x0, y0, x1, y1) -> dict:
    return {"polygon": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]}


#: [-1, 31] x [-1, 5]: refcart up's cart1 at (0, 0); walls at x = 2, 11, 21 part the scenarios; the
#: corridor x in [6, 7], y in [1.25, 2.75] (1.5 m wide) joins the rooms [2.3, 6] and [7, 10.7].
MAP = {
    "bounds": [-1.0, -1.0, 31.0, 5.0],
    "footprint": {"radius": RADIUS, "margin": 0.05},
    "obstacles": [
        _wall(2.0, -1.0, 2.3, 5.0),
        _wall(6.0, -1.0, 7.0, 1.25),
        _wall(6.0, 2.75, 7.0, 5.0),
        _wall(11.0, -1.0, 11.3, 5.0),
        _wall(20.7, -1.0, 21.0, 5.0),
    ],
}


@dataclass
class Floor:
    procs: Procs
    http: httpx.Client
    poses: Recorder
    endpoint: str
    statuses: Recorder

    def sim(self, name: str, carts: dict[str, tuple[float, float, float]]):
        argv = ["sim"]
        for robot, (x, y, th) in carts.items():
            argv += ["--robot", robot, "--pose", f"{x},{y},{th}"]
        proc = self.procs.refcart(name, *argv, "--connect", self.endpoint, "--prefix", "refcart")

        def online():
            items = {r["id"]: r for r in self.http.get("/v1/robots", params={"limit": 100}).json()["items"]}
            return all(r in items and items[r]["online"] and items[r]["pose"] for r in carts)

        wait_until(online, UP_TIMEOUT, message=f"{sorted(carts)} online with poses")
        return proc

    def post(self, robot: str, pose, limits: dict | None = None, occupied_ok: bool = False) -> dict | None:
        """Post a path goal (202); None for a 409 GOAL_OCCUPIED when ``occupied_ok`` (a cart stands there:
        one waiting for traffic in place, mid-path, may stand on a later goal's pose for a while)."""
        body = {"pose": list(pose), **({"limits": limits} if limits else {})}
        r = self.http.post(f"/v1/robots/{robot}/goals", json=body)
        if occupied_ok and r.status_code == 409 and r.json().get("code") == "GOAL_OCCUPIED":
            return None
        assert r.status_code == 202, r.text
        return r.json()

    def goal(self, gid: str) -> dict:
        return self.http.get(f"/v1/goals/{gid}").json()

    def last_xy(self, robot: str) -> tuple[float, float]:
        for s in reversed(self.poses.samples):
            if s.key.split("/")[-2] == robot and "x" in s.data:
                return float(s.data["x"]), float(s.data["y"])
        raise AssertionError(f"no pose of {robot}")

    def x_at(self, robot: str, t: float) -> float | None:
        """The robot's x [m] at its last pose stamped at or before ``t`` [s UNIX], or None."""
        for s in reversed(self.poses.samples):
            if s.key.split("/")[-2] == robot and "x" in s.data and float(s.data.get("t", s.t_rx)) <= t:
                return float(s.data["x"])
        return None

    def last_x(self, robot: str) -> float | None:
        for s in reversed(self.poses.samples):
            if s.key.split("/")[-2] == robot and "x" in s.data:
                return float(s.data["x"])
        return None


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_factory.mktemp("scenarios")
    (tmp / "floor.json").write_text(json.dumps(MAP))
    args = ["--carts", "1", "--map", str(tmp / "floor.json"), "--pose-timeout", "1.0"]
    with Procs(ARTIFACTS) as procs, running_up(procs, tmp, TOKEN, args, ("pose", "status"), UP_TIMEOUT) as up:
        yield Floor(procs, up.http, up.recorders["pose"], up.endpoint, up.recorders["status"])


def _final(floor: Floor, gid: str) -> tuple[str, list[str]]:
    """The goal's outcome, following re-timing to its successor: these tests never preempt a goal
    themselves, so a ``preempted by goal X`` is the service making it wait for traffic."""
    chain = [gid]
    while True:
        g = floor.goal(chain[-1])
        detail = g.get("detail") or ""
        if g["state"] == "preempted" and detail.startswith("preempted by goal "):
            chain.append(detail.rsplit(" ", 1)[-1])
            continue
        return g["state"], chain


def _running(floor: Floor, current: dict[str, str | None]) -> dict:
    """What holds the goals still running: each one's state, reason and detail, its robot's reservation and
    its entry among the waiting goals of ``GET /v1/traffic`` (a failure message, not a result)."""
    doc = floor.http.get("/v1/traffic").json()
    out = {}
    for robot, gid in current.items():
        g = floor.goal(gid) if gid else {}
        out[robot] = {"goal": gid, "state": g.get("state"), "reason": g.get("reason"),
                      "detail": g.get("detail"), "started_at": g.get("started_at"),
                      "reservation": next(({k: r.get(k) for k in ("kind", "goal_id", "t_start", "t_end")}
                                           for r in doc["reservations"] if r["robot"] == robot), None),
                      "waiting": next((w for w in doc["waiting"] if w["robot"] == robot), None)}
    return out


def run_jobs(floor: Floor, jobs: list[tuple[str, tuple[float, float, float]]], limits=None) -> dict:
    """Post each robot's first goal at once, each next one when the previous succeeded; wait for all."""
    queues: dict[str, list] = {}
    for robot, pose in jobs:
        queues.setdefault(robot, []).append(pose)
    current: dict[str, str | None] = {robot: None for robot in queues}  # None: its next goal to post
    occupied: list[str] = []  # robots whose next goal was 409 GOAL_OCCUPIED (posted again later)
    outcomes: list[tuple[str, str, list[str], dict]] = []
    deadline = time.monotonic() + RUN_TIMEOUT
    while current:
        assert time.monotonic() < deadline, f"goals still running: {_running(floor, current)}"
        for robot, gid in list(current.items()):
            if gid is None:
                goal = floor.post(robot, queues[robot][0], limits, occupied_ok=True)
                if goal is None:
                    occupied.append(robot)
                    continue
                queues[robot].pop(0)
                current[robot] = goal["id"]
                continue
            state, chain = _final(floor, gid)
            if state in ACTIVE:
                continue
            outcomes.append((robot, state, chain, floor.goal(chain[-1])))
            del current[robot]
            if state == "succeeded" and queues[robot]:
                current[robot] = None
        time.sleep(0.3)
    keys = ("duration", "delay", "waited", "length")
    times = ("created_at", "started_at", "updated_at")  # [s] UNIX: posted, reference t0, ended
    goals = []
    for r, s, c, g in outcomes:
        goal = {"robot": r, "state": s, "chain": c, "pose": g.get("pose")}
        goal.update({k: g.get(k) for k in times})
        goal.update({k: (g.get("trajectory") or {}).get(k) for k in keys})
        goals.append(goal)
    return {"goals": goals, "occupied": occupied}


def clearance(floor: Floor, robots, t_from: float, t_to: float) -> tuple[float, str, dict]:
    """Least footprint distance [m] of the robots' recorded poses over [t_from, t_to] (10 ms grid, poses
    interpolated, a cart's first and last poses held outside its samples), the pair, and where: the time
    [s from t_from] and both carts' positions [m] at the least distance."""
    rec: dict[str, list[tuple[float, float, float]]] = {r: [] for r in robots}
    for s in floor.poses.samples:
        robot = s.key.split("/")[-2]
        if robot in rec and "x" in s.data:
            rec[robot].append((float(s.data.get("t", s.t_rx)), float(s.data["x"]), float(s.data["y"])))
    t = np.arange(t_from, t_to, 0.01)
    xy = {}
    for robot, p in rec.items():
        assert p, f"no pose of {robot}"
        a = np.array(sorted(p))
        xy[robot] = np.column_stack([np.interp(t, a[:, 0], a[:, 1]), np.interp(t, a[:, 0], a[:, 2])])
    best, pair, where = math.inf, "", {}
    names = sorted(xy)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            dist = np.hypot(*(xy[a] - xy[b]).T)
            k = int(np.argmin(dist))
            d = float(dist[k]) - 2 * RADIUS
            if d < best:
                best, pair = d, f"{a}-{b}"
                where = {"t": float(t[k] - t_from), a: xy[a][k].round(3).tolist(),
                         b: xy[b][k].round(3).tolist()}
    return best, pair, where


def report(name: str, floor: Floor, robots, t_from: float, out: dict) -> float:
    """Least clearance of the run into ``out``, written to the scenario's artifact and printed."""
    t_to = time.time()
    least, pair, where = clearance(floor, robots, t_from, t_to)
    if where and "created_at" in (out["goals"] or [{}])[0]:  # the pair's goals around that time
        t_at, robots = t_from + where["t"], pair.split("-")
        where["goals"] = []
        for g in out["goals"]:
            if g["robot"] not in robots or not g["created_at"] - 5.0 <= t_at <= g["updated_at"] + 5.0:
                continue
            goal = {"robot": g["robot"], "id": g["chain"][-1], "pose": g["pose"], "state": g["state"]}
            stamps = ("created_at", "started_at", "updated_at")
            goal.update({k: round(g[k] - t_from, 2) for k in stamps if g[k]})
            where["goals"].append(goal)
    out.update({"scenario": name, "least_clearance": least, "pair": pair, "where": where,
                "duration": t_to - t_from})
    (ARTIFACTS / f"{name}.json").write_text(json.dumps(out, indent=2))
    print(
        f"refcart up {name}: least footprint clearance over the run {least:.3f} m ({pair}), "
        f"{len(out['goals'])} goals in {t_to - t_from:.1f} s"
    )
    return least


CORRIDOR_WEST = {f"w{i + 1}": (5.0, y, 0.0) for i, y in enumerate((0.0, 2.0, 4.0))}  # 2 m apart: passable
CORRIDOR_EAST = {f"e{i + 1}": (8.0, y, math.pi) for i, y in enumerate((0.0, 2.0, 4.0))}
TO_EAST = [(9.6, 1.0, 0.0), (9.6, 3.0, 0.0), (10.3, 2.0, 0.0)]
TO_WEST = [(3.4, 1.0, math.pi), (3.4, 3.0, math.pi), (2.7, 2.0, math.pi)]  # the mirror image
CORRIDOR_JOBS = [job for i in range(3) for job in ((f"w{i + 1}", TO_EAST[i]), (f"e{i + 1}", TO_WEST[i]))]


def run_corridor(floor: Floor) -> dict:
    floor.sim("sim-corridor", {**CORRIDOR_WEST, **CORRIDOR_EAST})
    t0 = time.time()
    out = run_jobs(floor, CORRIDOR_JOBS, BRISK)
    # where each cart was when its goal ended (an idle cart may make way for another's goal later)
    ended = {g["robot"]: g["updated_at"] for g in out["goals"]}
    out["arrived_x"] = {robot: floor.x_at(robot, ended[robot]) for robot, _ in CORRIDOR_JOBS}
    report("corridor", floor, [*CORRIDOR_WEST, *CORRIDOR_EAST], t0, out)
    return out


def _random_jobs() -> tuple[dict, list]:
    rng = np.random.default_rng(RANDOM_SEED)
    starts = {f"r{i + 1}": (12.0 + i * 1.0, -0.4, math.pi / 2) for i in range(8)}
    taken = [np.array(p[:2]) for p in starts.values()]
    jobs = []
    while len(jobs) < RANDOM_GOALS:
        p = rng.uniform((11.8, 0.8), (20.2, 4.4))
        if all(np.hypot(*(p - q)) >= 0.9 for q in taken):
            taken.append(p)
            theta = float(rng.uniform(-math.pi, math.pi))
            jobs.append((f"r{len(jobs) % 8 + 1}", (float(p[0]), float(p[1]), theta)))
    return starts, jobs


def run_random(floor: Floor) -> dict:
    starts, jobs = _random_jobs()
    floor.sim("sim-random", starts)
    t0 = time.time()
    out = run_jobs(floor, jobs, BRISK)
    report("random", floor, list(starts), t0, out)
    return out


FROZEN = {"f1": (22.0, 2.0, 0.0)}
#: p1 stands 0.75 m beside f1's way: it is held at its start until f1 has passed, then crosses at x = 24.2
PASSERS = {"p1": (24.2, 1.25, math.pi / 2), "p2": (23.0, 4.4, -math.pi / 2)}


def run_frozen(floor: Floor) -> dict:
    frozen = floor.sim("sim-frozen", FROZEN)
    floor.sim("sim-passers", PASSERS)
    t0 = time.time()
    gf = floor.post("f1", (29.5, 2.0, 0.0), limits=F1_LIMITS)
    try:
        t_post = time.monotonic()
        g1 = floor.post("p1", (24.2, 3.7, math.pi / 2), limits=P1_LIMITS)  # held until f1 has passed
        post_took = time.monotonic() - t_post
        wait_until(
            lambda: (floor.last_x("f1") or 0.0) >= FREEZE_X, 60.0, interval=0.02, message="f1 mid-path"
        )
        frozen.signal(signal.SIGSTOP)
        t_frozen = time.time()
        x_frozen = floor.last_x("f1")
        # the scenario's premise, not its result: p1 was accepted before f1, frozen, left p1's first path
        assert x_frozen < FROZEN_ON_P1_PATH_X, f"f1 frozen at x = {x_frozen}, POST took {post_took:.2f} s"
        # p1's first plan: a re-timing in place since keeps its path, so its distance to f1 is the same
        tr = floor.http.get(f"/v1/goals/{g1['id']}/trajectory", params={"dt": 0.05}).json()
        seen: dict = {}

        def f1_region():
            reservations = floor.http.get("/v1/traffic").json()["reservations"]
            seen["f1"] = next((r for r in reservations if r["robot"] == "f1"), None)
            return next((r for r in reservations if r["robot"] == "f1" and r["kind"] == "region"), None)

        def not_held() -> str:
            res = seen.get("f1") or {}
            goal = floor.goal(gf["id"])
            return (f"f1 reserved where it stands: f1's reservation {res.get('kind')} of goal "
                    f"{res.get('goal_id')} from {res.get('t_start')} to {res.get('t_end')}, its goal "
                    f"{goal['state']} ({goal.get('reason')}: {goal.get('detail')}), frozen at {t_frozen}")

        held = wait_until(f1_region, 30.0, message=not_held)
        g2 = floor.post("p2", (23.0, -0.4, -math.pi / 2))  # posted after the freeze: planned around f1
        out: dict = {"goals": []}
        deadline = time.monotonic() + RUN_TIMEOUT
        for robot, gid in (("p1", g1["id"]), ("p2", g2["id"]), ("f1", gf["id"])):
            while True:
                state, chain = _final(floor, gid)
                if state not in ACTIVE:
                    break
                assert time.monotonic() < deadline, (robot, state, chain, floor.goal(chain[-1]),
                                                     _running(floor, {"f1": gf["id"]}))
                time.sleep(0.3)
            out["goals"].append({"robot": robot, "state": state, "chain": chain})
        out["frozen_at"] = {"t": t_frozen - t0, "x": x_frozen, "held_region": held["regions"],
                            "p1_post_took": post_took}
        out["f1_x_end"] = floor.last_x("f1")
        fx, fy = floor.last_xy("f1")
        out["p1_first_reference_to_f1"] = float(
            np.hypot(np.array(tr["x"]) - fx, np.array(tr["y"]) - fy).min()
        )
        p1_statuses = [x.data for x in floor.statuses.samples if x.data.get("goal_id") == g1["id"]]
        out["p1_statuses"] = [(d.get("state"), d.get("detail")) for d in p1_statuses]
        report("frozen", floor, [*FROZEN, *PASSERS], t0, out)
    finally:
        frozen.signal(signal.SIGCONT)
    return out


@pytest.fixture(scope="module")
def runs(floor: Floor):
    """The three scenarios at once, each on its own part of the floor (the suite's time budget)."""
    drivers = {"corridor": run_corridor, "random": run_random, "frozen": run_frozen}
    with ThreadPoolExecutor(len(drivers)) as pool:
        futures = {name: pool.submit(fn, floor) for name, fn in drivers.items()}
        yield {name: f.result(timeout=RUN_TIMEOUT + UP_TIMEOUT) for name, f in futures.items()}


def test_six_carts_swap_ends_of_a_corridor(runs):
    out = runs["corridor"]
    assert [g["state"] for g in out["goals"]] == ["succeeded"] * 6, out
    for robot, goal in CORRIDOR_JOBS:  # every cart reached the other end
        x = out["arrived_x"][robot]
        assert x is not None and abs(x - goal[0]) < 0.2, (robot, x, goal)
    assert out["least_clearance"] > 0.0, out


def test_eight_carts_with_seeded_random_goals(runs):
    out = runs["random"]
    assert len(out["goals"]) == RANDOM_GOALS
    assert all(g["state"] == "succeeded" for g in out["goals"]), out
    assert out["least_clearance"] > 0.0, out


def test_frozen_sim_mid_path_is_passed(runs):
    out = runs["frozen"]
    states = {g["robot"]: g for g in out["goals"]}
    assert states["p1"]["state"] == "succeeded" and states["p2"]["state"] == "succeeded", out
    assert states["p1"]["chain"] == [states["p1"]["chain"][0]], out  # p1's own goal id succeeded
    seen = out["p1_statuses"]
    retimed = [d for st, d in seen if st == "executing" and (d or "").startswith("re-timed (rev ")]
    assert len(set(retimed)) >= 2, seen  # re-timed in place around the frozen cart: held, then rescheduled
    assert "preempted" not in [st for st, _ in seen] and seen[-1][0] == "succeeded", seen
    assert out["p1_first_reference_to_f1"] < 2 * RADIUS, out  # as first scheduled it would have hit f1
    assert out["f1_x_end"] < 29.0, out  # positive control: f1 never got there
    assert out["least_clearance"] > 0.0, out
