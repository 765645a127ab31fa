"""Fault injection at process level, seeded: what the carts, the trackers and the service do.

Every test runs real processes on loopback (router, ``refcart sim``, ``refcart tracker`` or
``refcart tracker --fleet``, ``refcart serve``) and asserts the outcome with numbers, which are also
written to ``tests/artifacts/faults_*.json``.
"""

from __future__ import annotations

import json
import math
import signal
import statistics
import time

import httpx
import numpy as np
import pytest

from harness import ARTIFACTS, Observer, Procs, free_port, wait_until
from harness.fleet import (
    POSE_TIMEOUT,
    START_TIMEOUT,
    assert_exclusive,
    make_stack,
    path_reference,
    pose_error,
    runs,
    start_together,
    tracker_ids_splitting,
)
from tracker.fleet.claims import rendezvous_owner

pytestmark = [pytest.mark.system, pytest.mark.slow]

TERMINAL = ("succeeded", "failed", "canceled", "preempted", "aborted")


def _record(name: str, data: dict) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / f"faults_{name}.json").write_text(json.dumps(data, indent=2))
    print(f"faults_{name}", json.dumps(data))


def _wait_end(obs: Observer, robot: str, goal_id: str, timeout: float) -> list[str]:
    wait_until(lambda: any(s in TERMINAL for s in obs.states(robot, goal_id)), timeout,
               message=lambda: f"{robot} {goal_id} ended (seen {obs.states(robot, goal_id)})")
    return obs.states(robot, goal_id)


def _last_reason(obs: Observer, robot: str, goal_id: str) -> str | None:
    st = [x.data.get("reason") for x in obs.get("status", robot) if x.data.get("goal_id") == goal_id]
    return st[-1] if st else None


def _stopped_after(obs: Observer, robot: str, t: float) -> float:
    """Distance [m] the cart moved between ``t`` + 0.6 s and ``t`` + 1.2 s (after its command timeout)."""
    wait_until(lambda: obs.get("pose", robot, since=t + 1.2), 10, message=f"poses of {robot}")
    ps = [p.data for p in obs.get("pose", robot, since=t + 0.6) if p.t_rx <= t + 1.2]
    return math.hypot(ps[-1]["x"] - ps[0]["x"], ps[-1]["y"] - ps[0]["y"])


def _tracking_errors(obs: Observer, robot: str, goal_id: str) -> np.ndarray:
    """|(e_x, e_y)| [m] of every telemetry sample of the goal while executing."""
    e = [math.hypot(r.data["error"][0], r.data["error"][1]) for r in obs.get("telemetry", robot)
         if r.data.get("goal_id") == goal_id and r.data.get("state") == "executing" and r.data.get("error")]
    return np.asarray(e)


# ------------------------------------------------------------------------ degraded carts (one run)

# robot -> (sim options, tracker, start pose, goal tolerance [m, rad])
CARTS = {
    "lossy": (["--drop", "0.3", "--latency", "0.1", "--seed", "11"], "main", (0.0, 0.0, 0.0), (0.02, 0.035)),
    "noisy": (["--noise-xy", "0.003", "--noise-theta", "0.003", "--seed", "12"], "main", (0.0, 1.5, 0.0),
              (0.03, 0.06)),
    "slippy": (["--slip", "0.05", "--radius-error", "0.05", "--seed", "13"], "main", (0.0, 3.0, 0.0),
               (0.02, 0.035)),
    "weak": (["--max-wheel-speed", "6", "--seed", "14"], "weak", (0.0, 4.5, 0.0), (0.02, 0.035)),
}
REST_POSES = 50  # [-] poses of the noisy cart at rest whose spread and mean are measured
WEAK_WHEEL = 6.0  # [rad/s] wheel limit of the weak cart (r = 0.05 m: 0.3 m/s, below the plan's 0.5 m/s)


