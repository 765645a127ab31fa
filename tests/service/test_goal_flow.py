"""End to end over real processes: HTTP goal -> planner pool -> Zenoh reference -> tracker -> simulated
cart, followed over SSE, WebSocket and a plain Zenoh subscription; cancel and preempt."""

from __future__ import annotations

import json
import math
import queue
import threading
import time

import httpx
import pytest

from harness import wait_until
from harness.service import Service
from wire.states import TERMINAL_STATES

pytestmark = pytest.mark.system

TOL = (0.03, 0.05)  # [m, rad] goal tolerance used here


class SSE(threading.Thread):
    """Reads an SSE stream into a queue of (event, data) until closed."""

    def __init__(self, svc: Service, robot: str) -> None:
        super().__init__(daemon=True)
        self.url = f"{svc.base}/v1/robots/{robot}/telemetry"
        self.headers = svc.auth
        self.events: queue.Queue = queue.Queue()
        self.connected = threading.Event()
        self._stop = threading.Event()

    def run(self) -> None:
        with httpx.Client(timeout=httpx.Timeout(5.0, read=30.0)) as c:
            with c.stream("GET", self.url, headers=self.headers) as r:
                assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
                self.connected.set()
                kind = None
                for line in r.iter_lines():
                    if self._stop.is_set():
                        return
                    if line.startswith("event: "):
                        kind = line[7:]
                    elif line.startswith("data: "):
                        self.events.put((kind, json.loads(line[6:])))

    def close(self) -> None:
        self._stop.set()

    def wait_for(self, pred, timeout: float):
        deadline = time.monotonic() + timeout
        seen = []
        while time.monotonic() < deadline:
            try:
                ev = self.events.get(timeout=0.5)
            except queue.Empty:
                continue
            seen.append(ev)
            if pred(*ev):
                return ev, seen
        raise AssertionError(f"no matching SSE event in {timeout} s; last: {seen[-3:]}")


def zsub(zsession, key: str) -> queue.Queue:
    q: queue.Queue = queue.Queue()
    sub = zsession.declare_subscriber(key, lambda s: q.put(json.loads(s.payload.to_bytes())))
    q.sub = sub  # keep it declared
    return q


def drain(q: queue.Queue) -> list[dict]:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


def robot(svc: Service, rid: str) -> dict:
    return httpx.get(f"{svc.base}/v1/robots/{rid}", headers=svc.auth).json()


