"""Zenoh access control for refcart: users, roles, and the router's ``access_control`` section.

A refcart router authenticates every session by user name and password (zenoh's ``usrpwd``) and
lets each user do only what its role needs (zenoh ``access_control``, default deny).  Roles, for
the key layout of :mod:`wire.keys` under the prefix ``P``:

======== ====================================================== ===========================================
role     may write                                              may read
======== ====================================================== ===========================================
service  ``P/*/reference``                                      ``P/*/{pose,telemetry,status}``,
                                                                ``P/batch/*/telemetry``,
                                                                ``P/tracker/*/stats``, liveliness under
                                                                ``P/alive``, ``P/claim``, ``P/fleet``
tracker  ``P/*/{cmd,telemetry,status}``, ``P/tracker/T/stats``, ``P/*/{pose,reference,status}``, liveliness
         tokens ``P/alive/tracker/T``, ``P/claim/*/T``,          under ``P/alive``, ``P/claim``,
         ``P/fleet/member/T``; answers ``P/fleet/reference/*``  ``P/fleet``; asks ``P/fleet/reference/*``
         and ``P/tracker/T/goals``; ``P/batch/*/cmd``,           and ``P/tracker/*/goals``;
         ``P/batch/T/telemetry``                                ``P/batch/*/pose``
robot    ``P/R/pose`` and the token ``P/alive/robot/R``, for    ``P/R/cmd``; tokens ``P/alive/robot/R``,
         each of its robot ids R only; ``P/batch/S/pose`` for   ``P/claim/R/*``, ``P/alive/tracker/*``;
         each of its batch senders S                            ``P/batch/S/cmd``
viewer   nothing                                                ``P/*/{telemetry,pose,status}``,
                                                                ``P/batch/*/telemetry``, liveliness under
                                                                ``P/alive``
ros2-    ``N/**`` for each ROS namespace N it serves, nothing   ``N/**``
bridge   under ``P`` (zenoh-bridge-ros2dds)
ros2-    as a robot for its ids R, plus ``N/cmd_vel``           as a robot, plus ``N/odom``
adapter  (``refcart ros2 --transport bridge``)
======== ====================================================== ===========================================

(T is the tracker's id, ``*`` unless the user is restricted to given ids; N a ROS namespace without its
leading slash, ``robot7`` for ``/robot7``, as the bridge maps ``/robot7/odom`` to the key ``robot7/odom``;
S a multi-cart simulator's batch sender id, ``--id`` of ``refcart sim``.)  A pose batch names its carts
inside the payload, where the router cannot look: a robot user given batch senders is trusted for every
id its batches name, so batch senders belong to a simulator's user only (``refcart up`` gives its ``sim``
user the one sender ``UP_SIM_ID`` of :mod:`session.zsecrets`), never to a real robot's.
How a grant maps to zenoh messages and flows (the router's point of view: *ingress* from the user,
*egress* to it):

- write a key: ``put`` ingress; plus ``declare_subscriber`` egress on ``P/**`` (*discovery*), because
  a zenoh publisher sends nothing until the router has told it that a matching subscriber exists;
- read a key: ``declare_subscriber`` ingress and ``put`` egress.  A robot may *declare* a subscriber
  on ``P/*/cmd`` (the simulator serves several carts with one wildcard subscriber) but only the puts
  on its own ``P/R/cmd`` are let out to it;
- own a liveliness token: ``liveliness_token`` ingress;
- watch liveliness tokens: ``declare_liveliness_subscriber`` and ``liveliness_query`` ingress,
  ``liveliness_token`` egress;
- answer queries: ``declare_queryable`` ingress, ``query`` egress, ``reply`` ingress;
- ask queries: ``query`` ingress, ``reply`` egress, ``declare_queryable`` egress (discovery).

Anything not granted (``delete``, other keys, other messages) is dropped by the router.  The
tables are checked against the real router by ``tests/wire/test_acl.py``; ``docs/security.md``
explains the threat model.
"""

from __future__ import annotations

import os
import re
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from wire.keys import DEFAULT_PREFIX, validate_prefix, validate_robot_id

__all__ = ["Role", "User", "Grant", "role_grants", "access_control", "users_dictionary", "client_config",
           "router_auth", "new_password", "ROBOT_ID_GLOB", "PASSWORD_BYTES",
           "ROS2_CMD_TOPIC", "ROS2_ODOM_TOPIC"]

