"""The planner facade: start, goal, map, limits -> a timed reference trajectory."""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from control.kinematics import wrap_angle
from planner.caps import leg_caps, span_caps
from planner.errors import (
    GoalInCollision,
    InvalidInput,
    NoPathFound,
    OutOfBounds,
    ReferenceTooLong,
    StartInCollision,
)
from planner.geometry import Segment, merge_segments, sample_path
from planner.limits import Limits
from planner.maps.map import Map, load_map, map_from_dict
from planner.paths.cost import CostModel, Reversing, reverse_length
from planner.paths.costaware import LATTICE, Timing, candidate_paths, cost_aware_path, parse_timing
from planner.paths.rs import ReedsShepp
from planner.paths.search import DEFAULT_PLANNER as OMPL_DEFAULT_PLANNER
from planner.paths.search import PLANNERS as OMPL_PLANNERS
from planner.paths.search import plan_states
from planner.paths.shortcut import shortcut
from planner.reference.cc import CCTrajectory
from planner.reference.trajectory import ReferenceTrajectory
from planner.smoothing.certified import cc_reference
from planner.timing.bound import check_duration, duration_lower_bound
from planner.timing.segment import TimingError, time_segment
from planner.via import Via, half_straights, parse_vias, passes, straight_through, with_headings

#: Default minimum turning radius [m] (= DEFAULT_V_MAX / DEFAULT_OMEGA_MAX).
DEFAULT_TURNING_RADIUS = 0.5
#: Largest accepted |x|, |y| of a pose [m].
MAX_COORDINATE = 1e6
#: Default time budget of the sampling planner [s].
DEFAULT_TIME_BUDGET = 1.0
#: Arc-length step of the swept-footprint check, as a fraction of the map resolution.
SWEEP_STEP_FACTOR = 0.5
#: Number of planner attempts within the budget when a simplified path fails the final check.
MAX_ATTEMPTS = 3
#: Share of the remaining budget given to the sampling planner (the rest goes to shortcutting).
SAMPLER_SHARE = 0.7
#: Shortcutting always gets at least this long [s].
MIN_SHORTCUT_TIME = 0.05
#: The default planner: the cost-aware Hybrid-A* (bench/planner_cc.py); the OMPL planners plan the
#: shortest Reeds-Shepp path (reversing allowed, no penalties).
DEFAULT_PLANNER = LATTICE
#: Share of the budget the lattice planner may use when the sampling planner can take over.
LATTICE_SHARE = 0.6
#: The sampling planner that takes over from the lattice (it answers at its first solution).
FALLBACK_PLANNER = "RRTConnect"
#: Least share of the budget the sampling fallback of the lattice planner gets.
FALLBACK_MIN_SHARE = 0.25
#: Every planner name accepted by :func:`plan`.
PLANNERS = (LATTICE, *OMPL_PLANNERS)


def parse_pose(pose, name: str) -> tuple[float, float, float]:
    """Validate a pose (x [m], y [m], theta [rad]); theta is wrapped to (-pi, pi]."""
    if isinstance(pose, str):
        pose = pose.split(",")
    try:
        vals = [float(v) for v in pose]
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be three numbers x,y,theta, got {pose!r}", field=name) from exc
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise InvalidInput(f"{name} must be three finite numbers x,y,theta, got {pose!r}", field=name)
    if max(abs(vals[0]), abs(vals[1])) > MAX_COORDINATE:
        raise InvalidInput(f"{name} coordinates must be within +-{MAX_COORDINATE:g} m", field=name)
    return vals[0], vals[1], wrap_angle(vals[2])


def _as_map(world) -> Map | None:
    if world is None or isinstance(world, Map):
        return world
    if isinstance(world, dict):
        return map_from_dict(world)
    if isinstance(world, str | Path):
        return load_map(world)
    raise InvalidInput(f"map must be a Map, a dict or a path, got {type(world).__name__}", field="map")


def path_is_free(world: Map, start, segments: list[Segment], step: float | None = None) -> bool:
    """Whether the footprint swept along the path is certified collision-free.

    Samples every ``step`` [m] (default half a map cell) and applies the Lipschitz bound of
    :meth:`planner.maps.map.Map.swept_is_free` between samples.
    """
    if not segments:
        return bool(world.is_valid(start[0], start[1], start[2])[0])
    step = step or SWEEP_STEP_FACTOR * world.resolution
    poses, sigma, kappa = sample_path(start, segments, step, with_steps=True)
    return world.swept_is_free(poses, sigma, kappa)


