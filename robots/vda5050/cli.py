"""``refcart vda5050``: refcart robots as VDA 5050 vehicles on an MQTT broker (docs/vda5050.md)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import threading

from process.cliargs import add_process_logging, positive, setup_logging
from wire.vda5050.topics import INTERFACE, MANUFACTURER

__all__ = ["parse_robot", "register", "run"]

#: environment: the broker password (never on the command line), and a JSON file of per-vehicle logins
PASSWORD_ENV = "REFCART_MQTT_PASSWORD"
CREDENTIALS_ENV = "REFCART_MQTT_CREDENTIALS"


def parse_robot(text: str) -> tuple[str, str]:
    """``cart1`` -> ``("cart1", "cart1")``; ``cart1=AGV-7`` -> ``("cart1", "AGV-7")`` (robot, serial)."""
    from wire.errors import ProtocolError
    from wire.keys import validate_robot_id
    from wire.vda5050.topics import Topics

    robot, _, serial = text.partition("=")
    serial = serial or robot
    try:
        validate_robot_id(robot)
        Topics(INTERFACE, "v2", MANUFACTURER, serial)
    except (ProtocolError, ValueError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return robot, serial


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``vda5050`` sub-command."""
    from wire.vda5050.schemas import SUPPORTED_VERSIONS

    p = subparsers.add_parser(
        "vda5050",
        help="refcart robots as VDA 5050 vehicles on an MQTT broker",
        description="Each --robot ID[=SERIAL] answers on INTERFACE/v2/MANUFACTURER/SERIAL/<topic>; its "
        "orders "
        "become goals of the REST service at --url (token: REFCART_TOKEN).  See docs/vda5050.md.",
    )
    p.add_argument("--broker", required=True, metavar="URL", help="mqtt://HOST:PORT or mqtts://HOST:PORT")
    p.add_argument("--username", default=None, help=f"broker user (password: ${PASSWORD_ENV})")
    p.add_argument("--cafile", default=None, help="CA certificate of a TLS broker (default: the system's)")
    p.add_argument(
        "--robot",
        action="append",
        type=parse_robot,
        required=True,
        metavar="ID[=SERIAL]",
        help="refcart robot id, and its serial number (default the id); repeatable",
    )
    p.add_argument("--manufacturer", default=MANUFACTURER)
    p.add_argument("--interface", default=INTERFACE, help="first topic level (default %(default)s)")
    p.add_argument(
        "--vda-version",
        choices=SUPPORTED_VERSIONS,
        default="2.0.0",
        help="header version sent and the only one accepted (default %(default)s)",
    )
    p.add_argument(
        "--url",
        default=os.environ.get("REFCART_URL", "http://127.0.0.1:8000"),
        help="the REST service (default $REFCART_URL or %(default)s)",
    )
    p.add_argument(
        "--map-id",
        default="refcart",
        help="the mapId reported in agvPosition and required of every order node (the service's "
        "current map; default %(default)s)",
    )
    p.add_argument(
        "--start-range",
        type=positive,
        default=0.25,
        help="[m] a new order's first node must be this close, or within its allowedDeviationXY",
    )
    p.add_argument("--state-period", type=positive, default=0.5, help="[s] state while an order is held")
    p.add_argument("--idle-state-period", type=positive, default=15.0, help="[s] state otherwise (<= 30)")
    p.add_argument("--visualization-period", type=float, default=1.0, help="[s] visualization (0: none)")
    add_process_logging(p, stats=False)
    p.set_defaults(func=run)


def _spec():  # noqa: ANN202 - wire.vda5050.messages.VehicleSpec
    """The factsheet's cart: the tracker loop's bounds, the default cart's wheels, the planner's default
    footprint (a map may set another: docs/vda5050.md)."""
    from control.cart import DEFAULT_CART
    from control.loop import DEFAULT_LOOP
    from planner.maps.footprint import DEFAULT_RADIUS
    from wire.vda5050.messages import VehicleSpec

    return VehicleSpec(
        "refcart-cart",
        speed_max=DEFAULT_LOOP.v_max,
        acceleration_max=DEFAULT_LOOP.a_max,
        deceleration_max=DEFAULT_LOOP.a_max,
        wheel_radius=DEFAULT_CART.wheel_radius,
        half_axle=DEFAULT_CART.half_axle,
        radius=DEFAULT_RADIUS,
    )


def run(args: argparse.Namespace) -> int:
    from robots.vda5050.adapter import Adapter, parse_broker
    from robots.vda5050.rest import Rest
    from robots.vda5050.vehicle import VehicleConfig

    setup_logging(args, "refcart.vda5050")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # not a line per poll
    broker = parse_broker(args.broker)
    broker = type(broker)(
        broker.host, broker.port, broker.tls, args.cafile, args.username, os.environ.get(PASSWORD_ENV)
    )
    credentials = None
    if os.environ.get(CREDENTIALS_ENV):
        with open(os.environ[CREDENTIALS_ENV], encoding="utf-8") as f:
            credentials = {k: (v[0], v[1]) for k, v in json.load(f).items()}
    spec = _spec()
    configs = [
        VehicleConfig(robot, serial, args.manufacturer, args.vda_version, args.map_id, args.start_range, spec)
        for robot, serial in args.robot
    ]
    rest = Rest(args.url, os.environ.get("REFCART_TOKEN"))
    adapter = Adapter(
        configs,
        rest,
        broker,
        args.interface,
        credentials,
        args.state_period,
        min(args.idle_state_period, 30.0),
        args.visualization_period,
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(
        f"refcart vda5050: {len(configs)} vehicles on {broker.host}:{broker.port} "
        f"({args.interface}/v2/{args.manufacturer}/...), VDA 5050 {args.vda_version}",
        flush=True,
    )
    try:
        adapter.run(stop)
    finally:
        rest.close()
    return 0
