"""docker-compose.yml really run: `scripts/compose.sh up 4` (what `make compose-up SIMS=4` runs), the fleet
driven from the host, then `scripts/compose.sh down -v`.

The fleet gets a project name, ports, Zenoh secrets and a token of its own, so it runs beside a developer's
`make compose-up` or `refcart up`.  The engine is the machine's if one answers, else the dockerd that
compose.sh starts (data in ~/.cache/refcart/docker) and stops again on `down`.  The images are the public
ones where a registry answers, else the ones compose.sh builds (a debootstrapped base, the refcart image,
the router image running session.zenohd): see docs/deploy-compose.md.  The tests of this module run in
order on one fleet:

- up: the script prints the URL, the token and the viewer's client config; every service is healthy;
- drive: `GET /v1/robots` lists the 4 sims online; a path goal and a park goal to two carts each succeed
  within 1 cm / 1 degree (the goal's reported error); telemetry of all 4 arrives from the host with the
  printed viewer config;
- crash: the tracker container's init is SIGKILLed from the host (a crash; `docker kill` is a manual stop
  to the engine, which no restart policy undoes); `restart: unless-stopped` brings it back, a goal succeeds;
- restart: the service container is restarted; the goals of before are still listed (the `data` volume);
- ros2: `up --ros2` adds the profile ros2 (bridge, ROS 2 robot, adapter) and a goal to cart7 succeeds;
- down: no container, network or volume of the project is left, nor the dockerd the test started, and the
  iptables FORWARD policy is what it was before (the network-namespace tests need ACCEPT).

The up and down timings go to tests/artifacts/deploy/compose/timings.json.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import ROOT, free_port, wait_until
from harness.recorders import Recorder

# the module's fixture (`up`, cold: the base and the images built) runs within its first test's timeout
pytestmark = [pytest.mark.system, pytest.mark.timeout(1800)]

ARTIFACTS = ALL_ARTIFACTS / "deploy" / "compose"
SCRIPT = ROOT / "scripts" / "compose.sh"
TOKEN = "compose-test-token-5b1e"
SIMS = 4
UP_TIMEOUT = 1200.0  # [s] cold: debootstrap, the image builds (pip), `up`; on two loaded cores
DOWN_TIMEOUT = 300.0  # [s]
HEALTHY = 180.0  # [s] a (re)started container healthy
GOAL_TIMEOUT = 120.0  # [s] a goal of 1-2 m ended
TOL = (0.01, math.radians(1.0))  # [m, rad]
CACHE = Path(os.environ.get("REFCART_DOCKER_CACHE", Path.home() / ".cache/refcart/docker"))
OWN_PID = CACHE / "run" / "dockerd.pid"  # scripts/compose.sh's own dockerd


def _pid_alive(path: Path) -> int | None:
    try:
        pid = int(path.read_text().strip())
        os.kill(pid, 0)
        return pid
    except (OSError, ValueError):
        return None


def _forward_policy() -> str | None:
    if not shutil.which("iptables"):
        return None
    r = subprocess.run(["iptables", "-S", "FORWARD"], capture_output=True, text=True, timeout=30)
    return next((ln.split()[-1] for ln in r.stdout.splitlines() if ln.startswith("-P FORWARD")), None)


class Fleet:
    def __init__(self, env: dict[str, str], out: str, project: str, port: int, secrets: Path) -> None:
        self.env, self.out, self.project, self.secrets = env, out, project, secrets
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30,
                                 headers={"Authorization": f"Bearer {TOKEN}"})

    def docker(self, *args: str, check: bool = True, timeout: float = 120) -> str:
        r = subprocess.run(["docker", *args], capture_output=True, text=True, env=self.env, timeout=timeout)
        assert not check or r.returncode == 0, f"docker {' '.join(args)}: {r.stderr}"
        return r.stdout.strip()

    def container(self, service: str) -> str:
        ids = self.docker("ps", "-aq", "--filter", f"label=com.docker.compose.project={self.project}",
                          "--filter", f"label=com.docker.compose.service={service}").split()
        assert len(ids) == 1, (service, ids)
        return ids[0]

    def state(self, service: str) -> dict:
        return json.loads(self.docker("inspect", "-f", "{{json .State}}", self.container(service)))

    def healthy(self, service: str) -> bool:
        return (self.state(service).get("Health") or {}).get("Status") == "healthy"

    def robots(self) -> list[dict]:
        return self.http.get("/v1/robots").json()["items"]

    def goal(self, robot: str, pose: tuple[float, float, float], mode: str) -> dict:
        """POST a goal and wait until it ended; return the goal document."""
        r = self.http.post(f"/v1/robots/{robot}/goals", json={"pose": list(pose), "mode": mode})
        assert r.status_code == 202, r.text
        gid = r.json()["id"]

        def ended():
            try:
                g = self.http.get(f"/v1/goals/{gid}").json()
            except httpx.TransportError:
                return None
            return g if g["state"] in ("succeeded", "failed", "canceled", "preempted") else None

        return wait_until(ended, GOAL_TIMEOUT, 0.5, f"goal {gid} of {robot} ended")

    def clear_goal(self, robot: str) -> tuple[float, float, float]:
        """1.5 or 2.5 m along x from where ``robot`` stands, clear of every other cart (heading +x)."""
        robots = self.robots()
        p = next(r for r in robots if r["id"] == robot)["pose"]
        others = [(r["pose"]["x"], r["pose"]["y"]) for r in robots if r["id"] != robot and r["pose"]]
        for dx in (1.5, -1.5, 2.5, -2.5):
            x, y = p["x"] + dx, p["y"]
            if all(math.hypot(x - ox, y - oy) > 1.0 for ox, oy in others):
                return (x, y, 0.0)
        raise AssertionError(f"no goal clear of the other carts around {robot}: {robots}")

    def off(self, robot: str, pose: tuple[float, float, float]) -> tuple[float, float]:
        """[m, rad] how far the pose the service last received of ``robot`` is from ``pose``."""
        p = next(r for r in self.robots() if r["id"] == robot)["pose"]
        dth = math.atan2(math.sin(p["theta"] - pose[2]), math.cos(p["theta"] - pose[2]))
        return math.hypot(p["x"] - pose[0], p["y"] - pose[1]), abs(dth)

    def assert_reached(self, robot: str, pose: tuple[float, float, float], goal: dict) -> None:
        """The goal succeeded with an error of at most 1 cm / 1 degree (the tracker's own measure, in the
        goal's detail); the pose the service last received of the cart is recorded beside it (not asserted:
        a path goal is declared reached before the cart has stopped, and one was seen to stop ~2 cm on)."""
        assert goal["state"] == "succeeded", goal
        m = re.search(r"within tolerance \(([-0-9.e]+) m, ([-0-9.e]+) rad\)", goal.get("detail") or "")
        assert m, goal
        err = (float(m.group(1)), float(m.group(2)))
        assert err[0] <= TOL[0] and err[1] <= TOL[1], goal
        d, a = self.off(robot, pose)
        _record(**{f"goal_{goal['id'][:8]}": {"robot": robot, "mode": goal["mode"], "goal_error": err,
                                              "service_pose_off_at_end": [round(d, 4), round(a, 4)]}})


def _run(env: dict[str, str], *args: str, timeout: float) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    r = subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, env=env, timeout=timeout,
                       cwd=ROOT)
    return r, time.monotonic() - t0


def _record(**kw: object) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / "timings.json"
    doc = json.loads(path.read_text()) if path.exists() else {}
    path.write_text(json.dumps({**doc, **kw}, indent=2) + "\n")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    if not (shutil.which("docker") or shutil.which("dockerd")) and not shutil.which("apt-get"):
        pytest.fail("no container engine and no apt-get to install one (docs/deploy-compose.md)")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    project = f"refcart-test-{os.getpid()}"
    secrets = tmp_path_factory.mktemp("compose-zenoh")
    port, zport = free_port(), free_port()
    env = {**os.environ, "COMPOSE_PROJECT_NAME": project, "REFCART_TOKEN": TOKEN,
           "REFCART_PORT": str(port), "REFCART_ZENOH_PORT": str(zport),
           "REFCART_ZENOH_SECRETS": str(secrets / "zenoh"), "REFCART_PYTHON": sys.executable}
    policy = _forward_policy()
    engine_before = _pid_alive(OWN_PID)
    load = os.getloadavg()[0]
    r, took = _run(env, "up", str(SIMS), timeout=UP_TIMEOUT)
    (ARTIFACTS / "up.log").write_text(r.stdout + r.stderr)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    built = [ln for ln in r.stderr.splitlines() if "cannot be pulled" in ln or "debootstrap" in ln]
    _record(up_s=round(took, 1), load_average_before=round(load, 1), built=built)
    base_env = dict(env)  # what `up` got (not the image names `env` prints)
    envs = subprocess.run(["bash", str(SCRIPT), "env"], capture_output=True, text=True, env=env, timeout=120,
                          cwd=ROOT)
    assert envs.returncode == 0, envs.stderr
    for line in envs.stdout.splitlines():
        for kv in line.removeprefix("export ").split():
            k, _, v = kv.partition("=")
            env[k] = v
    f = Fleet(env, r.stdout, project, port, secrets / "zenoh")
    f.base_env = base_env
    f.policy, f.engine_before = policy, engine_before
    try:
        yield f
    finally:
        f.http.close()
        if not getattr(f, "down", False):  # a failed test before test_down: still leave nothing behind
            r, _ = _run(env, "down", "-v", timeout=DOWN_TIMEOUT)
            (ARTIFACTS / "down.log").write_text(r.stdout + r.stderr)


def test_up_prints_the_fleet_and_every_service_is_healthy(fleet: Fleet):
    out = fleet.out
    assert f"http://127.0.0.1:{fleet.http.base_url.port}/" in out and f"token:     {TOKEN}" in out, out
    conf = fleet.secrets / "viewer.json5"
    assert f"zenoh client config: {conf}" in out and conf.is_file(), out
    for service in ("zenohd", "service", "tracker"):
        wait_until(lambda s=service: fleet.healthy(s), HEALTHY, 1.0, f"{service} healthy")
    assert fleet.http.get("/readyz").status_code == 200
    if fleet.policy is not None:  # the network-namespace tests of the same run need it unchanged
        assert _forward_policy() == fleet.policy


def test_drive_four_carts_path_and_park_and_telemetry_on_the_host(fleet: Fleet):
    import zenoh

    online = wait_until(lambda: [r for r in fleet.robots() if r["online"] and r["pose"]]
                        if len([r for r in fleet.robots() if r["online"] and r["pose"]]) == SIMS else None,
                        HEALTHY, 1.0, f"{SIMS} carts online")
    assert all(r["id"].startswith("sim-") for r in online)
    session = zenoh.open(zenoh.Config.from_file(str(fleet.secrets / "viewer.json5")))
    try:
        with Recorder(session, "refcart/*/telemetry") as tel:
            # each cart in turn, 1.5 m along its heading (+x) or back: the sims start on 1 m grid cells
            for i, r in enumerate(sorted(online, key=lambda r: r["id"])):
                pose, mode = fleet.clear_goal(r["id"]), ("path" if i % 2 == 0 else "park")
                g = fleet.goal(r["id"], pose, mode)
                assert g["state"] == "succeeded" and g["mode"] == mode, g
                fleet.assert_reached(r["id"], pose, g)
            ids = {online_r["id"] for online_r in online}
            wait_until(lambda: ids <= {s.key.split("/")[-2] for s in tel.samples}, 60.0, 0.5,
                       "telemetry of every cart over the viewer's config")
    finally:
        session.close()


def test_a_crashed_tracker_is_restarted_and_drives_again(fleet: Fleet):
    before = fleet.state("tracker")
    os.kill(int(before["Pid"]), 9)  # the container's init (init: true): the container dies, unasked
    wait_until(lambda: (s := fleet.state("tracker"))["Running"] and s["Pid"] != before["Pid"], HEALTHY, 0.5,
               "the tracker restarted by its restart policy")
    assert int(fleet.docker("inspect", "-f", "{{.RestartCount}}", fleet.container("tracker"))) >= 1
    wait_until(lambda: fleet.healthy("tracker"), HEALTHY, 1.0, "the restarted tracker healthy")
    robot = sorted(r["id"] for r in fleet.robots())[0]
    pose = fleet.clear_goal(robot)
    g = fleet.goal(robot, pose, "path")
    assert g["state"] == "succeeded", g
    fleet.assert_reached(robot, pose, g)


def test_the_goal_log_survives_a_service_restart(fleet: Fleet):
    before = {g["id"]: g["state"] for g in fleet.http.get("/v1/goals", params={"limit": 100}).json()["items"]}
    assert len(before) >= SIMS + 1 and set(before.values()) == {"succeeded"}, before
    fleet.docker("restart", fleet.container("service"), timeout=180)
    wait_until(lambda: fleet.healthy("service"), HEALTHY, 1.0, "the restarted service healthy")

    def listed():
        try:
            r = fleet.http.get("/v1/goals", params={"limit": 100})
        except httpx.TransportError:
            return None
        return {g["id"]: g["state"] for g in r.json()["items"]} if r.status_code == 200 else None

    after = wait_until(listed, 60.0, 0.5, "the goals listed after the restart")
    assert {k: v for k, v in after.items() if k in before} == before


def test_the_ros2_profile_drives_cart7(fleet: Fleet):
    """`up --ros2` on the running fleet adds the bridge, the ROS 2 robot (in the bridge's network namespace,
    DDS on its loopback) and the adapter; cart7 comes online beside the sims and a goal to it succeeds."""
    r, took = _run(fleet.base_env, "up", str(SIMS), "--ros2", timeout=UP_TIMEOUT)
    (ARTIFACTS / "up-ros2.log").write_text(r.stdout + r.stderr)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    _record(up_ros2_s=round(took, 1))
    assert "cart7" in r.stdout
    for service in ("ros2-bridge", "ros2-robot", "ros2-adapter"):
        assert fleet.state(service)["Running"], service
    wait_until(lambda: fleet.healthy("ros2-adapter"), HEALTHY, 1.0, "ros2-adapter healthy")
    wait_until(lambda: any(x["id"] == "cart7" and x["online"] and x["pose"] for x in fleet.robots()),
               HEALTHY, 1.0, "cart7 online")
    assert len([x for x in fleet.robots() if x["online"]]) == SIMS + 1
    pose = fleet.clear_goal("cart7")
    g = fleet.goal("cart7", pose, "path")
    assert g["state"] == "succeeded", g
    fleet.assert_reached("cart7", pose, g)


def test_down_leaves_nothing_running(fleet: Fleet):
    r, took = _run(fleet.env, "down", "-v", timeout=DOWN_TIMEOUT)
    fleet.down = True
    (ARTIFACTS / "down.log").write_text(r.stdout + r.stderr)
    assert r.returncode == 0, r.stderr
    _record(down_s=round(took, 1), load_average_at_down=round(os.getloadavg()[0], 1))
    own = fleet.env.get("DOCKER_HOST", "").endswith("run/docker.sock")
    started_here = fleet.engine_before is None and own
    if started_here:
        wait_until(lambda: _pid_alive(OWN_PID) is None, 60.0, 0.5, "the dockerd of the test stopped")
    else:  # the engine was there before: nothing of the project is left in it
        label = f"label=com.docker.compose.project={fleet.project}"
        assert fleet.docker("ps", "-aq", "--filter", label) == ""
        assert fleet.docker("network", "ls", "-q", "--filter", label) == ""
        assert fleet.docker("volume", "ls", "-q", "--filter", label) == ""
    if fleet.policy is not None:
        assert _forward_policy() == fleet.policy