@pytest.fixture(scope="module")
def degraded():
    procs = Procs("test_faults/degraded")
    obs = None
    try:
        st = make_stack(procs, "faults")
        st.start_router()
        obs = Observer(st.endpoint, "faults")
        common = ["--connect", st.endpoint, "--prefix", "faults"]
        for robot, (opts, _, pose, _) in CARTS.items():
            procs.refcart(f"sim-{robot}", "sim", "--robot", robot, "--pose", ",".join(map(str, pose)), *opts,
                          *common)
        tracker = ["tracker", "--pose-timeout", str(POSE_TIMEOUT), *common]
        procs.refcart("tracker-main", *tracker, "--id", "t-main", "--robot", "lossy", "--robot", "noisy",
                      "--robot", "slippy")
        procs.refcart("tracker-weak", *tracker, "--id", "t-weak", "--robot", "weak",
                      "--max-wheel-speed", str(WEAK_WHEEL))
        for name in ("tracker-main", "tracker-weak"):
            procs.get(name).wait_ready("tracker t-", START_TIMEOUT)
        for robot in CARTS:
            procs.get(f"sim-{robot}").wait_ready("simulating", START_TIMEOUT)
        wait_until(lambda: all(obs.get("pose", r) for r in CARTS), 30, message="poses of every cart")
        goals, msgs = {}, {}
        for robot, (_, _, pose, tol) in CARTS.items():
            goal = (pose[0] + 2.0, pose[1] + 0.5, 0.0)
            msg = path_reference(robot, f"deg-{robot}", pose, goal)
            msg["tolerance"] = list(tol)
            goals[robot] = (msg["goal_id"], goal, msg["trajectory"]["duration"])
            msgs[robot] = msg
        t0 = start_together(list(msgs.values()))  # planned first: t0 is not in the past when they arrive
        for robot, msg in msgs.items():
            obs.send(robot, msg)
        ends = {r: _wait_end(obs, r, g, d + 60) for r, (g, _, d) in goals.items()}
        yield {"obs": obs, "goals": goals, "ends": ends, "t0": t0}
    finally:
        if obs is not None:
            obs.close()
        procs.close()


@pytest.mark.solo  # the sim's pose rate and the injected latency: run alone (see the Makefile)
def test_pose_loss_and_latency(degraded) -> None:
    obs, (gid, goal, _) = degraded["obs"], degraded["goals"]["lossy"]
    states = degraded["ends"]["lossy"]
    poses = obs.get("pose", "lossy", since=degraded["t0"])
    span = poses[-1].t_rx - poses[0].t_rx
    rate = (len(poses) - 1) / span  # [Hz] received; the sim publishes at 100 Hz
    delay = statistics.median(p.t_rx - p.data["t"] for p in poses)  # [s] receive time - stamp
    err = _tracking_errors(obs, "lossy", gid)
    final = pose_error(obs.last_pose("lossy"), goal)
    out = {"states": states, "reason": _last_reason(obs, "lossy", gid), "pose_rate_hz": rate,
           "pose_delay_median_s": delay, "tracking_error_max_m": float(err.max()),
           "tracking_error_rms_m": float(np.sqrt(np.mean(err**2))), "final_error": final}
    if states[-1] != "succeeded":  # the other allowed outcome: a safe stop
        out["moved_after_stop_m"] = _stopped_after(obs, "lossy", obs.get("status", "lossy")[-1].t_rx)
    _record("pose_loss_latency", out)
    assert 60.0 <= rate <= 80.0, rate  # 30 % of 100 Hz lost
    assert 0.09 <= delay <= 0.16, delay  # 100 ms latency (+ loopback and scheduling)
    assert err.size > 20 and err.max() < 0.10, err.max()  # bounded while it ran
    if states[-1] == "succeeded":
        assert final[0] < 0.03
    else:  # the goal failed on stale poses: the cart must have stopped
        assert states[-1] == "failed" and out["reason"] == "POSE_STALE", out
        assert out["moved_after_stop_m"] < 0.005, out


def test_pose_noise(degraded) -> None:
    obs, (gid, goal, _) = degraded["obs"], degraded["goals"]["noisy"]
    states = degraded["ends"]["noisy"]
    err = _tracking_errors(obs, "noisy", gid)
    t_end = obs.get("status", "noisy")[-1].t_rx
    wait_until(lambda: len(obs.get("pose", "noisy", since=t_end + 0.3)) >= REST_POSES, 20,
               message="poses of the noisy cart at rest")  # the fixture may end right after its goal
    rest = [p.data for p in obs.get("pose", "noisy", since=t_end + 0.3)][:REST_POSES]  # at rest
    mean = {"x": np.mean([p["x"] for p in rest]), "y": np.mean([p["y"] for p in rest]),
            "theta": np.mean([p["theta"] for p in rest])}
    spread = float(np.std([p["x"] for p in rest]))
    final = pose_error(mean, goal)
    _record("pose_noise", {"states": states, "tracking_error_rms_m": float(np.sqrt(np.mean(err**2))),
                           "tracking_error_max_m": float(err.max()), "rest_pose_std_x_m": spread,
                           "final_error_of_mean_pose": final})
    assert 0.0015 <= spread <= 0.006, spread  # the 3 mm noise is there
    assert states[-1] == "succeeded", states
    assert float(np.sqrt(np.mean(err**2))) < 0.03
    assert final[0] < 0.04