def geometric_path(
    start,
    goal,
    world: Map | None,
    rs: ReedsShepp,
    time_budget: float,
    planner: str = OMPL_DEFAULT_PLANNER,
    seed: int | None = None,
    shortcuts: bool = True,
) -> list[Segment]:
    """Reeds-Shepp segments from ``start`` to ``goal``: exact shortest if free, else sampled + simplified."""
    direct = rs.segments(start, goal)
    if world is None or path_is_free(world, start, direct):
        return direct
    deadline = time.monotonic() + time_budget
    for attempt in range(MAX_ATTEMPTS):
        remaining = deadline - time.monotonic()
        if remaining <= 0.01:
            break
        # keep a share of the budget for another attempt should the dense final check fail
        share = remaining if attempt == MAX_ATTEMPTS - 1 else SAMPLER_SHARE * remaining
        waypoints = plan_states(
            world, rs, start, goal, share, planner=planner, seed=None if seed is None else seed + attempt
        )
        segs: list[Segment] = []
        for p, q in zip(waypoints[:-1], waypoints[1:], strict=True):
            segs.extend(rs.segments(p, q))
        segs = merge_segments(segs)
        if path_is_free(world, start, segs):
            if not shortcuts:
                return segs
            free = functools.partial(path_is_free, world)
            return shortcut(rs, start, goal, segs, free, max(deadline, time.monotonic() + MIN_SHORTCUT_TIME))
    raise NoPathFound(f"no collision-free path found within {time_budget:g} s")


