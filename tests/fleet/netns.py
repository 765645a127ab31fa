"""Several hosts on one machine: network namespaces on a private test subnet (needs root).

:class:`Hosts` creates ``n`` namespaces, each with one veth pair whose other end is attached to a
bridge in the root namespace (a LAN switch), addresses ``10.213.<x>.<i>/24`` inside the namespaces
and ``10.213.<x>.254`` on the bridge (so the test process reaches every host), and removes all of it
in :meth:`close`.  ``<x>`` is chosen from the process id among the subnets not already routed.
:meth:`cut` / :meth:`mend` set a host's switch port down / up (``ip link set ... down``): its
packets stop, with no reset, as when a cable is pulled.  :meth:`argv` runs a command inside a host.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass, field

SUBNET_BASE = "10.213"
IP = "ip"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run([IP, *args], capture_output=True, text=True, check=check, timeout=20)


def available() -> str | None:
    """None when namespaces can be made here, else the reason."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    try:
        _ip("netns", "list")
    except (OSError, subprocess.SubprocessError) as exc:
        return f"ip netns unusable: {exc}"
    return None


@dataclass
class Hosts:
    """``n`` hosts ``h1..hn`` on one switched test subnet."""

    n: int
    tag: str = field(default_factory=lambda: f"{os.getpid() % 100000}")
    subnet: str = ""
    namespaces: list[str] = field(default_factory=list)
    ports: list[str] = field(default_factory=list)  # root-side veth of each host (its switch port)
    bridge: str = ""

    def __post_init__(self) -> None:
        routes = _ip("-4", "route", "show").stdout
        x = next(k for k in [(os.getpid() + j) % 200 + 20 for j in range(200)]
                 if f"{SUBNET_BASE}.{k}." not in routes)
        self.subnet = f"{SUBNET_BASE}.{x}"
        self.bridge = f"rcbr{self.tag}"[:15]
        try:
            _ip("link", "add", self.bridge, "type", "bridge")
            _ip("addr", "add", f"{self.subnet}.254/24", "dev", self.bridge)
            _ip("link", "set", self.bridge, "up")
            for i in range(1, self.n + 1):
                ns, port, inner = f"rch{i}-{self.tag}", f"rcp{i}-{self.tag}"[:15], f"rci{i}-{self.tag}"[:15]
                _ip("netns", "add", ns)
                self.namespaces.append(ns)
                _ip("link", "add", port, "type", "veth", "peer", "name", inner)
                self.ports.append(port)
                _ip("link", "set", inner, "netns", ns)
                _ip("link", "set", port, "master", self.bridge)
                _ip("link", "set", port, "up")
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "link", "set", inner, "name", "eth0")
                _ip("-n", ns, "addr", "add", f"{self.addr(i)}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
        except BaseException:
            self.close()
            raise

    def addr(self, i: int) -> str:
        """IPv4 address of host ``i`` (1-based)."""
        return f"{self.subnet}.{i}"

    def endpoint(self, i: int, port: int = 7447) -> str:
        return f"tcp/{self.addr(i)}:{port}"

    def argv(self, i: int, *cmd: str) -> list[str]:
        """``cmd`` run inside host ``i`` (``ip netns exec`` execs it: the pid is the command's)."""
        return [IP, "netns", "exec", self.namespaces[i - 1], *cmd]

    def cut(self, i: int) -> None:
        """Pull host ``i``'s cable: its switch port goes down, packets stop, nothing is reset."""
        _ip("link", "set", self.ports[i - 1], "down")

    def mend(self, i: int) -> None:
        _ip("link", "set", self.ports[i - 1], "up")

    def close(self) -> None:
        """Kill what still runs inside, remove the namespaces (their veths go with them) and the bridge."""
        for ns in self.namespaces:
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            _ip("netns", "del", ns, check=False)
        for port in self.ports:
            _ip("link", "del", port, check=False)
        if self.bridge:
            _ip("link", "del", self.bridge, check=False)
        self.namespaces.clear()
        self.ports.clear()

    def leftovers(self) -> list[str]:
        """Namespaces or links of this object still present (empty after :meth:`close`)."""
        left = [ns for ns in _ip("netns", "list").stdout.split() if ns.endswith(f"-{self.tag}")]
        links = _ip("-o", "link", "show").stdout
        left += [name for name in (self.bridge, *self.ports) if name and f" {name}:" in links
                 or f" {name}@" in links]
        return left
