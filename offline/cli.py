"""``refcart simulate`` and ``refcart figures``: the offline simulator's command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "simulate_main", "figures_main"]

#: exit code for a bad scenario or a failed run
EXIT_BAD_INPUT = 2


def _error(cmd: str, msg: str) -> int:
    print(f"refcart {cmd}: error: {msg}", file=sys.stderr)
    return EXIT_BAD_INPUT


def simulate_main(args: argparse.Namespace) -> int:
    """Run one scenario file and write its CSV (and optional PNG)."""
    from offline.scenario import ScenarioError, load_scenario, run_scenario, write_csv
    from offline.simulate import SimulationError

    out = Path(args.out)
    for p, what in ((out, "--out"), (Path(args.plot) if args.plot else None, "--plot")):
        if p is not None and not p.parent.is_dir():
            return _error("simulate", f"{what}: directory {p.parent} does not exist")
    try:
        sc = load_scenario(args.scenario)
        result = run_scenario(sc)
    except (ScenarioError, SimulationError) as exc:
        return _error("simulate", str(exc))
    try:
        write_csv(result, out)
    except OSError as exc:
        return _error("simulate", f"--out: cannot write {out}: {exc.strerror or exc}")
    msg = f"wrote {out} ({len(result.t)} rows"
    if args.plot:
        from offline.figures import plot_run

        try:
            plot_run(result, args.plot, sc, title=f"{Path(args.scenario).name}")
        except OSError as exc:
            return _error("simulate", f"--plot: cannot write {args.plot}: {exc.strerror or exc}")
        msg += f"), {args.plot}"
    else:
        msg += ")"
    if sc.reference_kind == "park":
        import math

        gx, gy, gth = sc.reference.goal
        x, y, th = result["x"][-1, 0], result["y"][-1, 0], result["theta"][-1, 0]
        dth = math.remainder(th - gth, 2.0 * math.pi)
        ts = None if result.stop_time is None else float(result.stop_time[0])
        when = f"stopped at t = {ts:.4g} s" if ts is not None and math.isfinite(ts) else "not stopped"
        dist = math.hypot(x - gx, y - gy)
        print(f"{msg}; {when}; final pose error to the goal {dist:.3g} m, {dth:.3g} rad")
        return 0
    ex, ey, et = result["e_x"][-1, 0], result["e_y"][-1, 0], result["e_theta"][-1, 0]
    print(f"{msg}; final error e_x = {ex:.3g} m, e_y = {ey:.3g} m, e_theta = {et:.3g} rad")
    return 0


def figures_main(args: argparse.Namespace) -> int:
    """Write fig3.png ... fig7.png."""
    from offline.figures import SCENARIO_DIR, make_figures
    from offline.scenario import ScenarioError
    from offline.simulate import SimulationError

    src = Path(args.scenarios) if args.scenarios else SCENARIO_DIR
    if not src.is_dir():
        return _error("figures", f"--scenarios: directory {src} does not exist")
    try:
        paths = make_figures(args.out, src)
    except (ScenarioError, SimulationError) as exc:
        return _error("figures", str(exc))
    except OSError as exc:
        return _error("figures", f"--out: cannot write into {args.out}: {exc.strerror or exc}")
    for p in paths:
        print(f"wrote {p}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` and ``figures`` sub-parsers."""
    p = subparsers.add_parser(
        "simulate",
        help="integrate a closed-loop scenario offline (RK4) to CSV/PNG",
        description="Simulate the closed loop of a scenario JSON file and write one CSV row per dt.",
    )
    p.add_argument("scenario", help="scenario JSON file")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.add_argument("--plot", default=None, help="also plot the run to this PNG file")
    p.set_defaults(func=simulate_main)

    f = subparsers.add_parser(
        "figures",
        help="reproduce the paper's Figs 3-7",
        description="Simulate the figure scenarios and write fig3.png ... fig7.png.",
    )
    f.add_argument("--out", required=True, help="directory to write the PNG files into (created if missing)")
    f.add_argument("--scenarios", default=None, help="directory of fig3.json ... fig7.json")
    f.set_defaults(func=figures_main)
