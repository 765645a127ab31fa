"""``refcart up``: the whole system on one machine, no Docker and no external router.

This process hosts the Zenoh router endpoint (``--zenoh-listen``, default ``tcp/127.0.0.1:7447``) for
its whole life; it starts, each connecting to that endpoint as a client:

- the REST service (``refcart serve``) on ``--host``:``--port`` (default 127.0.0.1:8000),
- one tracker (``refcart tracker``),
- ``--carts N`` simulated carts ``cart1..cartN`` (``refcart sim``; cart *i* starts at x = 0 m,
  y = (i − 1) m, θ = 0, heading +x, or with ``--stations FILE`` at a station of that floor,
  :func:`refcart.stations.start_stations`, on the file's map unless ``--map`` names another),

waits until the service is ready and the carts are online, then prints the URL, the token
(``REFCART_TOKEN`` or a generated one) and a ``curl`` line that parks a cart.

The Zenoh endpoint authenticates every session and applies access control (:mod:`session.acl`): at each
start, fresh random passwords for the users ``service``, ``tracker``, ``sim`` (its carts only) and
``viewer`` (read-only) are written ``0600`` under ``var/up-<port>/zenoh/``, each child gets its user
and password file through the environment (never its command line), and the viewer's credentials and
ready client config (``viewer.json5``) are printed.  ``--insecure`` opens plain TCP with neither.

SIGINT or SIGTERM stops every child (SIGTERM, then SIGKILL after a grace period); children also die
with this process (``PR_SET_PDEATHSIG``).  Instances side by side need distinct ``--port`` and
``--zenoh-listen``; each keeps its goal log in ``var/up-<port>/`` unless ``--db`` is given.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import secrets
import shlex
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from process.cliargs import int_range, positive

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_MQTT_LISTEN = "127.0.0.1:1883"  # --vda5050: the broker's address
READY_TIMEOUT = 90.0  # [s] service ready and carts online
STOP_GRACE = 8.0  # [s] between SIGTERM and SIGKILL
RESTART_BACKOFF = 0.5  # [s] first wait before a crashed child is started again (doubles each time)
RESTART_BACKOFF_MAX = 8.0  # [s] longest wait between restarts
RESTART_LIMIT = 5  # [-] crashes of one child within RESTART_WINDOW before up gives up and stops
RESTART_WINDOW = 60.0  # [s]
#: [m, m, rad] pose of the printed curl line: cart1's park motion from (0, 0) toward it keeps clear of
#: cart2 at (0, 1), so the example is admitted at once (no cart is sent aside and nothing waits)
PARK_EXAMPLE = (1.0, -1.0, -1.5708)
#: the printed one-line Zenoh subscriber (zenoh-python, with the viewer's client config)
SUBSCRIBE_EXAMPLE = (
    "{python} -c \"import zenoh, time; s = zenoh.open(zenoh.Config.from_file('{conf}')); "
    "s.declare_subscriber('{key}', lambda m: print(m.key_expr, m.payload.to_string(), flush=True)); "
    'time.sleep(1e9)\"'
)

_positive_int = int_range(1, 1000)
_port = int_range(1, 65535)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "up",
        help="start the whole system on this machine",
        description=__doc__.split("\n\n", 1)[1].split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--carts", type=_positive_int, default=3, help="simulated carts cart1..cartN (default 3)")
    p.add_argument("--port", type=_port, default=8000, help="HTTP port of the service (default 8000)")
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address (default 127.0.0.1)")
    p.add_argument(
        "--zenoh-listen",
        default=DEFAULT_LISTEN,
        metavar="ENDPOINT",
        help=f"Zenoh endpoint this process hosts; the others connect to it (default {DEFAULT_LISTEN})",
    )
    p.add_argument(
        "--prefix", default=os.environ.get("REFCART_PREFIX", "refcart"), help="key-expression prefix"
    )
    p.add_argument("--db", default=None, help="SQLite goal log (default var/up-<port>/refcart.sqlite3)")
    p.add_argument("--map", default=None, help="initial planning map (JSON or ROS YAML)")
    p.add_argument(
        "--stations",
        default=None,
        metavar="FILE",
        help="a floor's stations file (refcart.stations): the carts start at its stations, spread over "
        "the floor, and its map is the planning map unless --map is given",
    )
    p.add_argument("--open-reads", action="store_true", help="serve read routes without the token")
    p.add_argument("--quiet-children", action="store_true", help="send the children's logs to var/up-<port>/")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="plain TCP with no authentication and no access control: anyone who reaches the Zenoh "
        "endpoint can drive the carts (default: users, generated passwords and per-role ACL)",
    )
    p.add_argument(
        "--pose-timeout",
        type=positive,
        default=None,
        metavar="S",
        help="passed to the tracker: a pose older than this fails the goal POSE_STALE [s] (tracker default)",
    )
    p.add_argument("--vda5050", action="store_true",
                   help="also start a mosquitto broker on --mqtt-listen and `refcart vda5050` for every "
                   "cart: the carts answer to a VDA 5050 master (docs/vda5050.md)")
    p.add_argument("--mqtt-listen", default=DEFAULT_MQTT_LISTEN, metavar="HOST:PORT",
                   help=f"with --vda5050: the broker's address (default {DEFAULT_MQTT_LISTEN})")
    p.add_argument("--vda-version", choices=["2.0.0", "2.1.0"], default="2.0.0",
                   help="with --vda5050: the protocol version sent and accepted (default %(default)s)")
    p.set_defaults(func=run)


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class Children:
    """The processes started by ``up``: restarted when they crash, stopped together.

    A child that exits while ``up`` runs is started again with the same arguments and environment after
    a backoff (:data:`RESTART_BACKOFF` doubling up to :data:`RESTART_BACKOFF_MAX`); a child that crashed
    :data:`RESTART_LIMIT` times within :data:`RESTART_WINDOW` is given up on, and then ``up`` stops
    everything (a crash loop is not hidden).
    """

    def __init__(self, log_dir: Path | None) -> None:
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.log_dir = log_dir
        self._spec: dict[str, tuple[list[str], dict[str, str], str | None]] = {}
        self._crashes: dict[str, list[float]] = {}  # name -> monotonic times of its crashes
        self._due: dict[str, float] = {}  # name -> monotonic time of its pending restart
        self.restarts = 0  # [-] restarts done

    def start(self, name: str, argv: list[str], env: dict[str, str], program: str | None = None
              ) -> subprocess.Popen:
        """Start ``refcart ARGV`` (or ``PROGRAM ARGV`` when given, e.g. mosquitto) as the child ``name``."""
        out = None
        if self.log_dir is not None:
            out = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - closed once handed over
        proc = subprocess.Popen(
            [program, *argv] if program else [sys.executable, "-m", "refcart.main", *argv],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT if out else None,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        self._spec[name] = (argv, env, program)
        self.procs = [(n, q) for n, q in self.procs if n != name] + [(name, proc)]
        if out is not None:
            out.close()  # the child holds its own descriptor
        return proc

    def dead(self) -> list[tuple[str, int]]:
        return [(n, p.returncode) for n, p in self.procs if p.poll() is not None]

    def supervise(self, now: float) -> list[str]:
        """Restart crashed children whose backoff has passed; returns the names given up on."""
        given_up = []
        for name, code in self.dead():
            if name not in self._due:
                times = [t for t in self._crashes.get(name, []) if now - t < RESTART_WINDOW] + [now]
                self._crashes[name] = times
                if len(times) > RESTART_LIMIT:
                    given_up.append(f"{name} exited with {code} {len(times)} times in {RESTART_WINDOW:g} s")
                    continue
                delay = min(RESTART_BACKOFF * 2 ** (len(times) - 1), RESTART_BACKOFF_MAX)
                self._due[name] = now + delay
                print(f"refcart up: {name} exited with {code}; restarting in {delay:g} s", file=sys.stderr,
                      flush=True)
            elif now >= self._due[name]:
                del self._due[name]
                argv, env, program = self._spec[name]
                self.start(name, argv, env, program)
                self.restarts += 1
                print(f"refcart up: {name} restarted", file=sys.stderr, flush=True)
        return given_up

    def stop(self) -> None:
        for _, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE
        for _, p in self.procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _get_json(url: str, token: str | None = None, timeout: float = 2.0) -> tuple[int, dict]:
    req = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"} if token else {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, {}


def _credentials(state_dir: Path, args: argparse.Namespace):  # noqa: ANN202 - session.zsecrets.Credentials
    """Fresh users and passwords of this instance, written under ``state_dir/zenoh``."""
    from session import zsecrets

    robots = [f"cart{i + 1}" for i in range(args.carts)]
    users = zsecrets.up_users(robots, (zsecrets.UP_SIM_ID,))
    return zsecrets.write_credentials(state_dir / "zenoh", users, args.zenoh_listen)


def _print_zenoh(args: argparse.Namespace, creds: object | None) -> None:
    if creds is None:
        print(f"  zenoh:     {args.zenoh_listen} (prefix {args.prefix!r}) INSECURE: no authentication, "
              "no access control (--insecure)")
        return
    viewer = creds.users["viewer"]
    conf = creds.client_config_file("viewer").resolve()
    print(f"  zenoh:     {args.zenoh_listen} (prefix {args.prefix!r}), authenticated users, access control")
    print(f"  viewer:    user viewer, password {viewer.password} (read-only: telemetry, poses, status)")
    print(f"  zenoh client config: {conf}")
    print("  subscribe to Zenoh telemetry:")
    key = f"{args.prefix}/*/telemetry"
    line = SUBSCRIBE_EXAMPLE.format(python=shlex.quote(sys.executable), conf=conf, key=key)
    print(f"    {line}")


def _sim_argv(args: argparse.Namespace) -> tuple[list[str], str]:
    """The ``refcart sim`` arguments of the carts (without the Zenoh ones) and where they start, for the
    printed summary; reads ``--stations`` (raises StationsInvalid) and sets ``args.map`` from it."""
    if args.stations is None:
        return ["sim", "--robots", str(args.carts)], "cart i starts at x=0 m, y=i-1 m, theta=0"
    from refcart.stations import load_stations, start_stations

    floor = load_stations(args.stations)
    starts = start_stations(floor.stations, args.carts)
    if args.map is None and floor.map_path is not None:
        args.map = str(floor.map_path)
    argv = ["sim"]
    for i, st in enumerate(starts):
        argv += ["--robot", f"cart{i + 1}", "--pose=" + ",".join(repr(v) for v in st.pose)]
    return argv, f"cart i starts at a station of {args.stations} ({starts[0].name} first)"


def _start_vda5050(args: argparse.Namespace, children: Children, state_dir: Path, base: str,
                   env: dict[str, str]):  # noqa: ANN202 - refcart.mqtt.Broker
    """mosquitto on ``--mqtt-listen`` (users, passwords and per-vehicle ACL unless ``--insecure``) and one
    ``refcart vda5050`` for every cart, logging each vehicle in as its own user."""
    from refcart.mqtt import mosquitto_binary, write_broker
    from wire.vda5050.topics import INTERFACE, MANUFACTURER

    carts = [f"cart{i + 1}" for i in range(args.carts)]
    broker = write_broker(state_dir / "mqtt", args.mqtt_listen, carts, INTERFACE, MANUFACTURER, args.insecure)
    children.start("mosquitto", ["-c", str(broker.config.resolve())], env, program=mosquitto_binary())
    adapter = ["vda5050", "--broker", f"mqtt://{args.mqtt_listen}", "--url", base,
               "--vda-version", args.vda_version]
    for cart in carts:
        adapter += ["--robot", cart]
    venv = dict(env)
    if broker.credentials is not None:
        venv["REFCART_MQTT_CREDENTIALS"] = str(broker.credentials.resolve())
    children.start("vda5050", adapter, venv)
    return broker


def _print_vda5050(args: argparse.Namespace, broker) -> None:  # noqa: ANN001 - refcart.mqtt.Broker
    from wire.vda5050.topics import INTERFACE, MANUFACTURER, TOPICS

    topics = f"{INTERFACE}/v2/{MANUFACTURER}/<cart>/{{{','.join(TOPICS)}}}"
    if broker.master.username is None:
        print(f"  vda5050:   mqtt://{args.mqtt_listen} INSECURE: anonymous, no ACL (--insecure); "
              f"VDA 5050 {args.vda_version}")
    else:
        print(f"  vda5050:   mqtt://{args.mqtt_listen}, master user {broker.master.username}, password "
              f"{broker.master.password} (VDA 5050 {args.vda_version}; per-vehicle ACL)")
    print(f"  vda5050 topics: {topics}, mapId refcart")


def run(args: argparse.Namespace) -> int:
    from session import acl, zconf

    sim_argv, starts = _sim_argv(args)  # a bad stations file is refused before anything starts
    token = os.environ.get("REFCART_TOKEN") or secrets.token_urlsafe(24)
    base = f"http://{args.host}:{args.port}"
    state_dir = Path("var") / f"up-{args.port}"
    state_dir.mkdir(parents=True, exist_ok=True)
    db = args.db or str(state_dir / "refcart.sqlite3")

    # Host the endpoint first: every child connects to it.
    creds = None if args.insecure else _credentials(state_dir, args)
    router_extra = {} if creds is None else acl.router_auth(creds.dictionary.resolve(), creds.users.values(),
                                                            args.prefix)
    session = zconf.open_session(
        zconf.ZenohSetup(listen=[args.zenoh_listen], mode="router", prefix=args.prefix, extra=router_extra)
    )
    stop_requested = False

    def _on_signal(signum: int, frame: object) -> None:  # noqa: ARG001
        nonlocal stop_requested
        stop_requested = True

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    children = Children(state_dir if args.quiet_children else None)
    env = {**os.environ, "REFCART_TOKEN": token, "PYTHONUNBUFFERED": "1"}
    env = {k: v for k, v in env.items() if k not in zconf.CREDENTIAL_ENV}

    def env_of(user: str) -> dict[str, str]:
        return env if creds is None else creds.child_env(user, env)

    zargs = ["--connect", args.zenoh_listen, "--prefix", args.prefix]
    try:
        serve = ["serve", "--host", args.host, "--port", str(args.port), "--db", db, *zargs]
        if args.map:
            serve += ["--map", args.map]
        if args.open_reads:
            serve.append("--open-reads")
        children.start("service", serve, env_of("service"))
        tracker = ["tracker", *zargs]
        if args.pose_timeout is not None:
            tracker += ["--pose-timeout", str(args.pose_timeout)]
        children.start("tracker", tracker, env_of("tracker"))
        from session.zsecrets import UP_SIM_ID  # the batch sender its ``sim`` user is granted

        children.start("sim", [*sim_argv, "--id", UP_SIM_ID, *zargs], env_of("sim"))
        broker = _start_vda5050(args, children, state_dir, base, env) if args.vda5050 else None

        deadline = time.monotonic() + READY_TIMEOUT
        ready = False
        while not stop_requested and time.monotonic() < deadline:
            if children.dead():
                break
            try:
                code, _ = _get_json(f"{base}/readyz")
                if code == 200:
                    _, robots = _get_json(f"{base}/v1/robots", token)
                    online = sum(1 for r in robots.get("items", []) if r.get("online"))
                    if online >= args.carts:
                        ready = True
                        break
            except (OSError, ValueError):
                pass
            time.sleep(0.25)
        if not ready:
            dead = children.dead()
            why = (
                ", ".join(f"{n} exited with {c}" for n, c in dead)
                if dead
                else "interrupted"
                if stop_requested
                else f"not ready after {READY_TIMEOUT:.0f} s"
            )
            print(f"refcart up: {why}; stopping", file=sys.stderr)
            return 0 if stop_requested and not dead else 1

        x, y, th = PARK_EXAMPLE
        body = json.dumps({"pose": [x, y, th], "mode": "park"})
        carts = ", ".join(f"cart{i + 1}" for i in range(args.carts))
        print(f"refcart is up: {base}/", flush=True)
        print(f"  dashboard: {base}/#token={token}")  # a fragment never reaches the server or its log
        print(f"  API docs:  {base}/docs")
        print(f"  token:     {token}")
        print(f"  carts:     {carts} ({starts})")
        _print_zenoh(args, creds)
        if broker is not None:
            _print_vda5050(args, broker)
        print("  park cart1:")
        print(
            f"    curl -X POST {base}/v1/robots/cart1/goals -H 'Authorization: Bearer {token}' "
            f"-H 'Content-Type: application/json' -d '{body}'"
        )
        print("  Ctrl-C stops everything.", flush=True)
        while not stop_requested:
            given_up = children.supervise(time.monotonic())
            if given_up:
                print("refcart up: " + "; ".join(given_up) + "; stopping", file=sys.stderr)
                return 1
            time.sleep(0.2)
        return 0
    finally:
        children.stop()
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
