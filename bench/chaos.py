"""Chaos run (a script, and a 60 s test): a ``refcart up``-like topology under random faults.

Topology on loopback, every part a real process: a Zenoh router (``python -m session.router``, so it can
be killed and restarted on its port), ``refcart serve`` (one planning worker, its goal log in a
temporary directory), two fleet trackers (``refcart tracker --fleet``) and two ``refcart sim``
processes of three carts each (cart k in its own lane ``y = LANE * k``), the sims dropping
:data:`POSE_DROP` of their poses at random.

For ``--duration`` s (default 300) a poster thread gives every cart without an active goal a new one (a
path or park goal in its lane, or a park goal beside the neighbouring lane, where the neighbour moves)
and a fault thread injects faults, drawn from a seeded generator, one at a time, a random gap apart:
SIGKILL then restart, and SIGSTOP then SIGCONT, of a tracker, a sim (a frozen sim is also the pose loss:
no pose for its carts) and the service; a router restart (SIGKILL, down for a while, restarted on the
same port); a tracker outage (SIGSTOP for 5-30 s, up to three Zenoh leases of 10 s); and a cancel during
such an outage (the goal of a cart the stopped tracker commands is canceled while it is stopped, and no
new goal is given to that cart until a while after it is continued). Each fault is logged with its
times. Every message under the prefix is recorded over Zenoh. Then faults and posts stop, every goal is
given time to end, and the invariants of :mod:`bench.chaos_check` are computed: one commander per robot
and 100 ms, no motion 0.5 s after the last command, no NaN, every goal terminal and a succeeded one at
its goal pose, the goal log equal to the trackers' answers, no two carts' footprints overlapping (the
traffic schedule of the service is on: the park goals beside a neighbour's lane are its to keep apart),
every cancel honoured (no command of the canceled goal stamped later than
:data:`bench.chaos_check.CANCEL_REACTION` after the tracker is continued), and the least footprint
clearance of the run.

Usage: ``.venv/bin/python -m bench.chaos [--duration 300] [--seed 1] [--out bench/out/chaos.json]``.
Exit status 0 when there is no violation, 1 otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import random
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from bench import chaos_check as check
from harness import Procs, free_endpoint, free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]

PREFIX = "chaos"
TOKEN = "chaos-token-0123456789"
CARTS = 6  # [-] cart1..cart6, three per sim process
LANE = 3.0  # [m] cart k starts at (0, LANE * (k - 1), 0)
POSE_DROP = 0.02  # [-] share of poses the sims drop at random
POSE_TIMEOUT = 0.5  # [s] the trackers' pose timeout
SIM_RATE = 50.0  # [Hz]
READY_TIMEOUT = 90.0  # [s] a (re)started process is up (two loaded cores)
POST_PERIOD = 0.5  # [s] the poster looks at the carts this often
FAULT_GAP = (2.0, 6.0)  # [s] between two faults
KILL_DOWN = (0.5, 2.0)  # [s] a killed process is restarted after this
STOP_FOR = (0.3, 2.0)  # [s] a stopped process is continued after this
OUTAGE_FOR = (5.0, 30.0)  # [s] a tracker outage: half to three times the Zenoh lease (10 s)
CANCEL_AFTER = (0.5, 3.0)  # [s] into an outage, the cancel of one of the stopped tracker's goals
#: [s] after the outage ends, the canceled cart gets no new goal for this long, so that a lost cancel
#: shows as the cart driving on under the canceled goal rather than under the next one
CANCEL_HOLD_OFF = 8.0
PARK_BESIDE = 0.2  # [-] share of goals that park beside the neighbouring lane
BESIDE_GAP = 0.75  # [m] from the neighbour's lane centre line (its path goals reach 0.3 m from it)
ROUTER_DOWN = (0.5, 1.5)  # [s]
DRAIN_TIMEOUT = 120.0  # [s] for every goal to end after the run
#: [s] then, for the log to equal the trackers' answers: two of the service's reconciliation periods
#: (service.goals.reconcile.DEFAULT_PERIOD, 5 s) and a query's time
CONVERGE_TIMEOUT = 14.0
FAULTS = ("tracker_kill", "tracker_stop", "sim_kill", "sim_stop", "service_kill", "service_stop",
          "router_restart", "tracker_outage", "cancel_during_outage")


class Topology:
    """The processes of the run, each restartable under its role name."""

    def __init__(self, procs: Procs, workdir: Path) -> None:
        self.procs = procs
        self.workdir = workdir
        self.endpoint = free_endpoint()
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.db = workdir / "goals.sqlite3"
        self.live: dict[str, Any] = {}
        self.starts: dict[str, int] = {}

    def _name(self, role: str) -> str:
        self.starts[role] = self.starts.get(role, 0) + 1
        return role if self.starts[role] == 1 else f"{role}-{self.starts[role]}"

    def start(self, role: str, wait: bool = True) -> None:
        p, ep = self.procs, self.endpoint
        name = self._name(role)
        if role == "router":
            proc = p.python(name, "-m", "session.router", "--listen", ep)
            needle = "ready "
        elif role.startswith("tracker"):
            tid = role.replace("tracker-", "trk")
            proc = p.refcart(name, "tracker", "--fleet", "--id", tid, "--connect", ep, "--prefix", PREFIX,
                             "--pose-timeout", str(POSE_TIMEOUT), "--stats-log-period", "30")
            needle = f"tracker {tid} at"
        elif role.startswith("sim"):
            k0 = 1 if role == "sim-a" else 1 + CARTS // 2
            robots = [a for k in range(k0, k0 + CARTS // 2)
                      for a in ("--robot", f"cart{k}", "--pose", f"0,{LANE * (k - 1)},0")]
            proc = p.refcart(name, "sim", *robots, "--id", role, "--rate", str(SIM_RATE), "--drop",
                             str(POSE_DROP), "--pose-keys", "robot", "--seed", str(self.starts[role]),
                             "--connect", ep, "--prefix", PREFIX, "--stats-log-period", "30")
            needle = "simulating"
        else:
            proc = p.refcart(name, "serve", "--port", str(self.port), "--db", str(self.db), "--connect", ep,
                             "--prefix", PREFIX, "--plan-workers", "1", "--log-level", "warning",
                             env={"REFCART_TOKEN": TOKEN})
            needle = None
        self.live[role] = proc
        if wait:
            self.wait_ready(role, needle)

    def wait_ready(self, role: str, needle: str | None = None) -> None:
        proc = self.live[role]
        if needle is not None:
            proc.wait_ready(needle, READY_TIMEOUT)
            return

        def ready() -> bool:
            if not proc.alive():
                raise AssertionError(f"service exited: {proc.tail()}")
            with contextlib.suppress(httpx.HTTPError):
                return httpx.get(self.base + "/readyz", timeout=2.0).status_code == 200
            return False

        wait_until(ready, READY_TIMEOUT, 0.2, "service /readyz")

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.base, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10.0)


class Recorder:
    """Every sample under the prefix, with its arrival time (a client session on the router)."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from session.zconf import build_config

        self.samples: list[tuple[float, str, bytes]] = []
        self.commander: dict[str, str] = {}  # robot -> the tracker of its newest command
        self._lock = threading.Lock()
        self.session = zenoh.open(build_config(connect=[endpoint], mode="client", env={}))
        self._sub = self.session.declare_subscriber(f"{PREFIX}/**", self._on)

    def _on(self, sample: Any) -> None:
        # a callback, so that t_rx is the arrival (a channel drained by a Python thread lags under load,
        # and a late t_rx would move commands after the poses they precede)
        item = (time.time(), str(sample.key_expr), sample.payload.to_bytes())
        with self._lock:
            self.samples.append(item)
        if item[1].endswith("/cmd"):
            with contextlib.suppress(ValueError, KeyError, TypeError):
                self.commander[item[1].split("/")[-2]] = json.loads(item[2])["tracker"]

    def truth(self) -> dict[str, dict]:
        """Every tracker's answer on its goals queryable: goal id -> status (claim holders' first, then
        the newest), as the service's reconciliation chooses."""
        import zenoh

        best: dict[str, dict] = {}
        for reply in self.session.get(f"{PREFIX}/tracker/*/goals", timeout=3.0,
                                      target=zenoh.QueryTarget.ALL,
                                      consolidation=zenoh.ConsolidationMode.NONE):
            if reply.ok is None:
                continue
            for st in json.loads(reply.ok.payload.to_bytes()).get("goals", []):
                cur = best.get(st["goal_id"])
                if cur is None or (st["t"], st["state"] not in check.ACTIVE) > (
                        cur["t"], cur["state"] not in check.ACTIVE):
                    best[st["goal_id"]] = st
        return best

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


