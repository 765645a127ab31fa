"""``refcart sim``: run simulated carts over Zenoh (see :mod:`robots.sim`)."""

from __future__ import annotations

import argparse
import signal

from control.cart import DEFAULT_CART, CartParams
from process.cliargs import add_process_logging, floats, int_range, setup_logging
from process.cliargs import nonneg as _nonneg
from process.cliargs import positive as _pos

__all__ = ["register", "parse_pose"]


#: ``"x,y,theta"`` ([m], [m], [rad]), three finite numbers
parse_pose = floats(3, "--pose")
_count = int_range(1)


def register(subparsers) -> None:
    """Add the ``sim`` sub-command."""
    from robots import sim
    from session.zconf import add_zenoh_args
    from wire.stamps import DEFAULT_CMD_TIMEOUT

    p = subparsers.add_parser("sim", help="run simulated carts over Zenoh",
                              description="Simulated carts: exact kinematics between commands, wheel-speed "
                                          "limit, stop after --cmd-timeout without command.")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--robot", action="append", metavar="ID",
                     help="robot id (repeatable; each may have its --pose)")
    who.add_argument("--robots", type=_count, metavar="N", help="run cart1..cartN at distinct default poses")
    p.add_argument("--pose", action="append", type=parse_pose, default=[], metavar="X,Y,THETA",
                   help="initial pose [m,m,rad] of the matching --robot (default 0,0,0)")
    p.add_argument("--pose-from-id", action="store_true",
                   help="start each --robot without its own --pose at a grid slot derived from a hash of its "
                        "id (for scaled containers named after their hostnames; see docs/deploy-compose.md)")
    p.add_argument("--rate", type=_pos, default=sim.DEFAULT_POSE_RATE,
                   help="pose rate [Hz] (default %(default)g)")
    p.add_argument("--wheel-radius", type=_pos, default=DEFAULT_CART.wheel_radius,
                   help="r [m] (default %(default)g)")
    p.add_argument("--half-axle", type=_pos, default=DEFAULT_CART.half_axle,
                   help="R [m] (default %(default)g)")
    p.add_argument("--max-wheel-speed", type=_pos, default=DEFAULT_CART.max_wheel_speed,
                   help="wheel speed limit [rad/s] (default %(default)g)")
    p.add_argument("--cmd-timeout", type=_pos, default=DEFAULT_CMD_TIMEOUT,
                   help="stop when no command arrived for this long [s] (default %(default)g)")
    p.add_argument("--noise-xy", type=_nonneg, default=0.0, help="pose noise std on x, y [m]")
    p.add_argument("--noise-theta", type=_nonneg, default=0.0, help="pose noise std on theta [rad]")
    p.add_argument("--latency", type=_nonneg, default=0.0, help="pose publication delay [s]")
    p.add_argument("--drop", type=_nonneg, default=0.0, help="pose drop probability [0..1]")
    p.add_argument("--slip", type=_nonneg, default=0.0, help="max wheel slip fraction per step [0..1)")
    p.add_argument("--radius-error", type=_nonneg, default=0.0,
                   help="max relative error of each true wheel radius, e.g. 0.02")
    p.add_argument("--seed", type=int, default=0, help="seed of noise, drops, slip and radius errors")
    p.add_argument("--id", dest="sim_id", default=None, metavar="ID",
                   help="sender id of this process's pose batches (default sim-<host>-<pid>)")
    p.add_argument("--pose-keys", choices=sim.POSE_KEYS, default="auto",
                   help="poses as one batch per tick on P/batch/<id>/pose ('batch'), on each P/<robot>/pose "
                        f"('robot'), or 'auto': batch from {sim.BATCH_MIN_ROBOTS} carts up "
                        "(default %(default)s)")
    p.add_argument("--robot-pose-rate", type=_nonneg, default=sim.DEFAULT_ROBOT_POSE_RATE,
                   help="[Hz] each P/<robot>/pose beside the batches, for per-robot observers; 0: none "
                        "(default %(default)g)")
    add_process_logging(p)
    add_zenoh_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from robots.sim import SimFleet, SimParams, default_poses, pose_from_id
    from session.zconf import keys_from_args, open_session, setup_from_args
    from wire.keys import validate_robot_id

    log = setup_logging(args, "refcart.sim")
    if args.robots:
        if args.pose or args.pose_from_id:
            raise ValueError("--pose and --pose-from-id go with --robot; --robots N sets distinct poses")
        robots = [f"cart{i + 1}" for i in range(args.robots)]
        poses = default_poses(args.robots)
    else:
        robots = [validate_robot_id(r) for r in args.robot]
        if len(args.pose) > len(robots):
            raise ValueError(f"{len(args.pose)} --pose for {len(robots)} --robot")
        rest = robots[len(args.pose):]
        poses = [*args.pose, *(pose_from_id(r) if args.pose_from_id else (0.0, 0.0, 0.0) for r in rest)]
    cart = CartParams(wheel_radius=args.wheel_radius, half_axle=args.half_axle,
                      max_wheel_speed=args.max_wheel_speed)
    params = SimParams(rate=args.rate, cart=cart, cmd_timeout=args.cmd_timeout,
                       noise_xy=args.noise_xy, noise_theta=args.noise_theta, latency=args.latency,
                       drop=args.drop, slip=args.slip, radius_error=args.radius_error, seed=args.seed,
                       pose_keys=args.pose_keys, robot_pose_rate=args.robot_pose_rate)
    keys = keys_from_args(args)
    session = open_session(setup_from_args(args))
    fleet = SimFleet(session, robots, poses, params, keys, sim_id=args.sim_id)
    fleet.stats_log_period = args.stats_log_period

    def _stop(signum, frame):  # noqa: ARG001
        fleet.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    log.info("simulating %d cart(s) %s at %.0f Hz under %r (%s)", len(robots),
             ", ".join(robots[:5]) + (" ..." if len(robots) > 5 else ""), params.rate, keys.prefix,
             f"pose batches as {fleet.sim_id}" if fleet.batching else "per-robot pose keys")
    for r, (x, y, th) in list(zip(robots, poses, strict=True))[:5]:
        log.info("%s starts at x=%.3f m, y=%.3f m, theta=%.3f rad", r, x, y, th)
    try:
        fleet.run()
    finally:
        fleet.close()
        session.close()
    return 0