def plan(
    start,
    goal,
    map=None,  # noqa: A002 - the documented contract name
    limits: Limits | dict | None = None,
    turning_radius: float | None = None,
    time_budget: float | None = None,
    planner: str = DEFAULT_PLANNER,
    seed: int | None = None,
    shortcuts: bool = True,
    timing: str | None = None,
    reversing: str | None = None,
    reverse_penalty: float | None = None,
    cusp_penalty: float | None = None,
    max_duration: float | None = None,
    via: Sequence | None = None,
    leg_v_max: Sequence[float | None] | None = None,
) -> ReferenceTrajectory | CCTrajectory:
    """Plan and time the reference cart's trajectory.

    Parameters
    ----------
    start, goal : (x [m], y [m], theta [rad]) or "x,y,theta"
    map : Map, dict (JSON map format), path to a JSON/YAML map, or None for free space
    limits : Limits or dict, default ``Limits()``
    turning_radius : float [m], default :data:`DEFAULT_TURNING_RADIUS`
    time_budget : float [s] most time the path search may take, default :data:`DEFAULT_TIME_BUDGET`
    planner : ``"lattice"`` (default: cost-aware Hybrid-A*, :mod:`planner.paths.lattice`) or an OMPL planner
        name (shortest Reeds-Shepp path by sampling, reversing allowed, no penalties)
    seed : optional seed of OMPL's random generator (honoured before its first draw in the process)
    shortcuts : shorten an OMPL path with exact Reeds-Shepp shortcuts (:mod:`planner.paths.shortcut`)
    timing : ``"cc"`` (default: curvature-continuous, rests only at cusps and the goal) or ``"rs_exact"``
        (the exact Reeds-Shepp path, at rest at every change of curvature)
    reversing : ``"quickest"`` (default: the best forward path and the cheapest penalised one are both
        timed and the one of least time cost is kept, :meth:`planner.paths.cost.CostModel.time_cost`),
        ``"forward_first"`` (forward only wherever a forward path is found, else penalised;
        :mod:`planner.paths.costaware`), ``"penalised"``, ``"allowed"`` or ``"forbidden"``
    reverse_penalty : float [-] >= 1, cost factor of a reverse metre (default 2.0; penalised, forward_first,
        quickest: there a reverse metre costs ``(reverse_penalty - 1) / v_max`` seconds more)
    cusp_penalty : float [m] >= 0, cost of a change of direction (default 1.0; penalised, forward_first,
        quickest: there a cusp costs ``cusp_penalty / v_max`` seconds)
    max_duration : float [s], optional
        The longest reference accepted: a path whose reference must last longer (estimated from its
        lengths and turns before timing, :func:`planner.timing.bound.duration_lower_bound`, then exactly
        before it is verified or sampled) raises ReferenceTooLong.  None: no cap.
    via : sequence, optional
        Poses the path passes in order, without stopping (:mod:`planner.via`): each ``[x, y, theta]``,
        ``[x, y]`` (position only) or ``{"pose": ..., "tolerance": [m, rad]}``, at most
        :data:`planner.via.MAX_VIAS`.  Where the reference passes each is in its ``info["via"]``.
    leg_v_max : sequence of float or None, optional
        [m/s] a speed cap per leg of the path, ``len(via) + 1`` of them (leg k ends at via k, the last at the
        goal; None: no cap but ``limits.v_max``): :mod:`planner.caps`.  The caps below ``limits.v_max`` are in
        the reference's ``info["leg_v_max"]``.

    Returns
    -------
    ReferenceTrajectory (``timing="rs_exact"``) or CCTrajectory (``timing="cc"``)

    Raises
    ------
    InvalidInput, OutOfBounds, StartInCollision, GoalInCollision, NoPathFound, ReferenceTooLong
    """
    start = parse_pose(start, "start")
    goal = parse_pose(goal, "goal")
    vias = with_headings(start, parse_vias(via, MAX_COORDINATE), goal)
    limits = limits if isinstance(limits, Limits) else Limits.from_dict(limits)
    caps = leg_caps(leg_v_max, len(vias) + 1, limits)
    if caps is not None and not vias:  # one leg: its cap is the path's speed limit
        limits, caps = dataclasses.replace(limits, v_max=caps[0]), None
    rho = DEFAULT_TURNING_RADIUS if turning_radius is None else turning_radius
    if isinstance(rho, bool) or not isinstance(rho, int | float) or not math.isfinite(rho) or rho <= 0:
        raise InvalidInput(f"turning_radius must be finite and > 0, got {rho!r}", field="turning_radius")
    cap = max_duration
    if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int | float)
                            or not math.isfinite(cap) or cap <= 0):
        raise InvalidInput(f"max_duration must be finite and > 0, got {max_duration!r}", field="max_duration")
    budget = DEFAULT_TIME_BUDGET if time_budget is None else time_budget
    if (
        isinstance(budget, bool)
        or not isinstance(budget, int | float)
        or not math.isfinite(budget)
        or budget <= 0
    ):
        raise InvalidInput(f"time_budget must be finite and > 0, got {budget!r}", field="time_budget")
    if planner not in PLANNERS:
        raise InvalidInput(
            f"unknown planner {planner!r} (choose from {', '.join(PLANNERS)})", field="planner"
        )
    mode = parse_timing(timing)
    model = CostModel.build(reversing, reverse_penalty, cusp_penalty)
    if planner != LATTICE and model.reversing is Reversing.FORBIDDEN:
        raise InvalidInput(
            f"planner {planner!r} plans Reeds-Shepp paths; reversing='forbidden' needs planner='{LATTICE}'",
            field="planner",
        )
    world = _as_map(map)
    if world is not None:
        for pose, name in ((start, "start"), (goal, "goal")):
            if not world.in_bounds(pose[0], pose[1]):
                raise OutOfBounds(
                    f"{name} ({pose[0]:g}, {pose[1]:g}) lies outside the map bounds {world.bounds}",
                    field=name,
                )
        if not world.is_valid(*start)[0]:
            raise StartInCollision(f"start pose {start} is in collision (footprint + margin)", field="start")
        if not world.is_valid(*goal)[0]:
            raise GoalInCollision(f"goal pose {goal} is in collision (footprint + margin)", field="goal")
        for k, v in enumerate(vias):
            if not world.in_bounds(v.x, v.y):
                raise OutOfBounds(f"via {k} ({v.x:g}, {v.y:g}) lies outside the map bounds {world.bounds}",
                                  field=f"via.{k}")
            if not world.is_valid(v.x, v.y, v.theta)[0]:
                raise GoalInCollision(f"via {k} ({v.x:g}, {v.y:g}, {v.theta:.4g}) is in collision "
                                      "(footprint + margin)", field=f"via.{k}")
    if vias:
        return _plan_through(start, vias, goal, world, limits, float(rho), float(budget), planner, seed,
                             shortcuts, mode, model, max_duration, caps)
    t_begin = time.perf_counter()
    candidates = _candidates(start, goal, world, float(rho), model, float(budget), planner, seed, shortcuts)
    path_time = time.perf_counter() - t_begin
    if len(candidates) == 1:
        segments, info = candidates[0]
        return _timed(start, goal, segments, {**info, "path_time": path_time}, limits, float(rho), world,
                      mode, planner, model, max_duration)
    # reversing quickest: time each candidate, keep the least time cost (the other's figures in the info)
    best = None
    tried = []
    error: Exception | None = None
    for segments, info in candidates:
        # a candidate that cannot beat the best one even at its duration's lower bound is not timed
        if best is not None and model.time_cost(
                duration_lower_bound(segments, limits), segments, limits.v_max) >= best[0]:
            tried.append({"forward": reverse_length(segments) == 0.0, "duration": None, "time_cost": None})
            continue
        try:
            ref = _timed(start, goal, segments, {**info, "path_time": path_time}, limits, float(rho), world,
                         mode, planner, model, max_duration)
        except (ReferenceTooLong, NoPathFound) as exc:
            error = error or exc  # the forward candidate's, the first one
            continue
        cost = model.time_cost(float(ref.duration), segments, limits.v_max)
        tried.append({"forward": reverse_length(segments) == 0.0, "duration": float(ref.duration),
                      "time_cost": cost})
        if best is None or cost < best[0]:
            best = (cost, ref)
    if best is None:
        assert error is not None
        raise error
    ref = best[1]
    if isinstance(getattr(ref, "info", None), dict):
        ref.info["quickest"] = {"time_cost": best[0], "candidates": tried}
    return ref


