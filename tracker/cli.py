"""``refcart tracker`` (the fixed-rate tracker over Zenoh) and ``refcart send`` (put a reference)."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
import uuid
from dataclasses import fields
from pathlib import Path

from process.cliargs import add_process_logging, int_range, setup_logging
from process.cliargs import floats as _floats
from process.cliargs import nonneg as _nonneg
from process.cliargs import positive as _pos
from tracker.fleet.claims import DEFAULT_SETTLE, DEFAULT_STALL_LIMIT
from tracker.params import DEFAULT_POINT_LAW, DEFAULT_TRACKING_LAW, TrackerParams, numeric_fields
from wire.payloads import DEFAULT_PARK, DEFAULT_TOLERANCE

__all__ = ["params_from_args", "register"]

_FIELDS = {f.name: f for f in fields(TrackerParams)}


def _law(text: str) -> dict:
    """``NAME`` or ``NAME:{"gain": value}`` or a JSON object ``{"name": ..., "gains": {...}}``."""
    text = text.strip()
    try:
        if text.startswith("{"):
            spec = json.loads(text)
        elif ":" in text:
            name, gains = text.split(":", 1)
            spec = {"name": name, "gains": json.loads(gains)}
        else:
            spec = {"name": text, "gains": {}}
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(
            f"law must be NAME, NAME:{{gains JSON}} or a JSON object: {exc}") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
        raise argparse.ArgumentTypeError(f"law must name a law, got {text!r}")
    return spec


def _law_text(spec: dict) -> str:
    return f"{spec['name']}:{json.dumps(spec['gains'], separators=(',', ':'))}"


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _add_param_flags(p: argparse.ArgumentParser) -> None:
    """One flag per numeric :class:`TrackerParams` field (``--pose-timeout`` for ``pose_timeout``), its
    default and help from the field; ``--no-predict`` for ``predict``."""
    for f in numeric_fields():
        lo, unit = f.metadata["minimum"], f.metadata["unit"]
        if f.type == "int":
            kind = int_range(1 if lo is None else int(lo))
        else:  # the float fields are > 0 (minimum None) or >= 0
            kind = _pos if lo is None else _nonneg
        p.add_argument(_flag(f.name), type=kind, default=f.default,
                       help=f"{f.metadata['help']}{f' [{unit}]' if unit else ''} (default {f.default:g})")
    p.add_argument("--no-predict", dest="predict", action="store_false",
                   help="do not " + _FIELDS["predict"].metadata["help"])


def params_from_args(args: argparse.Namespace) -> TrackerParams:
    """The :class:`TrackerParams` of parsed ``refcart tracker`` arguments."""
    kw: dict = {f.name: getattr(args, f.name) for f in numeric_fields()}
    if args.law is not None:
        kw["tracking_law"] = args.law
    if args.point_law is not None:
        kw["point_law"] = args.point_law
    if args.tracker_id:
        kw["tracker_id"] = args.tracker_id
    return TrackerParams(predict=args.predict, robots=tuple(args.robot) or ("*",), **kw)


def register(subparsers) -> None:
    """Add the ``tracker`` and ``send`` sub-commands."""
    from session.zconf import add_zenoh_args

    p = subparsers.add_parser("tracker", help="run the fixed-rate tracker over Zenoh",
                              description="Drive every robot that receives a reference: law (28) (or the "
                                          "goal's law) at a fixed rate, with parking and point modes.")
    p.add_argument("--id", dest="tracker_id", default=None,
                   help="tracker id (default tracker-<8 random hex digits>: no host name or PID)")
    p.add_argument("--robot", action="append", default=[], metavar="PATTERN",
                   help="only drive robots matching this glob (repeatable; default all)")
    _add_param_flags(p)
    p.add_argument("--law", type=_law, default=None,
                   help=f"default tracking law, e.g. 'eq28:{{\"g2\": 20}}' "
                        f"(default {_law_text(DEFAULT_TRACKING_LAW)})")
    p.add_argument("--point-law", type=_law, default=None,
                   help=f"default point law, e.g. eq14 (default {_law_text(DEFAULT_POINT_LAW)})")
    fl = p.add_argument_group("fleet (several trackers sharing the robots, see docs/deploy.md)")
    fl.add_argument("--fleet", action="store_true",
                    help="share the robots with the other --fleet trackers of this prefix (claims, failover)")
    fl.add_argument("--settle", type=_nonneg, default=DEFAULT_SETTLE,
                    help=f"[s] claim held uncontested before commanding a robot (default {DEFAULT_SETTLE:g})")
    fl.add_argument("--stall-limit", type=_pos, default=DEFAULT_STALL_LIMIT,
                    help=f"[s] a tick gap that drops every claim; keep below the Zenoh lease "
                         f"(default {DEFAULT_STALL_LIMIT:g})")
    add_process_logging(p, stats=False)
    add_zenoh_args(p)
    p.set_defaults(func=run_tracker)

    s = subparsers.add_parser("send", help="send a reference (trajectory, park, point) or a cancel",
                              description="Put one message on <prefix>/<robot>/reference and, with --wait, "
                                          "follow the goal's status until it ends.")
    s.add_argument("--robot", required=True, help="robot id")
    what = s.add_mutually_exclusive_group(required=True)
    what.add_argument("--trajectory", metavar="TRAJ.json", help="planned trajectory (refcart plan --out)")
    what.add_argument("--park", type=_floats(3, "--park"), metavar="X,Y,THETA", help="park at this pose")
    what.add_argument("--point", type=_floats(2, "--point"), metavar="X,Y", help="bring N to this point")
    what.add_argument("--cancel", action="store_true", help="cancel the goal --goal-id (default: current)")
    s.add_argument("--goal-id", default=None,
                   help="goal id (default: a new uuid; for --cancel: the current goal)")
    s.add_argument("--tolerance", type=_floats(2, "--tolerance"), default=None, metavar="M,RAD",
                   help=f"goal tolerance (default {DEFAULT_TOLERANCE[0]:g},{DEFAULT_TOLERANCE[1]:g})")
    s.add_argument("--law", type=_law, default=None,
                   help="law for this goal, e.g. eq28 or 'eq26:{\"k3\": 2}'")
    s.add_argument("--d", type=float, default=None,
                   help="[m] controlled-point offset (default: the law's, see control.catalogue)")
    s.add_argument("--amplitude", type=_pos, default=None,
                   help=f"[m] parking amplitude (default {DEFAULT_PARK['amplitude']:g})")
    s.add_argument("--period", type=_pos, default=None, help="[s] parking period (default: fastest allowed)")
    s.add_argument("--no-shrink", action="store_true", help="keep the parking amplitude constant")
    s.add_argument("--delay", type=_nonneg, default=0.0, help="[s] start the reference this long from now")
    s.add_argument("--wait", action="store_true", help="follow the goal status until it ends")
    s.add_argument("--watch", action="store_true",
                   help="with --wait: also print the cart's telemetry (pose, error, progress) twice a second")
    s.add_argument("--timeout", type=_pos, default=10.0,
                   help="[s] to find a tracker and get 'accepted' (and, with --wait, the whole goal: "
                        "then default 600)")
    add_zenoh_args(s)
    s.set_defaults(func=run_send)


# ---------------------------------------------------------------------------------- tracker
def run_tracker(args: argparse.Namespace) -> int:
    from session.zconf import keys_from_args, open_session, setup_from_args
    from tracker.node import TrackerNode

    setup_logging(args, "refcart.tracker")
    params = params_from_args(args)
    keys = keys_from_args(args)
    session = open_session(setup_from_args(args))
    if getattr(args, "fleet", False):
        from tracker.fleet.node import FleetTrackerNode

        node = FleetTrackerNode(session, params, keys, settle=args.settle, stall_limit=args.stall_limit)
    else:
        node = TrackerNode(session, params, keys)

    def _stop(signum, frame):  # noqa: ARG001
        node.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        node.run()
    finally:
        node.close()
        session.close()
    return 0


# ------------------------------------------------------------------------------------- send
def _build_message(args: argparse.Namespace, now: float) -> dict:
    from wire.payloads import Reference, decode_reference_message

    if args.cancel:
        msg = {"type": "cancel", "goal_id": args.goal_id, "t": now}
        decode_reference_message(msg)
        return msg
    goal_id = args.goal_id or f"g-{uuid.uuid4().hex[:12]}"
    park = None
    if args.trajectory:
        path = Path(args.trajectory)
        try:
            traj = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"--trajectory: no such file {str(path)!r}") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"--trajectory: {str(path)!r} is not JSON: {exc}") from None
        if not isinstance(traj, dict) or traj.get("kind", "trajectory") != "trajectory":
            raise ValueError(f"--trajectory: {str(path)!r} is not a planned trajectory (kind 'trajectory')")
        traj.setdefault("kind", "trajectory")
        goal = traj.get("goal")
        if not (isinstance(goal, list) and len(goal) == 3):
            raise ValueError(f"--trajectory: {str(path)!r} has no goal [x, y, theta]")
        mode = "path"
    elif args.park is not None:
        traj, goal, mode = None, list(args.park), "park"
    else:
        traj, goal, mode = None, [args.point[0], args.point[1], 0.0], "point"
    if mode in ("path", "park") and (args.amplitude or args.period or args.no_shrink):
        park = {"amplitude": args.amplitude or DEFAULT_PARK["amplitude"], "period": args.period,
                "shrink": not args.no_shrink}
    msg = {"type": "reference", "goal_id": goal_id, "robot": args.robot, "mode": mode, "t0": now + args.delay,
           "goal": goal, "tolerance": list(args.tolerance or DEFAULT_TOLERANCE), "law": args.law,
           "trajectory": traj, "park": park, "d": args.d}
    Reference.from_dict(msg)  # validate before sending: a clear error naming the field
    return msg


def _telemetry_line(d: dict) -> str:
    """One line of telemetry: state, pose, tracking error and progress."""
    pose = d.get("pose") or [math.nan] * 3
    line = f"  {d.get('state', '?'):<9} pose x {pose[0]:+.3f} y {pose[1]:+.3f} th {pose[2]:+.3f}"
    err = d.get("error")
    if err:
        line += f" | err x {err[0]:+.4f} y {err[1]:+.4f} th {err[2]:+.4f}"
    prog = d.get("progress")
    if prog:
        line += f" | {100 * prog['fraction']:5.1f} % left {prog['distance_left']:.3f} m"
    cmd = d.get("cmd")
    if cmd:
        line += f" | cmd v {cmd[0]:+.3f} w {cmd[1]:+.3f}"
    return line


def run_send(args: argparse.Namespace) -> int:
    import zenoh

    from session.zconf import declare_publisher, keys_from_args, open_session, setup_from_args
    from wire.keys import validate_robot_id
    from wire.payloads import Status
    from wire.states import TERMINAL_STATES, GoalState

    validate_robot_id(args.robot)
    keys = keys_from_args(args)
    msg = _build_message(args, time.time())
    session = open_session(setup_from_args(args))
    try:
        deadline = time.monotonic() + args.timeout
        # a tracker must be reachable, else the reference would go nowhere
        trackers: list[str] = []
        while not trackers and time.monotonic() < deadline:
            replies = session.liveliness().get(keys.all_alive_trackers(), timeout=1.0)
            trackers = [str(r.ok.key_expr) for r in replies if r.ok is not None]
            if not trackers:
                time.sleep(0.2)
        if not trackers:
            print(f"refcart send: error: no tracker alive under {keys.prefix!r} after {args.timeout:g} s",
                  file=sys.stderr)
            return 1
        statuses: list[Status] = []

        def on_status(sample: zenoh.Sample) -> None:
            try:
                statuses.append(Status.decode(sample.payload.to_bytes()))
            except ValueError:
                pass

        sub = session.declare_subscriber(keys.status(args.robot), on_status)
        latest_tel: list[dict] = []

        def on_telemetry(sample: zenoh.Sample) -> None:
            try:
                latest_tel[:] = [json.loads(sample.payload.to_bytes())]
            except ValueError:
                pass

        tel_sub = (session.declare_subscriber(keys.telemetry(args.robot), on_telemetry)
                   if args.watch and args.wait else None)
        next_print = 0.0
        pub = declare_publisher(session, keys.reference(args.robot), "reference")
        while not pub.matching_status and time.monotonic() < deadline:
            time.sleep(0.05)
        if not pub.matching_status:
            print("refcart send: error: no subscriber on the reference key", file=sys.stderr)
            return 1
        if msg["type"] == "reference":
            msg["t0"] = time.time() + args.delay  # the time spent finding the tracker does not count
        pub.put(json.dumps(msg, separators=(",", ":"), allow_nan=False).encode())
        goal_id = msg["goal_id"]
        print(f"sent {msg['type']} {goal_id or '(current goal)'} to {args.robot}", flush=True)
        wait_until = time.monotonic() + (args.timeout if not args.wait else max(args.timeout, 600.0))
        seen = 0
        ok = None
        while time.monotonic() < wait_until:
            while seen < len(statuses):
                st = statuses[seen]
                seen += 1
                if goal_id is not None and st.goal_id != goal_id:
                    continue
                print(f"{st.robot} {st.goal_id} {st.state}" + (f" {st.reason}" if st.reason else "")
                      + (f" ({st.detail})" if st.detail else ""), flush=True)
                if msg["type"] == "cancel" and st.state == GoalState.CANCELED:
                    ok = True
                elif st.state in TERMINAL_STATES:
                    ok = st.state == GoalState.SUCCEEDED
                elif st.state == GoalState.ACCEPTED and not args.wait:
                    ok = True
                if ok is not None:
                    break
            if ok is not None:
                break
            if tel_sub is not None and latest_tel and time.monotonic() >= next_print:
                next_print = time.monotonic() + 0.5
                print(_telemetry_line(latest_tel[0]), flush=True)
            time.sleep(0.02)
        if tel_sub is not None:
            tel_sub.undeclare()
        sub.undeclare()
        pub.undeclare()
        if ok is None:
            print(f"refcart send: error: no {'final ' if args.wait else ''}status for the goal in time",
                  file=sys.stderr)
            return 1
        return 0 if ok else 1
    finally:
        session.close()
