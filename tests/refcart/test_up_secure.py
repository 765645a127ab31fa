"""`refcart up` is secure by default on Zenoh; `--insecure` is explicit.

Secure (the default): a foreign session without credentials, or with a wrong password, cannot connect;
with the viewer's printed credentials it reads telemetry, poses and status but its forged reference and
cmd for cart2 (and the same from the sims' own user) change nothing, while a REST park goal succeeds
and the printed one-line subscriber, `refcart watch --zenoh` and the SDK's ZenohTelemetry, given the
printed client config, read its telemetry.  No child carries a password on its command line.
`--insecure`: the same forged reference from an unauthenticated session IS executed, and the forged
cmd moves the cart, which shows the secure test's negative checks would see an intrusion.
"""

from __future__ import annotations

import json
import re
import shlex
import signal
import stat
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from clients.sdk import ZenohTelemetry
from control.cart import DEFAULT_CART
from harness import Procs, artifact_dir_of, children_of, free_port, wait_until
from session import zconf
from wire.payloads import Cmd, Reference

pytestmark = pytest.mark.system

UP_TIMEOUT = 120.0  # [s] service ready and carts online, on two shared cores
GOAL_TIMEOUT = 90.0  # [s] a park goal reaches succeeded
SEEN_TIMEOUT = 15.0  # [s] a message reaches a subscriber
FORGE_TIME = 1.0  # [s] forged cmds are sent this long, at FORGE_RATE
FORGE_RATE = 50.0  # [Hz]
MOVED = 0.05  # [m] a cart that went further than this from its start was driven
START_CART2 = (0.0, 1.0)  # [m] cart2's start (x, y)


class Inbox:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[str, dict]] = []

    def __call__(self, sample: Any) -> None:
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            data = {}
        with self._lock:
            self.items.append((str(sample.key_expr), data))

    def where(self, **match: Any) -> list[dict]:
        with self._lock:
            return [d for _, d in self.items if all(d.get(k) == v for k, v in match.items())]


def start_up(procs: Procs, tmp: Path, carts: int, *extra: str) -> tuple[Any, str, str, int]:
    port, zport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    up = procs.refcart("up", "up", "--carts", str(carts), "--port", str(port), "--zenoh-listen", endpoint,
                       "--db", str(tmp / "goals.sqlite3"), *extra, connect=False, cwd=tmp,
                       env={"REFCART_TOKEN": None, "REFCART_ZENOH_USER": None, "REFCART_ZENOH_PASSWORD": None,
                            "REFCART_ZENOH_PASSWORD_FILE": None})
    up.wait_ready("Ctrl-C stops everything", UP_TIMEOUT)
    return up, f"http://127.0.0.1:{port}", endpoint, port


def forged_reference(goal_id: str) -> bytes:
    return Reference(goal_id=goal_id, robot="cart2", mode="park", t0=time.time(),
                              goal=(1.0, 1.5, 0.0)).encode()


def forged_cmd(seq: int) -> bytes:
    v = 0.4  # [m/s]
    w = v / DEFAULT_CART.wheel_radius  # [rad/s]
    return Cmd(t=time.time(), seq=seq, tracker="evil-tracker", goal_id=None, v=v, omega=0.0,
                        wheel_right=w, wheel_left=w).encode()


def forge_cmds(sessions: list[Any]) -> None:
    """FORGE_TIME of cmds driving cart2 straight ahead, from each session."""
    for i in range(int(FORGE_TIME * FORGE_RATE)):
        for s in sessions:
            s.put("refcart/cart2/cmd", forged_cmd(1_000_000 + i))
        time.sleep(1.0 / FORGE_RATE)


def forge_reference(sessions: list[Any], goal_id: str) -> None:
    for s in sessions:
        s.put("refcart/cart2/reference", forged_reference(goal_id))


def fresh_pose(inbox: Inbox) -> None:
    """Wait until a pose of cart2 newer than now has arrived (the cart's state after what came before)."""
    n = len(inbox.where())
    wait_until(lambda: len(inbox.where()) > n + 1, SEEN_TIMEOUT, message="a fresh pose of cart2")


def distance_from_start(inbox: Inbox) -> float:
    poses = inbox.where()
    if not poses:
        return 0.0
    return max(((p["x"] - START_CART2[0]) ** 2 + (p["y"] - START_CART2[1]) ** 2) ** 0.5 for p in poses)


@pytest.fixture
def procs(request: pytest.FixtureRequest):  # no hub: `refcart up` hosts its own endpoint
    with Procs(artifact_dir_of(request)) as group:
        yield group