#: random bytes of a generated password (``secrets.token_urlsafe``: 43 characters)
PASSWORD_BYTES = 32
#: zenoh's sub-chunk wildcard, allowed in robot ids of a robot user (``sim-$*``: every id starting ``sim-``)
ROBOT_ID_GLOB = "$*"
_USER_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$")
#: a ROS namespace as a zenoh key (no leading slash): ``robot7``, ``site/robot7``
_ROS_NS_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
#: the ROS topics ``refcart ros2`` uses under each namespace (its defaults, pose source ``odom``)
ROS2_CMD_TOPIC = "cmd_vel"
ROS2_ODOM_TOPIC = "odom"


class Role(StrEnum):
    """What a Zenoh user of a refcart system is (see the module docstring for each role's rights)."""

    SERVICE = "service"
    TRACKER = "tracker"
    ROBOT = "robot"
    VIEWER = "viewer"
    ROS2_BRIDGE = "ros2-bridge"
    ROS2_ADAPTER = "ros2-adapter"


@dataclass(frozen=True)
class Grant:
    """Zenoh messages allowed on key expressions, per flow (the router's view).

    Attributes
    ----------
    ingress : tuple of str
        Messages the user may send to the router on ``key_exprs``.
    egress : tuple of str
        Messages the router may send to the user on ``key_exprs``.
    key_exprs : tuple of str
        Zenoh key expressions (a message is allowed when one of them *includes* its key).
    """

    ingress: tuple[str, ...]
    egress: tuple[str, ...]
    key_exprs: tuple[str, ...]


def _write(*keys: str) -> Grant:
    return Grant(("put",), (), keys)


def _read(*keys: str) -> Grant:
    return Grant(("declare_subscriber",), ("put",), keys)


def _own_tokens(*keys: str) -> Grant:
    return Grant(("liveliness_token",), (), keys)


def _watch_tokens(*keys: str) -> Grant:
    return Grant(("declare_liveliness_subscriber", "liveliness_query"), ("liveliness_token",), keys)


def _answer(*keys: str) -> Grant:
    return Grant(("declare_queryable", "reply"), ("query",), keys)


def _ask(*keys: str) -> Grant:
    return Grant(("query",), ("reply", "declare_queryable"), keys)


def _discover_subscribers(p: str) -> Grant:
    return Grant((), ("declare_subscriber",), (f"{p}/**",))


def _check_id(robot: str, field_name: str) -> str:
    """A robot/tracker id, or an id pattern with zenoh's ``$*`` sub-chunk wildcard (``sim-$*``)."""
    validate_robot_id(robot.replace(ROBOT_ID_GLOB, "x"), field_name)
    return robot


def _check_ros_namespace(ns: str, prefix: str) -> str:
    """A ROS namespace as a key (``robot7``), never inside the refcart prefix's first chunk."""
    if not _ROS_NS_RE.match(ns):
        raise ValueError(f"ROS namespace {ns!r}: name[/name...] without the leading slash (e.g. robot7)")
    if ns.split("/")[0] == prefix.split("/")[0]:
        raise ValueError(f"ROS namespace {ns!r} overlaps the refcart prefix {prefix!r}")
    return ns


@dataclass(frozen=True)
class User:
    """One Zenoh user of a refcart system.

    Attributes
    ----------
    name : str
        User name (``usrpwd`` user), 1-64 characters of ``[A-Za-z0-9_.-]``.
    role : Role
        What it may do.
    password : str
        Its password (no ``:`` at the start, no newline; generated ones are URL-safe base64).
    ids : tuple of str
        Robot role: the robot ids it serves (required, at least one; ``sim-$*`` patterns allowed).
        Tracker role: the tracker ids it may use (empty: any id).  ROS 2 adapter: as a robot.
        Ignored for the other roles.
    ros_namespaces : tuple of str
        ROS 2 bridge and adapter roles: the ROS namespaces served, as keys (``robot7``; required).
    batch_senders : tuple of str
        Robot role: the batch sender ids (``refcart sim --id``) whose pose batches it may publish and
        whose command batches it may read (a simulator's user only: see the module docstring).
    """

    name: str
    role: Role
    password: str = field(repr=False)
    ids: tuple[str, ...] = ()
    ros_namespaces: tuple[str, ...] = ()
    batch_senders: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not _USER_RE.match(self.name):
            raise ValueError(f"zenoh user name {self.name!r}: 1-64 characters of A-Z a-z 0-9 _ . -")
        pw = self.password
        if not pw or "\n" in pw or "\r" in pw or pw != pw.strip():
            raise ValueError(f"zenoh password of {self.name!r}: non-empty, one line, no surrounding blanks")
        object.__setattr__(self, "role", Role(self.role))
        object.__setattr__(self, "ids", tuple(_check_id(i, self.role.value) for i in self.ids))
        if self.role in (Role.ROBOT, Role.ROS2_ADAPTER) and not self.ids:
            raise ValueError(f"zenoh user {self.name!r}: a robot user needs its robot ids")
        object.__setattr__(self, "ros_namespaces", tuple(self.ros_namespaces))
        object.__setattr__(self, "batch_senders", tuple(validate_robot_id(b, "batch sender")
                                                        for b in self.batch_senders))
        if self.batch_senders and self.role is not Role.ROBOT:
            raise ValueError(f"zenoh user {self.name!r}: only a robot user has batch senders")
        if self.role in (Role.ROS2_BRIDGE, Role.ROS2_ADAPTER) and not self.ros_namespaces:
            raise ValueError(f"zenoh user {self.name!r}: a ROS 2 user needs its ROS namespaces")


