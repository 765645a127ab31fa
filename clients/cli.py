"""``refcart goal | goals | robots | cancel | watch``: the command line over the SDK.

The service URL and token come from ``--url`` / ``--token`` or ``REFCART_URL`` / ``REFCART_TOKEN``.
Every failure is one line on stderr naming the problem, and a non-zero exit code:
1 for an error, 2 for bad arguments, 3 when a goal ends in another state than ``succeeded``,
4 when ``--wait`` times out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TextIO

from clients.sdk import (
    AuthError,
    Goal,
    GoalMode,
    GoalState,
    GoalTimeout,
    Refcart,
    RefcartError,
    Reversing,
    Robot,
    Status,
    Telemetry,
    Timing,
)
from process.cliargs import finite, int_range, positive

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_GOAL_NOT_SUCCEEDED = 3
EXIT_TIMEOUT = 4
BAR_WIDTH = 24  # characters of the progress bar
PLAIN_PROGRESS_PERIOD = 1.0  # [s] between two progress lines when stdout is not a terminal


# ------------------------------------------------------------------------------------------ formatting


def _num(value: float | None, fmt: str = "{:.2f}", none: str = "-") -> str:
    return none if value is None or not math.isfinite(value) else fmt.format(value)


def format_table(headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """Left-aligned text table with a header line and one space-padded column per field."""
    cells = [[str(h) for h in headers]] + [["-" if c is None else str(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in cells]
    return "\n".join(lines)


def _age(stamp: float | None, now: float) -> str:
    if stamp is None:
        return "-"
    dt = max(0.0, now - stamp)
    if dt < 60:
        return f"{dt:.1f}s ago"
    if dt < 3600:
        return f"{dt / 60:.0f}m ago"
    return f"{dt / 3600:.1f}h ago"


def robots_table(robots: Sequence[Robot], now: float | None = None) -> str:
    """The ``refcart robots`` table."""
    now = time.time() if now is None else now
    rows = []
    for r in sorted(robots, key=lambda r: r.id):
        x, y, th = r.pose if r.pose else (None, None, None)
        rows.append([r.id, "online" if r.online else "offline", _num(x, "{:.3f}"), _num(y, "{:.3f}"),
                     _num(th, "{:.3f}"), _num(r.v), _num(r.omega), r.goal_id or "-",
                     str(r.goal_state) if r.goal_state else "-", _age(r.last_seen, now)])
    return format_table(["ROBOT", "STATUS", "X[m]", "Y[m]", "THETA[rad]", "V[m/s]", "OMEGA[rad/s]",
                         "GOAL", "GOAL STATE", "SEEN"], rows)


def goals_table(goals: Sequence[Goal], now: float | None = None) -> str:
    """The ``refcart goals`` table."""
    now = time.time() if now is None else now
    rows = []
    for g in goals:
        pose = " ".join(_num(v, "{:.2f}") for v in g.pose) if g.pose else "-"
        frac = g.progress.fraction if g.progress else None
        rows.append([g.id, g.robot, str(g.mode) if g.mode else "-", pose, str(g.state), g.reason or "-",
                     _num(None if frac is None else 100 * frac, "{:.0f}%"), _age(g.created_at, now)])
    return format_table(["ID", "ROBOT", "MODE", "POSE", "STATE", "REASON", "PROGRESS", "CREATED"], rows)


def via_pose(text: str) -> tuple[float, ...]:
    """``X,Y`` or ``X,Y,TH``: finite numbers (an ``argparse`` type)."""
    try:
        vals = tuple(float(p) for p in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) not in (2, 3) or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected X,Y or X,Y,TH (finite numbers), got {text!r}")
    return vals


def leg_speeds(text: str) -> list[float | None]:
    """``V,V,...``: one speed cap [m/s] per leg, each a finite number > 0 or ``-`` for none (an
    ``argparse`` type)."""
    out: list[float | None] = []
    for part in text.split(","):
        if part.strip() == "-":
            out.append(None)
            continue
        try:
            v = float(part)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v > 0.0):
            raise argparse.ArgumentTypeError(f"expected speeds [m/s] > 0 or '-', comma-separated, "
                                             f"got {text!r}")
        out.append(v)
    return out


def progress_line(goal: Goal, width: int = BAR_WIDTH) -> str:
    """One line: ``[#########---------------]  37%  1.23 m to go  ETA 3.4 s  executing``."""
    prog = goal.progress
    frac = prog.fraction if prog and prog.fraction is not None else 0.0
    if goal.state == GoalState.SUCCEEDED:
        frac = 1.0
    frac = min(1.0, max(0.0, frac))
    filled = int(round(frac * width))
    parts = [f"[{'#' * filled}{'-' * (width - filled)}] {100 * frac:3.0f}%"]
    if prog and prog.distance_left is not None:
        parts.append(f"{prog.distance_left:.2f} m to go")
    if prog and prog.time_left is not None:
        parts.append(f"ETA {prog.time_left:.1f} s")
    if prog and prog.via_passed is not None and goal.via:
        parts.append(f"via {prog.via_passed}/{len(goal.via)}")
    parts.append(str(goal.state))
    return "  ".join(parts)


def _summary(goal: Goal) -> str:
    tr = goal.trajectory or {}
    parts = [str(goal.mode) if goal.mode else "goal"]
    if isinstance(tr.get("length"), int | float):
        parts.append(f"{tr['length']:.2f} m")
    if isinstance(tr.get("duration"), int | float):
        parts.append(f"{tr['duration']:.1f} s")
    if isinstance(tr.get("plan_time"), int | float):
        parts.append(f"planned in {1000 * tr['plan_time']:.0f} ms")
    plan = goal.planning
    if plan:
        parts.append(f"timing {plan.get('timing')}, reversing {plan.get('reversing')}")
    if isinstance(tr.get("reverse_length"), int | float) and tr["reverse_length"] > 0:
        parts.append(f"{tr['reverse_length']:.2f} m backwards, {tr.get('cusps')} cusps")
    return ", ".join(parts)


def watch_line(msg: Telemetry | Status) -> str:
    """One line of ``refcart watch``."""
    if isinstance(msg, Status):
        reason = f" ({msg.reason})" if msg.reason else ""
        detail = f": {msg.detail}" if msg.detail else ""
        return f"status  goal {msg.goal_id or '-'} -> {msg.state}{reason}{detail}"
    e_x, e_y, e_th = msg.error if msg.error else (None, None, None)
    v, w = msg.cmd if msg.cmd else (None, None)
    prog = msg.progress
    frac = _num(None if not prog or prog.fraction is None else 100 * prog.fraction, "{:3.0f}%")
    return (f"{msg.state or '-':<9} e_x={_num(e_x, '{:+.3f}')} m  e_y={_num(e_y, '{:+.3f}')} m  "
            f"e_theta={_num(e_th, '{:+.3f}')} rad  v={_num(v, '{:+.3f}')} m/s  "
            f"omega={_num(w, '{:+.3f}')} rad/s  {frac}")


# ----------------------------------------------------------------------------------------- handlers


def _client(args: argparse.Namespace) -> Refcart:
    return Refcart(args.url, args.token, timeout=args.http_timeout)


def _fail(args: argparse.Namespace, exc: RefcartError) -> int:
    msg = str(exc)
    if isinstance(exc, AuthError):
        msg += " (set REFCART_TOKEN or pass --token)"
    print(f"refcart {args.command}: error: {msg}", file=sys.stderr)
    return EXIT_TIMEOUT if isinstance(exc, GoalTimeout) else EXIT_ERROR


def _guarded(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def handler(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except RefcartError as exc:
            return _fail(args, exc)

    handler.__name__ = fn.__name__
    handler.__doc__ = fn.__doc__
    return handler


class _ProgressPrinter:
    """Redraws one line on a terminal; prints a line per second (and per state change) otherwise."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.tty = out.isatty()
        self._last_state: Any = None
        self._last_print = -math.inf

    def __call__(self, goal: Goal) -> None:
        line = progress_line(goal)
        now = time.monotonic()
        if self.tty:
            self.out.write("\r\x1b[2K" + line)
            self.out.flush()
        elif goal.state != self._last_state or now - self._last_print >= PLAIN_PROGRESS_PERIOD:
            self.out.write(line + "\n")
            self.out.flush()
            self._last_print = now
        self._last_state = goal.state

    def finish(self) -> None:
        if self.tty:
            self.out.write("\n")
            self.out.flush()


def _outcome(goal: Goal) -> int:
    reason = f" ({goal.reason})" if goal.reason else ""
    detail = f": {goal.detail}" if goal.detail else ""
    print(f"goal {goal.id} {goal.state}{reason}{detail}")
    return EXIT_OK if goal.state == GoalState.SUCCEEDED else EXIT_GOAL_NOT_SUCCEEDED


@_guarded
def cmd_goal(args: argparse.Namespace) -> int:
    """Send a goal; with --wait, follow it to the end with a progress bar."""
    tolerance = args.tolerance
    with _client(args) as api:
        theta = math.radians(args.theta) if args.deg else args.theta
        if args.deg and tolerance is not None:
            tolerance = [tolerance[0], math.radians(tolerance[1])]
        via = None
        if args.via is not None:
            via = [[*v[:2], math.radians(v[2])] if args.deg and len(v) == 3 else list(v) for v in args.via]
        goal = api.send_goal(args.robot, (args.x, args.y, theta), args.mode, tolerance=tolerance,
                             timing=args.timing, reversing=args.reverse,
                             reverse_penalty=args.reverse_penalty, cusp_penalty=args.cusp_penalty, via=via,
                             leg_v_max=args.leg_v_max)
        if args.json and not args.wait:
            print(json.dumps(goal.raw, indent=2))
            return EXIT_OK
        print(f"goal {goal.id} {goal.state} for {goal.robot or args.robot} ({_summary(goal)})")
        if not args.wait:
            return EXIT_OK
        printer = _ProgressPrinter(sys.stdout)
        try:
            final = api.wait(goal.id, timeout=args.timeout, on_update=printer)
        except GoalTimeout:
            printer.finish()
            raise
        printer.finish()
        if args.json:
            print(json.dumps(final.raw, indent=2))
        return _outcome(final)


@_guarded
def cmd_goals(args: argparse.Namespace) -> int:
    """List goals (newest first)."""
    with _client(args) as api:
        page = api.list_goals(args.robot, args.state, limit=args.limit, offset=args.offset)
    if args.json:
        print(json.dumps(page.raw, indent=2))
        return EXIT_OK
    if not page.items:
        print("no goals")
    else:
        print(goals_table(page.items))
    if page.total is not None and page.total > len(page.items):
        first = (page.offset or 0) + 1
        print(f"({first}-{first + len(page.items) - 1} of {page.total}; see --offset/--limit)")
    return EXIT_OK


@_guarded
def cmd_robots(args: argparse.Namespace) -> int:
    """Table of the robots the service has seen."""
    with _client(args) as api:
        robots = api.robots()
    if args.json:
        print(json.dumps([r.raw for r in robots], indent=2))
    elif not robots:
        print("no robots seen yet")
    else:
        print(robots_table(robots))
    return EXIT_OK


@_guarded
def cmd_cancel(args: argparse.Namespace) -> int:
    """Cancel a goal."""
    with _client(args) as api:
        goal = api.cancel(args.goal_id)
    reason = f" ({goal.reason})" if goal.reason else ""
    pending = ("; stop not confirmed by its tracker yet (cancel_pending): the service keeps sending the "
               "cancel") if goal.cancel_pending else ""
    print(f"goal {goal.id} {goal.state}{reason}{pending}")
    return EXIT_OK


@_guarded
def cmd_pause(args: argparse.Namespace) -> int:
    """Pause a robot where it stands, or resume it."""
    with _client(args) as api:
        robot = api.pause(args.robot) if args.command == "pause" else api.resume(args.robot)
    goal = f"; goal {robot.goal_id} {robot.goal_state}" if robot.goal_id else ""
    print(f"{robot.id} {'paused' if robot.paused else 'resumed'}{goal}")
    return EXIT_OK


def _watch_source(args: argparse.Namespace, api: Refcart) -> Iterable[Telemetry | Status]:
    if args.zenoh:
        from clients.sdk.zenoh_telemetry import ZenohTelemetry

        tel = ZenohTelemetry(args.robot, connect=args.connect, config_file=args.zenoh_config,
                             prefix=args.prefix)
        try:
            yield from tel
        finally:
            tel.close()
    else:
        yield from api.telemetry(args.robot)


@_guarded
def cmd_watch(args: argparse.Namespace) -> int:
    """Print the robot's live tracking error and speeds until Ctrl-C (or --count messages)."""
    tty = sys.stdout.isatty() and not args.lines
    seen = 0
    deadline = None if args.duration is None else time.monotonic() + args.duration
    with _client(args) as api:
        source = _watch_source(args, api)
        try:
            for msg in source:
                if not isinstance(msg, Telemetry | Status) or (msg.robot and msg.robot != args.robot):
                    continue
                line = watch_line(msg)
                if tty and isinstance(msg, Telemetry):
                    sys.stdout.write("\r\x1b[2K" + line)
                elif tty:
                    sys.stdout.write("\r\x1b[2K" + line + "\n")
                else:
                    sys.stdout.write(line + "\n")
                sys.stdout.flush()
                if isinstance(msg, Telemetry):
                    seen += 1
                if (args.count is not None and seen >= args.count) or (
                        deadline is not None and time.monotonic() >= deadline):
                    break
        finally:
            close = getattr(source, "close", None)
            if close is not None:
                close()
            if tty:
                sys.stdout.write("\n")
    return EXIT_OK


# ------------------------------------------------------------------------------------------ parsers


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", default=os.environ.get("REFCART_URL"),
                   help="service URL (default $REFCART_URL or http://127.0.0.1:8000)")
    p.add_argument("--token", default=None, help="bearer token (default $REFCART_TOKEN)")
    p.add_argument("--http-timeout", type=positive, default=30.0, metavar="S",
                   help="per-request timeout [s] (default 30)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``goal``, ``goals``, ``robots``, ``cancel`` and ``watch`` to the ``refcart`` command."""
    p = subparsers.add_parser("goal", help="send a goal to a robot",
                              description="Send a goal pose to a robot; --wait follows it to the end.")
    p.add_argument("robot", help="robot id, e.g. cart1")
    p.add_argument("x", type=finite, help="goal x [m]")
    p.add_argument("y", type=finite, help="goal y [m]")
    p.add_argument("theta", type=finite, help="goal heading [rad], any finite angle (degrees with --deg)")
    p.add_argument("--deg", action="store_true", help="theta and the heading tolerance are in degrees")
    p.add_argument("--mode", choices=[m.value for m in GoalMode], default=GoalMode.PATH.value,
                   help="planned path (default), parking motion, or point stabilisation")
    p.add_argument("--tolerance", type=positive, nargs=2, metavar=("M", "RAD"),
                   help="success tolerance: distance [m] and heading [rad] (degrees with --deg)")
    p.add_argument("--timing", choices=[t.value for t in Timing], default=None,
                   help="path goals: cc (service default: curvature-continuous, rests only at cusps and "
                   "the goal) or rs_exact (the exact Reeds-Shepp path, at rest at every change of curvature)")
    p.add_argument("--reverse", choices=[r.value for r in Reversing], default=None,
                   help="path goals: may the cart drive backwards (service default quickest: the least "
                   "time cost of the best forward and the best penalised plans; forward_first: forward "
                   "only wherever a forward path is found, else penalised; forbidden: forward only, "
                   "NO_PATH_FOUND when no forward path exists)")
    p.add_argument("--reverse-penalty", type=finite, default=None, metavar="F",
                   help="path goals: cost factor of a reverse metre, 1..1000 (default 2; with "
                   "--reverse penalised, forward_first or quickest)")
    p.add_argument("--cusp-penalty", type=finite, default=None, metavar="M",
                   help="path goals: cost of a change of direction [m], 0..1000 (default 1; with "
                   "--reverse penalised, forward_first or quickest)")
    p.add_argument("--via", type=via_pose, action="append", default=None, metavar="X,Y[,TH]",
                   help="path goals: a pose passed on the way, without a stop (repeat for more, in order; "
                   "X,Y alone: position only; TH in degrees with --deg)")
    p.add_argument("--leg-v-max", type=leg_speeds, default=None, metavar="V,V,...",
                   help="path goals: a speed cap [m/s] per leg, one more than the --via poses (leg k ends "
                   "at via k, the last at the goal; '-' for no cap), e.g. --leg-v-max -,0.3,-")
    p.add_argument("--wait", action="store_true", help="wait for the end, showing progress")
    p.add_argument("--timeout", type=positive, default=300.0, metavar="S",
                   help="give up waiting after S seconds (default 300; exit code 4)")
    p.add_argument("--json", action="store_true", help="print the goal as JSON")
    _common(p)
    p.set_defaults(func=cmd_goal)

    p = subparsers.add_parser("goals", help="list goals", description="List goals, newest first.")
    p.add_argument("--robot", help="only this robot's goals")
    p.add_argument("--state", choices=[s.value for s in GoalState], help="only goals in this state")
    p.add_argument("--limit", type=int_range(1, 500), default=20, help="goals per page, 1..500 (default 20)")
    p.add_argument("--offset", type=int_range(0), default=0, help="skip this many goals")
    p.add_argument("--json", action="store_true", help="print the page as JSON")
    _common(p)
    p.set_defaults(func=cmd_goals)

    p = subparsers.add_parser("robots", help="list robots",
                              description="Robots seen through Zenoh liveliness.")
    p.add_argument("--json", action="store_true", help="print the robots as JSON")
    _common(p)
    p.set_defaults(func=cmd_robots)

    p = subparsers.add_parser("cancel", help="cancel a goal", description="Cancel a goal; the cart stops.")
    p.add_argument("goal_id", metavar="ID", help="goal id")
    _common(p)
    p.set_defaults(func=cmd_cancel)

    p = subparsers.add_parser("pause", help="hold a robot where it stands",
                              description="Hold a robot where it stands: its goal waits (PAUSED).")
    p.add_argument("robot", help="robot id")
    _common(p)
    p.set_defaults(func=cmd_pause)

    p = subparsers.add_parser("resume", help="resume a paused robot",
                              description="Resume a paused robot: its goal goes on from where it stands.")
    p.add_argument("robot", help="robot id")
    _common(p)
    p.set_defaults(func=cmd_pause)

    p = subparsers.add_parser("watch", help="watch a robot's live tracking error and speeds",
                              description="Live e_x, e_y, e_theta, v, omega of a robot (SSE, or --zenoh).")
    p.add_argument("robot", help="robot id")
    p.add_argument("--count", type=int_range(1), help="stop after this many telemetry messages")
    p.add_argument("--duration", type=positive, metavar="S", help="stop after S seconds")
    p.add_argument("--lines", action="store_true", help="one line per message even on a terminal")
    p.add_argument("--zenoh", action="store_true", help="subscribe over Zenoh instead of the service's SSE")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to with --zenoh (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh configuration file with --zenoh")
    p.add_argument("--prefix", default="refcart", help="Zenoh key prefix with --zenoh (default refcart)")
    _common(p)
    p.set_defaults(func=cmd_watch)