class Poster(threading.Thread):
    """Gives every cart without an active goal a new one, every POST_PERIOD s, until stopped."""

    def __init__(self, topo: Topology, rng: random.Random) -> None:
        super().__init__(name="poster", daemon=True)
        self.topo = topo
        self.rng = rng
        self.stop_event = threading.Event()
        self.current: dict[str, str] = {}  # robot -> newest goal id
        self.outcomes: dict[str, int] = {}  # "202", "409 POSE_STALE", "unanswered"...
        self.held: dict[str, float] = {}  # robot -> [s UNIX] no new goal before this (a cancel in flight)
        self.lock = threading.Lock()

    def _count(self, key: str) -> None:
        self.outcomes[key] = self.outcomes.get(key, 0) + 1

    def _body(self, k: int) -> dict:
        x = self.rng.uniform(0.8, 2.5)
        y = LANE * (k - 1) + self.rng.uniform(-0.3, 0.3)
        mode = "path" if self.rng.random() < 0.7 else "park"
        if self.rng.random() < PARK_BESIDE:  # beside a neighbour's lane, where that neighbour moves
            side = self.rng.choice([s for s in (-1, 1) if 1 <= k + s <= CARTS])
            y = LANE * (k - 1 + side) - side * BESIDE_GAP
            mode = "park"
        return {"pose": [round(x, 3), round(y, 3), round(self.rng.uniform(-0.5, 0.5), 3)], "mode": mode}

    def hold(self, robot: str, until: float) -> None:
        """No new goal for ``robot`` before ``until`` [s UNIX]."""
        with self.lock:
            self.held[robot] = until

    def run(self) -> None:
        with self.topo.client() as c:
            while not self.stop_event.wait(POST_PERIOD):
                for k in range(1, CARTS + 1):
                    robot = f"cart{k}"
                    with self.lock:
                        if time.time() < self.held.get(robot, 0.0):
                            continue
                    try:
                        gid = self.current.get(robot)
                        if gid is not None and c.get(f"/v1/goals/{gid}").json()["state"] in check.ACTIVE:
                            continue
                        r = c.post(f"/v1/robots/{robot}/goals", json=self._body(k))
                    except (httpx.HTTPError, ValueError, KeyError):
                        self._count("unanswered")
                        continue
                    if r.status_code == 202:
                        self.current[robot] = r.json()["id"]
                        self._count("202")
                    else:
                        with contextlib.suppress(ValueError, KeyError):
                            self._count(f"{r.status_code} {r.json()['code']}")


