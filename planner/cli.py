"""``refcart plan``: plan a Reeds-Shepp path and time it with Ruckig, to JSON (and PNG)."""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path

from planner.errors import InvalidInput


def register(subparsers) -> None:
    """Add the ``plan`` sub-parser."""
    p = subparsers.add_parser(
        "plan",
        help="plan a Reeds-Shepp path and time it with Ruckig",
        description="Plan the reference cart's trajectory from START to GOAL and write it as JSON.",
    )
    # Let poses such as "-1.5,2,0" be values, not options (argparse only knows plain negative numbers).
    if hasattr(p, "_negative_number_matcher"):
        p._negative_number_matcher = re.compile(
            r"^-\d+$|^-\d*\.\d+$|^-[\d.]+([eE][-+]?\d+)?(,[-+]?[\d.eE+-]+)+$"
        )
    p.add_argument("--start", required=True, metavar="X,Y,THETA", help="start pose [m, m, rad]")
    p.add_argument("--goal", required=True, metavar="X,Y,THETA", help="goal pose [m, m, rad]")
    p.add_argument(
        "--map", metavar="MAP", help="map: JSON (bounds/obstacles/footprint) or ROS map_server YAML"
    )
    p.add_argument(
        "--limits", metavar="LIMITS.json", help="limits JSON {v_max, a_max, j_max, omega_max, alpha_max}"
    )
    p.add_argument(
        "--turning-radius", type=float, metavar="RHO", help="minimum turning radius [m] (default 0.5)"
    )
    p.add_argument(
        "--dt", type=float, default=0.01, help="sample period of the JSON samples [s] (default 0.01)"
    )
    p.add_argument("--time-budget", type=float, help="sampling-planner budget with obstacles [s] (default 1)")
    p.add_argument(
        "--planner",
        default=None,
        help="'lattice' (default: cost-aware Hybrid-A*) or an OMPL planner (shortest Reeds-Shepp path)",
    )
    p.add_argument(
        "--timing",
        default=None,
        metavar="{cc,rs_exact}",
        help="cc (default: curvature-continuous, rests only at cusps and the goal) or rs_exact "
        "(the exact Reeds-Shepp path, at rest at every change of curvature)",
    )
    p.add_argument(
        "--reverse",
        default=None,
        metavar="{quickest,forward_first,penalised,allowed,forbidden}",
        help="reversing mode (default quickest: the best forward plan and the best penalised one are "
        "timed, the least time cost wins; forward_first: forward only wherever a forward path is found, "
        "else penalised)",
    )
    p.add_argument(
        "--reverse-penalty",
        type=float,
        default=None,
        metavar="F",
        help="cost factor of a reverse metre (default 2)",
    )
    p.add_argument(
        "--cusp-penalty",
        type=float,
        default=None,
        metavar="M",
        help="cost of a change of direction [m] (default 1)",
    )
    p.add_argument("--out", required=True, metavar="TRAJ.json", help="output trajectory JSON")
    p.add_argument("--plot", metavar="TRAJ.png", help="also write a plot")
    p.set_defaults(func=handler)


def _read_json(path: str, what: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except OSError as exc:
        raise InvalidInput(f"cannot read {what} file {path}: {exc.strerror or exc}", field=what) from exc
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"{what} file {path} is not valid JSON: {exc}", field=what) from exc


def handler(args: argparse.Namespace) -> int:
    """Run ``refcart plan``; errors are raised with a one-line message."""
    from planner.api import DEFAULT_PLANNER, PLANNERS, parse_pose, plan
    from planner.limits import Limits
    from planner.maps.map import load_map

    for path, flag in ((args.out, "--out"), (args.plot, "--plot")):
        if path is not None:
            parent = Path(path).resolve().parent
            if not parent.is_dir() or not os.access(parent, os.W_OK):
                raise InvalidInput(
                    f"{flag} {path}: directory {parent} does not exist or is not writable", field=flag
                )
    start = parse_pose(args.start, "--start")
    goal = parse_pose(args.goal, "--goal")
    limits = Limits.from_dict(_read_json(args.limits, "limits")) if args.limits else Limits()
    world = load_map(args.map) if args.map else None
    planner = args.planner or DEFAULT_PLANNER
    if planner not in PLANNERS:
        raise InvalidInput(
            f"unknown --planner {planner!r} (choose from {', '.join(PLANNERS)})", field="planner"
        )
    if not (args.dt > 0 and args.dt < 1e3):
        raise InvalidInput(f"--dt must be in (0, 1000) s, got {args.dt}", field="dt")
    ref = plan(
        start,
        goal,
        map=world,
        limits=limits,
        turning_radius=args.turning_radius,
        time_budget=args.time_budget,
        planner=planner,
        timing=args.timing,
        reversing=args.reverse,
        reverse_penalty=args.reverse_penalty,
        cusp_penalty=args.cusp_penalty,
    )
    doc = ref.to_json(dt=args.dt)
    out = Path(args.out)
    if args.plot:
        from planner.plot import plot_trajectory

        try:
            plot_trajectory(ref, args.plot, world)
        except OSError as exc:
            raise InvalidInput(f"cannot write {args.plot}: {exc.strerror or exc}", field="plot") from exc
    try:
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(doc))
        tmp.replace(out)  # all or nothing
    except OSError as exc:
        raise InvalidInput(f"cannot write {out}: {exc.strerror or exc}", field="out") from exc
    extra = ""
    if getattr(ref, "rs_deviation", None) is not None:
        extra = f", {len(ref.stops)} stops, {ref.rs_deviation:.3f} m from the Reeds-Shepp path"
    print(
        f"planned {ref.length:.3f} m in {len(ref.segments)} segments ({len(ref.cusps)} cusps{extra}), "
        f"duration {ref.duration:.3f} s -> {out}" + (f", plot {args.plot}" if args.plot else "")
    )
    return 0