def new_password() -> str:
    """A random password (:data:`PASSWORD_BYTES` bytes from :mod:`secrets`, URL-safe base64)."""
    return secrets.token_urlsafe(PASSWORD_BYTES)


def role_grants(role: Role | str, prefix: str = DEFAULT_PREFIX, ids: Sequence[str] = (),
                ros_namespaces: Sequence[str] = (), batch_senders: Sequence[str] = ()) -> list[Grant]:
    """The grants of ``role`` under ``prefix`` (the table of the module docstring).

    Parameters
    ----------
    role : Role
    prefix : str
        Key-expression prefix ``P``.
    ids : sequence of str
        Robot ids of a robot user (required for :attr:`Role.ROBOT` and :attr:`Role.ROS2_ADAPTER`); tracker
        ids of a tracker user (empty: any tracker id).
    ros_namespaces : sequence of str
        ROS namespaces as keys (``robot7``) of a ROS 2 bridge or adapter user (required for those).
    batch_senders : sequence of str
        Batch sender ids of a robot user (a simulator's): its ``P/batch/S/pose`` and ``P/batch/S/cmd``.

    Returns
    -------
    list of Grant
    """
    p = validate_prefix(prefix)
    role = Role(role)
    ids = tuple(_check_id(i, role.value) for i in ids)
    senders = tuple(validate_robot_id(b, "batch sender") for b in batch_senders)
    if senders and role is not Role.ROBOT:
        raise ValueError(f"a {role.value} user has no batch senders")
    nss = tuple(_check_ros_namespace(n, p) for n in ros_namespaces)
    if role in (Role.ROS2_BRIDGE, Role.ROS2_ADAPTER) and not nss:
        raise ValueError(f"a {role.value} user needs its ROS namespaces")
    if role is Role.ROS2_BRIDGE:
        return [_write(*(f"{n}/**" for n in nss)),
                Grant((), ("declare_subscriber",), tuple(f"{n}/**" for n in nss)),  # discovery
                _read(*(f"{n}/**" for n in nss))]
    if role is Role.ROS2_ADAPTER:
        return [*role_grants(Role.ROBOT, p, ids),
                _write(*(f"{n}/{ROS2_CMD_TOPIC}" for n in nss)),
                Grant((), ("declare_subscriber",), tuple(f"{n}/**" for n in nss)),  # discovery
                _read(*(f"{n}/{ROS2_ODOM_TOPIC}" for n in nss))]
    if role is Role.SERVICE:
        return [
            _write(f"{p}/*/reference"),
            _discover_subscribers(p),
            _read(f"{p}/*/pose", f"{p}/*/telemetry", f"{p}/*/status", f"{p}/tracker/*/stats",
                  f"{p}/batch/*/telemetry"),
            _watch_tokens(f"{p}/alive/**", f"{p}/claim/**", f"{p}/fleet/**"),
            _ask(f"{p}/tracker/*/goals"),
        ]
    if role is Role.TRACKER:
        tids = ids or ("*",)
        return [
            _write(f"{p}/*/cmd", f"{p}/*/telemetry", f"{p}/*/status",
                   *(f"{p}/tracker/{t}/stats" for t in tids),
                   f"{p}/batch/*/cmd", *(f"{p}/batch/{t}/telemetry" for t in tids)),
            _discover_subscribers(p),
            _read(f"{p}/*/pose", f"{p}/*/reference", f"{p}/*/status", f"{p}/batch/*/pose"),
            _own_tokens(*(k for t in tids for k in (f"{p}/alive/tracker/{t}", f"{p}/claim/*/{t}",
                                                    f"{p}/fleet/member/{t}", f"{p}/fleet/epoch/*/{t}/*"))),
            _watch_tokens(f"{p}/alive/**", f"{p}/claim/**", f"{p}/fleet/**"),
            _answer(f"{p}/fleet/reference/*", *(f"{p}/tracker/{t}/goals" for t in tids)),
            _ask(f"{p}/fleet/reference/*", f"{p}/tracker/*/goals"),  # catch-up, re-sync
        ]
    if role is Role.ROBOT:
        if not ids:
            raise ValueError("a robot user needs its robot ids")
        return [
            _write(*(f"{p}/{r}/pose" for r in ids)),
            _discover_subscribers(p),
            # the simulator declares one wildcard subscriber for all its carts; only its own cmd goes out
            Grant(("declare_subscriber",), (), (f"{p}/*/cmd",)),
            Grant((), ("put",), tuple(f"{p}/{r}/cmd" for r in ids)),
            *([_write(*(f"{p}/batch/{b}/pose" for b in senders)),
               _read(*(f"{p}/batch/{b}/cmd" for b in senders))] if senders else []),
            _own_tokens(*(f"{p}/alive/robot/{r}" for r in ids)),
            _watch_tokens(*(f"{p}/alive/robot/{r}" for r in ids), *(f"{p}/claim/{r}/*" for r in ids),
                          f"{p}/alive/tracker/*"),
        ]
    return [  # viewer
        _read(f"{p}/*/telemetry", f"{p}/*/pose", f"{p}/*/status", f"{p}/batch/*/telemetry"),
        _watch_tokens(f"{p}/alive/**"),
    ]