def _cancel_one(topo: Topology, rec: Recorder, poster: Poster, tracker: str, entry: dict) -> None:
    """Cancel the active goal of a cart ``tracker`` commanded last, holding back its next goal; the
    goal, the robot and the answer go into the fault's ``entry``."""
    with poster.lock:
        robots = sorted(r for r, t in rec.commander.items() if t == tracker and r in poster.current)
    with topo.client() as c:
        for robot in robots:
            gid = poster.current[robot]
            with contextlib.suppress(httpx.HTTPError, ValueError, KeyError):
                if c.get(f"/v1/goals/{gid}").json()["state"] not in check.ACTIVE:
                    continue
                poster.hold(robot, math.inf)
                r = c.delete(f"/v1/goals/{gid}")
                entry.update({"robot": robot, "goal": gid, "t_cancel": time.time(),
                              "answer": f"{r.status_code} {r.json().get('state', r.json().get('code'))}"})
                return


def inject(topo: Topology, rng: random.Random, kind: str, log: list[dict], t_start: float,
           rec: Recorder, poster: Poster) -> None:
    """One fault of ``kind`` on a random target, and its recovery."""
    if kind.startswith("tracker") or kind == "cancel_during_outage":
        role = rng.choice(["tracker-a", "tracker-b"])
    elif kind.startswith("sim"):
        role = rng.choice(["sim-a", "sim-b"])
    elif kind.startswith("service"):
        role = "service"
    else:
        role = "router"
    proc = topo.live[role]
    entry: dict[str, Any] = {"kind": kind, "target": role, "t": round(time.time() - t_start, 3)}
    if kind in ("tracker_outage", "cancel_during_outage"):
        entry["for"] = d = round(rng.uniform(*OUTAGE_FOR), 3)
        t0 = time.time()
        proc.signal(signal.SIGSTOP)
        if kind == "cancel_during_outage":
            time.sleep(rng.uniform(*CANCEL_AFTER))
            _cancel_one(topo, rec, poster, role.replace("tracker-", "trk"), entry)
        time.sleep(max(0.0, t0 + d - time.time()))
        proc.signal(signal.SIGCONT)
        entry["t_cont"] = time.time()
        if "robot" in entry:
            poster.hold(entry["robot"], entry["t_cont"] + CANCEL_HOLD_OFF)
    elif kind.endswith("_stop"):
        entry["for"] = d = round(rng.uniform(*STOP_FOR), 3)
        proc.signal(signal.SIGSTOP)
        time.sleep(d)  # the fault's own duration
        proc.signal(signal.SIGCONT)
    else:
        entry["down"] = d = round(rng.uniform(*(ROUTER_DOWN if role == "router" else KILL_DOWN)), 3)
        proc.kill()
        time.sleep(d)
        topo.start(role)
    entry["recovered"] = round(time.time() - t_start, 3)
    log.append(entry)
    print(f"[{entry['t']:7.1f} s] {kind} {role} ({d:.2f} s), recovered at {entry['recovered']:.1f} s",
          flush=True)


