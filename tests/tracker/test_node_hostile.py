"""Hostile input on every key the tracker, the sim and the service subscribe to, against the real
processes over real Zenoh: nothing kills a process, and a legitimate goal still succeeds.

Two payloads that break a naive JSON decoder: a pose whose ``x`` has 401 digits ("int too large to
convert to float") and ``"[" * 5000 + "]" * 5000`` (maximum recursion depth), on ``refcart/cart1/pose``
and on ``refcart/cart1/cmd``.  Then 10,000 random and adversarial payloads on every subscribed key (a
bounded, seeded loop).
"""

from __future__ import annotations

import json
import random
import struct
import time

import httpx
import numpy as np
import pytest

from harness import Recorder, wait_until
from harness.service import start_service
from wire import batch as B
from wire.keys import Keys

pytestmark = pytest.mark.process

KEYS = Keys()  # the default prefix "refcart": the keys the processes use by default
START_TIMEOUT = 60.0
GOAL_TIMEOUT = 60.0
X401 = b'{"t": 1.0, "x": ' + b"1" * 401 + b', "y": 0.0, "theta": 0.0}'
DEEP = b"[" * 5000 + b"]" * 5000
FUZZ_COUNT = 10_000
SEED = 12


def park_goal(session, robot: str, goal: tuple[float, float, float], goal_id: str) -> None:
    msg = {"type": "reference", "goal_id": goal_id, "robot": robot, "mode": "park", "t0": time.time(),
           "goal": list(goal), "tolerance": [0.02, 0.05], "law": None, "trajectory": None, "park": None}
    session.put(KEYS.reference(robot), json.dumps(msg).encode())


def test_huge_number_and_deep_nesting_on_pose_and_cmd_keep_tracker_and_sim_alive(procs, zenoh_hub):
    session = zenoh_hub.session
    with Recorder(session, KEYS.all("status")) as status:
        sim = procs.refcart("sim", "sim", "--robots", "2", "--rate", "50")
        trk = procs.refcart("trk", "tracker", "--id", "trk-hostile", "--pose-timeout", "1.0")
        sim.wait_ready("simulating", START_TIMEOUT)
        trk.wait_ready("tracker trk-hostile at", START_TIMEOUT)
        # for a second, every 5 ms: the tracker decodes only the newest pose of a key at each tick
        # (the sim's own cart1 pose usually supersedes a single hostile one unread)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            for key in (KEYS.pose("cart1"), KEYS.cmd("cart1")):
                for payload in (X401, DEEP):
                    session.put(key, payload)
            time.sleep(0.005)
        # the drops are counted and logged with their key (the processes read them, not missed them)
        wait_until(lambda: "dropped pose on refcart/cart1/pose" in trk.text(), 20, message=trk.tail)
        wait_until(lambda: "refcart/cart1/cmd: rejected command" in sim.text(), 20, message=sim.tail)
        assert sim.alive() and trk.alive()
        park_goal(session, "cart1", (0.3, 0.0, 0.0), "g-after-hostile")
        wait_until(lambda: status.where(goal_id="g-after-hostile", state="succeeded"), GOAL_TIMEOUT,
                   message=lambda: f"goal: {[s.data for s in status.where(goal_id='g-after-hostile')]}")
        assert sim.alive() and trk.alive()


# --------------------------------------------------------------------------------------------- fuzz
def _random_json(rng: random.Random, depth: int = 0) -> object:
    kind = rng.randrange(9 if depth < 40 else 5)
    if kind == 0:
        return rng.choice([None, True, False])
    if kind == 1:
        return rng.choice([0, -1, 2**63, -(2**64), 10**rng.randrange(1, 500), rng.randrange(-10**6, 10**6)])
    if kind == 2:
        return rng.choice([0.0, -0.0, 1e308, -1e308, 5e-324, rng.uniform(-1e6, 1e6)])
    if kind == 3:
        return "".join(rng.choice("ab\u00e9\u4e2d\\\"\n\x00") for _ in range(rng.randrange(0, 40)))
    if kind == 4:
        return rng.choice(["succeeded", "executing", "cart1", "", "reference", "cancel", "park", "path"])
    if kind in (5, 6):
        return [_random_json(rng, depth + 1) for _ in range(rng.randrange(0, 4))]
    keys = ["t", "x", "y", "theta", "v", "omega", "seq", "tracker", "goal_id", "wheel_right", "wheel_left",
            "robot", "state", "type", "mode", "t0", "goal", "tolerance", "law", "trajectory", "park", "pose",
            "reference", "error", "cmd", "progress", "held", "epoch", "carts", "rate", "ticks"]
    return {rng.choice(keys): _random_json(rng, depth + 1) for _ in range(rng.randrange(0, 8))}