def test_up_is_secure_by_default(procs: Procs, tmp_path: Path):
    import zenoh

    t_start = time.monotonic()
    up, base, endpoint, port = start_up(procs, tmp_path, 2)
    t_ready = time.monotonic() - t_start
    out = up.text()
    token = re.search(r"token:\s+(\S+)", out).group(1)
    auth = {"Authorization": f"Bearer {token}"}
    assert "authenticated users, access control" in out and "INSECURE" not in out
    viewer_pw = re.search(r"viewer:\s+user viewer, password (\S+)", out).group(1)
    conf_file = Path(re.search(r"zenoh client config: (\S+)", out).group(1))
    zdir = tmp_path / "var" / f"up-{port}" / "zenoh"
    assert conf_file == zdir / "viewer.json5" and viewer_pw in conf_file.read_text()
    assert stat.S_IMODE(zdir.stat().st_mode) == 0o700
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in zdir.iterdir())

    # each child: its own user through the environment, no password on any command line
    kids = children_of(up.pid)
    assert len(kids) == 3
    passwords = [f.read_text().strip() for f in zdir.glob("*.password")]
    users = set()
    for k in kids:
        cmdline = Path(f"/proc/{k}/cmdline").read_bytes().decode()
        raw = Path(f"/proc/{k}/environ").read_bytes().decode().split("\0")
        env = dict(kv.split("=", 1) for kv in raw if "=" in kv)
        assert not any(pw in cmdline for pw in passwords)
        assert "REFCART_ZENOH_PASSWORD" not in env
        assert Path(env["REFCART_ZENOH_PASSWORD_FILE"]).parent == zdir.resolve()
        users.add(env["REFCART_ZENOH_USER"])
    assert users == {"service", "tracker", "sim"}

    # strangers cannot connect: no credentials, a wrong password, another user's password
    wrong = tmp_path / "wrong.password"
    wrong.write_text("guess\n")
    for kw in ({}, {"user": "viewer", "password_file": str(wrong)},
               {"user": "service", "password_file": str(zdir / "viewer.password")}):
        with pytest.raises(zconf.ZConfError, match="cannot open zenoh session"):
            zconf.open_session(connect=[endpoint], env={}, **kw)

    # the viewer, through the printed client config as a stock tool would; the sims' own user too
    viewer = zenoh.open(zenoh.Config.from_file(str(conf_file)))
    sim_user = zconf.open_session(connect=[endpoint], env={}, user="sim",
                                  password_file=str(zdir / "sim.password"))
    poses, statuses, tel = Inbox(), Inbox(), Inbox()
    subs = [viewer.declare_subscriber("refcart/cart2/pose", poses),
            viewer.declare_subscriber("refcart/cart2/status", statuses),
            viewer.declare_subscriber("refcart/cart2/telemetry", tel)]
    line = next(x.strip() for x in out.splitlines() if x.strip().startswith(("/", "python")) and " -c " in x)
    one_liner = procs.spawn("one-liner", shlex.split(line), cwd=tmp_path)
    # the other Zenoh readers of a user, given the same client config: `refcart watch --zenoh` and the SDK
    watch = procs.refcart("watch", "watch", "cart2", "--zenoh", "--zenoh-config", str(conf_file),
                          "--count", "3", connect=False, cwd=tmp_path)
    sdk = ZenohTelemetry("cart2", config_file=conf_file, status=False)
    try:
        wait_until(lambda: poses.where(), SEEN_TIMEOUT, message="cart2's pose at the viewer")
        forge_cmds([viewer, sim_user])
        forge_reference([viewer, sim_user], "forged-goal")
        fresh_pose(poses)
        assert distance_from_start(poses) < MOVED  # the forged cmds did not drive it (see the insecure test)
        # positive control: a REST park goal for the same cart succeeds, its statuses reach the viewer
        r = httpx.post(f"{base}/v1/robots/cart2/goals", json={"pose": [0.6, 1.0, 0.0], "mode": "park"},
                       headers=auth, timeout=60)
        assert r.status_code == 202, r.text
        gid = r.json()["id"]
        t_goal = time.monotonic()
        wait_until(lambda: httpx.get(f"{base}/v1/goals/{gid}", headers=auth).json()["state"] == "succeeded",
                   GOAL_TIMEOUT, interval=0.25, message="the REST park goal succeeded")
        t_goal = time.monotonic() - t_goal
        wait_until(lambda: statuses.where(goal_id=gid, state="succeeded"), SEEN_TIMEOUT,
                   message="the goal's statuses at the viewer")
        assert statuses.where(goal_id="forged-goal") == [] and tel.where(goal_id="forged-goal") == []
        assert tel.where(goal_id=gid)  # the viewer reads telemetry
        # the printed one-line subscriber printed the goal's telemetry
        wait_until(lambda: gid in one_liner.text(), SEEN_TIMEOUT, message=lambda: one_liner.tail())
        assert "refcart/cart2/telemetry" in one_liner.text()
        assert watch.wait(SEEN_TIMEOUT) == 0, watch.tail()
        got = sdk.get(timeout=SEEN_TIMEOUT)
        assert got is not None and got.robot == "cart2", got
    finally:
        sdk.close()
        for s in subs:
            s.undeclare()
        viewer.close()
        sim_user.close()
    assert up.stop(signal.SIGINT, 30) == 0
    print(f"\nsecure refcart up --carts 2: ready {t_ready:.1f} s, park goal {t_goal:.1f} s")


def test_up_insecure_is_explicit_and_open(procs: Procs, tmp_path: Path):
    up, base, endpoint, port = start_up(procs, tmp_path, 2, "--insecure")
    out = up.text()
    assert "INSECURE: no authentication, no access control" in out and "viewer:" not in out
    assert not (tmp_path / "var" / f"up-{port}" / "zenoh").exists()
    kids = children_of(up.pid)
    for k in kids:
        env = Path(f"/proc/{k}/environ").read_bytes().decode()
        assert "REFCART_ZENOH_USER=" not in env
    stranger = zconf.open_session(connect=[endpoint], env={})  # no credentials at all
    poses, statuses = Inbox(), Inbox()
    subs = [stranger.declare_subscriber("refcart/cart2/pose", poses),
            stranger.declare_subscriber("refcart/cart2/status", statuses)]
    try:
        wait_until(lambda: poses.where(), SEEN_TIMEOUT, message="cart2's pose")
        # what the secure default prevents: the stranger's cmds drive the cart, its reference is executed
        forge_cmds([stranger])
        fresh_pose(poses)
        assert distance_from_start(poses) > MOVED
        forge_reference([stranger], "forged-goal")
        wait_until(lambda: statuses.where(goal_id="forged-goal"), SEEN_TIMEOUT,
                   message="the tracker's status for the forged goal")
    finally:
        for s in subs:
            s.undeclare()
        stranger.close()
    assert up.stop(signal.SIGTERM, 30) == 0