def run(duration: float, seed: int, out: Path) -> dict:
    rng = random.Random(seed)
    with tempfile.TemporaryDirectory(prefix="refcart-chaos-") as tmp, \
            Procs(out.parent / f"{out.stem}-logs") as procs:
        topo = Topology(procs, Path(tmp))
        topo.start("router")
        rec = Recorder(topo.endpoint)
        for role in ("tracker-a", "tracker-b", "sim-a", "sim-b", "service"):
            topo.start(role)
        poster = Poster(topo, random.Random(seed + 1))
        t_start = time.time()
        poster.start()
        faults: list[dict] = []
        cycle: list[str] = []
        while time.time() - t_start < duration:
            time.sleep(rng.uniform(*FAULT_GAP))  # the gap between faults is part of the schedule
            if time.time() - t_start >= duration:
                break
            if not cycle:
                cycle = list(FAULTS)
                rng.shuffle(cycle)
            inject(topo, rng, cycle.pop(), faults, t_start, rec, poster)
        poster.stop_event.set()
        poster.join(30)
        t_end = time.time()
        goals: list[dict] = []

        def drained() -> bool:
            goals.clear()
            with topo.client() as c:
                offset = 0
                while True:
                    page = c.get("/v1/goals", params={"limit": 500, "offset": offset}).json()
                    goals.extend(page["items"])
                    offset += 500
                    if offset >= page["total"]:
                        break
            return not [g for g in goals if g["state"] in check.ACTIVE]

        with contextlib.suppress(AssertionError):
            wait_until(drained, DRAIN_TIMEOUT, 1.0, "every goal ended")
        t_drained = time.time()
        truth: dict[str, dict] = {}

        def converged() -> bool:  # the log is the trackers' word (service.goals.reconcile overrides a guess)
            truth.clear()
            truth.update(rec.truth())
            return drained() and not check.log_equals_truth(goals, truth)[0]

        with contextlib.suppress(AssertionError):
            wait_until(converged, CONVERGE_TIMEOUT, 1.0, "the log equal to the trackers' word")
        converge = time.time() - t_drained
        rec.close()
        samples = list(rec.samples)
    cancels = [f for f in faults if "goal" in f]
    report = evaluate(samples, goals, truth, cancels)
    report.update({"seed": seed, "duration": duration, "drain": round(time.time() - t_end, 1),
                   "converge": round(converge, 1),
                   "faults": faults, "fault_counts": _counts(f["kind"] for f in faults),
                   "posts": poster.outcomes})
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    return report