def _batch_header(kind: int, n: int, sender: bytes, ids: bytes, magic: bytes = b"RCB1") -> bytes:
    head = struct.pack("<4sHHIIII", magic, kind, 0, n, len(sender), len(ids), 0) + sender + ids
    return head + b"\0" * (-len(head) % 8)


def _adversarial(rng: random.Random) -> list[bytes]:
    fake = [f"fake{k}" for k in range(5000)]
    rec = np.zeros(5000, B.POSE_DTYPE)
    rec["t"] = time.time()
    nan_rec = np.zeros(2, B.CMD_DTYPE)
    nan_rec["v"] = np.nan
    return [
        b"", b"null", b"[]", b"{}", b"\xff\xfe\xfd", b"1e999", b'{"t": NaN}', b'{"t": Infinity}', X401, DEEP,
        b"{" * 100_000, b'{"a":' * 3000 + b"1" + b"}" * 3000, b"9" * 5000, b'{"t": ' + b"9" * 5000 + b"}",
        b'"' + b"a" * 60_000 + b'"', b" " * (5 * 1024 * 1024),  # over every size cap
        json.dumps({"t": 1.0, "x": 1e308, "y": -1e308, "theta": 1e308}).encode(),
        json.dumps({"t": True, "x": "0", "y": None, "theta": [], "v": {}}).encode(),
        json.dumps({"type": "reference", "goal_id": "g", "robot": "cart1", "mode": "path", "t0": 1e12,
                    "goal": [0, 0, 0], "trajectory": {"kind": "trajectory", "t": [[[[]]]]}}).encode(),
        json.dumps({"type": "cancel", "goal_id": 5, "t": "now"}).encode(),
        json.dumps({"t": 1.0, "seq": -1, "tracker": "", "wheel_right": 1e400 if False else 1e308,
                    "wheel_left": -1e308, "epoch": 2**70}).encode(),
        _batch_header(1, 10_000, b"simF", b""),  # a count with no records
        _batch_header(1, 1, b"simF", b"\xff\xfe") + bytes(48),  # ids not UTF-8
        _batch_header(1, 2, b"simF", b"cart1\ncart1") + bytes(96),  # duplicate ids
        _batch_header(2, 1, b"simF", b"cart1") + bytes(48),  # kind mismatch, wrong size
        _batch_header(1, 1, b"simF", b"cart1", magic=b"XXXX") + bytes(48),
        _batch_header(1, 1, b"s" * 200, b"cart1") + bytes(48),  # sender too long
        struct.pack("<4sHHIIII", b"RCB1", 1, 0, 2**32 - 1, 2**32 - 1, 2**32 - 1, 0),
        B.encode_pose_batch("simF", fake, rec),  # 5000 robots no liveliness announces
        _batch_header(2, 2, b"trkF", b"cart2\nfake1") + nan_rec.tobytes(),  # non-finite records
        bytes(rng.randrange(256) for _ in range(4096)),
    ]


def _keys(sim_id: str) -> list[str]:
    robots = ["cart1", "cart2", "fake7", "alive", "batch", "a" * 64, "x.y-z_w"]
    out = []
    for r in robots:
        for leaf in ("pose", "cmd", "reference", "telemetry", "status"):
            out.append(f"refcart/{r}/{leaf}")
    out += [KEYS.batch(sim_id, "pose"), KEYS.batch(sim_id, "cmd"), KEYS.batch("simF", "pose"),
            KEYS.batch("simF", "cmd"), KEYS.stats("trkF"), KEYS.stats("trk-fuzz"), "refcart/tracker/x/stats",
            "refcart/batch/a/b/pose"]
    return out


