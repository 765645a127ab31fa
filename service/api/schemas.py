"""Request and response bodies of the REST API (pydantic v2).

Request bodies are strict: unknown fields, strings for numbers, booleans for numbers, NaN, ±Inf, absurd
magnitudes and headings outside [−π, π] are refused with HTTP 422 naming the field.  Units are in every
field description.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    StrictBool,
    StringConstraints,
    ValidationInfo,
    WithJsonSchema,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError, ValidationError

from control.catalogue import LAW_NAMES, MATRIX_GAINS
from control.kinematics import wrap_angle
from planner.limits import MIN_A_MAX, MIN_ALPHA_MAX, MIN_J_MAX, MIN_OMEGA_MAX, MIN_V_MAX
from planner.paths.cost import DEFAULT_CUSP_PENALTY, DEFAULT_REVERSE_PENALTY, MAX_PENALTY, Reversing
from planner.paths.cost import DEFAULT_REVERSING as PLANNER_DEFAULT_REVERSING
from planner.paths.cost import PENALISED_MODES as PLANNER_PENALISED_MODES
from planner.paths.costaware import Timing
from planner.via import DEFAULT_VIA_TOLERANCE, MAX_VIA_TOLERANCE, MAX_VIAS
from service.goals.states import GoalState
from wire import states as wire_states
from wire.errors import ProtocolError
from wire.fields import MAX_GAIN_DIM, decode_gain
from wire.keys import ROBOT_ID_PATTERN, validate_robot_id

# Named magnitude bounds ("absurd magnitude" = outside these).  The limits' floors are the planner's
# (planner.limits.FLOORS); a limit above the trackers' own bound is refused after the schema
# (service.goals.checks.check_limits, Settings.tracker_limits).
MAX_COORD = 1.0e3  # [m] |x|, |y| of any pose (a cart beyond 1 km of the origin is absurd)
MAX_TOL_DIST = 10.0  # [m]
MAX_V = 20.0  # [m/s]
MAX_A = 50.0  # [m/s^2]
MAX_J = 1000.0  # [m/s^3]
MAX_OMEGA = 20.0  # [rad/s]
MAX_ALPHA = 200.0  # [rad/s^2]
MAX_GAIN = 1.0e4  # [-] |gain| of a control law
MAX_PAGE = 500  # goals per page
MIN_REVERSE_PENALTY = 1.0  # [-] a reverse metre costs at least a forward one (planner.paths.cost.CostModel)

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
_OUT = ConfigDict(extra="forbid")

Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]  # a JSON number (no string, no bool)
Coord = Annotated[Num, Field(ge=-MAX_COORD, le=MAX_COORD)]
# any finite angle, as people write it (3.1416, 7.0, -270 degrees in radians), is taken modulo 2 pi into
# (-pi, pi]: the goal's record, its reference and its events carry the wrapped angle
Heading = Annotated[Num, AfterValidator(wrap_angle)]  # [rad]


def _robot_id(value: str) -> str:
    """The wire's robot-id rule beyond its pattern (the reserved first key segments)."""
    try:
        return validate_robot_id(value)
    except ProtocolError as exc:
        raise PydanticCustomError("robot_id", "{problem}", {"problem": str(exc)}) from None


# the wire's robot-id rule (wire.keys): its pattern (in the OpenAPI document) and the reserved ids
RobotId = Annotated[str, StringConstraints(pattern=ROBOT_ID_PATTERN), AfterValidator(_robot_id)]
GoalId = Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{32}$")]


# path: planned Reeds-Shepp/Ruckig reference, then parking if not within tolerance;
# park: periodic parking reference around the goal (Fig. 6); point: eq. (14) stabilisation of N.
Mode = wire_states.Mode


DEFAULT_TIMING = Timing.CC
DEFAULT_REVERSING = PLANNER_DEFAULT_REVERSING
#: The reversing modes that use reverse_penalty and cusp_penalty (forward_first: in its fallback).
PENALISED_MODES = PLANNER_PENALISED_MODES
#: The planning options of a goal body: they shape the planned path, so only ``path`` goals take them.
PLAN_OPTIONS = ("timing", "reversing", "reverse_penalty", "cusp_penalty")


# ----------------------------------------------------------------------------------------------- requests


