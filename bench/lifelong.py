"""Lifelong warehouse run through the real stack: carts sent from station to station for T minutes.

Each row starts ``refcart up --carts N --stations examples/maps/warehouse-aisles.stations.json`` (the
shipped floor: racks, aisles, a cross aisle and 126 stations; the carts start at stations spread over
it) and, for ``--minutes`` T, gives every cart whose goal has ended a new path goal to a random free
station (seeded; a station is free when no cart rests there or drives to it) through ``POST
/v1/robots/{id}/goals``.  Then the posting stops and every goal is given :data:`DRAIN` s to end.  Every
cart's poses and command stamps are recorded over Zenoh (:class:`harness.tracks.TrackRecorder`: the
sims' pose batches and the tracker's command batches decoded), the trackers' statuses too, and the goal
log is read over REST at the end.

Three coordinations side by side, each its own ``refcart up``, same N, T and seed:

- ``traffic``: the service's traffic schedule (the default);
- ``none``: no coordination (``REFCART_TRAFFIC=false``: each goal planned alone and sent as planned):
  its throughput, with the collisions it causes counted;
- ``one``: one goal in flight fleet-wide (the schedule on), the carts served in turn.

Per row:

- throughput: goals succeeded within the T minutes per cart per hour;
- decision latency p50 / p99: from sending the POST to the arrival of the goal's first command, the
  first command to its cart stamped at or after the tracker's first status of the goal (the tracker
  publishes a tick's commands, then its statuses, both stamped with the tick's time); a goal never
  commanded is counted apart;
- waiting share: the goals' time spent waiting (``waited``, in state ``waiting``, plus ``delay``, the
  holds and slower runs written into the reference) over their time from POST to their end;
- yields: goals in the log the service gave idle carts to make way (``yield_for`` set, reason ``YIELD``);
- deadlocks detected and resolved: counters of ``GET /v1/traffic`` whose name holds ``deadlock``, or
  ``null`` when the service has none (then say so); the longest any goal stayed unfinished (from its
  POST to its end, or to the end of the drain), and the longest *overtime*: that time less the goal's own
  motion, its reference's duration without the holds and slower runs written into it (``duration -
  delay``): what it spent waiting, held or parking beyond its path (a long trip at 0.5 m/s is not stuck);
- least footprint clearance (centre distance minus twice :data:`RADIUS`) and collisions (contiguous
  episodes of two footprints overlapping), on the recorded poses;
- CPU of the service (its planning workers included), the tracker and the sims [% of one core], from
  ``/proc`` over the T minutes.

The invariants of a row: no collision, every goal ended at the end of the drain, none with an overtime
longer than :data:`STUCK` s, at least :data:`SUCCESS_SHARE` of the goals succeeded, no deadlock left
unresolved (when counted).  The largest N of the ``traffic`` rows whose invariants hold and whose
decision p99 is at most :data:`DECISION_P99` is reported.

Usage: ``.venv/bin/python -m bench.lifelong [--carts 10,25,50,100] [--minutes 10] [--seed 1]
[--modes traffic,none,one] [--out bench/out/lifelong.json]``.  Exit status 0 when every ``traffic`` row
holds its invariants, 1 otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import shutil
import sys
import tempfile
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from harness import Procs, children_of, wait_until
from harness.tracks import TrackRecorder, close_episodes, least_distance
from harness.up import running_up
from planner.maps.footprint import DEFAULT_RADIUS
from refcart.stations import Station, load_stations, start_stations

ROOT = Path(__file__).resolve().parents[1]
STATIONS = ROOT / "examples" / "maps" / "warehouse-aisles.stations.json"
TOKEN = "lifelong-bench-token-3f9a"
MODES = ("traffic", "none", "one")
ACTIVE = ("accepted", "waiting", "executing", "parking")
RADIUS = DEFAULT_RADIUS  # [m] the carts' footprint (the floor's and the schedule's)
POLL = 0.5  # [s] the poster looks for ended goals this often
POST_WORKERS = 4  # [-] POSTs in flight at once (an operator's dispatcher sends them concurrently)
ONLINE_TIMEOUT = 120.0  # [s] every cart online with a pose (REST) and recorded over Zenoh
DRAIN = 150.0  # [s] after the posting stops, for every goal to end
STUCK = 120.0  # [s] a goal whose overtime (unfinished less its own motion) is longer breaks an invariant
SUCCESS_SHARE = 0.95  # [-] of the goals posted must succeed
DECISION_P99 = 1.0  # [s] the decision latency bound of the largest N
GRID = 0.02  # [s] the recorded tracks are compared on this grid
STATUS_EPS = 1e-6  # [s] a command stamped at the status's tick time (float round trip)
PAGE = 500  # goals per REST page (the service's MAX_PAGE)


# ------------------------------------------------------------------------------------------ the poster


class Poster(threading.Thread):
    """Gives every cart whose goal ended a new goal to a random free station, until stopped.

    Parameters
    ----------
    http : httpx.Client
        Holds the token; thread-safe.
    stations : sequence of Station
    starts : dict
        ``robot -> Station`` each cart starts at (claimed from the start).
    rng : random.Random
    one_at_a_time : bool
        At most one goal in flight fleet-wide, the carts served in turn.
    """

    def __init__(self, http: httpx.Client, stations: tuple[Station, ...], starts: dict[str, Station],
                 rng: random.Random, one_at_a_time: bool = False) -> None:
        super().__init__(name="poster", daemon=True)
        self.http = http
        self.stations = stations
        self.robots = list(starts)
        self.rng = rng
        self.one = one_at_a_time
        self.stop_event = threading.Event()
        self.lock = threading.Lock()
        self.at = {r: s.name for r, s in starts.items()}  # robot -> station it rests at or drives to
        self.claimed = {s.name: r for r, s in starts.items()}  # station -> robot
        self.current: dict[str, str] = {}  # robot -> its active goal id
        self.inflight: set[str] = set()  # robots whose POST is out
        self.posts: dict[str, dict[str, Any]] = {}  # goal id -> robot, station, t_post, t_answer [s UNIX]
        self.answers: Counter[str] = Counter()  # "202", "409 GOAL_OCCUPIED", "unanswered"...
        self._turn = 0

    def active_ids(self) -> set[str]:
        """The ids of every goal in an active state, from the goal log (paged)."""
        ids: set[str] = set()
        for state in ACTIVE:
            offset = 0
            while True:
                page = self.http.get("/v1/goals", params={"state": state, "limit": PAGE, "offset": offset})
                page.raise_for_status()
                d = page.json()
                ids |= {g["id"] for g in d["items"]}
                offset += PAGE
                if offset >= d["total"]:
                    break
        return ids

    def _settle(self) -> None:
        """Forget the goals that ended (their carts get a new one)."""
        with self.lock:
            current = dict(self.current)
        if not current:
            return
        active = self.active_ids()
        for robot, gid in current.items():
            if gid in active:
                continue
            r = self.http.get(f"/v1/goals/{gid}")
            if r.status_code == 200 and r.json()["state"] not in ACTIVE:
                with self.lock:
                    if self.current.get(robot) == gid:
                        del self.current[robot]

    def _post(self, robot: str, st: Station) -> None:
        t_post = time.time()
        try:
            r = self.http.post(f"/v1/robots/{robot}/goals", json={"pose": list(st.pose), "mode": "path"})
            code = r.status_code
            body = r.json()
        except (httpx.HTTPError, ValueError):
            code, body = None, {}
        t_answer = time.time()
        with self.lock:
            self.inflight.discard(robot)
            if code == 202:
                gid = body["id"]
                self.posts[gid] = {"robot": robot, "station": st.name, "t_post": t_post, "t_answer": t_answer}
                self.current[robot] = gid
                old = self.at.get(robot)
                if old is not None and old != st.name and self.claimed.get(old) == robot:
                    del self.claimed[old]
                self.at[robot] = st.name
                self.answers["202"] += 1
            else:
                if self.claimed.get(st.name) == robot and self.at.get(robot) != st.name:
                    del self.claimed[st.name]
                self.answers["unanswered" if code is None else f"{code} {body.get('code', '')}".strip()] += 1

    def _dispatch(self, pool: ThreadPoolExecutor) -> None:
        with self.lock:
            idle = [r for r in self.robots if r not in self.current and r not in self.inflight]
            if self.one:
                if self.current or self.inflight or not idle:
                    return
                robot = self.robots[self._turn % len(self.robots)]
                self._turn += 1
                idle = [robot] if robot in idle else []
            free = [s for s in self.stations if s.name not in self.claimed]
            for robot in idle:
                if not free:
                    break
                st = free.pop(self.rng.randrange(len(free)))
                self.claimed[st.name] = robot
                self.inflight.add(robot)
                pool.submit(self._post, robot, st)

    def run(self) -> None:
        with ThreadPoolExecutor(POST_WORKERS, thread_name_prefix="post") as pool:
            while not self.stop_event.is_set():
                try:
                    self._settle()
                except (httpx.HTTPError, ValueError, KeyError):
                    self.answers["list unanswered"] += 1
                else:
                    self._dispatch(pool)
                self.stop_event.wait(POLL)


# ------------------------------------------------------------------------------------------ CPU


def _tree(pid: int) -> set[int]:
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        out.add(p)
        todo += [c for c in children_of(p) if c not in out]
    return out


def _cpu_s(pids: set[int]) -> float:
    """[s] user + system CPU of the processes (and of their children waited for)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += sum(int(f) for f in fields[11:15])  # utime, stime, cutime, cstime
    return total / tick