def _fuzz(session, rng: random.Random, keys: list[str], count: int) -> int:
    adversarial = _adversarial(rng)
    sent = 0
    for k in range(count):
        key = rng.choice(keys)
        r = rng.random()
        if r < 0.3:
            payload = rng.choice(adversarial)
        elif r < 0.65:
            payload = json.dumps(_random_json(rng)).encode()
        else:
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
        session.put(key, payload)
        sent += 1
        if k % 200 == 199:
            time.sleep(0.01)  # a hostile sender at ~10k messages/s, not a transport stress test
    return sent


def test_10k_random_and_adversarial_payloads_on_every_key_leave_every_process_alive(procs, zenoh_hub,
                                                                                    tmp_path):
    session = zenoh_hub.session
    rng = random.Random(SEED)
    sim = procs.refcart("sim", "sim", "--robots", "2", "--rate", "50")
    bsim = procs.refcart("bsim", "sim", "--robot", "bcart1", "--robot", "bcart2", "--pose", "0,5,0",
                         "--pose", "0,6,0", "--pose-keys", "batch", "--id", "simB", "--rate", "50")
    trk = procs.refcart("trk", "tracker", "--id", "trk-fuzz", "--pose-timeout", "1.0")
    svc = start_service("service", zenoh_hub.endpoint, tmp_path / "goals.sqlite3", procs=procs)
    for p in (sim, bsim):
        p.wait_ready("simulating", START_TIMEOUT)
    trk.wait_ready("tracker trk-fuzz at", START_TIMEOUT)
    tokens = [session.liveliness().declare_token(f"refcart/alive/{kind}/{name}")
              for kind in ("robot", "tracker") for name in ("fake-live", "alive", "b" * 80, "x.y")]
    tokens += [session.liveliness().declare_token(f"refcart/claim/cart1/{name}")
               for name in ("evil", "c" * 80)]
    keys = _keys("simB")
    sent = _fuzz(session, rng, keys, FUZZ_COUNT)
    for t in tokens:
        t.undeclare()
    assert sent == FUZZ_COUNT
    # every process read the storm (its drop counters moved) and is alive
    wait_until(lambda: "dropped batch on refcart/batch/" in trk.text(), 30, message=trk.tail)
    wait_until(lambda: "rejected command" in sim.text() and "rejected command" in bsim.text(), 30,
               message=lambda: sim.tail() + bsim.tail())
    for p in (sim, bsim, trk, svc.proc):
        assert p.alive(), f"{p.name} died:\n{p.tail()}"
    assert httpx.get(svc.base + "/healthz", timeout=10.0).status_code == 200
    # a legitimate goal through REST then succeeds, for a per-robot cart and for a batched one
    with svc.client() as c:
        ids = {}
        for robot, pose in (("cart1", [1.0, 0.0, 0.0]), ("bcart1", [1.0, 5.0, 0.0])):
            def posted(robot=robot, pose=pose) -> bool:
                r = c.post(f"/v1/robots/{robot}/goals", json={"pose": pose})
                if r.status_code == 202:
                    ids[robot] = r.json()["id"]
                    return True
                return False  # e.g. the pose not yet fresh again in the service after the storm
            wait_until(posted, 30, 0.5, message=lambda robot=robot: f"goal for {robot} accepted")
        for robot, gid in ids.items():
            wait_until(lambda gid=gid: c.get(f"/v1/goals/{gid}").json()["state"] == "succeeded",
                       GOAL_TIMEOUT, 0.25,
                       message=lambda gid=gid, robot=robot: f"{robot}: {c.get(f'/v1/goals/{gid}').json()}")
    for p in (sim, bsim, trk, svc.proc):
        assert p.alive(), f"{p.name} died:\n{p.tail()}"