class LimitsIn(BaseModel):
    """Kinematic limits of the reference cart; omitted fields take the planner's defaults.

    Each is at least its physical floor (planner.limits.FLOORS) and at most the schema's bound; the
    service also refuses a limit above its trackers' command bound (``LIMIT_ABOVE_TRACKER``).
    """

    model_config = _STRICT

    v_max: Num | None = Field(None, ge=MIN_V_MAX, le=MAX_V, description="[m/s] speed bound")
    a_max: Num | None = Field(None, ge=MIN_A_MAX, le=MAX_A, description="[m/s^2] acceleration bound")
    j_max: Num | None = Field(None, ge=MIN_J_MAX, le=MAX_J, description="[m/s^3] jerk bound")
    omega_max: Num | None = Field(None, ge=MIN_OMEGA_MAX, le=MAX_OMEGA, description="[rad/s] turn-rate bound")
    alpha_max: Num | None = Field(None, ge=MIN_ALPHA_MAX, le=MAX_ALPHA,
                                  description="[rad/s^2] turn acceleration bound")


def _gain_value(val: Any) -> float | list[float] | list[list[float]]:
    """A gain as the protocol takes it (a finite number or a small numeric matrix), entries in ±MAX_GAIN."""
    try:
        gain = decode_gain(val, "gain")
    except ProtocolError as exc:
        raise PydanticCustomError("gain_value", "{problem}", {"problem": str(exc)}) from None
    rows = gain if isinstance(gain, list) else [gain]
    if any(abs(x) > MAX_GAIN for row in rows for x in (row if isinstance(row, list) else [row])):
        bound = {"bound": f"{MAX_GAIN:g}"}
        raise PydanticCustomError("gain_magnitude", "entries must be within ±{bound}", bound)
    return gain


_GAIN_ENTRY = {"type": "number", "minimum": -MAX_GAIN, "maximum": MAX_GAIN}
_GAIN_ROW = {"type": "array", "items": _GAIN_ENTRY, "minItems": 1, "maxItems": MAX_GAIN_DIM}
Gain = Annotated[
    float | list[float] | list[list[float]],
    PlainValidator(_gain_value),
    WithJsonSchema(
        {
            "anyOf": [
                _GAIN_ENTRY,
                _GAIN_ROW,
                {"type": "array", "items": _GAIN_ROW, "minItems": 1, "maxItems": MAX_GAIN_DIM},
            ],
            "description": "[-] a number; lq's Q and R: a 3x3 / 2x2 matrix (list of rows) or its diagonal",
        }
    ),
]


def _shape(gain: float | list) -> tuple[int, ...]:
    if not isinstance(gain, list):
        return ()
    return (len(gain), len(gain[0])) if isinstance(gain[0], list) else (len(gain),)


def _shape_text(shape: tuple[int, ...]) -> str:
    if len(shape) < 2:
        return f"a list of {shape[0]}" if shape else "a number"
    return f"a {shape[0]}x{shape[1]} matrix"