def test_wheel_slip_and_radius_error(degraded) -> None:
    obs, (gid, goal, _) = degraded["obs"], degraded["goals"]["slippy"]
    states = degraded["ends"]["slippy"]
    err = _tracking_errors(obs, "slippy", gid)
    final = pose_error(obs.last_pose("slippy"), goal)
    _record("slip_radius", {"states": states, "tracking_error_max_m": float(err.max()),
                            "tracking_error_rms_m": float(np.sqrt(np.mean(err**2))), "final_error": final})
    assert states[-1] == "succeeded", states
    assert err.max() < 0.10, err.max()
    assert final[0] < 0.03 and final[1] < 0.05


def test_wheel_speed_saturation(degraded) -> None:
    obs, (gid, goal, duration) = degraded["obs"], degraded["goals"]["weak"]
    states = degraded["ends"]["weak"]
    cmds = [c.data for c in obs.get("cmd", "weak") if c.data.get("goal_id") == gid]
    wheel = max(max(abs(c["wheel_right"]), abs(c["wheel_left"])) for c in cmds)
    err = _tracking_errors(obs, "weak", gid)
    st = [r for r in obs.get("status", "weak") if r.data.get("goal_id") == gid]
    t_goal = st[-1].t_rx - degraded["t0"]
    final = pose_error(obs.last_pose("weak"), goal)
    _record("saturation", {"states": states, "max_wheel_cmd_rad_s": wheel, "wheel_limit_rad_s": WEAK_WHEEL,
                           "tracking_error_max_m": float(err.max()) if err.size else None,
                           "plan_duration_s": duration, "goal_end_after_t0_s": t_goal, "final_error": final})
    assert wheel <= WEAK_WHEEL + 1e-6, wheel  # the tracker never asks more than the wheels can do
    assert states[-1] == "succeeded", states  # the slow cart lags, then parks within tolerance
    assert t_goal > duration  # it could not keep up with the plan
    assert final[0] < 0.03


# -------------------------------------------------------------------------- router restart mid-goal