def _role(pid: int) -> str | None:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    for word, role in ((b"serve", "service"), (b"tracker", "tracker"), (b"sim", "sims")):
        if word in argv:
            return role
    return None


class CpuMeter:
    """CPU of ``refcart up``'s children by role over a window: :meth:`start`, then :meth:`stop` ->
    ``{role: % of one core}``."""

    def __init__(self, up_pid: int) -> None:
        self.up_pid = up_pid
        self._t0 = 0.0
        self._cpu0: dict[str, float] = {}

    def _sample(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for child in children_of(self.up_pid):
            role = _role(child)
            if role is not None:
                out[role] = out.get(role, 0.0) + _cpu_s(_tree(child))
        return out

    def start(self) -> None:
        self._t0, self._cpu0 = time.monotonic(), self._sample()

    def stop(self) -> dict[str, float]:
        wall = time.monotonic() - self._t0
        now = self._sample()
        return {role: round(100.0 * (now[role] - self._cpu0.get(role, 0.0)) / wall, 1)
                for role in sorted(now)}


# ------------------------------------------------------------------------------------------ a row


def _all_goals(http: httpx.Client) -> list[dict]:
    goals, offset = [], 0
    while True:
        d = http.get("/v1/goals", params={"limit": PAGE, "offset": offset}).json()
        goals += d["items"]
        offset += PAGE
        if offset >= d["total"]:
            return goals


def _deadlock_counters(doc: Any) -> dict[str, float] | None:
    """The numbers of ``GET /v1/traffic`` (top level or one object down) whose key holds ``deadlock``;
    None when there is none."""
    found: dict[str, float] = {}
    if isinstance(doc, dict):
        for k, v in doc.items():
            if isinstance(v, dict):
                found |= {f"{k}.{k2}": v2 for k2, v2 in v.items()
                          if "deadlock" in k2.lower() and isinstance(v2, int | float)}
            elif "deadlock" in k.lower() and isinstance(v, int | float):
                found[k] = v
    return found or None


def decision_latencies(posts: dict[str, dict], statuses: list[Any],
                       cmds: dict[str, np.ndarray]) -> tuple[list[float], int]:
    """[s] POST -> first command of every posted goal that was commanded, and how many were not.

    The goal's first command is its cart's first one stamped at or after the tracker's first status of
    the goal (``statuses``: :class:`harness.Sample` of ``P/<robot>/status``)."""
    first: dict[str, float] = {}
    for s in statuses:
        gid, t = s.data.get("goal_id"), s.data.get("t")
        if gid in posts and isinstance(t, int | float) and (gid not in first or t < first[gid]):
            first[gid] = float(t)
    out, never = [], 0
    for gid, p in posts.items():
        rows = cmds.get(p["robot"])
        if gid not in first or rows is None:
            never += 1
            continue
        k = int(np.searchsorted(rows[:, 0], first[gid] - STATUS_EPS))
        if k >= len(rows):
            never += 1
            continue
        out.append(float(rows[k, 1]) - p["t_post"])
    return out, never


def own_motion(goal: dict) -> float:
    """[s] a goal's own motion: its reference's duration less the holds and slower runs the schedule
    wrote into it (``trajectory.duration - trajectory.delay``); 0 for a goal with no finite reference."""
    tr = goal.get("trajectory") or {}
    duration = tr.get("duration")
    if not isinstance(duration, int | float) or not math.isfinite(duration):
        return 0.0
    return max(0.0, float(duration) - float(tr.get("delay") or 0.0))


def evaluate(n: int, minutes: float, mode: str, posts: dict[str, dict], goals: list[dict],
             statuses: list[Any], tracks: dict[str, np.ndarray], cmds: dict[str, np.ndarray],
             t_start: float, t_stop: float, t_end: float) -> dict[str, Any]:
    """The figures and invariants of one row (see the module docstring)."""
    rows = {g["id"]: g for g in goals}
    mine = [rows[g] for g in posts if g in rows]
    states = Counter(f"{g['state']} {g['reason'] or ''}".strip() for g in mine)
    succeeded = [g for g in mine if g["state"] == "succeeded"]
    in_window = [g for g in succeeded if g["finished_at"] is not None and g["finished_at"] <= t_stop]
    hours = (t_stop - t_start) / 3600.0
    ended = [g for g in mine if g["state"] not in ACTIVE and g["finished_at"] is not None]
    goal_time = sum(g["finished_at"] - posts[g["id"]]["t_post"] for g in ended)
    waited = sum(((g.get("trajectory") or {}).get("waited") or 0.0)
                 + ((g.get("trajectory") or {}).get("delay") or 0.0) for g in ended)
    unfinished = [(g["finished_at"] if g["finished_at"] is not None else t_end) - posts[g["id"]]["t_post"]
                  for g in mine]
    overtime = [u - own_motion(g) for u, g in zip(unfinished, mine, strict=True)]
    lat, never = decision_latencies(posts, statuses, cmds)
    answer = [p["t_answer"] - p["t_post"] for p in posts.values()]
    plan_time = [g["trajectory"]["plan_time"] for g in mine if g.get("trajectory")]
    span = [r for r, a in tracks.items() if len(a)]
    if len(span) >= 2:
        t0 = max(t_start, max(tracks[r][0, 0] for r in span))
        t1 = min(t_end, min(tracks[r][-1, 0] for r in span))
        least, pair, when = least_distance({r: tracks[r] for r in span}, t0, t1, GRID)
        hits = close_episodes({r: tracks[r] for r in span}, t0, t1, 2 * RADIUS, GRID)
    else:
        least, pair, when, hits = math.nan, "", math.nan, []
    active_left = sum(1 for g in mine if g["state"] in ACTIVE)
    share = len(succeeded) / len(mine) if mine else 0.0
    row: dict[str, Any] = {
        "carts": n, "minutes": minutes, "mode": mode, "posted": len(posts), "goals_in_log": len(goals),
        "outcomes": dict(states),
        "succeeded": len(succeeded), "succeeded_in_window": len(in_window),
        "throughput_per_cart_hour": round(len(in_window) / n / hours, 2) if hours > 0 else math.nan,
        "succeeded_share": round(share, 4),
        "decision_n": len(lat), "never_commanded": never,
        "decision_p50_s": round(float(np.percentile(lat, 50)), 3) if lat else None,
        "decision_p99_s": round(float(np.percentile(lat, 99)), 3) if lat else None,
        "decision_max_s": round(max(lat), 3) if lat else None,
        "answer_p50_s": round(float(np.percentile(answer, 50)), 3) if answer else None,
        "answer_p99_s": round(float(np.percentile(answer, 99)), 3) if answer else None,
        "plan_p50_s": round(float(np.percentile(plan_time, 50)), 3) if plan_time else None,
        "plan_p99_s": round(float(np.percentile(plan_time, 99)), 3) if plan_time else None,
        "decision_s": [round(x, 3) for x in lat],
        "waiting_share": round(waited / goal_time, 4) if goal_time > 0 else None,
        "yields": sum(1 for g in goals if g.get("yield_for") or g.get("reason") == "YIELD"),
        "longest_unfinished_s": round(max(unfinished), 1) if unfinished else None,
        "longest_overtime_s": round(max(overtime), 1) if overtime else None,
        "active_after_drain": active_left,
        "least_clearance_m": round(least - 2 * RADIUS, 4) if math.isfinite(least) else None,
        "least_pair": pair, "least_at_s": round(when, 2) if math.isfinite(when) else None,
        "collisions": len(hits), "collision_episodes": hits[:20],
        "not_succeeded": [{k: g.get(k) for k in ("id", "robot", "state", "reason", "detail")}
                          for g in mine if g["state"] != "succeeded"][:20],
        "carts_recorded": len(span),
    }
    return row


def invariants(row: dict[str, Any]) -> dict[str, bool]:
    """Each invariant of a row, held or not."""
    dl = row.get("deadlocks") or {}
    unresolved = [v for k, v in dl.items() if "unresolved" in k.lower() or "open" in k.lower()]
    return {
        "no_collision": row["collisions"] == 0,
        "every_goal_ended": row["active_after_drain"] == 0,
        "none_stuck": row["longest_overtime_s"] is not None and row["longest_overtime_s"] <= STUCK,
        "succeeded_share": row["succeeded_share"] >= SUCCESS_SHARE,
        "no_unresolved_deadlock": not any(unresolved),
    }


def run_row(n: int, minutes: float, seed: int, mode: str, logs: Path, drain: float = DRAIN) -> dict[str, Any]:
    """One ``refcart up`` of ``n`` carts under coordination ``mode`` for ``minutes``, then at most
    ``drain`` [s] for every goal to end; the row's figures (:func:`evaluate`) and invariants.  The
    processes' logs go under ``logs/<mode>-<n>/``."""
    floor = load_stations(STATIONS)
    starts = {f"cart{i + 1}": s for i, s in enumerate(start_stations(floor.stations, n))}
    env = {"REFCART_TRAFFIC": "false"} if mode == "none" else {}
    args = ["--carts", str(n), "--stations", str(STATIONS)]
    with tempfile.TemporaryDirectory(prefix="refcart-lifelong-") as tmp, \
            Procs(logs / f"{mode}-{n}") as procs, \
            running_up(procs, Path(tmp), TOKEN, args, leaves=("status",), env=env) as up:
        rec = TrackRecorder(up.session)

        def online() -> bool:
            items = up.http.get("/v1/robots").json()["items"]
            return (len([r for r in items if r["online"] and r["pose"]]) == n
                    and len(rec.tracks()) == n)

        wait_until(online, ONLINE_TIMEOUT, 0.5, f"the {n} carts online and recorded")
        cpu = CpuMeter(up.proc.pid)
        poster = Poster(up.http, floor.stations, starts, random.Random(seed), one_at_a_time=(mode == "one"))
        t_start = time.time()
        cpu.start()
        poster.start()
        while time.time() - t_start < 60.0 * minutes:
            if not up.proc.alive():
                raise RuntimeError(f"refcart up exited: {up.proc.tail()}")
            time.sleep(min(1.0, max(0.0, t_start + 60.0 * minutes - time.time())))
        t_stop = time.time()
        use = cpu.stop()
        poster.stop_event.set()
        poster.join(60.0)

        def drained() -> bool:
            with contextlib.suppress(httpx.HTTPError, ValueError):
                return not (set(poster.posts) & poster.active_ids())
            return False

        with contextlib.suppress(AssertionError):
            wait_until(drained, drain, 1.0, "every goal ended")
        t_end = time.time()
        goals = _all_goals(up.http)
        traffic = up.http.get("/v1/traffic").json()
        statuses = up.recorders["status"].samples
        tracks, cmds = rec.tracks(), rec.commands()
        bad = rec.bad
        rec.close()
        kept = logs / f"{mode}-{n}"
        kept.mkdir(parents=True, exist_ok=True)
        for log in Path(tmp).glob("var/up-*/*.log"):  # the children's logs (--quiet-children), kept
            shutil.copy(log, kept / log.name)
    row = evaluate(n, minutes, mode, dict(poster.posts), goals, statuses, tracks, cmds, t_start, t_stop,
                   t_end)
    row |= {"seed": seed, "answers": dict(poster.answers), "cpu_percent": use, "undecoded_samples": bad,
            "deadlocks": _deadlock_counters(traffic), "loadavg": list(os.getloadavg()),
            "drain_s": round(t_end - t_stop, 1), "t_start": t_start}  # [s UNIX] episodes' t count from it
    row["invariants"] = invariants(row)
    row["ok"] = all(row["invariants"].values())
    return row


def largest_ok(rows: list[dict[str, Any]]) -> int | None:
    """The largest N of the ``traffic`` rows whose invariants hold with decision p99 <= DECISION_P99."""
    good = [r["carts"] for r in rows if r["mode"] == "traffic" and r["ok"]
            and r["decision_p99_s"] is not None and r["decision_p99_s"] <= DECISION_P99]
    return max(good) if good else None


def _f(x: Any, fmt: str = "{:.2f}") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def markdown(d: dict, load: str = "") -> list[str]:
    """The docs/performance.md section of a bench/lifelong.json report (also used by bench/run_all.py)."""
    L = [
        "| N | coordination | goals | succeeded | throughput [goals/cart/h] | decision p50 / p99 [s] "
        "| waiting share | yields | deadlocks | longest unfinished [s] | least clearance [m] | collisions "
        "| CPU service / tracker / sims [%] | invariants |",
        "|---" * 14 + "|",
    ]
    names = {"traffic": "schedule", "none": "none", "one": "one at a time"}
    for r in sorted(d["rows"], key=lambda r: (r["carts"], MODES.index(r["mode"]))):
        c = r["cpu_percent"]
        dl = r.get("deadlocks")
        held = [k for k, v in r["invariants"].items() if not v]
        L.append(
            f"| {r['carts']} | {names[r['mode']]} | {r['posted']} | {r['succeeded']} "
            f"| {_f(r['throughput_per_cart_hour'], '{:.1f}')} "
            f"| {_f(r['decision_p50_s'])} / {_f(r['decision_p99_s'])} | {_f(r['waiting_share'])} "
            f"| {r['yields']} | {'n/a' if dl is None else json.dumps(dl)} "
            f"| {_f(r['longest_unfinished_s'], '{:.0f}')} | {_f(r['least_clearance_m'], '{:.3f}')} "
            f"| {r['collisions']} | {c.get('service', 0):.0f} / {c.get('tracker', 0):.0f} / "
            f"{c.get('sims', 0):.0f} | {'hold' if not held else 'broken: ' + ', '.join(held)} |"
        )
    big = d.get("largest_ok")
    L += [
        "",
        f"Largest N at which every invariant holds and decision p99 <= {DECISION_P99:g} s: "
        f"**{big if big is not None else 'none of those run'}** (of N = {', '.join(map(str, d['carts']))}; "
        f"T = {d['minutes']:g} min, seed {d['seed']}).",
        "",
        f"Method: `bench/lifelong.py` {load}: `refcart up --carts N --stations "
        "examples/maps/warehouse-aisles.stations.json` (23.8 m x 24.2 m, six racks split by a cross aisle, "
        "seven 2.6 m aisles, 126 stations); every cart whose goal ended is sent to a random free station "
        "through REST for T minutes, then every goal gets "
        f"{DRAIN:g} s to end. Throughput counts the goals succeeded within T; decision latency is from "
        "sending the POST to the arrival of the goal's first command over Zenoh (waiting for traffic "
        "included); waiting share is the goals' time in `waiting` plus the holds written into their "
        "references, over their time from POST to end; clearance and collisions are on the poses recorded "
        f"over Zenoh (footprints of radius {RADIUS:g} m). *deadlocks* is n/a when `GET /v1/traffic` has no "
        "deadlock counter. Invariants: no collision, every goal ended, none unfinished longer than its own "
        f"motion (its reference's duration less the holds written into it) plus {STUCK:g} s, at least "
        f"{100 * SUCCESS_SHARE:g} % succeeded (and no unresolved deadlock when "
        "counted). *none*: no coordination (`REFCART_TRAFFIC=false`), which collides; *one at a time*: "
        "one goal in flight fleet-wide.",
        "",
    ]
    return L


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--carts", default="10,25,50,100", help="comma-separated fleet sizes N (10,25,50,100)")
    ap.add_argument("--minutes", type=float, default=10.0, help="[min] T of goals per row (10)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--modes", default=",".join(MODES), help=f"comma-separated coordinations of {MODES}")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "lifelong.json")
    args = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in args.carts.split(",")]
    except ValueError:
        ap.error(f"--carts must be comma-separated integers, got {args.carts!r}")
    modes = args.modes.split(",")
    if any(m not in MODES for m in modes) or not all(1 <= s <= 126 for s in sizes) or args.minutes <= 0:
        ap.error(f"--modes of {MODES}, --carts in 1..126 (the floor's stations), --minutes > 0")
    logs = args.out.resolve().parent / f"{args.out.stem}-logs"
    rows = []
    report = {"carts": sizes, "minutes": args.minutes, "seed": args.seed, "modes": modes, "rows": rows,
              "started_at": time.time(), "loadavg_at_start": list(os.getloadavg())}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for n in sizes:
        for mode in modes:
            print(f"lifelong: N={n} {mode} for {args.minutes:g} min ...", flush=True)
            row = run_row(n, args.minutes, args.seed, mode, logs)
            rows.append(row)
            print(f"  {row['posted']} goals {row['outcomes']}; throughput {row['throughput_per_cart_hour']} "
                  f"/cart/h; decision p50/p99 {row['decision_p50_s']}/{row['decision_p99_s']} s; waiting "
                  f"{row['waiting_share']}; longest unfinished {row['longest_unfinished_s']} s; clearance "
                  f"{row['least_clearance_m']} m; collisions {row['collisions']}; CPU {row['cpu_percent']}; "
                  f"invariants {'hold' if row['ok'] else row['invariants']}", flush=True)
            report["largest_ok"] = largest_ok(rows)
            args.out.write_text(json.dumps(report, indent=1) + "\n")  # a long run keeps what it measured
    print(f"largest N with every invariant and decision p99 <= {DECISION_P99:g} s: {report['largest_ok']} "
          f"-> {args.out}")
    return 0 if all(r["ok"] for r in rows if r["mode"] == "traffic") else 1


if __name__ == "__main__":
    sys.exit(main())