class LawIn(BaseModel):
    """Feedback law run by the tracker, e.g. ``{"name": "eq28", "gains": {"g1": 1.0}}``.

    Omitted gains take the law's defaults; the law's conditions are checked (422 naming ``law``).
    Default law: eq28 for path and park goals, eq14 for point goals.
    """

    model_config = _STRICT

    name: Literal[LAW_NAMES] = Field(..., description="law of the paper: " + ", ".join(LAW_NAMES))
    gains: dict[Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_]{1,16}$")], Gain] = Field(
        default_factory=dict,
        max_length=16,
        description="[-] named gains of the law: numbers, and for lq the matrices Q (3x3) and R (2x2), "
        'e.g. {"Q": [[4, 0, 0], [0, 4, 0], [0, 0, 1]], "R": [1, 0.5]}',
    )

    @field_validator("gains")
    @classmethod
    def _gain_shapes(cls, gains: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        """Matrix gains where the law takes one (an n x n matrix or its diagonal of n), numbers elsewhere."""
        if "name" not in info.data:  # the name was refused: that is the error to report
            return gains
        matrices = MATRIX_GAINS.get(info.data["name"], {})
        errors = []
        for key, gain in gains.items():
            shape, n = _shape(gain), matrices.get(key)
            got = _shape_text(shape)
            if n is None and shape != ():
                errors.append((key, gain, f"{key} is a number for this law, got {got}"))
            elif n is not None and shape not in ((n, n), (n,)):
                errors.append((key, gain, f"{key} is a {n}x{n} matrix (or its diagonal of {n}), got {got}"))
        if errors:
            raise ValidationError.from_exception_data(
                "gains",
                [
                    {"type": PydanticCustomError("gain_shape", msg), "loc": (key,), "input": gain}
                    for key, gain, msg in errors
                ],
            )
        return gains


class ViaIn(BaseModel):
    """One via of a through-pose path goal: ``{"pose": [x, y, theta], "tolerance": [m, rad]}``, or the
    pose alone as the shorthand ``[x, y, theta]``; ``[x, y]`` is a position-only via (its heading is the
    bisector of the directions in and out).  The cart passes it on a straight, driving forward, without
    stopping (``planner.via``)."""

    model_config = ConfigDict(
        **_STRICT,
        json_schema_extra={"examples": [{"pose": [2.0, 1.0, 0.0]}, {"pose": [4.0, 2.0], "tolerance": [0.1]}]},
    )

    pose: Annotated[list[Num], Field(min_length=2, max_length=3)] = Field(
        ..., description="(x [m], y [m]) or (x [m], y [m], theta [rad]; any finite angle, wrapped)"
    )
    tolerance: (
        Annotated[list[Annotated[Num, Field(gt=0.0)]], Field(min_length=1, max_length=2)] | None
    ) = Field(None, description="(distance [m]) or (distance [m], heading [rad]); default "
              f"({DEFAULT_VIA_TOLERANCE[0]:g} m, {math.degrees(DEFAULT_VIA_TOLERANCE[1]):g} deg)")

    @model_validator(mode="before")
    @classmethod
    def _shorthand(cls, value: Any) -> Any:
        """A bare list is the pose."""
        return {"pose": list(value)} if isinstance(value, list | tuple) else value

    @field_validator("pose")
    @classmethod
    def _pose(cls, value: list[float]) -> list[float]:
        if max(abs(value[0]), abs(value[1])) > MAX_COORD:
            raise PydanticCustomError("coordinate", "x and y must be within +-{bound} m",
                                      {"bound": MAX_COORD})
        return [value[0], value[1], wrap_angle(value[2])] if len(value) == 3 else list(value)

    @field_validator("tolerance")
    @classmethod
    def _tolerance(cls, value: list[float] | None) -> list[float] | None:
        if value is not None and (value[0] > MAX_VIA_TOLERANCE or (len(value) == 2 and value[1] > math.pi)):
            raise PydanticCustomError("tolerance", "a via's tolerance is at most {d} m and pi rad",
                                      {"d": MAX_VIA_TOLERANCE})
        return value

    def to_planner(self) -> dict[str, Any]:
        """The planner's form (``planner.via.parse_vias``)."""
        tolerance = None if self.tolerance is None else list(self.tolerance)
        return {"pose": list(self.pose), "tolerance": tolerance}


class GoalIn(BaseModel):
    """A goal for one robot.  Only ``pose`` is required."""

    model_config = ConfigDict(
        **_STRICT,
        json_schema_extra={
            "examples": [
                {"pose": [2.0, 1.0, 1.5708]},
                {"pose": [0.0, 0.0, 0.0], "mode": "park", "tolerance": [0.01, 0.0174533]},
                {
                    "pose": [3.0, -1.0, 3.14159],
                    "mode": "path",
                    "limits": {"v_max": 0.5, "a_max": 0.5},
                    "law": {"name": "eq28", "gains": {"g1": 1.0, "g2": 1.0, "g3": 1.5}},
                },
                {"pose": [2.0, 1.0, 3.14159], "reversing": "forbidden", "timing": "rs_exact"},
                {"pose": [2.0, 1.0, 3.14159], "reversing": "penalised", "reverse_penalty": 3.0,
                 "cusp_penalty": 0.5},
                {"pose": [6.0, 0.0, 0.0], "via": [[2.0, 1.0, 0.0], [4.0, 2.0],
                                                   {"pose": [5.0, 1.0, -1.0], "tolerance": [0.1, 0.2]}]},
            ]
        },
    )

    pose: tuple[Coord, Coord, Heading] = Field(
        ..., description="goal pose (x [m], y [m], theta [rad]; any finite angle, wrapped to (-pi, pi])"
    )
    mode: Mode = Field(Mode.PATH, description="path | park | point")
    tolerance: (
        tuple[Annotated[Num, Field(gt=0.0, le=MAX_TOL_DIST)], Annotated[Num, Field(gt=0.0, le=math.pi)]]
        | None
    ) = Field(None, description="success tolerance (distance [m], heading [rad]); default from settings")
    limits: LimitsIn | None = None
    law: LawIn | None = None
    # planning options (path goals only; omitted = the planner's default, written in the goal's record)
    timing: Timing | None = Field(
        None,
        description="path goals: cc (default: curvature-continuous, the cart rests only at cusps and the "
        "goal) | rs_exact (the paper's exact Reeds-Shepp path, at rest at every change of curvature)",
    )
    reversing: Reversing | None = Field(
        None,
        description="path goals: quickest (default: the best forward path and the cheapest penalised one "
        "are timed, the least time cost wins: duration [s] + (reverse_penalty - 1) x reverse metres / v_max "
        "+ cusp_penalty x cusps / v_max) | forward_first (forward only wherever a forward path is found, "
        "else penalised) | allowed (reverse metres cost as forward ones, cusps free) | penalised "
        "(reverse_penalty and cusp_penalty apply) | forbidden (forward only; a goal with no "
        "forward path fails NO_PATH_FOUND)",
    )
    reverse_penalty: Annotated[Num, Field(ge=MIN_REVERSE_PENALTY, le=MAX_PENALTY)] | None = Field(
        None,
        description=f"[-] cost factor of a reverse metre, default {DEFAULT_REVERSE_PENALTY:g}; "
        "with reversing penalised, forward_first or quickest only",
    )
    cusp_penalty: Annotated[Num, Field(ge=0.0, le=MAX_PENALTY)] | None = Field(
        None,
        description=f"[m] cost of a change of direction, default {DEFAULT_CUSP_PENALTY:g}; "
        "with reversing penalised, forward_first or quickest only",
    )

    via: Annotated[list[ViaIn], Field(max_length=MAX_VIAS)] | None = Field(
        None,
        description=f"path goals: poses passed in order on the way to ``pose``, without a stop (at most "
        f"{MAX_VIAS}); each [x, y, theta], [x, y] (position only) or {{pose, tolerance}}",
    )
    leg_v_max: (
        Annotated[list[Annotated[Num, Field(ge=MIN_V_MAX, le=MAX_V)] | None], Field(min_length=1,
                                                                                   max_length=MAX_VIAS + 1)]
        | None
    ) = Field(
        None,
        description="path goals: [m/s] a speed cap per leg, one more than the vias (leg k ends at via k, "
        "the last leg at the goal; null: no cap but limits.v_max), as a VDA 5050 edge's maxSpeed",
    )

    @field_validator(*PLAN_OPTIONS, "via", "leg_v_max")
    @classmethod
    def _plan_option(cls, value: Any, info: ValidationInfo) -> Any:
        """Planning options and vias shape a planned path: path goals only, and the penalties only where
        they apply (reversing penalised), so that what the record shows is what the planner used."""
        if value is None:
            return value
        mode = info.data.get("mode")  # absent when the mode itself was refused
        if mode is not None and Mode(mode) is not Mode.PATH:
            raise PydanticCustomError(
                "path_only",
                "{field} applies to path goals only (a {mode} goal plans no path)",
                {"field": info.field_name, "mode": Mode(mode).value},
            )
        reversing = info.data.get("reversing")
        if info.field_name.endswith("_penalty") and reversing not in (None, *PENALISED_MODES):
            raise PydanticCustomError(
                "penalty_unused",
                "{field} applies only with reversing penalised (got reversing {reversing})",
                {"field": info.field_name, "reversing": Reversing(reversing).value},
            )
        if info.field_name == "leg_v_max" and len(value) != len(info.data.get("via") or ()) + 1:
            raise PydanticCustomError(
                "legs", "leg_v_max has {n} entries: the path has {legs} legs (one more than its vias)",
                {"n": len(value), "legs": len(info.data.get("via") or ()) + 1},
            )
        return value


class JsonMapIn(BaseModel):
    """A planning map in the planner's JSON form (bounds, obstacles, footprint)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "format": "json",
                    "map": {
                        "bounds": [-5.0, -5.0, 5.0, 5.0],
                        "obstacles": [
                            {"circle": [1.0, 1.0, 0.3]},
                            {"polygon": [[-2, -2], [-1, -2], [-1, -1]]},
                        ],
                        "footprint": {"radius": 0.25},
                    },
                }
            ]
        },
    )

    format: Literal["json"]
    map: dict[str, Any] = Field(..., description="planner map document (docs/protocol.md, planner.maps.map)")


class RosMapIn(BaseModel):
    """A ROS map_server map: the YAML text and its image (PGM/PNG) encoded in base64."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["ros"]
    yaml: str = Field(..., max_length=100_000, description="map YAML (image, resolution, origin, thresholds)")
    image: str = Field(..., max_length=40_000_000, description="the image file named in the YAML, base64")


MapIn = Annotated[JsonMapIn | RosMapIn, Field(discriminator="format")]


# ---------------------------------------------------------------------------------------------- responses


class FieldError(BaseModel):
    model_config = _OUT

    field: str = Field(..., description="dotted path of the offending field, e.g. pose.2")
    message: str
    type: str


class ErrorOut(BaseModel):
    """Every error response: a stable reason code and a human-readable detail."""

    model_config = _OUT

    code: str = Field(..., description="reason code, e.g. VALIDATION_ERROR, ROBOT_UNKNOWN, NO_PATH_FOUND")
    detail: str
    errors: list[FieldError] | None = None


class Progress(BaseModel):
    model_config = _OUT

    fraction: float | None = Field(None, description="[-] 0..1 along the reference")
    distance_left: float | None = Field(None, description="[m]")
    time_left: float | None = Field(None, description="[s]")
    via_passed: int | None = Field(None, description="[-] path goals through vias: how many the reference "
                                   "has passed so far")


class PlanningOut(BaseModel):
    """The planning options a path goal was planned with, defaults filled in (penalties: None unless
    reversing is penalised)."""

    model_config = _OUT

    timing: Timing
    reversing: Reversing
    reverse_penalty: float | None = Field(None, description="[-] cost factor of a reverse metre")
    cusp_penalty: float | None = Field(None, description="[m] cost of a change of direction")


class ViaPass(BaseModel):
    """Where a path goal's reference passes one of its vias."""

    model_config = _OUT

    pose: list[float] = Field(..., description="[m, m] or [m, m, rad] the via as requested (wrapped)")
    tolerance: list[float] = Field(..., description="[m] or [m, rad] its tolerance, defaults filled in")
    heading: float = Field(..., description="[rad] the heading it is passed at (a position-only via: the "
                           "bisector)")
    t: float = Field(..., description="[s] time of the pass from the reference's start")
    s: float = Field(..., description="[m] arc length of the pass from the reference's start")
    error: float = Field(..., description="[m] the reference's distance to the via there")
    heading_error: float = Field(..., description="[rad] the reference's heading error there")
    v: float = Field(..., description="[m/s] the reference's speed there (a via is never a rest; the speed "
                   "is low only where a cusp follows it closely)")


class TrajectorySummary(BaseModel):
    model_config = _OUT

    kind: str = Field(..., description="trajectory | park | none")
    duration: float | None = Field(None, description="[s] None for a periodic reference")
    length: float | None = Field(None, description="[m] path length, None when not defined")
    plan_time: float = Field(..., description="[s] wall time spent planning")
    start: tuple[float, float, float] | None = Field(None, description="pose planned from [m, m, rad]")
    delay: float | None = Field(
        None, description="[s] holds and slower runs the traffic schedule wrote into the reference"
    )
    waited: float | None = Field(None, description="[s] time the goal spent in state waiting (traffic)")
    planning: PlanningOut | None = Field(None, description="path goals: the options planned with")
    reverse_length: float | None = Field(None, description="[m] path goals: length driven backwards")
    cusps: int | None = Field(None, description="[-] path goals: changes of direction")
    via: list[ViaPass] | None = Field(None, description="path goals through vias: where each is passed")
    leg_v_max: list[float] | None = Field(None, description="[m/s] path goals with leg_v_max: the speed cap "
                                          "each leg was timed with (limits.v_max where none was given)")


class GoalOut(BaseModel):
    model_config = _OUT

    id: str
    robot: str
    mode: Mode
    state: GoalState
    reason: str | None = Field(None, description="reason code of the last transition")
    detail: str | None = None
    pose: tuple[float, float, float] = Field(..., description="goal pose [m, m, rad]")
    tolerance: tuple[float, float] = Field(..., description="[m, rad]")
    limits: dict[str, float] | None = None
    law: dict[str, Any] | None = None
    created_at: float = Field(..., description="[s] UNIX time")
    updated_at: float = Field(..., description="[s] UNIX time")
    started_at: float | None = Field(None, description="[s] UNIX time of the reference's t0")
    finished_at: float | None = Field(None, description="[s] UNIX time of the terminal state")
    progress: Progress | None = None
    trajectory: TrajectorySummary | None = None
    yield_for: str | None = Field(
        None, description="a YIELD goal (an idle cart sent aside, or back afterwards): the id of the goal "
        "it makes way for")
    waiting_for: list[str] | None = Field(
        None, description="a goal waiting for traffic: the robots whose reservations it waits for (the "
        "edges of the wait-for graph, GET /v1/traffic); None otherwise")
    cancel_pending: bool = Field(
        False, description="the service ended the goal (a cancel, a preemption, TRACKER_UNCONFIRMED) but the "
        "goal's owner has not confirmed the stop yet: its cart may still drive it, and the cancel is sent "
        "again until the owner confirms it")


class GoalPage(BaseModel):
    model_config = _OUT

    items: list[GoalOut]
    total: int
    limit: int
    offset: int


class TrajectorySamples(BaseModel):
    """The goal's reference sampled at a fixed step (arrays of equal length)."""

    model_config = _OUT

    goal_id: str
    kind: str
    duration: float | None = Field(None, description="[s] None when periodic (one period is sampled)")
    dt: float = Field(..., description="[s]")
    t: list[float] = Field(..., description="[s] from the reference's t0")
    x: list[float] = Field(..., description="[m]")
    y: list[float] = Field(..., description="[m]")
    theta: list[float] = Field(..., description="[rad]")
    v: list[float] = Field(..., description="[m/s]")
    omega: list[float] = Field(..., description="[rad/s]")


class PoseOut(BaseModel):
    model_config = _OUT

    t: float = Field(..., description="[s] UNIX stamp")
    x: float = Field(..., description="[m]")
    y: float = Field(..., description="[m]")
    theta: float = Field(..., description="[rad]")
    v: float = Field(..., description="[m/s]")
    omega: float = Field(..., description="[rad/s]")


class RobotOut(BaseModel):
    model_config = _OUT

    id: str
    online: bool = Field(..., description="its Zenoh liveliness token is alive")
    pose: PoseOut | None = None
    last_seen: float | None = Field(None, description="[s] UNIX time of the last pose or token")
    current_goal: str | None = Field(None, description="id of its active goal")
    goal_state: GoalState | None = None
    may_yield: bool = Field(True, description="sent aside when idle in another goal's way: the fleet's "
                            "setting yield_idle and the robot's own (PUT /v1/robots/{robot}/yielding)")
    paused: bool = Field(False, description="held where it stands until resumed "
                         "(PUT /v1/robots/{robot}/paused)")


class YieldingIn(BaseModel):
    """Whether an idle robot may be sent aside out of another goal's way (a cart being loaded may not)."""

    model_config = ConfigDict(**_STRICT)

    allowed: StrictBool = Field(..., description="false: the robot is never sent aside (goals it blocks "
                                "wait, or are refused GOAL_OCCUPIED)")


class PausedIn(BaseModel):
    """Pause a robot (its goal held where the cart stands, no goal of it driven) or resume it."""

    model_config = ConfigDict(**_STRICT)

    paused: StrictBool = Field(..., description="true: hold the robot where it stands; false: resume it")


class PausedOut(BaseModel):
    model_config = _OUT

    robot: str
    paused: bool
    goal_id: str | None = Field(None, description="its active goal (waiting, reason PAUSED, while paused)")
    goal_state: GoalState | None = None


class YieldingOut(BaseModel):
    model_config = _OUT

    robot: str
    allowed: bool = Field(..., description="the robot's own setting")
    may_yield: bool = Field(..., description="the robot's setting and the fleet's (yield_idle) together")


class RobotList(BaseModel):
    model_config = _OUT

    items: list[RobotOut]


class MapOut(BaseModel):
    model_config = _OUT

    format: Literal["json", "ros", "none"] = Field(..., description="none = free space, no map loaded")
    version: int
    updated_at: float | None = None
    map: dict[str, Any] | None = Field(None, description="map document (JSON form) when format is json")
    yaml: str | None = None
    image: str | None = Field(None, description="base64 image when format is ros")
    summary: dict[str, Any] | None = Field(
        None, description="bounds and obstacle count as the planner sees it"
    )


class TicketOut(BaseModel):
    """A one-time ticket for ``?ticket=`` on the live streams."""

    ticket: str = Field(description="random, valid once")
    expires_in: float = Field(description="[s] validity from now")


class Health(BaseModel):
    model_config = _OUT

    status: Literal["ok"]


class Ready(BaseModel):
    model_config = _OUT

    ready: bool
    zenoh: bool
    planner: bool
    db: bool  # the goal log took a write and has room for a goal
    db_problem: str | None = None  # why not, when db is false
