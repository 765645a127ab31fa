"""The payloads of refcart's wire protocol over Zenoh: pose, command, reference, cancel, telemetry, status.

The rest of the protocol has a home of its own: key expressions and the robot-id rule in
:mod:`wire.keys`, goal states and reason codes in :mod:`wire.states`, per-key QoS in :mod:`wire.qos`,
the JSON Schemas in :mod:`wire.schema`, the error in :mod:`wire.errors`.

Pure JSON (standard library only; ``jsonschema`` is imported lazily by :func:`validate_schema`),
so the service, the clients and the tracker share one definition without importing Zenoh.
See ``docs/protocol.md`` for the full description and ``wire/schemas/`` for the JSON Schemas
and the example payloads used as test vectors.

Every payload is a small frozen dataclass with ``to_dict()`` / ``from_dict()`` and
``encode()`` (UTF-8 JSON bytes) / ``decode(bytes)``.  Decoding validates every field and raises
:class:`ProtocolError` naming the offending field; encoding refuses NaN and Inf
(``allow_nan=False``), so a non-finite number can never leave a process through this module.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

from wire.errors import ProtocolError
from wire.fields import MAX_JSON_BYTES, decode_gain, encode, load, num, obj, string, vec
from wire.keys import (
    validate_robot_id,
)
from wire.states import HOLD_REASONS, GoalState, Mode, Reason

__all__ = [
    "DEFAULT_TOLERANCE",
    "DEFAULT_PARK",
    "PATH_PARK",
    "MAX_REV",
    "Pose",
    "Cmd",
    "Reference",
    "Cancel",
    "Telemetry",
    "Status",
    "TrackerStats",
    "decode_reference_message",
    "PAYLOAD_CLASSES",
]

DEFAULT_TOLERANCE = (0.01, 0.0174533)  # [m, rad]: 1 cm, 1 degree
#: parking reference defaults: amplitude [m]; period [s] (None: the shortest the parking limits allow);
#: shrink: lower the amplitude as the tracking error falls
DEFAULT_PARK = {"amplitude": 0.3, "period": None, "shrink": True}
#: the parking the service gives a path goal, should its cart end the path outside its tolerance: a swing
#: of at most ``amplitude`` [m] along the goal heading, which the path's reservation holds after its end
#: (traffic.reservations.swing_tail).  Half a park goal's: a longer tail keeps other carts off the goal's
#: surroundings for the whole motion; a smaller swing parks slower (from 5 cm off the goal: 9.4 s at 0.3 m,
#: 16 s at 0.15 m, 21 s at 0.1 m; tests/tracker/test_region_sweep.py), and a path rarely ends that far off.
PATH_PARK = {**DEFAULT_PARK, "amplitude": 0.15}
#: [-] largest reference revision (``Reference.rev``)
MAX_REV = 2**31 - 1


# -------------------------------------------------------------------------------------- payloads

#: [bytes] size cap of every payload but the reference (checked before parsing)
MAX_SMALL_BYTES = 64 * 1024

class _Payload:
    """Mixin: JSON encode/decode around ``to_dict``/``from_dict``.

    ``MAX_BYTES`` [bytes] is the size cap :meth:`decode` checks before parsing (per payload class).
    """

    MAX_BYTES: ClassVar[int] = MAX_SMALL_BYTES

    def to_dict(self) -> dict:
        return asdict(self)  # type: ignore[call-overload]

    def encode(self) -> bytes:
        """UTF-8 JSON bytes; raises :class:`ProtocolError` on NaN/Inf."""
        return encode(self.to_dict())

    @classmethod
    def from_dict(cls, d: Any):  # pragma: no cover - overridden
        raise NotImplementedError

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview | str):
        """Parse and validate; raises :class:`ProtocolError` naming the field."""
        return cls.from_dict(load(data, cls.MAX_BYTES))



@dataclass(frozen=True)
class Pose(_Payload):
    """``P/<robot>/pose``: pose of the mid-axle point M in the world frame."""

    t: float  # [s] UNIX stamp of the measurement
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad] in (-pi, pi]
    v: float = 0.0  # [m/s] measured translational velocity
    omega: float = 0.0  # [rad/s] measured angular velocity

    @classmethod
    def from_dict(cls, d: Any) -> Pose:
        d = obj(d, "pose")
        return cls(t=num(d, "t"), x=num(d, "x"), y=num(d, "y"), theta=num(d, "theta"),
                   v=num(d, "v", required=False, default=0.0),
                   omega=num(d, "omega", required=False, default=0.0))


@dataclass(frozen=True)
class Cmd(_Payload):
    """``P/<robot>/cmd``: velocity command (and the wheel speeds from D^-1 of (4))."""

    t: float  # [s] UNIX stamp at which the command was computed
    seq: int  # [-] per-robot sequence number, +1 per command
    tracker: str  # [-] id of the sending tracker
    goal_id: str | None  # [-] goal being executed, None when idle/stopping
    v: float  # [m/s]
    omega: float  # [rad/s]
    wheel_right: float  # [rad/s] q1'
    wheel_left: float  # [rad/s] q2'
    #: [-] epoch of the sender's fleet claim on the robot (grows per robot, docs/deploy.md "Fencing");
    #: a robot drops commands older than the newest epoch it has seen.  None: not a fleet command.
    epoch: int | None = None

    @classmethod
    def from_dict(cls, d: Any) -> Cmd:
        d = obj(d, "cmd")
        seq = d.get("seq")
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
            raise ProtocolError("seq", "must be a non-negative integer")
        epoch = d.get("epoch")
        if epoch is not None and (isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0):
            raise ProtocolError("epoch", "must be a non-negative integer or null")
        return cls(t=num(d, "t"), seq=seq, tracker=string(d, "tracker"),
                   goal_id=string(d, "goal_id", nullable=True) if "goal_id" in d else None,
                   v=num(d, "v"), omega=num(d, "omega"),
                   wheel_right=num(d, "wheel_right"), wheel_left=num(d, "wheel_left"), epoch=epoch)


@dataclass(frozen=True)
class Reference(_Payload):
    """``P/<robot>/reference`` with ``"type": "reference"``: a goal for one robot.

    ``trajectory`` is the planner's reference JSON (``kind`` ``"trajectory"`` for mode path, ``"park"``
    or null for mode park, null for mode point).  ``d`` (an addition to the base spec) is the
    controlled-point offset [m]; null selects the default (0 for tracking laws, 0.2 m for point laws).
    ``law`` null selects the tracker's default law (eq28 for path/park, eq14 for point).
    ``rev`` (default 0) is the revision of the goal's reference: a reference with the goal id the tracker
    runs and a higher ``rev`` replaces its trajectory in place (the goal goes on, re-timed); the same or a
    lower ``rev`` is a replay and is ignored.
    """

    MAX_BYTES: ClassVar[int] = MAX_JSON_BYTES

    goal_id: str
    robot: str
    mode: str  # Mode value
    t0: float  # [s] UNIX stamp of the reference's time 0
    goal: tuple[float, float, float]  # [m, m, rad] final pose
    tolerance: tuple[float, float] = DEFAULT_TOLERANCE  # [m, rad]
    law: dict | None = None  # {"name": str, "gains": {str: number or matrix (list of rows)}}
    trajectory: dict | None = None  # planner reference JSON
    park: dict | None = None  # {"amplitude" [m], "period" [s] or null, "shrink" bool}
    d: float | None = None  # [m] controlled point offset (null: default per law kind)
    rev: int = 0  # [-] revision of the goal's reference (a higher one replaces it in place)
    type: str = field(default="reference")

    def to_dict(self) -> dict:
        """The message as a dict, shallow: the trajectory (the planner's JSON, up to MAX_BYTES) is encoded as
        it is, never deep-copied (``asdict`` copied every sample, the most of a long reference's encoding)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["goal"] = list(self.goal)
        out["tolerance"] = list(self.tolerance)
        return out

    def encode(self) -> bytes:
        """UTF-8 JSON bytes, written in pieces (``wire.fields.dumps``: a long trajectory in one call would
        hold the GIL, and stall the sender's other threads, for as long); ProtocolError on NaN/Inf."""
        return encode(self.to_dict(), pieces=True)

    @classmethod
    def from_dict(cls, d: Any) -> Reference:
        d = obj(d, "reference")
        if d.get("type", "reference") != "reference":
            raise ProtocolError("type", f"must be 'reference', got {d.get('type')!r}")
        goal_id = string(d, "goal_id")
        robot = validate_robot_id(d.get("robot"), "robot")
        mode = string(d, "mode", choices=frozenset(m.value for m in Mode))
        t0 = num(d, "t0")
        goal = vec(d, "goal", 3)
        tol = vec(d, "tolerance", 2, required=False, positive=True) or DEFAULT_TOLERANCE
        law = d.get("law")
        if law is not None:
            if not isinstance(law, dict):
                raise ProtocolError("law", "must be an object {name, gains} or null")
            if not isinstance(law.get("name"), str) or not law["name"]:
                raise ProtocolError("law.name", "must be a non-empty string")
            gains = law.get("gains", {})
            if gains is None:
                gains = {}
            if not isinstance(gains, dict):
                raise ProtocolError("law.gains", "must be an object of numbers or numeric matrices")
            law = {"name": law["name"],
                   "gains": {k: decode_gain(v, f"law.gains.{k}") for k, v in gains.items()}}
        traj = d.get("trajectory")
        if traj is not None:
            if not isinstance(traj, dict):
                raise ProtocolError("trajectory", "must be an object (planner reference JSON) or null")
            kind = traj.get("kind")
            if mode == Mode.PATH and kind != "trajectory":
                raise ProtocolError("trajectory.kind", f"mode 'path' needs kind 'trajectory', got {kind!r}")
            if mode == Mode.PARK and kind != "park":
                raise ProtocolError("trajectory.kind", f"mode 'park' needs kind 'park' or null, got {kind!r}")
            if mode == Mode.POINT:
                raise ProtocolError("trajectory", "must be null for mode 'point'")
        elif mode == Mode.PATH:
            raise ProtocolError("trajectory", "is required for mode 'path'")
        park = d.get("park")
        if park is not None:
            if not isinstance(park, dict):
                raise ProtocolError("park", "must be an object {amplitude, period, shrink} or null")
            shrink = park.get("shrink", DEFAULT_PARK["shrink"])
            if not isinstance(shrink, bool):
                raise ProtocolError("park.shrink", f"must be true or false, got {shrink!r}")
            park = {
                "amplitude": num(park, "amplitude", prefix="park.", default=DEFAULT_PARK["amplitude"],
                                  minimum=0.0, exclusive_min=True),
                "period": num(park, "period", prefix="park.", required=False, minimum=0.0,
                               exclusive_min=True),
                "shrink": shrink,
            }
        dd = num(d, "d", required=False)
        rev = d.get("rev", 0)
        if isinstance(rev, float) and rev.is_integer():  # 2.0 is an integer to JSON Schema
            rev = int(rev)
        if isinstance(rev, bool) or not isinstance(rev, int) or not 0 <= rev <= MAX_REV:
            raise ProtocolError("rev", f"must be an integer in [0, {MAX_REV}], got {rev!r}")
        return cls(goal_id=goal_id, robot=robot, mode=mode, t0=t0, goal=goal, tolerance=tol, law=law,
                   trajectory=traj, park=park, d=dd, rev=rev)


#: the reasons a service fails a goal with itself, which a cancel may carry (``Cancel.failed``)
SERVICE_FAILURES = (Reason.DEADLOCK.value, Reason.REVISION_LIMIT.value)


@dataclass(frozen=True)
class Cancel(_Payload):
    """``P/<robot>/reference`` with ``"type": "cancel"``: stop the goal ``goal_id`` (smooth stop).

    ``goal_id`` null cancels whatever goal the robot is executing (an addition to the base spec).
    ``preempted_by``: the id of the goal that replaces it, when the service preempted the goal without
    sending that goal's reference yet (it waits for traffic): the tracker ends the goal ``preempted``
    (reason ``PREEMPTED``), as a reference of the new goal would, so that its word and the goal log agree.
    ``failed``: the reason the service failed the goal with (one of :data:`SERVICE_FAILURES`): the tracker
    ends it ``failed`` with that reason, for the same agreement.
    """

    goal_id: str | None
    t: float  # [s] UNIX stamp
    type: str = field(default="cancel")
    preempted_by: str | None = None
    failed: str | None = None

    @classmethod
    def from_dict(cls, d: Any) -> Cancel:
        d = obj(d, "cancel")
        if d.get("type") != "cancel":
            raise ProtocolError("type", f"must be 'cancel', got {d.get('type')!r}")
        if "goal_id" not in d:
            raise ProtocolError("goal_id", "is required (null cancels the current goal)")
        failed = string(d, "failed", required=False, nullable=True)
        if failed is not None and failed not in SERVICE_FAILURES:
            raise ProtocolError("failed", f"must be one of {', '.join(SERVICE_FAILURES)} or null, "
                                          f"got {failed!r}")
        return cls(goal_id=string(d, "goal_id", nullable=True), t=num(d, "t"),
                   preempted_by=string(d, "preempted_by", required=False, nullable=True), failed=failed)


def decode_reference_message(data: bytes | bytearray | memoryview | str | dict) -> Reference | Cancel:
    """Decode a message of ``P/<robot>/reference``: a :class:`Reference` or a :class:`Cancel`."""
    d = obj(data if isinstance(data, dict) else load(data, MAX_JSON_BYTES), "reference message")
    kind = d.get("type")
    if kind == "cancel":
        return Cancel.from_dict(d)
    if kind == "reference":
        return Reference.from_dict(d)
    raise ProtocolError("type", f"must be 'reference' or 'cancel', got {kind!r}")


_STATES = frozenset(s.value for s in GoalState)
_HOLD_REASONS = frozenset(r.value for r in HOLD_REASONS)


@dataclass(frozen=True)
class Telemetry(_Payload):
    """``P/<robot>/telemetry``: periodic tracking state of one robot."""

    t: float  # [s]
    robot: str
    tracker: str
    goal_id: str | None
    state: str  # GoalState value ("idle" when no goal)
    pose: tuple[float, float, float]  # [m, m, rad] newest pose of M
    reference: tuple[float, float, float] | None  # [m, m, rad] reference pose (N_r target for point)
    error: tuple[float, float, float] | None  # [m, m, rad] (e_x, e_y, e_theta) in F_M
    cmd: tuple[float, float]  # [m/s, rad/s] last command sent
    progress: dict | None  # {"fraction" [-], "distance_left" [m], "time_left" [s] or null}
    #: the goal's hold, or None: {"reason" (wire.states.HOLD_REASONS), "since" [s] UNIX start,
    #: "duration" [s] of this hold, "total" [s] this goal has been held}
    held: dict | None = None

    def to_dict(self) -> dict:
        out = asdict(self)
        for k in ("pose", "reference", "error", "cmd"):
            if out[k] is not None:
                out[k] = list(out[k])
        return out

    @classmethod
    def from_dict(cls, d: Any) -> Telemetry:
        d = obj(d, "telemetry")
        prog = d.get("progress")
        if prog is not None:
            if not isinstance(prog, dict):
                raise ProtocolError("progress", "must be an object or null")
            prog = {
                "fraction": num(prog, "fraction", prefix="progress.", minimum=0.0),
                "distance_left": num(prog, "distance_left", prefix="progress.", minimum=0.0),
                "time_left": num(prog, "time_left", prefix="progress.", required=False, minimum=0.0),
            }
            if prog["fraction"] > 1.0:
                raise ProtocolError("progress.fraction", "must be in [0, 1]")
        held = d.get("held")
        if held is not None:
            if not isinstance(held, dict):
                raise ProtocolError("held", "must be an object or null")
            held = {"reason": string(held, "reason", choices=_HOLD_REASONS),
                    "since": num(held, "since", prefix="held."),
                    "duration": num(held, "duration", prefix="held.", minimum=0.0),
                    "total": num(held, "total", prefix="held.", minimum=0.0)}
        return cls(t=num(d, "t"), robot=validate_robot_id(d.get("robot")), tracker=string(d, "tracker"),
                   goal_id=string(d, "goal_id", nullable=True) if "goal_id" in d else None,
                   state=string(d, "state", choices=_STATES), pose=vec(d, "pose", 3),
                   reference=vec(d, "reference", 3, nullable=True, required=False),
                   error=vec(d, "error", 3, nullable=True, required=False), cmd=vec(d, "cmd", 2),
                   progress=prog, held=held)


@dataclass(frozen=True)
class Status(_Payload):
    """``P/<robot>/status``: one goal state change."""

    t: float  # [s]
    robot: str
    tracker: str
    goal_id: str | None
    state: str  # GoalState value (never "idle")
    reason: str | None = None  # Reason value or null
    detail: str | None = None  # human-readable detail

    @classmethod
    def from_dict(cls, d: Any) -> Status:
        d = obj(d, "status")
        reason = d.get("reason")
        if reason is not None and not isinstance(reason, str):
            raise ProtocolError("reason", "must be a string code or null")
        detail = d.get("detail")
        if detail is not None and not isinstance(detail, str):
            raise ProtocolError("detail", "must be a string or null")
        return cls(t=num(d, "t"), robot=validate_robot_id(d.get("robot")), tracker=string(d, "tracker"),
                   goal_id=string(d, "goal_id", nullable=True) if "goal_id" in d else None,
                   state=string(d, "state", choices=_STATES - {"idle"}), reason=reason, detail=detail)


@dataclass(frozen=True)
class TrackerStats(_Payload):
    """``P/tracker/<id>/stats``: fixed-rate loop statistics over the last ``window`` ticks."""

    t: float  # [s]
    tracker: str
    rate: float  # [Hz] configured loop rate
    carts: int  # [-] robots known (pose seen)
    active: int  # [-] robots with an active goal
    ticks: int  # [-] ticks since start
    overruns: int  # [-] deadlines missed since start (skipped, never burst)
    window: int  # [-] ticks in the percentile window
    tick_p50: float  # [s] compute+publish time of a tick, median
    tick_p99: float  # [s]
    tick_max: float  # [s]
    jitter_p50: float  # [s] wake-up lateness after the deadline, median
    jitter_p99: float  # [s]

    @classmethod
    def from_dict(cls, d: Any) -> TrackerStats:
        d = obj(d, "stats")
        ints = {}
        for k in ("carts", "active", "ticks", "overruns", "window"):
            v = d.get(k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ProtocolError(k, "must be a non-negative integer")
            ints[k] = v
        return cls(t=num(d, "t"), tracker=string(d, "tracker"),
                   rate=num(d, "rate", minimum=0.0, exclusive_min=True), **ints,
                   tick_p50=num(d, "tick_p50", minimum=0.0), tick_p99=num(d, "tick_p99", minimum=0.0),
                   tick_max=num(d, "tick_max", minimum=0.0), jitter_p50=num(d, "jitter_p50", minimum=0.0),
                   jitter_p99=num(d, "jitter_p99", minimum=0.0))


# ------------------------------------------------------------------------------------- schemas

PAYLOAD_CLASSES = {"pose": Pose, "cmd": Cmd, "reference": Reference, "cancel": Cancel,
                   "telemetry": Telemetry, "status": Status, "stats": TrackerStats}


