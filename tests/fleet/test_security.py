"""The example Zenoh security configs (examples/zenoh/) in real sessions and a real router process.

Certificates are generated for the test by examples/zenoh/make-test-certs.sh (openssl) in a
temporary directory; nothing secret is committed.  Shown: a client with the credentials and the
CA talks through the TLS router; without credentials, with a wrong password, over plain TCP or
without trusting the CA it cannot even open a session; an authenticated read-only user receives
telemetry but its commands never reach the fleet; two routers join over TLS (multi-host).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from harness import ROOT, free_port
from session.zconf import build_config

pytestmark = pytest.mark.system

EXAMPLES = ROOT / "examples" / "zenoh"
DELIVERY_WAIT = 1.0  # [s] generous for loopback


@pytest.fixture
def secure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working directory with the example configs, users file and freshly generated certs."""
    assert shutil.which("openssl"), "openssl is required to generate the test certificates"
    for f in ("router.json5", "client.json5", "viewer.json5", "users.txt"):
        shutil.copy(EXAMPLES / f, tmp_path / f)
    subprocess.run(["sh", str(EXAMPLES / "make-test-certs.sh"), "certs"], cwd=tmp_path, check=True,
                   capture_output=True, timeout=60)
    assert (tmp_path / "certs" / "router.pem").exists()
    monkeypatch.chdir(tmp_path)  # relative paths of the configs
    return tmp_path


def _router(procs, cwd: Path, name: str, listen: str, connect: str | None = None):
    args = ["-m", "session.router", "--zenoh-config", "router.json5", "--listen", listen]
    if connect:
        args += ["--connect", connect]
    p = procs.python(name, *args, cwd=cwd)
    p.wait_ready("ready ")
    return p


def _variant(src: str, dst: str, sub: tuple[str, str]) -> str:
    text = Path(src).read_text()
    new = re.sub(sub[0], sub[1], text)
    assert new != text, f"pattern {sub[0]!r} not found in {src}"
    Path(dst).write_text(new)
    return dst


def _open(config_file: str, endpoint: str):
    return zenoh.open(build_config(connect=[endpoint], config_file=config_file))


class Inbox:
    def __init__(self, session, key: str):
        self.items: list[tuple[str, str]] = []
        self.sub = session.declare_subscriber(key, lambda s: self.items.append(
            (str(s.key_expr), s.payload.to_string())))

    def wait(self, n: int = 1, timeout: float = DELIVERY_WAIT) -> list[tuple[str, str]]:
        t_end = time.monotonic() + timeout
        while len(self.items) < n and time.monotonic() < t_end:
            time.sleep(0.02)
        return list(self.items)


def test_tls_auth_and_access_control(secure: Path, procs) -> None:
    port = free_port()
    ep = f"tls/localhost:{port}"
    _router(procs, secure, "router", ep)

    # --- with the credentials and the CA: data, liveliness and queries go through
    a = _open("client.json5", ep)
    b = _open("client.json5", ep)
    try:
        inbox = Inbox(b, "refcart/*/cmd")
        alive = []
        b.liveliness().declare_subscriber("refcart/alive/tracker/*", lambda s: alive.append(str(s.key_expr)))
        time.sleep(0.3)
        token = a.liveliness().declare_token("refcart/alive/tracker/t1")
        a.put("refcart/cart1/cmd", json.dumps({"from": "a"}))
        got = inbox.wait(1)
        assert got == [("refcart/cart1/cmd", '{"from": "a"}')]
        t_end = time.monotonic() + DELIVERY_WAIT
        while not alive and time.monotonic() < t_end:
            time.sleep(0.02)
        assert alive == ["refcart/alive/tracker/t1"]
        token.undeclare()

        # --- without credentials, with a wrong password, over plain TCP, without the CA: no session
        no_auth = _variant("client.json5", "noauth.json5", (r"\n\s*auth: \{[^\n]*\n", "\n"))
        wrong = _variant("client.json5", "wrong.json5", (r"tracker-example-password", "guess"))
        no_ca = _variant("client.json5", "noca.json5", (r"tls: \{ root_ca_certificate: [^}]*\}", "tls: {}"))
        attempts = {
            "no credentials": (no_auth, ep),
            "wrong password": (wrong, ep),
            "plain tcp": ("client.json5", f"tcp/127.0.0.1:{port}"),
            "untrusted certificate": (no_ca, ep),
        }
        for what, (conf, endpoint) in attempts.items():
            with pytest.raises(zenoh.ZError):
                s = _open(conf, endpoint)
                s.close()  # pragma: no cover - reached only if the router let it in
                pytest.fail(f"{what}: a session was opened")
        assert inbox.wait(2, timeout=0.3) == got  # nothing else arrived

        # --- authenticated read-only user: receives telemetry, its commands are dropped by the router
        v = _open("viewer.json5", ep)
        try:
            tel = Inbox(v, "refcart/*/telemetry")
            cmds_seen_by_viewer = Inbox(v, "refcart/*/cmd")
            time.sleep(0.3)
            a.put("refcart/cart1/telemetry", json.dumps({"from": "a"}))
            a.put("refcart/cart1/cmd", json.dumps({"from": "a", "n": 2}))
            v.put("refcart/cart1/cmd", json.dumps({"from": "viewer"}))
            assert ("refcart/cart1/telemetry", '{"from": "a"}') in tel.wait(1)
            fleet_got = inbox.wait(3, timeout=DELIVERY_WAIT)
            assert ("refcart/cart1/cmd", '{"from": "a", "n": 2}') in fleet_got
            assert all("viewer" not in payload for _, payload in fleet_got), fleet_got
            # the viewer's own subscription to commands gets nothing from the fleet
            assert [p for _, p in cmds_seen_by_viewer.items if '"a"' in p] == []
        finally:
            v.close()
    finally:
        a.close()
        b.close()


def test_two_routers_over_tls(secure: Path, procs) -> None:
    """Multi-host layout: a router per host, joined over TLS with the routers' own credentials."""
    ep_a, ep_b = f"tls/localhost:{free_port()}", f"tls/localhost:{free_port()}"
    _router(procs, secure, "router-a", ep_a)
    _router(procs, secure, "router-b", ep_b, connect=ep_a)
    on_a = _open("client.json5", ep_a)
    on_b = _open("client.json5", ep_b)
    try:
        inbox = Inbox(on_b, "refcart/*/pose")
        t_end = time.monotonic() + 10.0
        while not inbox.items and time.monotonic() < t_end:  # routes settle after the routers link
            on_a.put("refcart/cart1/pose", "p")
            time.sleep(0.1)
        assert inbox.items and inbox.items[0] == ("refcart/cart1/pose", "p")
    finally:
        on_a.close()
        on_b.close()
