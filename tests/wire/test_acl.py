"""Zenoh roles against the REAL router: what each role may do works, what it may not is dropped.

One authenticating router (``session.acl.router_auth``, built by ``session.zconf.build_config`` as
``refcart up`` does) and one client session per user, each opened with its generated password file
(``session.zsecrets``).  The *observer* is the router's own in-process session: it is not subject to the
access control, so it sees every message the router lets in.

- A forbidden put is followed, on the same session, by a permitted one (the *control*): the control
  arriving proves the link works, and a reliable link keeps the order, so the forbidden put would have
  arrived before it.  It must then stay absent for :data:`DENY_WINDOW` more.
- A forbidden read: the reader declares the forbidden subscriber, then a permitted one; a put on the
  permitted key reaching it proves the router processed both declarations.  A put on the forbidden
  key, seen by the observer (so it was sent and let in), must not reach the reader.
"""

from __future__ import annotations

import itertools
import json
import os
import stat
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from harness import ROOT, free_endpoint, wait_until
from session import acl, zconf, zsecrets

pytestmark = pytest.mark.process

P = "refcart"
ARRIVE_TIMEOUT = 10.0  # [s] a permitted message reaches its receiver (loaded 2-core machine)
DENY_WINDOW = 0.3  # [s] a forbidden message stays absent this long after its control arrived
BIND_ATTEMPTS = 5
_seq = itertools.count()


def token() -> str:
    return f"m{next(_seq)}-{os.getpid()}"


