"""``refcart ros2``: serve ROS 2 diff-drive robots as refcart carts (see :mod:`robots.ros2.adapter`)."""

from __future__ import annotations

import argparse
import re
import signal

from control.cart import DEFAULT_CART, CartParams
from process.cliargs import add_process_logging, int_range, setup_logging
from process.cliargs import positive as _pos

__all__ = ["parse_robot", "register", "run"]

#: a ROS namespace: "/" or "/tok(/tok)*", each token [A-Za-z_][A-Za-z0-9_]*
_NS_RE = re.compile(r"^(/|(/[A-Za-z_][A-Za-z0-9_]*)+)$")
#: a ROS topic name, relative or absolute
_TOPIC_RE = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
_FRAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_./-]{0,127}$")


def parse_robot(text: str) -> tuple[str, str]:
    """``cart7=/robot7`` -> ``("cart7", "/robot7")`` (robot id by the wire's rule, ROS namespace)."""
    from wire.errors import ProtocolError
    from wire.keys import validate_robot_id

    robot, sep, ns = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected ROBOT=/NAMESPACE, e.g. cart7=/robot7, got {text!r}")
    try:
        validate_robot_id(robot)
    except ProtocolError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not _NS_RE.match(ns):
        raise argparse.ArgumentTypeError(f"{ns!r} is not a ROS namespace (/ or /name[/name...])")
    return robot, ns


def _topic(text: str) -> str:
    if not _TOPIC_RE.match(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not a ROS topic name")
    return text


def _frame(text: str) -> str:
    if not _FRAME_RE.match(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not a TF frame id")
    return text


def register(subparsers) -> None:
    """Add the ``ros2`` sub-command."""
    from robots.ros2 import adapter as ad
    from session.zconf import add_zenoh_args
    from wire.stamps import DEFAULT_CMD_TIMEOUT

    p = subparsers.add_parser(
        "ros2", help="serve ROS 2 diff-drive robots as refcart carts",
        description="Each --robot ID=/NAMESPACE: nav_msgs/Odometry (or TF map->base_link) becomes the "
                    "refcart pose of ID, refcart commands become cmd_vel.  See docs/ros2.md.")
    p.add_argument("--robot", action="append", type=parse_robot, required=True, metavar="ID=/NS",
                   help="refcart robot id and the robot's ROS namespace, e.g. cart7=/robot7 (repeatable)")
    p.add_argument("--cmd-type", choices=[c.value for c in ad.CmdType], default=ad.CmdType.TWIST_STAMPED,
                   help="cmd_vel message type (default %(default)s: Jazzy and later diff_drive_controller)")
    p.add_argument("--transport", choices=["bridge", "rmw_zenoh"], default="bridge",
                   help="bridge: DDS robots behind zenoh-bridge-ros2dds (default); rmw_zenoh: native "
                        "rmw_zenoh_cpp keys (not verified against a live rmw_zenoh node)")
    p.add_argument("--domain", type=int_range(0, 232), default=0, help="ROS_DOMAIN_ID (rmw_zenoh only)")
    p.add_argument("--pose-source", choices=[s.value for s in ad.PoseSource], default=ad.PoseSource.ODOM,
                   help="odom: the Odometry pose; tf: map->base_link composed from tf and tf_static")
    p.add_argument("--cmd-topic", type=_topic, default="cmd_vel", help="(relative: under each namespace)")
    p.add_argument("--odom-topic", type=_topic, default="odom")
    p.add_argument("--tf-topic", type=_topic, default="tf", help="e.g. /tf for an un-namespaced TF tree")
    p.add_argument("--tf-static-topic", type=_topic, default="tf_static")
    p.add_argument("--map-frame", type=_frame, default="map")
    p.add_argument("--base-frame", type=_frame, default="base_link", help="also the TwistStamped frame_id")
    p.add_argument("--wheel-radius", type=_pos, default=DEFAULT_CART.wheel_radius, help="r [m] (%(default)g)")
    p.add_argument("--half-axle", type=_pos, default=DEFAULT_CART.half_axle, help="R [m] (%(default)g)")
    p.add_argument("--max-wheel-speed", type=_pos, default=DEFAULT_CART.max_wheel_speed,
                   help="wheel speed limit [rad/s] (%(default)g): commands are scaled into it, and it "
                        "bounds the plausible pose jump")
    p.add_argument("--cmd-timeout", type=_pos, default=DEFAULT_CMD_TIMEOUT,
                   help="[s] without command: one zero cmd_vel, then silence (%(default)g)")
    p.add_argument("--odom-timeout", type=_pos, default=ad.DEFAULT_ODOM_TIMEOUT,
                   help="[s] without pose: the robot goes offline (%(default)g)")
    p.add_argument("--jump-margin", type=_pos, default=ad.JUMP_MARGIN_XY,
                   help="[m] a pose further than v_max dt + this from the previous one is dropped "
                        "(%(default)g)")
    p.add_argument("--jump-margin-theta", type=_pos, default=ad.JUMP_MARGIN_THETA,
                   help="[rad] same for the heading, beyond omega_max dt (%(default)g)")
    add_process_logging(p)
    add_zenoh_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from robots.ros2.adapter import AdapterParams, CmdType, PoseSource, Ros2Adapter
    from robots.ros2.transport import make_transport
    from session.zconf import keys_from_args, open_session, setup_from_args

    log = setup_logging(args, "refcart.ros2")
    robots = dict(args.robot)
    if len(robots) != len(args.robot):
        raise ValueError("robot ids must be distinct")
    if len(set(robots.values())) != len(robots):
        raise ValueError("ROS namespaces must be distinct")
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise RuntimeError("refcart ros2 needs rosbags: pip install 'refcart[ros2]'") from None
    params = AdapterParams(
        cart=CartParams(wheel_radius=args.wheel_radius, half_axle=args.half_axle,
                        max_wheel_speed=args.max_wheel_speed),
        cmd_type=CmdType(args.cmd_type), pose_source=PoseSource(args.pose_source),
        cmd_timeout=args.cmd_timeout, odom_timeout=args.odom_timeout, jump_margin_xy=args.jump_margin,
        jump_margin_theta=args.jump_margin_theta, cmd_topic=args.cmd_topic, odom_topic=args.odom_topic,
        tf_topic=args.tf_topic, tf_static_topic=args.tf_static_topic, map_frame=args.map_frame,
        base_frame=args.base_frame, stats_log_period=args.stats_log_period)
    keys = keys_from_args(args)
    session = open_session(setup_from_args(args))
    transport = make_transport(args.transport, session, args.domain)
    adapter = Ros2Adapter(session, robots, transport, params, keys)

    def _stop(signum, frame):  # noqa: ARG001
        adapter.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    for link in adapter.links:
        log.info("%s <-> %s: pose from %s, commands to %s (%s) over %s", link.robot, link.namespace,
                 link.odom_topic if params.pose_source == PoseSource.ODOM else
                 f"tf {params.map_frame}->{params.base_frame}", link.cmd_topic, params.cmd_type.value,
                 transport.name + ("" if transport.name == "bridge" else f" domain {args.domain}"))
    log.info("fencing: commands with an epoch drop older epochs; without one each robot locks onto the "
             "first tracker id until %.2f s of silence", params.cmd_timeout)
    log.info("serving %d ROS 2 robot(s) under %r", len(robots), keys.prefix)
    try:
        adapter.run()
    finally:
        adapter.close()
        session.close()
    return 0