def test_router_restart_mid_goal(procs) -> None:
    """Two fleet trackers, four carts; the router is killed 3 s into the goals and restarted 1.5 s later.
    Cut off, the carts stop (command timeout 0.5 s) and the goals are held (POSE_STALE, reference clock
    paused, tracker/hold.py); after the restart, within the hold grace, they resume re-timed from where the
    carts stand and succeed; new goals succeed, and no cart is ever commanded by two trackers."""
    robots = [f"cart{i}" for i in range(1, 5)]
    a, b = tracker_ids_splitting(robots)
    st = make_stack(procs, "rr")
    st.start_router()
    obs = Observer(st.endpoint, "rr")
    try:
        st.start_sims(4)
        st.start_tracker(a)
        st.start_tracker(b)
        wait_until(lambda: all(obs.get("pose", r) for r in robots), 20, message="poses")
        from robots.sim import default_poses

        starts = default_poses(4)
        msgs = {r: path_reference(r, f"rr1-{r}", s, (s[0] + 2.0, s[1] + 0.5, 0.0))
                for r, s in zip(robots, starts, strict=True)}
        gids = {r: msg["goal_id"] for r, msg in msgs.items()}
        t0 = start_together(list(msgs.values()))
        for r, msg in msgs.items():
            obs.send(r, msg)
        time.sleep(max(0.0, t0 + 3.0 - time.time()))
        before = {r: obs.last_pose(r) for r in robots}
        t_cut = time.time()
        st.router.kill()
        time.sleep(1.5)
        t_back = time.time()
        st.start_router("router2")
        # telemetry comes back (the trackers publish idle telemetry at 1 Hz)
        wait_until(lambda: all(obs.get("telemetry", r, since=t_back + 0.5) for r in robots), 20,
                   message="telemetry after the restart")
        first_pose = {}
        for r in robots:
            wait_until(lambda r=r: obs.get("pose", r, since=t_back), 20, message=f"pose of {r} after restart")
            first_pose[r] = obs.get("pose", r, since=t_back)[0]
        moved_cut_off = {r: math.hypot(first_pose[r].data["x"] - before[r]["x"],
                                       first_pose[r].data["y"] - before[r]["y"]) for r in robots}
        ends = {r: _wait_end(obs, r, gids[r], 30) for r in robots}
        reasons = {r: _last_reason(obs, r, gids[r]) for r in robots}
        # commands resume: a new goal from where each cart stands
        msgs2 = {}
        for r in robots:
            p = obs.last_pose(r)
            start = (p["x"], p["y"], p["theta"])
            msgs2[r] = path_reference(r, f"rr2-{r}", start, (start[0] + 0.8, start[1], 0.0))
        gids2 = {r: msg["goal_id"] for r, msg in msgs2.items()}
        start_together(list(msgs2.values()))
        for r, msg in msgs2.items():
            obs.send(r, msg)
        ends2 = {r: _wait_end(obs, r, gids2[r], 40) for r in robots}
        overlap = {}
        for r in robots:
            rs = runs(obs.get("cmd", r, since=t0 - 0.5))
            owner = rendezvous_owner(r, [a, b])
            overlap[r] = [x[0] for x in rs]
            assert rs[0][0] == owner, (r, rs)
            assert_exclusive(rs, r)  # after the restart a robot may move between trackers, never shared
        _record("router_restart", {"cut_off_s": t_back - t_cut, "moved_while_cut_off_m": moved_cut_off,
                                   "first_goal": ends, "first_goal_reason": reasons, "second_goal": ends2,
                                   "cmd_runs": overlap})
        for r in robots:
            assert ends[r][-1] == "succeeded", (r, ends[r], reasons[r])  # held through the outage
            # v <= 0.5 m/s, a <= 1.5 m/s^2: at most ~0.5 m in the 0.5 s command timeout and the stop
            assert moved_cut_off[r] < 0.6, moved_cut_off
            assert ends2[r][-1] == "succeeded", (r, ends2[r])
    finally:
        obs.close()


# -------------------------------------------------------------------- tracker killed, poses degraded


def test_tracker_killed_with_lossy_poses(procs) -> None:
    """30 % pose loss and 100 ms latency on every cart, and the owner of cart1 is killed mid-goal."""
    robots = [f"cart{i}" for i in range(1, 5)]
    a, b = tracker_ids_splitting(robots)
    st = make_stack(procs, "tk")
    st.start_router()
    obs = Observer(st.endpoint, "tk")
    try:
        st.start_sims(4, "--drop", "0.3", "--latency", "0.1", "--seed", "21")
        st.start_tracker(a)
        st.start_tracker(b)
        wait_until(lambda: all(obs.get("pose", r) for r in robots), 20, message="poses")
        from robots.sim import default_poses

        goals, msgs = {}, {}
        for r, s in zip(robots, default_poses(4), strict=True):
            goal = (s[0] + 2.0, s[1] + 0.5, 0.0)
            msgs[r] = msg = path_reference(r, f"tk-{r}", s, goal)
            goals[r] = (msg["goal_id"], goal)
            duration = msg["trajectory"]["duration"]
        t0 = start_together(list(msgs.values()))
        for r, msg in msgs.items():
            obs.send(r, msg)
        victim = rendezvous_owner("cart1", [a, b])
        time.sleep(max(0.0, t0 + 0.4 * duration - time.time()))
        t_kill = time.time()
        st.trackers[victim].kill()
        # the survivor answers for the goals it took over while they run, though the wire had their state
        # already and it had no change of state to publish (a restarting service would otherwise abort them)
        survivor = b if victim == a else a
        taken = [r for r in robots if rendezvous_owner(r, [a, b]) == victim]
        answers = wait_until(lambda: (d := _goals_answer(obs, survivor)) and all(
            d.get(goals[r][0], {}).get("tracker") == survivor for r in taken) and d, 0.5 * duration,
            0.1, "the survivor answering for the goals it took over")
        assert {answers[goals[r][0]]["state"] for r in taken} <= {"executing", "parking"}, answers
        ends = {r: _wait_end(obs, r, g, duration + 40) for r, (g, _) in goals.items()}
        takeover, err_max = {}, {}
        for r in robots:
            rs = runs(obs.get("cmd", r, since=t0 - 0.5))
            if rendezvous_owner(r, [a, b]) == victim:
                assert len(rs) == 2 and rs[0][0] == victim, (r, rs)
                takeover[r] = rs[1][1] - t_kill
            else:
                assert len(rs) == 1, (r, rs)
            e = _tracking_errors(obs, r, goals[r][0])
            err_max[r] = float(e.max())
        _record("tracker_killed_lossy", {"takeover_s": takeover, "states": ends,
                                         "tracking_error_max_m": err_max})
        for r in robots:
            assert ends[r][-1] == "succeeded", (r, ends[r])
            assert err_max[r] < 0.10
        assert takeover and max(takeover.values()) <= 1.0, takeover
    finally:
        obs.close()


