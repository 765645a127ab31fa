"""The ``refcart`` command: a thin dispatcher over the subcommands of each package (no package imports it).

Each subcommand lives in the package that owns it and is imported only when it is
invoked, so ``refcart simulate`` never loads Zenoh and ``refcart goal`` never loads OMPL.
A module named in :data:`COMMANDS` exposes ``register(subparsers)``, which adds its
sub-parser(s) with ``set_defaults(func=handler)``; ``handler(args) -> int`` returns the
exit code.  Any error that escapes a handler is printed as one line (no traceback
unless ``REFCART_DEBUG=1``) and the exit code is 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("offline.cli", "integrate a closed-loop scenario offline (RK4) to CSV/PNG"),
    "figures": ("offline.cli", "reproduce the paper's Figs 3-7"),
    "plan": ("planner.cli", "plan a Reeds-Shepp path and time it with Ruckig"),
    "tracker": ("tracker.cli", "run the fixed-rate tracker over Zenoh"),
    "send": ("tracker.cli", "send a planned trajectory (or cancel) to a tracker over Zenoh"),
    "sim": ("robots.sim_cli", "run simulated carts over Zenoh"),
    "ros2": ("robots.ros2.cli", "serve ROS 2 diff-drive robots as refcart carts"),
    "vda5050": ("robots.vda5050.cli", "serve refcart robots as VDA 5050 vehicles on an MQTT broker"),
    "serve": ("refcart.serve", "run the REST service (uvicorn)"),
    "up": ("refcart.up", "start the whole system on this machine"),
    "goal": ("clients.cli", "send a goal to a robot"),
    "goals": ("clients.cli", "list goals"),
    "robots": ("clients.cli", "list robots"),
    "cancel": ("clients.cli", "cancel a goal"),
    "pause": ("clients.cli", "hold a robot where it stands (its goal waits) until resumed"),
    "resume": ("clients.cli", "resume a paused robot"),
    "watch": ("clients.cli", "watch a robot's live tracking error and speeds"),
}


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="refcart",
        description="refcart: trajectory service for wheeled carts.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands:\n" + "\n".join(f"  {name:<10} {hlp}" for name, (_, hlp) in COMMANDS.items()),
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``refcart`` command line and return its exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    if not argv or argv[0] in ("-h", "--help"):
        top.print_help()
        return 0 if argv else 2
    name = argv[0]
    if name not in COMMANDS:
        print(f"refcart: error: unknown command {name!r} (see refcart --help)", file=sys.stderr)
        return 2
    module_name, _ = COMMANDS[name]
    parser = argparse.ArgumentParser(prog="refcart")
    sub = parser.add_subparsers(dest="command", required=True)
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:  # a missing optional part, never a traceback
        print(f"refcart {name}: error: cannot load {module_name}: {exc}", file=sys.stderr)
        return 1
    module.register(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # noqa: BLE001 - the one place errors become a message
        if os.environ.get("REFCART_DEBUG"):
            raise
        print(f"refcart {name}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
