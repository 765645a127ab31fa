"""The one helper that builds the ``zenoh.Config`` (and opens the session) for every refcart process.

Sources, in order (later ones win):

1. ``--zenoh-config FILE``, else the file named by the ``ZENOH_CONFIG`` environment variable, else
   zenoh's defaults;
2. ``--mode``, ``--connect ENDPOINT`` and ``--listen ENDPOINT`` (both repeatable);
3. multicast scouting is switched off unless the configuration file explicitly enables it
   (TCP endpoints only, as in containers).

Embedded default (no endpoint from flags or file): the first refcart process on the machine becomes
the hub — a zenoh *router* listening on ``tcp/127.0.0.1:7447`` (:data:`DEFAULT_ENDPOINT`) — and every
later process is a *client* connecting to it.  No external ``zenohd`` is needed.  Which role a process
takes is decided by probing the port; if two processes race for it, the loser falls back to client.

``REFCART_ZENOH_ENDPOINT`` replaces :data:`DEFAULT_ENDPOINT` for the embedded default (e.g. to run
two independent systems on one machine).

Credentials (zenoh ``usrpwd``, for a router that authenticates, such as the one ``refcart up`` hosts;
see ``docs/security.md``): ``--zenoh-user`` (else ``$REFCART_ZENOH_USER``) and a password read from
``--zenoh-password-file`` (else ``$REFCART_ZENOH_PASSWORD_FILE``, else ``$REFCART_ZENOH_PASSWORD``).
There is deliberately no password flag: the command line of a process is visible to every user.

Mode when endpoints are given and ``--mode`` is not: ``router`` if the process listens, ``client``
otherwise (star topology through the listening process).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from wire.keys import DEFAULT_PREFIX, Keys, validate_prefix
from wire.qos import QOS

__all__ = [
    "DEFAULT_ENDPOINT",
    "embedded_endpoint",
    "ZenohSetup",
    "ZConfError",
    "add_zenoh_args",
    "setup_from_args",
    "build_config",
    "open_session",
    "declare_publisher",
    "publisher_options",
    "keys_from_args",
    "credentials",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")
ENV_CONFIG = "ZENOH_CONFIG"
ENV_PREFIX = "REFCART_PREFIX"
ENV_ENDPOINT = "REFCART_ZENOH_ENDPOINT"
ENV_USER = "REFCART_ZENOH_USER"
ENV_PASSWORD = "REFCART_ZENOH_PASSWORD"
ENV_PASSWORD_FILE = "REFCART_ZENOH_PASSWORD_FILE"
#: every environment variable that carries credentials (``refcart up`` sets them per child)
CREDENTIAL_ENV = (ENV_USER, ENV_PASSWORD, ENV_PASSWORD_FILE)
#: transmission queue depth per priority [batches of 64 KiB] (zenoh default: 2)
TX_QUEUE_SIZE = {p: 16 for p in ("control", "real_time", "interactive_high", "interactive_low", "data_high",
                                 "data", "data_low", "background")}
#: [us] how long a DROP put waits for room in a full queue before dropping (zenoh default: 1000)
WAIT_BEFORE_DROP_US = 100
#: [ms] a client cut off from its router tries to connect again every this long, without backing off
#: (zenoh default: 1000 ms growing to 4000 ms, so that a router back 1.6 s after it went was reached
#: only 7 s after, past the trackers' hold_grace of 3 s: every held goal failed POSE_STALE)
RECONNECT_PERIOD_MS = 250


def embedded_endpoint(env: Mapping[str, str] | None = None) -> str:
    """Endpoint of the embedded default: ``$REFCART_ZENOH_ENDPOINT`` or :data:`DEFAULT_ENDPOINT`."""
    env = os.environ if env is None else env
    return _check_endpoint(env.get(ENV_ENDPOINT) or DEFAULT_ENDPOINT)


class ZConfError(RuntimeError):
    """A Zenoh set-up problem (bad endpoint, unreadable config file, no router reachable)."""


@dataclass
class ZenohSetup:
    """Everything needed to open a session: the resolved flags (see :func:`build_config`)."""

    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config_file: str | None = None
    mode: str | None = None
    prefix: str = DEFAULT_PREFIX
    user: str | None = None
    password_file: str | None = None
    #: config insertions applied last, key path -> JSON value (e.g. a router's ``access_control``)
    extra: dict[str, Any] = field(default_factory=dict)


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--connect``, ``--listen``, ``--zenoh-config``, ``--mode`` and ``--prefix`` to ``parser``."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/10.0.0.5:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help=f"zenoh JSON5 config file (default: ${ENV_CONFIG} if set)")
    g.add_argument("--mode", choices=MODES, default=None,
                   help="zenoh mode (default: router if listening, else client; embedded default: "
                        f"router on {DEFAULT_ENDPOINT} if free, else client of it)")
    g.add_argument("--prefix", default=os.environ.get(ENV_PREFIX, DEFAULT_PREFIX),
                   help=f"key-expression prefix (default: ${ENV_PREFIX} or {DEFAULT_PREFIX!r})")
    g.add_argument("--zenoh-user", metavar="USER", default=None,
                   help=f"zenoh user name for an authenticating router (default: ${ENV_USER})")
    g.add_argument("--zenoh-password-file", metavar="FILE", default=None,
                   help=f"file holding that user's password (default: ${ENV_PASSWORD_FILE}, "
                        f"else the password in ${ENV_PASSWORD})")
    return parser


def setup_from_args(args: argparse.Namespace) -> ZenohSetup:
    """Read the flags added by :func:`add_zenoh_args`."""
    return ZenohSetup(connect=list(getattr(args, "connect", []) or []),
                      listen=list(getattr(args, "listen", []) or []),
                      config_file=getattr(args, "zenoh_config", None),
                      mode=getattr(args, "mode", None),
                      prefix=validate_prefix(getattr(args, "prefix", DEFAULT_PREFIX)),
                      user=getattr(args, "zenoh_user", None),
                      password_file=getattr(args, "zenoh_password_file", None))


def keys_from_args(args: argparse.Namespace) -> Keys:
    """The :class:`~wire.keys.Keys` builder for ``--prefix``."""
    return Keys(getattr(args, "prefix", DEFAULT_PREFIX))


def _check_endpoint(ep: str) -> str:
    proto, sep, addr = ep.partition("/")
    if not sep or not proto or not addr:
        raise ZConfError(f"invalid zenoh endpoint {ep!r} (expected e.g. tcp/127.0.0.1:7447)")
    return ep


def _port_free(endpoint: str) -> bool:
    """True when the TCP host:port of ``endpoint`` can be bound now."""
    host, _, port = endpoint.partition("/")[2].rpartition(":")
    host = host.strip("[]")
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((host, int(port)))
        return True
    except OSError:
        return False


def credentials(user: str | None = None, password_file: str | None = None,
                env: Mapping[str, str] | None = None) -> tuple[str, str] | None:
    """The ``(user, password)`` a process authenticates with, or None (rules: module docstring).

    Raises :class:`ZConfError` when only one of the two is given or the password file is unreadable.
    """
    env = os.environ if env is None else env
    user = user or env.get(ENV_USER) or None
    path = password_file or env.get(ENV_PASSWORD_FILE) or None
    if path:
        try:
            password = Path(path).read_text().strip()
        except OSError as exc:
            raise ZConfError(f"cannot read the zenoh password file {path!r}: {exc.strerror}") from exc
        if not password:
            raise ZConfError(f"the zenoh password file {path!r} is empty")
    else:
        password = env.get(ENV_PASSWORD) or None
    if user is None and password is None:
        return None
    if user is None:
        raise ZConfError(f"a zenoh password is given but no user (--zenoh-user or ${ENV_USER})")
    if password is None:
        raise ZConfError(f"no password for zenoh user {user!r} "
                         f"(--zenoh-password-file, ${ENV_PASSWORD_FILE} or ${ENV_PASSWORD})")
    return user, password


def build_config(connect: Sequence[str] = (), listen: Sequence[str] = (), config_file: str | None = None,
                 mode: str | None = None, env: Mapping[str, str] | None = None,
                 embedded_role: str | None = None, user: str | None = None,
                 password_file: str | None = None, extra: Mapping[str, Any] | None = None) -> Any:
    """Build the ``zenoh.Config`` of a refcart process.

    Parameters
    ----------
    connect, listen : sequence of str
        Zenoh endpoints (``tcp/host:port``).
    config_file : str or None
        JSON5 file; when None, ``env["ZENOH_CONFIG"]`` is used if set.
    mode : {"peer", "client", "router"} or None
        Zenoh mode; None selects it as described in the module docstring.
    env : mapping, optional
        Environment (default ``os.environ``).
    embedded_role : {"router", "client"} or None
        Force the role of the embedded default (no endpoint given); None probes the port.
    user, password_file : str or None
        Credentials, see :func:`credentials` (they replace any in the file).
    extra : mapping, optional
        Config insertions applied last, key path -> JSON-serialisable value.

    Returns
    -------
    zenoh.Config
    """
    import zenoh

    env = os.environ if env is None else env
    connect = [_check_endpoint(e) for e in connect]
    listen = [_check_endpoint(e) for e in listen]
    if mode is not None and mode not in MODES:
        raise ZConfError(f"invalid zenoh mode {mode!r}; one of {MODES}")
    path = config_file or env.get(ENV_CONFIG) or None
    if path:
        try:
            conf = zenoh.Config.from_file(path)
        except Exception as exc:  # zenoh raises its own error types
            raise ZConfError(f"cannot load zenoh config {path!r}: {_short(exc)}") from exc
    else:
        conf = zenoh.Config()

    file_connect = _json(conf, "connect/endpoints") if path else None
    file_listen = _json(conf, "listen/endpoints") if path else None
    file_has_endpoints = bool(file_connect) or (bool(file_listen) and isinstance(file_listen, list))
    if not connect and not listen and not file_has_endpoints:
        hub = embedded_endpoint(env)
        role = embedded_role or ("router" if _port_free(hub) else "client")
        if role == "router":
            listen = [hub]
        else:
            connect = [hub]
        mode = mode or role
    if mode is None and not (path and _json(conf, "mode")):
        mode = "router" if listen else "client"
    if mode is not None:
        conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if not path or _json(conf, "scouting/multicast/enabled") is None:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if not path:
        # A tracker puts hundreds of commands per tick on one priority: zenoh's default of 2 batches
        # per priority queue fills up, and every put then waits wait_before_drop (1 ms) before it is
        # dropped, stalling the loop.  Deeper queues, and a shorter wait for the DROP streams.
        conf.insert_json5("transport/link/tx/queue/size", json.dumps(TX_QUEUE_SIZE))
        conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                          str(WAIT_BEFORE_DROP_US))
        # A lost link is tried again at a steady short period: the carts, trackers and service are back
        # on the router within RECONNECT_PERIOD_MS of its return, whatever the length of the outage.
        conf.insert_json5("connect/retry", json.dumps({"period_init_ms": RECONNECT_PERIOD_MS,
                                                       "period_max_ms": RECONNECT_PERIOD_MS,
                                                       "period_increase_factor": 1}))
    creds = credentials(user, password_file, env)
    if creds is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(creds[0]))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(creds[1]))
    for key, value in (extra or {}).items():
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:  # noqa: BLE001 - zenoh rejects an invalid section
            raise ZConfError(f"invalid zenoh config {key!r}: {_short(exc)}") from exc
    return conf


def _json(conf: Any, key: str) -> Any:
    try:
        return json.loads(conf.get_json(key))
    except Exception:  # noqa: BLE001 - absent key
        return None


def open_session(setup: ZenohSetup | None = None, **kw: Any) -> Any:
    """Open a zenoh session for ``setup`` (or keyword arguments of :func:`build_config`).

    With the embedded default, a failed attempt to become the router (the port was taken in the
    meantime) falls back to connecting to it as a client.  Raises :class:`ZConfError` with a one-line
    message when no session can be opened.
    """
    import zenoh

    if setup is not None:
        kw = {"connect": setup.connect, "listen": setup.listen, "config_file": setup.config_file,
              "mode": setup.mode, "user": setup.user, "password_file": setup.password_file,
              "extra": setup.extra, **kw}
    embedded = not kw.get("connect") and not kw.get("listen") and not (
        kw.get("config_file") or os.environ.get(ENV_CONFIG))
    try:
        return zenoh.open(build_config(**kw))
    except ZConfError:
        raise
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError and friends
        if embedded and kw.get("embedded_role") is None:
            try:
                return zenoh.open(build_config(**{**kw, "embedded_role": "client"}))
            except Exception as exc2:  # noqa: BLE001
                raise ZConfError(
                    f"cannot open zenoh session (embedded {embedded_endpoint()}): {_short(exc2)}") from exc2
        where = ", ".join(kw.get("connect") or []) or ", ".join(kw.get("listen") or []) or "config"
        hint = ""
        if kw.get("connect") and "Unable to connect" in str(exc):
            hint = (" (is it running? a router that authenticates refuses a missing or wrong zenoh user/"
                    f"password (--zenoh-user, ${ENV_PASSWORD_FILE}), one that does not refuses any; "
                    "see docs/security.md)")
        raise ZConfError(f"cannot open zenoh session ({where}): {_short(exc)}{hint}") from exc


def _short(exc: BaseException) -> str:
    """Zenoh error text without the Rust source location."""
    return str(exc).split(" at /")[0].strip()


def publisher_options(kind: str) -> dict[str, Any]:
    """Keyword arguments of ``Session.declare_publisher`` for a key kind of :data:`~wire.qos.QOS`."""
    import zenoh

    q = QOS[kind]
    return {
        "reliability": {"reliable": zenoh.Reliability.RELIABLE,
                        "best_effort": zenoh.Reliability.BEST_EFFORT}[q.reliability],
        "congestion_control": {"block": zenoh.CongestionControl.BLOCK,
                               "drop": zenoh.CongestionControl.DROP}[q.congestion_control],
        "priority": getattr(zenoh.Priority, q.priority.upper()),
        "express": q.express,
    }


def declare_publisher(session: Any, key: str, kind: str) -> Any:
    """Declare a publisher on ``key`` with the QoS of ``kind`` (``"pose"``, ``"cmd"``, ...)."""
    import zenoh

    return session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON, **publisher_options(kind))
