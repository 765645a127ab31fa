"""Fixtures of the ROS 2 tests: the ROS 2 venv and the bridge (built when missing, never skipped),
rclpy run as a subprocess of the ROS venv, and a loopback-only network namespace.

The ROS 2 venv (``scripts/ros2-venv.sh``) and the bridge (``scripts/ros2-bridge.sh``) are made by
their scripts, which are idempotent and return at once when warm; a cold bridge build takes ~25 min
on two cores (``make test`` runs the scripts before pytest).  A script that fails fails the tests.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from harness import ROOT

VENV_TIMEOUT = 600.0  # [s] a cold ROS venv: ~40 s of downloads, more on a slow link
BRIDGE_TIMEOUT = 2400.0  # [s] a cold bridge build: ~25 min on two cores
HELPER = Path(__file__).with_name("ros_helper.py")
#: Fast DDS participant profile of the tests: announcements every 0.5 s (discovery well under 15 s)
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="refcart_tests" is_default_profile="true">
      <rtps><builtin><discovery_config>
        <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
      </discovery_config></builtin></rtps>
    </participant>
  </profiles>
</dds>
"""


def _script(name: str, timeout: float) -> Path:
    res = subprocess.run(["bash", str(ROOT / "scripts" / name)], capture_output=True, text=True,
                         timeout=timeout, stdin=subprocess.DEVNULL)
    lines = res.stdout.strip().splitlines()
    if res.returncode != 0 or not lines or not Path(lines[-1]).is_file():
        pytest.fail(f"scripts/{name} failed (exit {res.returncode}):\n{res.stdout[-2000:]}\n"
                    f"{res.stderr[-4000:]}", pytrace=False)
    return Path(lines[-1])


@pytest.fixture(scope="session")
def ros_python() -> Path:
    """The python of the ROS 2 Kilted venv (rclpy on Fast DDS)."""
    return _script("ros2-venv.sh", VENV_TIMEOUT)


@pytest.fixture(scope="session")
def bridge_bin() -> Path:
    """The zenoh-bridge-ros2dds binary."""
    return _script("ros2-bridge.sh", BRIDGE_TIMEOUT)


@pytest.fixture(scope="session")
def ros_run(ros_python: Path) -> Callable[..., object]:
    """``ros_run(command, payload)``: ``ros_helper.py <command>`` in the ROS venv, ``payload`` as JSON on
    stdin; returns its JSON answer (AssertionError with its stderr when it fails)."""

    def run(command: str, payload: object, timeout: float = 120.0) -> object:
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "ZENOH_CONFIG")}
        res = subprocess.run([str(ros_python), str(HELPER), command], input=json.dumps(payload),
                             capture_output=True, text=True, timeout=timeout, env=env)
        if res.returncode != 0:
            raise AssertionError(f"ros_helper {command} failed ({res.returncode}):\n{res.stderr[-4000:]}")
        return json.loads(res.stdout)

    return run


class LoopbackNetns:
    """A network namespace with only ``lo`` (up, multicast on, 224.0.0.0/4 routed to it), deleted on close.

    DDS discovery multicasts: on a ``lo`` without the multicast flag and route Fast DDS falls back to
    its slower unicast announcements.  Processes enter it with :meth:`argv`.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        subprocess.run(["ip", "netns", "del", name], capture_output=True)  # a leftover of a killed run
        self._ip("netns", "add", name)
        try:
            self._ip("-n", name, "link", "set", "lo", "up", "multicast", "on")
            self._ip("-n", name, "route", "add", "224.0.0.0/4", "dev", "lo")
        except AssertionError:
            self.close()
            raise

    @staticmethod
    def _ip(*args: str) -> None:
        res = subprocess.run(["ip", *args], capture_output=True, text=True)
        if res.returncode != 0:
            raise AssertionError(f"ip {' '.join(args)}: {res.stderr.strip()}")

    def argv(self, *cmd: str | Path) -> list[str]:
        """``cmd`` run inside the namespace (``ip netns exec`` execs it: the pid stays the command's)."""
        return ["ip", "netns", "exec", self.name, *(str(c) for c in cmd)]

    def interfaces(self) -> list[str]:
        res = subprocess.run(["ip", "-n", self.name, "-j", "link"], capture_output=True, text=True,
                             check=True)
        return [i["ifname"] for i in json.loads(res.stdout)]

    def close(self) -> None:
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)


@pytest.fixture(scope="module")
def netns() -> Iterator[LoopbackNetns]:
    ns = LoopbackNetns(f"refcart-ros2-{os.getpid()}")
    try:
        yield ns
    finally:
        ns.close()


@pytest.fixture(scope="module")
def short_tmp() -> Iterator[Path]:
    """A short directory under /tmp (a Unix socket path has at most 107 bytes)."""
    d = Path(tempfile.mkdtemp(prefix="rc-ros2-", dir="/tmp"))
    (d / "fastdds.xml").write_text(FASTDDS_PROFILE)
    try:
        yield d
    finally:
        for p in sorted(d.rglob("*"), reverse=True):
            if p.is_dir():
                p.rmdir()
            else:
                p.unlink()
        d.rmdir()


@pytest.fixture(scope="module")
def ros_env(short_tmp: Path) -> dict[str, str | None]:
    """Environment of a ROS process: the tests' Fast DDS profile; nothing of refcart's PYTHONPATH."""
    return {"FASTDDS_DEFAULT_PROFILES_FILE": str(short_tmp / "fastdds.xml"), "PYTHONPATH": None,
            "ROS_DOMAIN_ID": "0"}
