"""docker-compose.yml: validated by Debian's `docker-compose config`, then its topology run as processes.

No Docker engine runs here.  The compose file is resolved by docker-compose itself; the commands,
environment and health checks it resolves are then executed on loopback, with `tcp/zenohd:7447`
replaced by a local endpoint served by `python -m wire.router` (the zenohd stand-in; zenohd's own
REST health check is the one command that cannot run here), five sims with distinct HOSTNAMEs (as
`--scale sim=5` gives), and each service's health check polled the way compose does.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml
from support import ROOT, free_port
from support.service import SERVICE_ARTIFACTS as ARTIFACTS
from support.service import TOKEN

from robots import sim as simlib
from wire.protocol import ProtocolError

COMPOSE = ROOT / "docker-compose.yml"


@pytest.fixture(scope="module")
def resolved() -> dict:
    exe = shutil.which("docker-compose")
    assert exe, "docker-compose is needed to validate docker-compose.yml (installed by `make system-deps`)"
    env = {**os.environ, "REFCART_TOKEN": TOKEN}
    r = subprocess.run(
        [exe, "-f", str(COMPOSE), "config"], capture_output=True, text=True, env=env, timeout=60
    )
    assert r.returncode == 0, r.stderr
    # without the secret the file refuses to resolve (never a default token)
    env.pop("REFCART_TOKEN")
    bad = subprocess.run(
        [exe, "-f", str(COMPOSE), "config"], capture_output=True, text=True, env=env, timeout=60
    )
    assert bad.returncode != 0 and "REFCART_TOKEN" in bad.stderr
    return yaml.safe_load(r.stdout)


def test_compose_structure(resolved: dict):
    s = resolved["services"]
    assert set(s) == {"zenohd", "service", "tracker", "sim"}
    assert s["zenohd"]["image"].startswith("eclipse/zenoh:")
    z = s["zenohd"]["command"]
    assert "--no-multicast-scouting" in z and z[z.index("--listen") + 1].startswith("tcp/")
    for name in ("service", "tracker", "sim"):
        svc = s[name]
        assert svc["build"]["context"] == str(ROOT) and Path(svc["build"]["context"], "Dockerfile").is_file()
        assert svc["depends_on"]["zenohd"]["condition"] == "service_healthy"
        text = json.dumps(svc)
        assert "tcp/zenohd:7447" in text and "udp/" not in text
    for name, svc in s.items():
        assert svc["healthcheck"]["test"][0] in ("CMD", "CMD-SHELL"), name
    assert s["sim"]["depends_on"]["tracker"]["condition"] == "service_healthy"
    # --scale sim=N: no fixed name, no host port, an id derived from the container's hostname
    assert "container_name" not in s["sim"] and "ports" not in s["sim"]
    assert "HOSTNAME" in " ".join(s["sim"]["command"])
    assert "--pose-from-id" in " ".join(s["sim"]["command"])  # scaled sims do not overlap at the origin
    assert s["service"]["ports"] == ["127.0.0.1:8000:8000/tcp"]
    assert s["service"]["environment"]["REFCART_TOKEN"] == TOKEN
    assert any(v.endswith(":/data:rw") for v in s["service"]["volumes"])


def test_pose_from_id_is_stable_distinct_and_on_the_grid():
    side, s = simlib.POSE_GRID_SIDE, simlib.DEFAULT_SPACING
    ids = [f"sim-{i:012x}" for i in range(2000)]
    poses = [simlib.pose_from_id(r) for r in ids]
    assert poses == [simlib.pose_from_id(r) for r in ids]  # a function of the id alone
    # pinned values: the rule is documented (docs/deploy-compose.md), so it must not drift between releases
    assert simlib.pose_from_id("sim-c0ffee000000") == (15.0, -2.0, 0.0)
    for x, y, th in poses:
        assert th == 0.0 and -side // 2 * s <= x < side // 2 * s and -side // 2 * s <= y < side // 2 * s
        assert (x / s).is_integer() and (y / s).is_integer()
    # the hash spreads ids over the whole grid: 2000 ids fill most of the 1024 slots, none crowds one
    counts: dict = {}
    for p in poses:
        counts[p] = counts.get(p, 0) + 1
    assert len(counts) > 0.8 * side * side and max(counts.values()) <= 10
    with pytest.raises(ProtocolError, match="not a valid id"):
        simlib.pose_from_id("bad id")


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--robots", "2", "--pose-from-id"], "--pose-from-id go with --robot"),
        (["--robots", "2", "--pose", "1,2,0"], "--pose and --pose-from-id go with --robot"),
    ],
)
def test_sim_cli_refuses_pose_flags_that_do_not_apply(argv: list[str], message: str):
    refcart = str(Path(sys.executable).parent / "refcart")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = subprocess.run(
        [refcart, "sim", *argv, "--connect", endpoint], capture_output=True, text=True, timeout=60
    )
    assert r.returncode != 0 and message in r.stderr and "Traceback" not in r.stderr, r.stderr


def _entrypoint() -> list[str]:
    m = re.search(r"^ENTRYPOINT\s+(\[.*\])\s*$", (ROOT / "Dockerfile").read_text(), re.M)
    return json.loads(m.group(1))


def _local(words: list[str], endpoint: str, port: int, data: Path) -> list[str]:
    out = []
    for w in words:
        w = w.replace("$$", "$").replace("tcp/zenohd:7447", endpoint)
        w = w.replace("127.0.0.1:8000", f"127.0.0.1:{port}").replace("/data/", f"{data}/")
        out.append(str(port) if w == "8000" else w)
    return out


def _healthcheck(test: list[str], env: dict, endpoint: str, port: int, data: Path, timeout: float) -> None:
    words = _local(test[1:], endpoint, port, data)
    argv = ["sh", "-c", words[0]] if test[0] == "CMD-SHELL" else words
    deadline = time.monotonic() + timeout
    while True:
        r = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=30)
        if r.returncode == 0:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"health check {argv} still failing: {r.stderr}")
        time.sleep(1.0)


def test_compose_topology_as_processes(resolved: dict, tmp_path: Path):
    s = resolved["services"]
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    bindir = str(Path(sys.executable).parent)
    base_env = {**os.environ, "PATH": f"{bindir}:{os.environ['PATH']}", "PYTHONUNBUFFERED": "1"}
    procs: list[subprocess.Popen] = []
    logs = []

    def run(name: str, svc: dict, extra_env: dict | None = None) -> dict:
        entry = svc.get("entrypoint") or _entrypoint()
        argv = _local(list(entry) + list(svc.get("command") or []), endpoint, port, tmp_path)
        env = {
            **base_env,
            **{k: str(v) for k, v in (svc.get("environment") or {}).items()},
            **(extra_env or {}),
        }
        log = open(ARTIFACTS / f"compose-{name}.log", "wb")  # noqa: SIM115
        logs.append(log)
        procs.append(subprocess.Popen(argv, env=env, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT))
        return env

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        log = open(ARTIFACTS / "compose-zenohd.log", "wb")  # noqa: SIM115
        logs.append(log)
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "wire.router", "--listen", endpoint],
                cwd=ROOT,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        )
        # compose order: zenohd healthy -> service, tracker -> tracker healthy -> sims
        env = run("service", s["service"])
        _healthcheck(s["service"]["healthcheck"]["test"], env, endpoint, port, tmp_path, 60)
        env = run("tracker", s["tracker"])
        _healthcheck(s["tracker"]["healthcheck"]["test"], env, endpoint, port, tmp_path, 60)
        hosts = [f"c0ffee00{i:04x}" for i in range(5)]  # what five scaled containers' hostnames look like
        envs = [run(f"sim-{h}", s["sim"], {"HOSTNAME": h}) for h in hosts]
        for e in envs:
            _healthcheck(s["sim"]["healthcheck"]["test"], e, endpoint, port, tmp_path, 60)
        base = f"http://127.0.0.1:{port}"
        auth = {"Authorization": f"Bearer {TOKEN}"}
        items = httpx.get(f"{base}/v1/robots", headers=auth).json()["items"]
        assert sorted(r["id"] for r in items if r["online"]) == sorted(f"sim-{h}" for h in hosts)
        # each scaled cart starts at the slot derived from its id, all distinct
        poses = {r["id"]: r["pose"] for r in items}
        starts = set()
        for h in hosts:
            want = simlib.pose_from_id(f"sim-{h}")
            p = poses[f"sim-{h}"]
            assert (p["x"], p["y"], p["theta"]) == pytest.approx(want, abs=1e-9), (h, p)
            starts.add(want)
        assert len(starts) == len(hosts)
        # the topology works end to end: a goal to one of the scaled carts is executed by the tracker
        r = httpx.post(
            f"{base}/v1/robots/sim-{hosts[2]}/goals", json={"pose": [0.5, 0.2, 0.0]}, headers=auth, timeout=60
        )
        assert r.status_code == 202, r.text
        gid = r.json()["id"]
        deadline = time.monotonic() + 20
        state = None
        while time.monotonic() < deadline and state not in ("executing", "parking", "succeeded"):
            state = httpx.get(f"{base}/v1/goals/{gid}", headers=auth).json()["state"]
            time.sleep(0.2)
        assert state in ("executing", "parking", "succeeded"), state
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for f in logs:
            f.close()
