"""Step 1 of the goal pipeline: a goal body checked against its mode, defaults filled in.

:func:`check_goal` is pure: the law against the mode (``control.catalogue.LAWS``: kind, default d,
design point) and the settings' defaults give a :class:`CheckedGoal`; a law that does not fit is refused
with :class:`~service.errors.LawInvalid` before anything else happens, and a limit above the trackers'
command bound with :class:`~service.errors.LimitAboveTracker` (the schema refused one below its floor).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from control.catalogue import LAWS, make_law
from control.laws import LawError, LawKind
from planner.paths.cost import DEFAULT_CUSP_PENALTY, DEFAULT_REVERSE_PENALTY
from service import errors
from service.api.schemas import (
    DEFAULT_REVERSING,
    DEFAULT_TIMING,
    PENALISED_MODES,
    GoalIn,
    LawIn,
    PlanningOut,
    Reversing,
)
from service.planning import Pose3
from wire.states import Mode


@dataclass(frozen=True)
class LawChoice:
    """The law a goal's tracker runs, as the protocol carries it."""

    spec: dict[str, Any] | None  # {"name", "gains"}; None = the tracker's default law for the mode
    d: float | None  # [m] controlled-point offset of a point goal; None = the tracker's default


def check_law(mode: Mode, law: LawIn | None) -> LawChoice:
    """Check ``law`` against ``mode`` and the law's own conditions.

    Parameters
    ----------
    mode : Mode
        The goal's mode: ``point`` takes a point law (eq13, eq14), ``path`` and ``park`` a tracking law.
    law : LawIn or None
        The requested law; None keeps the tracker's default for the mode.

    Returns
    -------
    LawChoice
        The law spec and, for a point goal, the law's default controlled point d [m] (eq13: 0).

    Raises
    ------
    service.errors.LawInvalid
        Wrong kind for the mode (field ``law.name``), a broken condition (``law``), or a linear law
        without its fixed design point (``law.gains``).
    """
    if law is None:
        return LawChoice(None, None)
    spec = law.model_dump()
    point = mode == Mode.POINT
    info = LAWS[spec["name"]]
    if (info.kind is LawKind.POINT) != point:
        need = "a point law (eq13, eq14)" if point else "a tracking law (eq25, lq, eq26, eq28)"
        raise errors.LawInvalid(f"mode {mode.value} needs {need}, got {spec['name']}", field="law.name")
    d = info.default_d  # [m] the law's own controlled point
    try:
        make_law(spec, d=d)
    except LawError as exc:
        raise errors.LawInvalid(str(exc), field="law") from exc
    if info.needs_design_point and "v_r" not in spec["gains"]:
        # Planned and parking references come to rest (cusps, the goal), where a linear law scheduled
        # on the current (v_r, omega_r) is undefined (paper §5.2): refuse it now rather than accept a
        # goal that fails at its first stop.
        need = "v_r" if spec["name"] == "eq25" else "v_r and omega_r"
        raise errors.LawInvalid(
            f"{spec['name']} needs a design point (gains {need}): the references of mode "
            f"{mode.value} come to rest, where the linear law is undefined",
            field="law.gains",
        )
    return LawChoice(spec, d if point else None)


#: units of the limits, by name (for the messages)
LIMIT_UNITS = {"v_max": "m/s", "a_max": "m/s^2", "j_max": "m/s^3", "omega_max": "rad/s",
               "alpha_max": "rad/s^2"}


def check_limits(limits: Mapping[str, float] | None, bounds: Mapping[str, float]) -> None:
    """Refuse a limit above the trackers' own command bound: the reference would outrun the cart.

    Parameters
    ----------
    limits : mapping or None
        The goal's limits as given [m/s, m/s^2, m/s^3, rad/s, rad/s^2]; None = the planner's defaults.
    bounds : mapping
        The trackers' bounds by limit name (``Settings.tracker_limits``); a limit not named is unbounded
        here (the jerk: the tracker has no jerk bound).

    Raises
    ------
    service.errors.LimitAboveTracker
        Naming the field ``limits.<name>`` and the trackers' bound.
    """
    for name, value in (limits or {}).items():
        bound = bounds.get(name)
        if bound is not None and value > bound:
            unit = LIMIT_UNITS[name]
            raise errors.LimitAboveTracker(
                f"limits.{name} = {value:g} {unit} is above the trackers' bound of {bound:g} {unit} "
                f"(setting tracker_{name}): the cart could not follow the reference", field=f"limits.{name}")


@dataclass(frozen=True)
class CheckedGoal:
    """A goal body that passed :func:`check_goal`, defaults filled in."""

    robot: str
    mode: Mode
    pose: Pose3  # [m, m, rad] goal pose
    tolerance: tuple[float, float]  # [m, rad] success tolerance
    limits: dict[str, float] | None  # [m/s, m/s^2, m/s^3, rad/s, rad/s^2] as given; None = planner's
    law: LawChoice
    planning: PlanningOut | None = None  # path goals: the planning options, defaults filled in
    # path goals through vias: each {"pose": [x, y(, theta)] [m, m, rad], "tolerance": [m(, rad)] or None}
    via: tuple[dict[str, Any], ...] = ()
    # path goals: [m/s] a speed cap per leg (len(via) + 1; None: limits.v_max only); None: no caps
    leg_v_max: tuple[float | None, ...] | None = None


def planning_options(body: GoalIn) -> PlanningOut | None:
    """The planning options of a path goal with the planner's defaults filled in (None for park and
    point goals, which plan no path): what the goal's record shows and the planner gets.

    The penalties are None unless reversing is penalised or forward_first (the schema refuses them
    otherwise).
    """
    if Mode(body.mode) is not Mode.PATH:
        return None
    reversing = Reversing(body.reversing or DEFAULT_REVERSING)
    if reversing not in PENALISED_MODES:
        return PlanningOut(timing=body.timing or DEFAULT_TIMING, reversing=reversing)
    return PlanningOut(
        timing=body.timing or DEFAULT_TIMING,
        reversing=reversing,
        reverse_penalty=DEFAULT_REVERSE_PENALTY if body.reverse_penalty is None else body.reverse_penalty,
        cusp_penalty=DEFAULT_CUSP_PENALTY if body.cusp_penalty is None else body.cusp_penalty,
    )


def check_goal(robot: str, body: GoalIn, default_tolerance: tuple[float, float],
               tracker_limits: Mapping[str, float] | None = None) -> CheckedGoal:
    """:func:`check_law`, :func:`check_limits` against ``tracker_limits`` (None: not checked), then the
    tolerance default [m, rad] and the planning options; raises LawInvalid or LimitAboveTracker."""
    law = check_law(body.mode, body.law)
    limits = body.limits.model_dump(exclude_none=True) if body.limits is not None else None
    check_limits(limits, tracker_limits or {})
    return CheckedGoal(
        robot=robot,
        mode=Mode(body.mode),
        pose=tuple(body.pose),
        tolerance=tuple(body.tolerance or default_tolerance),
        limits=limits,
        law=law,
        planning=planning_options(body),
        via=tuple(v.to_planner() for v in body.via or ()),
        leg_v_max=None if body.leg_v_max is None else tuple(body.leg_v_max),
    )