def _counts(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for i in items:
        out[i] = out.get(i, 0) + 1
    return out


def evaluate(samples: list, goals: list[dict], truth: dict[str, dict], cancels: list[dict] = ()) -> dict:
    """The report's figures and violations from the records (see :mod:`bench.chaos_check`);
    ``cancels`` are the faults that canceled a goal during an outage (``goal``, ``t_cont``)."""
    msgs, nan = check.decode(samples, PREFIX)
    double, fenced = check.double_commands(msgs["cmd"])
    moving = check.moving_without_command(msgs["pose"], msgs["cmd"])
    outcome = check.outcomes_match_poses(goals, msgs["pose"])
    collide = check.collisions(msgs["pose"])
    honoured = check.cancels_honoured(cancels, msgs["cmd"])
    nan += [{"invariant": "no_nan", "goal": g["id"]} for g in goals if check._non_finite(g) is not None]
    mismatch, unknown = check.log_equals_truth(goals, truth)
    violations = nan + double + moving + outcome + mismatch + collide + honoured
    return {
        "messages": {leaf: len(v) for leaf, v in msgs.items()} | {"all": len(samples)},
        "goals": len(goals),
        "outcomes": _counts(f"{g['state']} {g['reason'] or ''}".strip() for g in goals),
        "known_to_trackers": sum(1 for g in goals if g["id"] in truth),
        "unknown_to_trackers_by_state": unknown,
        "fenced_commands": fenced,
        "least_clearance": check.least_clearance(msgs["pose"]),
        "cancels_during_outage": [{k: f.get(k) for k in ("robot", "goal", "answer", "for")} for f in cancels],
        "double_commands_unfenced": len(check.double_commands(msgs["cmd"], fence=False)[0]),
        "stale_commands": (stale := check.stale_commands(msgs["cmd"]))[:20],
        "stale_commands_total": len(stale),
        "violation_counts": _counts(v["invariant"] for v in violations),
        "invariants": {name: sum(v["invariant"] == name for v in violations) for name in check.INVARIANTS},
        "violations": violations[:200],
        "violations_total": len(violations),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=300.0, help="[s] of faults and goals (300)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "chaos.json")
    args = ap.parse_args(argv)
    rep = run(args.duration, args.seed, args.out)
    print(f"chaos: {args.duration:g} s, seed {args.seed}: {len(rep['faults'])} faults {rep['fault_counts']}, "
          f"{rep['goals']} goals {rep['outcomes']}, posts {rep['posts']}, {rep['messages']['all']} messages, "
          f"{rep['fenced_commands']} fenced commands, least clearance {rep['least_clearance']}; "
          f"violations {rep['violations_total']} "
          f"{rep['violation_counts']} -> {args.out}")
    return 0 if rep["violations_total"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