def _candidates(start, goal, world: Map | None, rho: float, model: CostModel, budget: float, planner: str,
                seed: int | None, shortcuts: bool) -> list[tuple[list[Segment], dict]]:
    """The paths from ``start`` to ``goal`` the timing chooses among: ``(segments, info)``, at least one.

    The lattice (both candidates of reversing ``quickest``, else the one of the model), falling back to
    the sampling planner's shortest path where the lattice finds none; or an OMPL planner's path.

    Raises
    ------
    NoPathFound
    """
    t_begin = time.perf_counter()
    if planner == LATTICE:
        share = 1.0 if model.reversing is Reversing.FORBIDDEN else LATTICE_SHARE
        try:
            if model.reversing is Reversing.QUICKEST:
                return candidate_paths(start, goal, world, rho, model, share * budget)
            return [cost_aware_path(start, goal, world, rho, model, share * budget)]
        except NoPathFound:
            # a start or goal too tight for the lattice: the sampling planner's shortest path, if any
            if model.reversing is Reversing.FORBIDDEN:
                raise
            # (at least a share of the budget, should a loaded machine have slowed the lattice)
            remaining = max(budget - (time.perf_counter() - t_begin), FALLBACK_MIN_SHARE * budget)
            segments = geometric_path(start, goal, world, ReedsShepp(rho), remaining,
                                      planner=FALLBACK_PLANNER, seed=seed, shortcuts=shortcuts)
            return [(segments, {"fallback": FALLBACK_PLANNER})]
    segments = geometric_path(start, goal, world, ReedsShepp(rho), budget, planner=planner, seed=seed,
                              shortcuts=shortcuts)
    return [(segments, {})]


def _quickest(candidates: list[tuple[list[Segment], dict]], model: CostModel, limits: Limits):
    """The candidate of least time cost at its duration's lower bound (a leg of a through-pose goal is
    chosen so, not timed: the legs are timed together)."""
    return min(candidates, key=lambda c: model.time_cost(duration_lower_bound(c[0], limits), c[0],
                                                         limits.v_max))