class Inbox:
    """Samples of one subscriber: (key, payload text, kind)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[str, str, str]] = []

    def __call__(self, sample: Any) -> None:
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_string(), str(sample.kind)))

    def has(self, key: str | None, payload: str) -> bool:
        with self._lock:
            return any((key is None or k == key) and p == payload for k, p, _ in self.items)


def absent_for(predicate, window: float, what: str) -> None:
    """``predicate`` stays false for ``window`` seconds (an absence has no earlier proof)."""
    try:
        wait_until(predicate, window, interval=0.02)
    except AssertionError:
        return
    raise AssertionError(f"{what} arrived although it is forbidden")


USERS = [
    ("service", acl.Role.SERVICE, ()),
    ("tracker", acl.Role.TRACKER, ()),
    ("sim", acl.Role.ROBOT, ("cart1", "cart2")),
    ("sim3", acl.Role.ROBOT, ("cart3",)),
    ("simc", acl.Role.ROBOT, ("sim-$*",)),  # the compose sims: any id starting with sim-
    ("viewer", acl.Role.VIEWER, ()),
]
#: the docker-compose ros2 profile's users: (name, role, robot ids, ROS namespaces as keys)
ROS_USERS = [
    ("ros2-bridge", acl.Role.ROS2_BRIDGE, (), ("robot7",)),
    ("ros2-adapter", acl.Role.ROS2_ADAPTER, ("cart7",), ("robot7",)),
]
#: key spaces outside the prefix the observer watches (the bridge's, and a namespace nobody serves)
ROS_SPACES = ("robot7/**", "robot8/**")


class System:
    def __init__(self, tmp: Path) -> None:
        import zenoh

        users = [acl.User(n, r, acl.new_password(), ids) for n, r, ids in USERS]
        users += [acl.User(n, r, acl.new_password(), ids, nss) for n, r, ids, nss in ROS_USERS]
        self.creds = zsecrets.write_credentials(tmp / "zenoh", users, "tcp/127.0.0.1:1")
        extra = acl.router_auth(self.creds.dictionary, users, P)
        last: Exception | None = None
        for _ in range(BIND_ATTEMPTS):
            self.endpoint = free_endpoint()
            try:
                self.router = zenoh.open(zconf.build_config(listen=[self.endpoint], mode="router", env={},
                                                            extra=extra))
                break
            except Exception as exc:  # noqa: BLE001 - zenoh.ZError: port taken meanwhile
                last = exc
        else:
            raise RuntimeError(f"cannot open the router: {last}")
        self.seen = Inbox()
        self._keep = [self.router.declare_subscriber(k, self.seen) for k in (f"{P}/**", *ROS_SPACES)]
        self.s = {n: self.open(n) for n, *_ in USERS + ROS_USERS}
        self.s["tracker2"] = self.open("tracker")  # another tracker (a session's own puts never leave it)

    def open(self, name: str, **kw: Any) -> Any:
        return zconf.open_session(connect=[self.endpoint], env={}, user=name,
                                  password_file=str(self.creds.password_file(name)), **kw)

    def close(self) -> None:
        for x in self._keep:
            x.undeclare()
        for s in self.s.values():
            s.close()
        self.router.close()


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory):
    sysm = System(tmp_path_factory.mktemp("acl"))
    yield sysm
    sysm.close()


# ------------------------------------------------------------------------------------------ writes

#: user -> a key it may put on (the control of its forbidden puts); the viewer has none
CONTROL = {"service": f"{P}/cart1/reference", "tracker": f"{P}/cart1/cmd", "sim": f"{P}/cart1/pose",
           "sim3": f"{P}/cart3/pose", "simc": f"{P}/sim-c0ffee/pose",
           "ros2-bridge": "robot7/odom", "ros2-adapter": f"{P}/cart7/pose"}

PERMITTED_PUTS = [
    # (writer, key, a permitted subscriber that must receive it, its subscription)
    ("service", f"{P}/cart1/reference", "tracker", f"{P}/*/reference"),
    ("tracker", f"{P}/cart1/cmd", "sim", f"{P}/*/cmd"),
    ("tracker", f"{P}/cart3/cmd", "sim3", f"{P}/*/cmd"),
    ("tracker", f"{P}/cart1/telemetry", "viewer", f"{P}/*/telemetry"),
    ("tracker", f"{P}/cart1/telemetry", "service", f"{P}/*/telemetry"),
    ("tracker", f"{P}/batch/t1/telemetry", "service", f"{P}/batch/*/telemetry"),
    ("tracker", f"{P}/cart1/status", "service", f"{P}/*/status"),
    ("tracker", f"{P}/cart1/status", "viewer", f"{P}/*/status"),
    ("tracker", f"{P}/tracker/t1/stats", "service", f"{P}/tracker/*/stats"),
    ("sim", f"{P}/cart1/pose", "tracker", f"{P}/*/pose"),
    ("sim", f"{P}/cart2/pose", "service", f"{P}/*/pose"),
    ("sim", f"{P}/cart2/pose", "viewer", f"{P}/*/pose"),
    ("sim3", f"{P}/cart3/pose", "tracker", f"{P}/*/pose"),
    ("simc", f"{P}/sim-c0ffee/pose", "tracker", f"{P}/*/pose"),
    # the ros2 profile: odometry bridge -> adapter, cmd_vel adapter -> bridge, the adapter is robot cart7
    ("ros2-bridge", "robot7/odom", "ros2-adapter", "robot7/odom"),
    ("ros2-adapter", "robot7/cmd_vel", "ros2-bridge", "robot7/**"),
    ("ros2-adapter", f"{P}/cart7/pose", "tracker", f"{P}/*/pose"),
    ("tracker", f"{P}/cart7/cmd", "ros2-adapter", f"{P}/cart7/cmd"),
]


@pytest.mark.parametrize("writer,key,reader,sub_key", PERMITTED_PUTS,
                         ids=[f"{w}->{k.split('/', 1)[1]}->{r}" for w, k, r, _ in PERMITTED_PUTS])
def test_permitted_put_reaches_a_permitted_subscriber(system: System, writer, key, reader, sub_key):
    inbox = Inbox()
    sub = system.s[reader].declare_subscriber(sub_key, inbox)
    try:
        # the subscription may take a moment to reach the router: keep putting until one arrives
        payload = token()

        def arrived() -> bool:
            system.s[writer].put(key, payload)
            return inbox.has(key, payload)

        wait_until(arrived, ARRIVE_TIMEOUT, interval=0.1, message=f"{writer}'s put on {key} at {reader}")
        # the router's own subscriber gets it too, not necessarily before the reader
        wait_until(lambda: system.seen.has(key, payload), ARRIVE_TIMEOUT, message=f"{key} at the router")
    finally:
        sub.undeclare()


def test_publisher_of_each_role_delivers(system: System):
    """Declared publishers (what the processes use) need the discovery grant: without it they send nothing."""
    inbox = Inbox()
    sub = system.s["service"].declare_subscriber(f"{P}/*/pose", inbox)
    pub = zconf.declare_publisher(system.s["sim"], f"{P}/cart1/pose", "pose")
    try:
        payload = token()

        def arrived() -> bool:
            pub.put(payload)
            return inbox.has(f"{P}/cart1/pose", payload)

        wait_until(arrived, ARRIVE_TIMEOUT, interval=0.1, message="the sim's declared pose publisher")
    finally:
        pub.undeclare()
        sub.undeclare()


@pytest.mark.parametrize("writer,key,reader", [("ros2-bridge", "robot7/odom", "ros2-adapter"),
                                               ("ros2-adapter", "robot7/cmd_vel", "ros2-bridge")])
def test_declared_publishers_of_the_ros2_profile_deliver(system: System, writer, key, reader):
    """The bridge's odometry route and the adapter's cmd_vel publisher need their discovery grant."""
    inbox = Inbox()
    sub = system.s[reader].declare_subscriber(key, inbox)
    pub = system.s[writer].declare_publisher(key)
    try:
        payload = token()

        def arrived() -> bool:
            pub.put(payload)
            return inbox.has(key, payload)

        wait_until(arrived, ARRIVE_TIMEOUT, interval=0.1, message=f"{writer}'s declared publisher on {key}")
    finally:
        pub.undeclare()
        sub.undeclare()


FORBIDDEN_PUTS = [
    ("service", f"{P}/cart1/cmd"), ("service", f"{P}/cart1/pose"), ("service", f"{P}/cart1/status"),
    ("service", f"{P}/cart1/telemetry"), ("service", "elsewhere/x"),
    ("tracker", f"{P}/cart1/reference"), ("tracker", f"{P}/cart1/pose"),
    ("sim", f"{P}/cart3/pose"), ("sim", f"{P}/cart1/cmd"), ("sim", f"{P}/cart1/reference"),
    ("sim", f"{P}/cart1/status"), ("sim", f"{P}/cart1/telemetry"), ("sim", f"{P}/tracker/t1/stats"),
    ("sim3", f"{P}/cart1/pose"), ("simc", f"{P}/cart1/pose"),
    ("viewer", f"{P}/cart1/reference"), ("viewer", f"{P}/cart1/cmd"), ("viewer", f"{P}/cart1/pose"),
    ("viewer", f"{P}/cart1/telemetry"), ("viewer", f"{P}/cart1/status"),
    ("ros2-bridge", "robot8/odom"), ("ros2-bridge", f"{P}/cart7/pose"), ("ros2-bridge", f"{P}/cart7/cmd"),
    ("ros2-adapter", "robot7/odom"), ("ros2-adapter", "robot8/cmd_vel"), ("ros2-adapter", "robot7/scan"),
    ("ros2-adapter", f"{P}/cart1/pose"), ("ros2-adapter", f"{P}/cart7/cmd"),
    ("sim", "robot7/cmd_vel"), ("tracker", "robot7/cmd_vel"),
]


@pytest.mark.parametrize("writer,key", FORBIDDEN_PUTS, ids=[f"{w}->{k}" for w, k in FORBIDDEN_PUTS])
def test_forbidden_put_is_dropped(system: System, writer, key):
    bad, good = token(), token()
    system.s[writer].put(key, bad)
    # control: a permitted put sent right after, on the same session if the role has one
    ctl_writer = writer if writer in CONTROL else "service"
    system.s[ctl_writer].put(CONTROL[ctl_writer], good)
    wait_until(lambda: system.seen.has(CONTROL[ctl_writer], good), ARRIVE_TIMEOUT,
               message=f"the control put of {ctl_writer}")
    absent_for(lambda: system.seen.has(key, bad), DENY_WINDOW, f"{writer}'s put on {key}")


def test_delete_is_dropped(system: System):
    bad, good = token(), token()
    system.s["service"].delete(f"{P}/cart1/reference", attachment=bad)
    system.s["service"].put(CONTROL["service"], good)
    wait_until(lambda: system.seen.has(CONTROL["service"], good), ARRIVE_TIMEOUT, message="control put")
    absent_for(lambda: any("DELETE" in kind for _, _, kind in system.seen.items), DENY_WINDOW, "a delete")


# ------------------------------------------------------------------------------------------- reads

#: user -> (a key it may subscribe to, a user that may put on it, the key put)
READ_CONTROL = {"viewer": (f"{P}/*/telemetry", "tracker", f"{P}/cart1/telemetry"),
                "sim": (f"{P}/*/cmd", "tracker", f"{P}/cart1/cmd"),
                "service": (f"{P}/*/telemetry", "tracker", f"{P}/cart1/telemetry"),
                "tracker": (f"{P}/*/pose", "sim", f"{P}/cart1/pose"),
                "ros2-adapter": ("robot7/odom", "ros2-bridge", "robot7/odom"),
                "ros2-bridge": ("robot7/cmd_vel", "ros2-adapter", "robot7/cmd_vel")}

FORBIDDEN_READS = [
    # (reader, its subscription, writer, key put)
    ("viewer", f"{P}/*/reference", "service", f"{P}/cart1/reference"),
    ("viewer", f"{P}/*/cmd", "tracker", f"{P}/cart1/cmd"),
    ("viewer", f"{P}/**", "service", f"{P}/cart1/reference"),
    ("viewer", f"{P}/tracker/*/stats", "tracker", f"{P}/tracker/t1/stats"),
    ("sim", f"{P}/*/cmd", "tracker", f"{P}/cart3/cmd"),  # another robot's cmd, on its own wildcard
    ("sim", f"{P}/cart3/cmd", "tracker", f"{P}/cart3/cmd"),
    ("sim", f"{P}/*/reference", "service", f"{P}/cart1/reference"),
    ("sim", f"{P}/*/pose", "sim3", f"{P}/cart3/pose"),
    ("service", f"{P}/*/cmd", "tracker", f"{P}/cart1/cmd"),
    ("tracker", f"{P}/*/telemetry", "tracker2", f"{P}/cart1/telemetry"),
    ("ros2-adapter", "robot7/**", "ros2-bridge", "robot7/scan"),  # only odom of its namespace
    ("ros2-adapter", f"{P}/*/cmd", "tracker", f"{P}/cart1/cmd"),  # another robot's cmd
    ("ros2-bridge", f"{P}/**", "tracker", f"{P}/cart7/cmd"),  # nothing of refcart's keys
    ("viewer", "robot7/**", "ros2-bridge", "robot7/odom"),  # nor does anyone else read ROS topics
    ("tracker", "robot7/odom", "ros2-bridge", "robot7/odom"),
]


@pytest.mark.parametrize("reader,sub_key,writer,key", FORBIDDEN_READS,
                         ids=[f"{r}<-{k}" for r, _, _, k in FORBIDDEN_READS])
def test_forbidden_read_is_dropped(system: System, reader, sub_key, writer, key):
    denied, control = Inbox(), Inbox()
    ctl_sub_key, ctl_writer, ctl_key = READ_CONTROL[reader]
    subs = [system.s[reader].declare_subscriber(sub_key, denied),
            system.s[reader].declare_subscriber(ctl_sub_key, control)]
    try:
        good = token()

        def control_arrived() -> bool:
            system.s[ctl_writer].put(ctl_key, good)
            return control.has(ctl_key, good)

        wait_until(control_arrived, ARRIVE_TIMEOUT, interval=0.1, message=f"{reader}'s control read")
        bad = token()
        system.s[writer].put(key, bad)
        wait_until(lambda: system.seen.has(key, bad), ARRIVE_TIMEOUT, message=f"{writer}'s put at the router")
        absent_for(lambda: denied.has(key, bad), DENY_WINDOW, f"{key} at {reader}")
        assert not denied.has(None, bad)
    finally:
        for s in subs:
            s.undeclare()


def test_robot_gets_its_own_cmd_and_no_other(system: System):
    """The wildcard cmd subscriber of a multi-cart sim: cart1 and cart2 reach it, cart3 only the other sim."""
    inboxes = {n: Inbox() for n in ("sim", "sim3")}
    subs = [system.s[n].declare_subscriber(f"{P}/*/cmd", inboxes[n]) for n in inboxes]
    try:
        marks = {r: token() for r in ("cart1", "cart2", "cart3")}

        def all_arrived() -> bool:
            for r, m in marks.items():
                system.s["tracker"].put(f"{P}/{r}/cmd", m)
            return (inboxes["sim"].has(f"{P}/cart1/cmd", marks["cart1"])
                    and inboxes["sim"].has(f"{P}/cart2/cmd", marks["cart2"])
                    and inboxes["sim3"].has(f"{P}/cart3/cmd", marks["cart3"]))

        wait_until(all_arrived, ARRIVE_TIMEOUT, interval=0.1, message="each robot's own cmd")
        assert not any(k.endswith("/cart3/cmd") for k, _, _ in inboxes["sim"].items)
        assert not any(not k.endswith("/cart3/cmd") for k, _, _ in inboxes["sim3"].items)
    finally:
        for s in subs:
            s.undeclare()


# -------------------------------------------------------------------------------------- liveliness

def _router_tokens(system: System) -> set[str]:
    return {str(r.ok.key_expr) for r in system.router.liveliness().get(f"{P}/**", timeout=1.0) if r.ok}


def test_tokens_of_each_role(system: System):
    allowed = [("sim", f"{P}/alive/robot/cart1"), ("sim", f"{P}/alive/robot/cart2"),
               ("tracker", f"{P}/alive/tracker/t1"), ("tracker", f"{P}/claim/cart1/t1"),
               ("tracker", f"{P}/fleet/member/t1")]
    denied = [("sim", f"{P}/alive/robot/cart3"), ("sim", f"{P}/alive/tracker/fake"),
              ("sim", f"{P}/claim/cart1/fake"), ("service", f"{P}/alive/robot/cart9"),
              ("tracker", f"{P}/alive/robot/cart9"), ("viewer", f"{P}/alive/robot/cart9"),
              ("viewer", f"{P}/alive/tracker/fake")]
    # denied first: the allowed tokens of the same sessions, declared after them, are the controls
    toks = [system.s[u].liveliness().declare_token(k) for u, k in denied + allowed]
    try:
        want = {k for _, k in allowed}
        wait_until(lambda: want <= _router_tokens(system), ARRIVE_TIMEOUT, message=f"tokens {want}")
        # the service's history liveliness subscriber (as service.robots.bridge) sees them too
        live = Inbox()
        sub = system.s["service"].liveliness().declare_subscriber(f"{P}/alive/**", live, history=True)
        try:
            wait_until(lambda: live.has(f"{P}/alive/robot/cart1", ""), ARRIVE_TIMEOUT, message="history")
        finally:
            sub.undeclare()
        # the viewer's link works (it reads tokens) although its own token is refused
        seen = {str(r.ok.key_expr) for r in system.s["viewer"].liveliness().get(f"{P}/alive/**", timeout=2.0)
                if r.ok}
        assert f"{P}/alive/robot/cart1" in seen and f"{P}/alive/tracker/t1" in seen, seen
        absent_for(lambda: _router_tokens(system) & {k for _, k in denied}, DENY_WINDOW, "a forbidden token")
    finally:
        for t in toks:
            t.undeclare()


def test_robot_reads_only_its_own_liveliness_and_the_trackers(system: System):
    toks = [system.s["sim3"].liveliness().declare_token(f"{P}/alive/robot/cart3"),
            system.s["tracker"].liveliness().declare_token(f"{P}/alive/tracker/t2"),
            system.s["sim"].liveliness().declare_token(f"{P}/alive/robot/cart1")]
    try:
        wait_until(lambda: {f"{P}/alive/robot/cart3", f"{P}/alive/tracker/t2"} <= _router_tokens(system),
                   ARRIVE_TIMEOUT, message="tokens")

        def sim_sees() -> set[str]:
            out = set()
            for key in (f"{P}/alive/tracker/*", f"{P}/alive/robot/cart1"):
                replies = system.s["sim"].liveliness().get(key, timeout=1.0)
                out |= {str(r.ok.key_expr) for r in replies if r.ok}
            return out

        want = {f"{P}/alive/tracker/t2", f"{P}/alive/robot/cart1"}
        got = wait_until(lambda: (s := sim_sees()) >= want and s, ARRIVE_TIMEOUT,
                         message="the sim's own liveliness reads")
        assert f"{P}/alive/robot/cart3" not in got
        other = [r for r in system.s["sim"].liveliness().get(f"{P}/alive/robot/cart3", timeout=1.0) if r.ok]
        assert other == []  # another robot's token: the query is refused
    finally:
        for t in toks:
            t.undeclare()


# ----------------------------------------------------------------------------------------- queries

def test_fleet_queries_between_trackers_only(system: System):
    def answer(name: str):
        return lambda q: q.reply(f"{P}/fleet/reference/cart1", name)

    forger = system.open("sim")  # its own session: a session answers its own queries locally
    qs = [system.s["tracker"].declare_queryable(f"{P}/fleet/reference/*", answer("tracker")),
          forger.declare_queryable(f"{P}/fleet/reference/*", answer("forged-by-sim"))]
    other = system.open("tracker")  # a second tracker of the fleet
    try:
        def answers(session: Any) -> list[str]:
            return sorted(r.ok.payload.to_string() for r in session.get(f"{P}/fleet/reference/*", timeout=1.0)
                          if r.ok)

        wait_until(lambda: answers(other) == ["tracker"], ARRIVE_TIMEOUT,
                   message=lambda: f"the tracker's answer alone, got {answers(other)}")
        for name in ("viewer", "sim", "service"):
            assert answers(system.s[name]) == [], name
    finally:
        for q in qs:
            q.undeclare()
        other.close()
        forger.close()


# ---------------------------------------------------------------------------------- authentication

def test_wrong_password_unknown_user_or_no_credentials_are_refused(system: System, tmp_path: Path):
    wrong = tmp_path / "wrong.password"
    wrong.write_text("not-the-password\n")
    for kw in ({"user": "viewer", "password_file": str(wrong)},
               {"user": "intruder", "password_file": str(wrong)},
               {"user": "sim", "password_file": str(system.creds.password_file("viewer"))},
               {}):
        with pytest.raises(zconf.ZConfError, match="cannot open zenoh session"):
            zconf.open_session(connect=[system.endpoint], env={}, **kw)
    # positive control: the right password opens, through the environment as refcart up's children do
    env = system.creds.child_env("viewer", {})
    s = zconf.open_session(connect=[system.endpoint], env=env)
    try:
        assert s.info.zid() is not None
    finally:
        s.close()


def test_stock_client_config_of_a_user_connects_and_reads(system: System):
    """The generated <user>.json5 as zenoh.Config.from_file reads it (what stock tools use)."""
    import zenoh

    text = system.creds.client_config_file("viewer").read_text()
    conf = json.loads("".join(line for line in text.splitlines(True) if not line.startswith("//")))
    conf["connect"]["endpoints"] = [system.endpoint]
    f = system.creds.directory / "viewer-here.json5"
    f.write_text(json.dumps(conf))
    s = zenoh.open(zenoh.Config.from_file(str(f)))
    inbox = Inbox()
    sub = s.declare_subscriber(f"{P}/*/telemetry", inbox)
    try:
        m = token()

        def arrived() -> bool:
            system.s["tracker"].put(f"{P}/cart2/telemetry", m)
            return inbox.has(f"{P}/cart2/telemetry", m)

        wait_until(arrived, ARRIVE_TIMEOUT, interval=0.1, message="telemetry through the client config")
    finally:
        sub.undeclare()
        s.close()


# ---------------------------------------------------------------------------- configuration pieces

def test_credentials_precedence_and_errors(tmp_path: Path):
    f = tmp_path / "pw"
    f.write_text("from-file\n")
    g = tmp_path / "pw2"
    g.write_text("from-env-file")
    env = {"REFCART_ZENOH_USER": "u", "REFCART_ZENOH_PASSWORD": "from-env",
           "REFCART_ZENOH_PASSWORD_FILE": str(g)}
    assert zconf.credentials(env={}) is None
    assert zconf.credentials(env={"REFCART_ZENOH_USER": "u", "REFCART_ZENOH_PASSWORD": "p"}) == ("u", "p")
    assert zconf.credentials(env=env) == ("u", "from-env-file")
    assert zconf.credentials("v", str(f), env=env) == ("v", "from-file")
    with pytest.raises(zconf.ZConfError, match="no password"):
        zconf.credentials("u", env={})
    with pytest.raises(zconf.ZConfError, match="no user"):
        zconf.credentials(env={"REFCART_ZENOH_PASSWORD": "p"})
    with pytest.raises(zconf.ZConfError, match="cannot read"):
        zconf.credentials("u", str(tmp_path / "missing"), env={})
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(zconf.ZConfError, match="empty"):
        zconf.credentials("u", str(tmp_path / "empty"), env={})
    c = zconf.build_config(connect=["tcp/127.0.0.1:1"], env={"REFCART_ZENOH_USER": "u",
                                                             "REFCART_ZENOH_PASSWORD": "p"})
    assert json.loads(c.get_json("transport/auth/usrpwd/user")) == "u"
    assert json.loads(zconf.build_config(connect=["tcp/127.0.0.1:1"], env={}).get_json(
        "transport/auth/usrpwd/user")) is None


def test_cli_flags_carry_a_user_and_a_password_file_never_a_password():
    import argparse

    p = zconf.add_zenoh_args(argparse.ArgumentParser())
    a = p.parse_args(["--zenoh-user", "viewer", "--zenoh-password-file", "/x/viewer.password"])
    s = zconf.setup_from_args(a)
    assert (s.user, s.password_file) == ("viewer", "/x/viewer.password")
    # no flag takes a password: argparse reads --zenoh-password as an abbreviation of the file flag
    a = p.parse_args(["--zenoh-user", "viewer", "--zenoh-password", "not-a-file"])
    s = zconf.setup_from_args(a)
    assert s.password_file == "not-a-file"
    with pytest.raises(zconf.ZConfError, match="cannot read the zenoh password file"):
        zconf.credentials(s.user, s.password_file, env={})


def test_users_and_rules_are_validated():
    with pytest.raises(ValueError, match="robot ids"):
        acl.User("r", acl.Role.ROBOT, "pw")
    with pytest.raises(ValueError, match="user name"):
        acl.User("bad name", acl.Role.VIEWER, "pw")
    with pytest.raises(ValueError, match="password"):
        acl.User("v", acl.Role.VIEWER, "pw\nevil:pw")
    with pytest.raises(ValueError, match="not a valid id"):
        acl.User("r", acl.Role.ROBOT, "pw", ("cart/1",))
    with pytest.raises(ValueError, match="ROS namespaces"):
        acl.User("b", acl.Role.ROS2_BRIDGE, "pw")
    with pytest.raises(ValueError, match="robot ids"):
        acl.User("a", acl.Role.ROS2_ADAPTER, "pw", (), ("robot7",))
    for bad_ns in ("/robot7", "robot7/**", "robot 7", P):  # a key, no wildcard, never the refcart prefix
        with pytest.raises(ValueError, match="ROS namespace"):
            acl.access_control([acl.User("b", acl.Role.ROS2_BRIDGE, "pw", (), (bad_ns,))], P)
    ac_ros = acl.access_control([acl.User("b", acl.Role.ROS2_BRIDGE, "pw", (), ("robot7",))], P)
    assert {k for r in ac_ros["rules"] for k in r["key_exprs"]} == {"robot7/**"}
    with pytest.raises(ValueError, match="twice"):
        acl.access_control([acl.User("v", "viewer", "a"), acl.User("v", "viewer", "b")])
    ac = acl.access_control([acl.User(n, r, "pw", ids) for n, r, ids in USERS])
    assert ac["enabled"] is True and ac["default_permission"] == "deny"
    assert len({r["id"] for r in ac["rules"]}) == len(ac["rules"])
    assert {p["subjects"][0] for p in ac["policies"]} == {f"user-{n}" for n, _, _ in USERS}
    viewer_rules = [r for r in ac["rules"] if r["id"].startswith("viewer-")]
    assert not any("put" in r["messages"] and "ingress" in r["flows"] for r in viewer_rules)
    assert len(acl.new_password()) >= 40 and acl.new_password() != acl.new_password()


def test_credential_files_are_private(tmp_path: Path):
    users = [acl.User(n, r, acl.new_password(), ids) for n, r, ids in USERS]
    creds = zsecrets.write_credentials(tmp_path / "z", users, "tcp/127.0.0.1:7447")
    assert stat.S_IMODE(creds.directory.stat().st_mode) == 0o700
    files = sorted(creds.directory.iterdir())
    assert len(files) == 1 + 2 * len(users)
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    lines = creds.dictionary.read_text().splitlines()
    assert lines == [f"{u.name}:{u.password}" for u in users]
    assert creds.password_file("viewer").read_text().strip() == creds.users["viewer"].password
    env = creds.child_env("sim", {"REFCART_ZENOH_PASSWORD": "leak", "PATH": "/bin"})
    assert env["REFCART_ZENOH_USER"] == "sim" and "REFCART_ZENOH_PASSWORD" not in env
    assert env["REFCART_ZENOH_PASSWORD_FILE"] == str(creds.password_file("sim").resolve())


def test_compose_secrets_generator(tmp_path: Path):
    import zenoh

    out = tmp_path / "compose-zenoh"
    cmd = [sys.executable, "-m", "session.zsecrets", "compose", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    for f in out.iterdir():  # readable by the image's user through a bind mount, inside a 0700 directory
        assert stat.S_IMODE(f.stat().st_mode) == 0o644, f
    conf = zenoh.Config.from_file(str(out / "router.json5"))  # zenohd's own parser accepts it
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == "/run/secrets/zenoh-users"
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    sims = [r for r in json.loads(conf.get_json("access_control/rules")) if r["id"].startswith("sim-")]
    assert f"{P}/sim-$*/pose" in sims[0]["key_exprs"]
    first = (out / "users.txt").read_text()
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert again.returncode == 1 and "--rotate" in again.stderr
    assert (out / "users.txt").read_text() == first
    rotated = subprocess.run([*cmd, "--rotate"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert rotated.returncode == 0 and (out / "users.txt").read_text() != first