def _goals_answer(obs: Observer, tracker: str) -> dict[str, dict]:
    """Goal id -> status that ``tracker`` answers on its goals queryable (empty if it does not answer)."""
    out: dict[str, dict] = {}
    for reply in obs.session.get(obs.keys.goals(tracker), timeout=1.0):
        if reply.ok is not None:
            out.update({g["goal_id"]: g for g in json.loads(reply.ok.payload.to_bytes())["goals"]})
    return out


# -------------------------------------------------------------------------- service killed mid-goal


def test_service_killed_mid_goal(procs, tmp_path) -> None:
    """SIGKILL of the REST service while its goal runs: the tracker holds the reference, so the cart
    finishes; after a restart on the same database the goal's record is still there."""
    st = make_stack(procs, "svc")
    st.start_router()
    obs = Observer(st.endpoint, "svc")
    token = "fault-test-token-0123456789"
    port = free_port()
    db = tmp_path / "goals.sqlite3"
    env = {"REFCART_TOKEN": token}
    serve = ["serve", "--port", str(port), "--db", str(db), "--connect", st.endpoint,
             "--prefix", "svc"]
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {token}"}
    try:
        st.start_sims(1)
        tracker = procs.refcart("tracker", "tracker", "--id", "t-svc", "--connect", st.endpoint,
                                "--prefix", "svc", "--pose-timeout", str(POSE_TIMEOUT))
        tracker.wait_ready("tracker t-svc at", START_TIMEOUT)
        svc = procs.refcart("service1", *serve, env=env)

        def online():
            try:
                r = httpx.get(f"{base}/v1/robots/cart1", headers=auth, timeout=2)
                return r.status_code == 200 and r.json().get("online")
            except httpx.HTTPError:
                return False
        wait_until(online, START_TIMEOUT, message="service up and cart1 online")
        r = httpx.post(f"{base}/v1/robots/cart1/goals", json={"pose": [2.0, 0.5, 0.0]}, headers=auth,
                       timeout=30)
        assert r.status_code == 202, r.text
        before = r.json()
        gid = before["id"]
        wait_until(lambda: "executing" in obs.states("cart1", gid), 20, message="goal executing")
        time.sleep(2.0)
        t_kill = time.time()
        svc.kill()
        states = _wait_end(obs, "cart1", gid, 60)
        t_end = obs.get("status", "cart1")[-1].t_rx
        svc2 = procs.refcart("service2", *serve, env=env)
        wait_until(online, START_TIMEOUT, message="service restarted")
        after = httpx.get(f"{base}/v1/goals/{gid}", headers=auth, timeout=5).json()
        final = pose_error(obs.last_pose("cart1"), (2.0, 0.5, 0.0))
        _record("service_killed", {"killed_after_accept_s": t_kill - before["created_at"],
                                   "tracker_states": states, "goal_end_after_kill_s": t_end - t_kill,
                                   "record_after_restart": {k: after.get(k) for k in ("state", "reason")},
                                   "final_error": final})
        assert t_end > t_kill and states[-1] == "succeeded", states  # finished without the service
        assert final[0] < 0.03
        for k in ("id", "robot", "mode", "pose", "tolerance", "created_at", "trajectory"):
            assert after[k] == before[k], k  # the record survived the crash
        assert after["state"] in ("succeeded", "aborted"), after  # never left active
        svc2.stop(signal.SIGTERM)
    finally:
        obs.close()