def _plan_through(start, vias: list[Via], goal, world: Map | None, limits: Limits, rho: float, budget: float,
                  planner: str, seed: int | None, shortcuts: bool, mode: Timing, model: CostModel,
                  max_duration: float | None, caps: tuple[float, ...] | None = None):
    """The timed reference from ``start`` through ``vias`` to ``goal`` (:mod:`planner.via`), leg k's speed
    capped at ``caps[k]`` [m/s] (None: ``limits.v_max`` on every leg).

    Each via is passed on the longest straight of :func:`planner.via.half_straights` that is free; the
    legs between them share the budget (what is left, evenly over the legs left) and are chosen as
    :func:`plan` chooses a path (reversing ``quickest``: by their time cost's lower bound); the path is
    timed as one reference, the smoothing cut at every via so that each is passed exactly.

    Raises
    ------
    NoPathFound
        No room for a straight through a via, or a leg with no path (field ``via.<k>`` of the via the
        leg ends at; ``pose`` for the last leg).
    ReferenceTooLong, OutOfBounds, GoalInCollision
    """
    t_begin = time.perf_counter()
    ends: list[tuple[tuple[float, float, float], tuple[float, float, float], Segment]] = []
    points = [start, *((v.x, v.y) for v in vias), goal]
    for k, v in enumerate(vias):
        halves = half_straights(points[k], v, points[k + 2])
        for half in halves:
            approach, depart, straight = straight_through(v, half)
            if world is None or (world.in_bounds(approach[0], approach[1])
                                 and world.in_bounds(depart[0], depart[1])
                                 and path_is_free(world, approach, [straight])):
                ends.append((approach, depart, straight))
                break
        else:
            raise NoPathFound(f"via {k}: no room to pass it on a straight of {2 * halves[-1]:.3g} m "
                              "in its heading (footprint + margin)", field=f"via.{k}")
    froms = [start, *(d for _, d, _ in ends)]
    tos = [*(a for a, _, _ in ends), goal]
    chunks: list[list[Segment]] = []
    infos = []
    for k, (a, b) in enumerate(zip(froms, tos, strict=True)):
        left = budget - (time.perf_counter() - t_begin)
        leg_budget = max(left, FALLBACK_MIN_SHARE * budget) / (len(froms) - k)
        try:
            segs, info = _quickest(_candidates(a, b, world, rho, model, leg_budget, planner, seed, shortcuts),
                                   model, limits)
        except NoPathFound as exc:
            field = f"via.{k}" if k < len(vias) else "goal"
            to = f"via {k}" if k < len(vias) else "the goal"
            raise NoPathFound(f"no path to {to}: {exc.message}", field=field) from exc
        # via k's straight is cut in its middle, at the via: its first half ends leg k, its second opens
        # leg k + 1
        before = [Segment(0.0, 1, 0.5 * ends[k - 1][2].length)] if k > 0 else []
        after = [Segment(0.0, 1, 0.5 * ends[k][2].length)] if k < len(vias) else []
        chunks.append([*before, *segs, *after])
        infos.append(info)
    merged = [merge_segments(c) for c in chunks]
    segments = [seg for c in merged for seg in c]
    breaks = list(np.cumsum([len(c) for c in merged])[:-1])
    info = {"path_time": time.perf_counter() - t_begin, "legs": infos}
    if caps is not None:
        info["leg_v_max"] = list(caps)
    ref = _timed(start, goal, segments, info, limits, rho, world, mode, planner, model, max_duration, breaks,
                 caps)
    via_info = [{**v.to_dict(), **p} for v, p in zip(vias, passes(ref, vias), strict=True)]
    if isinstance(getattr(ref, "info", None), dict):
        ref.info["via"] = via_info
    else:
        ref.info = {"via": via_info}
    return ref


def _timed(start, goal, segments: list[Segment], info: dict, limits: Limits, rho: float, world: Map | None,
           mode: Timing, planner: str, model: CostModel, max_duration: float | None,
           breaks: Sequence[int] = (), caps: Sequence[float] | None = None):
    """The timed reference along ``segments`` (curvature-continuous or exact, as ``mode`` says); the
    smoothing is cut at ``breaks`` (a through-pose path's vias, :func:`_plan_through`), and the speed of
    the stretch before each break and of the last one capped by ``caps`` [m/s] (None: no cap).

    Raises
    ------
    ReferenceTooLong, NoPathFound
    """
    if max_duration is not None:
        check_duration(duration_lower_bound(segments, limits), max_duration, segments, estimated=True)
    if mode is Timing.CC:
        info = {**info, "planner": planner, **model.to_dict()}
        try:
            return cc_reference(start, goal, segments, limits, rho, world, info=info,
                                max_duration=max_duration, breaks=breaks, leg_v_max=caps)
        except (TimingError, ValueError):
            pass  # not expected (every CC reference is verified): the exact timing below is the safe one
    exact = merge_segments(segments)  # (a via's straight is one segment, not a rest at its middle)
    try:
        per = _segment_limits(segments, exact, limits, breaks, caps)
        profiles = [time_segment(seg, lim) for seg, lim in zip(exact, per, strict=True)]
    except TimingError as exc:
        raise NoPathFound(f"timing failed: {exc}") from exc
    ref = ReferenceTrajectory(start, goal, exact, profiles, limits, rho)
    if max_duration is not None:
        check_duration(float(ref.duration), max_duration, exact)
    return ref


def _segment_limits(segments: list[Segment], exact: list[Segment], limits: Limits, breaks: Sequence[int],
                    caps: Sequence[float] | None) -> list[Limits]:
    """The limits of each of the ``exact`` segments (``segments`` merged): ``limits`` with ``v_max`` the
    least of ``caps`` over the segment (the caps change at the arc lengths of ``breaks`` along
    ``segments``; a merged straight through a via keeps the lower cap of its two legs)."""
    if caps is None:
        return [limits] * len(exact)
    lengths = np.array([seg.length for seg in segments], dtype=float)
    cuts = [float(np.sum(lengths[:b])) for b in breaks]
    per = span_caps(cuts, caps, [seg.length for seg in exact])
    return [dataclasses.replace(limits, v_max=float(v)) for v in per]