def wait_state(svc: Service, gid: str, states: set[str], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    g = {}
    while time.monotonic() < deadline:
        g = httpx.get(f"{svc.base}/v1/goals/{gid}", headers=svc.auth).json()
        if g["state"] in states:
            return g
        time.sleep(0.2)
    raise AssertionError(f"goal {gid} not in {states} after {timeout} s: {g}")


def wait_live_progress(svc: Service, gid: str, timeout: float) -> dict:
    """The goal as GET shows it once it is active with a progress (the tracker's telemetry)."""
    deadline = time.monotonic() + timeout
    g = {}
    while time.monotonic() < deadline:
        g = httpx.get(f"{svc.base}/v1/goals/{gid}", headers=svc.auth).json()
        if g["state"] in ("executing", "parking") and g["progress"] is not None:
            return g
        time.sleep(0.1)
    raise AssertionError(f"goal {gid} showed no live progress in {timeout} s: {g}")


def test_goal_succeeds_followed_over_sse_and_zenoh(fleet: Service, zsession):
    start = robot(fleet, "cart1")["pose"]
    goal = (start["x"] + 1.2, start["y"] + 0.4, 0.6)
    status_q = zsub(zsession, "refcart/cart1/status")
    cmd_q = zsub(zsession, "refcart/cart1/cmd")
    sse = SSE(fleet, "cart1")
    sse.start()
    assert sse.connected.wait(10)
    try:
        with fleet.client() as c:
            r = c.post("/v1/robots/cart1/goals", json={"pose": list(goal), "tolerance": list(TOL)})
            assert r.status_code == 202, r.text
            g = r.json()
        gid, duration = g["id"], g["trajectory"]["duration"]
        # live progress over SSE, then the terminal status
        (_, tel), seen1 = sse.wait_for(
            lambda k, d: k == "telemetry" and d["goal_id"] == gid and d["progress"], 10
        )
        assert 0.0 <= tel["progress"]["fraction"] <= 1.0 and len(tel["error"]) == 3
        # GET goal shows the live progress while the goal is active
        live = wait_live_progress(fleet, gid, duration + 10)
        assert live["state"] in ("executing", "parking"), live
        assert 0.0 <= live["progress"]["fraction"] <= 1.0 and live["progress"]["distance_left"] >= 0.0
        (_, st), seen = sse.wait_for(
            lambda k, d: k == "status" and d["goal_id"] == gid and d["state"] in TERMINAL_STATES,
            duration + 40,
        )
        assert st["state"] == "succeeded", st
        assert any(
            k == "status" and d["goal_id"] == gid and d["state"] == "executing" for k, d in seen1 + seen
        )
        # the goal log agrees; the cart is within tolerance of the goal
        g = wait_state(fleet, gid, {"succeeded"}, 5)
        assert g["reason"] is None, g  # success carries no reason code (cancel/preempt do: below)
        assert g["finished_at"] >= g["created_at"]
        p = robot(fleet, "cart1")["pose"]
        assert math.hypot(p["x"] - goal[0], p["y"] - goal[1]) <= TOL[0] + 0.01
        assert abs(protocol_wrap(p["theta"] - goal[2])) <= TOL[1] + 0.02
        # the same story over plain Zenoh: statuses and commands carrying the goal id
        statuses = [s for s in drain(status_q) if s["goal_id"] == gid]
        assert [s["state"] for s in statuses][-1] == "succeeded"
        cmds = [m for m in drain(cmd_q) if m["goal_id"] == gid]
        assert len(cmds) > duration * 10  # the 50 Hz tracker commanded the cart throughout
        assert max(abs(m["v"]) for m in cmds) > 0.1
    finally:
        sse.close()
        status_q.sub.undeclare()
        cmd_q.sub.undeclare()


def protocol_wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def test_cancel_stops_the_cart(fleet: Service):
    start = robot(fleet, "cart2")["pose"]
    with fleet.client() as c:
        g = c.post("/v1/robots/cart2/goals", json={"pose": [start["x"] + 3.0, start["y"], 0.0]}).json()
        wait_state(fleet, g["id"], {"executing"}, 10)
        deadline = time.monotonic() + 10
        while abs(robot(fleet, "cart2")["pose"]["v"]) < 0.1 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert abs(robot(fleet, "cart2")["pose"]["v"]) >= 0.1, "cart2 never got moving"
        r = c.delete(f"/v1/goals/{g['id']}")
        assert r.status_code in (200, 202) and r.json()["state"] == "canceled", r.text  # 202: unconfirmed
        assert r.json()["reason"] == "CANCELED" and r.json()["cancel_pending"] == (r.status_code == 202)
        wait_until(lambda: not c.get(f"/v1/goals/{g['id']}").json()["cancel_pending"], 10, 0.1,
                   "the tracker confirming the stop")
        # the cart stops (smoothly: within the tracker's deceleration bound) and stays canceled
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            p = robot(fleet, "cart2")["pose"]
            if abs(p["v"]) < 1e-3 and abs(p["omega"]) < 1e-3:
                break
            time.sleep(0.1)
        assert abs(p["v"]) < 1e-3 and abs(p["omega"]) < 1e-3, p
        # and the goal stays canceled (a terminal goal never changes), checked over half a second
        stable_until = time.monotonic() + 0.5
        while time.monotonic() < stable_until:
            assert c.get(f"/v1/goals/{g['id']}").json()["state"] == "canceled"
            time.sleep(0.1)
        assert robot(fleet, "cart2")["current_goal"] is None


def test_new_goal_preempts(fleet: Service, zsession):
    status_q = zsub(zsession, "refcart/cart3/status")
    start = robot(fleet, "cart3")["pose"]
    try:
        with fleet.client() as c:
            a = c.post("/v1/robots/cart3/goals", json={"pose": [start["x"] + 2.0, start["y"], 0.0]}).json()
            wait_state(fleet, a["id"], {"executing"}, 10)
            b = c.post(
                "/v1/robots/cart3/goals",
                json={
                    # 0.2 m aside: a park's sweep from cart3's start reaches farther than the straight way,
                    # and 0.4 m would bring it within the reserved margin of cart4, 1 m away (it would wait)
                    "pose": [start["x"] + 0.5, start["y"] + 0.2, 0.5],
                    "mode": "park",
                    "tolerance": [0.03, 0.05],
                },
            )
            assert b.status_code == 202, b.text
            b = b.json()
            ga = c.get(f"/v1/goals/{a['id']}").json()
            assert ga["state"] == "preempted" and ga["reason"] == "PREEMPTED" and b["id"] in ga["detail"]
            assert robot(fleet, "cart3")["current_goal"] == b["id"]
            # the park goal is executed to the end: the cart parks within tolerance
            gb = wait_state(fleet, b["id"], {"succeeded", "failed"}, 60)
            assert gb["state"] == "succeeded", gb
            p = robot(fleet, "cart3")["pose"]
            assert math.hypot(p["x"] - start["x"] - 0.5, p["y"] - start["y"] - 0.2) <= 0.03 + 0.01
            # the tracker itself reported the preemption of the first goal over Zenoh
            deadline = time.monotonic() + 5
            seen = []
            while time.monotonic() < deadline and not any(
                s["goal_id"] == a["id"] and s["state"] == "preempted" for s in seen
            ):
                seen += drain(status_q)
                time.sleep(0.1)
            assert any(s["goal_id"] == a["id"] and s["state"] == "preempted" for s in seen), seen
    finally:
        status_q.sub.undeclare()


def test_websocket_streams_events(fleet: Service):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    url = fleet.base.replace("http://", "ws://") + "/v1/telemetry"
    auth = {"Authorization": f"Bearer {fleet.token}"}

    def ticket() -> str:
        r = httpx.post(f"{fleet.base}/v1/telemetry/ticket", headers=auth, timeout=10)
        assert r.status_code == 200, r.text
        return r.json()["ticket"]

    def stream(ws) -> set[str]:
        kinds: set[str] = set()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and "pose" not in kinds:
            msg = json.loads(ws.recv(timeout=5))
            assert msg["robot"] == "cart4" and isinstance(msg["data"], dict)
            kinds.add(msg["event"])
        return kinds

    t = ticket()
    with connect(f"{url}?robot=cart4&ticket={t}", open_timeout=10) as ws:  # a browser's way
        assert "pose" in stream(ws)
    with connect(f"{url}?robot=cart4", additional_headers=auth, open_timeout=10) as ws:  # a program's way
        assert "pose" in stream(ws)
    # refused before accept (HTTP 403): no credentials, a wrong or spent ticket, a token in the URL,
    # a foreign browser origin (with a valid ticket), an invalid robot filter
    refused_cases = [("?robot=cart4", {}), (f"?robot=cart4&ticket={t}", {}),
                     ("?robot=cart4&ticket=wrong", {}),
                     (f"?robot=cart4&token={fleet.token}", {}),
                     (f"?robot=cart4&ticket={ticket()}", {"Origin": "http://evil.example"}),
                     ("?robot=-cart", auth)]
    for query, headers in refused_cases:
        with pytest.raises(InvalidStatus) as refused:
            with connect(url + query, additional_headers=headers, open_timeout=10):
                pass
        assert refused.value.response.status_code == 403, query
    own = fleet.base  # positive control: the service's own origin (http://host:port) passes
    with connect(f"{url}?robot=cart4&ticket={ticket()}", additional_headers={"Origin": own},
                 open_timeout=10) as ws:
        assert "pose" in stream(ws)


def test_metrics_carry_tracker_tick_figures_and_goal_states(fleet: Service):
    deadline = time.monotonic() + 15  # the tracker publishes its stats periodically
    text = ""
    while time.monotonic() < deadline:
        text = httpx.get(f"{fleet.base}/metrics").text
        if "refcart_tracker_tick_seconds{" in text:
            break
        time.sleep(0.5)
    for needle in (
        'refcart_tracker_tick_seconds{quantile="0.99",tracker=',
        "refcart_tracker_jitter_seconds{",
        "refcart_tracker_overruns_total{",
        "refcart_tracker_rate_hz{",
        'refcart_robots{online="true"} 4.0',
        "refcart_trackers 1.0",
        'refcart_zenoh_messages_total{kind="telemetry"}',
    ):
        assert needle in text, needle
    assert any(
        line.startswith('refcart_goals{state="succeeded"}') and not line.endswith(" 0.0")
        for line in text.splitlines()
    )


def test_sse_errors(fleet: Service):
    r = httpx.get(f"{fleet.base}/v1/robots/nobody/telemetry", headers=fleet.auth)
    assert r.status_code == 404 and r.json()["code"] == "ROBOT_UNKNOWN"
    r = httpx.get(
        f"{fleet.base}/v1/robots/cart1/telemetry", params={"events": "pose,gossip"}, headers=fleet.auth
    )
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "events"
    assert httpx.get(f"{fleet.base}/v1/robots/cart1/telemetry").status_code == 401