def access_control(users: Iterable[User], prefix: str = DEFAULT_PREFIX) -> dict[str, Any]:
    """The router's ``access_control`` section for ``users`` (default deny).

    Parameters
    ----------
    users : iterable of User
    prefix : str
        Key-expression prefix.

    Returns
    -------
    dict
        JSON-serialisable ``{enabled, default_permission, rules, subjects, policies}``.
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    seen: set[str] = set()
    for u in users:
        if u.name in seen:
            raise ValueError(f"zenoh user {u.name!r} given twice")
        seen.add(u.name)
        ids: list[str] = []
        for n, g in enumerate(role_grants(u.role, prefix, u.ids, u.ros_namespaces, u.batch_senders)):
            for flow, messages in (("ingress", g.ingress), ("egress", g.egress)):
                if messages:
                    rid = f"{u.name}-{n}-{flow}"
                    rules.append({"id": rid, "messages": list(messages), "flows": [flow],
                                  "permission": "allow", "key_exprs": list(g.key_exprs)})
                    ids.append(rid)
        subjects.append({"id": f"user-{u.name}", "usernames": [u.name]})
        policies.append({"id": f"policy-{u.name}", "rules": ids, "subjects": [f"user-{u.name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def users_dictionary(users: Iterable[User]) -> str:
    """zenoh's ``usrpwd`` dictionary file: one ``user:password`` line per user."""
    return "".join(f"{u.name}:{u.password}\n" for u in users)


def router_auth(dictionary_file: str | os.PathLike[str], users: Iterable[User],
                prefix: str = DEFAULT_PREFIX) -> dict[str, Any]:
    """Config insertions of an authenticating router (key path -> JSON value, for ``build_config``).

    Parameters
    ----------
    dictionary_file : path
        The users dictionary (:func:`users_dictionary`) as the router will read it.
    users : iterable of User
    prefix : str

    Returns
    -------
    dict
        ``{"transport/auth/usrpwd/dictionary_file": ..., "access_control": ...}``.
    """
    return {"transport/auth/usrpwd/dictionary_file": str(dictionary_file),
            "access_control": access_control(users, prefix)}


def client_config(endpoint: str, user: User) -> dict[str, Any]:
    """A client configuration for stock Zenoh tools and zenoh-python (``zenoh.Config.from_file``).

    Parameters
    ----------
    endpoint : str
        Router endpoint, ``tcp/host:port``.
    user : User

    Returns
    -------
    dict
        Client mode, the endpoint, multicast scouting off, the user's credentials.
    """
    return {"mode": "client", "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": user.name, "password": user.password}}}}

