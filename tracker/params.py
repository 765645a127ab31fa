"""Tracker configuration: :class:`TrackerParams`, the one home of every tracker default.

Each numeric field carries its unit and a one-line description in its ``metadata`` (``unit``,
``help``); ``refcart tracker`` builds its flags, defaults and help strings from them
(:mod:`tracker.cli`), so a default is written once, here.  The cart geometry and wheel
limit come from :data:`control.cart.DEFAULT_CART`; the rate, the command bounds and the default laws
from :data:`control.loop.DEFAULT_LOOP` (the traffic schedule simulates the same loop).

This module is light (standard library, :mod:`control.cart`, :mod:`control.loop`,
:mod:`wire.payloads`): the law catalogue (numpy, scipy) is imported only when a
:class:`TrackerParams` is validated.
"""

from __future__ import annotations

import math
import secrets
from dataclasses import dataclass, field, fields
from typing import Any

from control.cart import DEFAULT_CART
from control.loop import DEFAULT_LOOP, DEFAULT_POINT_LAW, DEFAULT_TRACKING_LAW
from wire.keys import DEFAULT_MAX_ROBOTS, validate_robot_id
from wire.payloads import DEFAULT_PARK

__all__ = ["DEFAULT_POINT_LAW", "DEFAULT_TRACKING_LAW", "TrackerParams", "default_tracker_id",
           "numeric_fields"]

MAX_RT_PRIORITY = 99  # [-] highest SCHED_FIFO priority (Linux)


def default_tracker_id() -> str:
    """``tracker-<8 random hex digits>``: distinct per process, and it tells a reader of the metrics,
    the status messages or the claims nothing about the host or the process (no host name, no PID)."""
    return f"tracker-{secrets.token_hex(4)}"


def _p(default: float | bool, unit: str, help: str, *, minimum: float | None = None) -> Any:
    """A documented field: ``unit`` ('' for none), ``help`` line; ``minimum`` None means > 0, else >= it."""
    return field(default=default, metadata={"unit": unit, "help": help, "minimum": minimum})


@dataclass(frozen=True)
class TrackerParams:
    """Tracker configuration.

    No-progress rule: the goal error g = |M - goal| + half_axle * |wrap(theta - theta_goal)| [m]
    (for point goals g = |N - O|) is remembered at its best; every improvement by more than
    ``progress_eps`` restarts a timer, and so does every tick of the path phase in which the
    position tracking error stays below ``max_tracking_error`` (the reference moving on counts as
    progress).  The goal fails with NO_PROGRESS when the timer exceeds ``no_progress_timeout``.
    """

    tracker_id: str = field(default_factory=default_tracker_id)
    rate: float = _p(DEFAULT_LOOP.rate, "Hz", "control rate")  # [Hz]
    pose_timeout: float = _p(0.2, "s", "newest pose older than this fails the goal POSE_STALE")  # [s]
    telemetry_rate: float = _p(10.0, "Hz", "telemetry of carts with a goal")  # [Hz]
    idle_telemetry_rate: float = _p(1.0, "Hz", "telemetry of idle carts")  # [Hz]
    stats_period: float = _p(1.0, "s", "period of the stats key")  # [s]
    stats_log_period: float = _p(10.0, "s", "period of the stats line on stderr")  # [s]
    stats_window: int = _p(1000, "", "ticks in the stats percentiles", minimum=1)  # [-]
    v_max: float = _p(DEFAULT_LOOP.v_max, "m/s", "|v| bound")  # [m/s]
    omega_max: float = _p(DEFAULT_LOOP.omega_max, "rad/s", "|omega| bound")  # [rad/s]
    a_max: float = _p(DEFAULT_LOOP.a_max, "m/s^2", "|v_dot| bound")  # [m/s^2]
    alpha_max: float = _p(DEFAULT_LOOP.alpha_max, "rad/s^2", "|omega_dot| bound")  # [rad/s^2]
    wheel_radius: float = _p(DEFAULT_CART.wheel_radius, "m", "wheel radius r")  # [m]
    half_axle: float = _p(DEFAULT_CART.half_axle, "m", "half axle R")  # [m]
    max_wheel_speed: float = _p(DEFAULT_CART.max_wheel_speed, "rad/s", "|wheel speed| bound")  # [rad/s]
    stop_hold: float = _p(1.0, "s", "zero commands after a goal ends", minimum=0.0)  # [s]
    no_progress_timeout: float = _p(30.0, "s", "no progress for this long: goal fails NO_PROGRESS")  # [s]
    progress_eps: float = _p(0.002, "m", "goal-error decrease that counts as progress")  # [m]
    max_tracking_error: float = _p(1.0, "m", "a path tracking error below this is progress")  # [m]
    predict: bool = _p(True, "", "predict each pose to the tick time with its (v, omega)")
    tracking_law: dict = field(default_factory=lambda: dict(DEFAULT_TRACKING_LAW))
    point_law: dict = field(default_factory=lambda: dict(DEFAULT_POINT_LAW))
    park_amplitude: float = _p(DEFAULT_PARK["amplitude"], "m", "default parking amplitude")  # [m]
    hold_grace: float = _p(3.0, "s", "a goal held for a stale or jumping pose fails after this")  # [s]
    pose_jump_margin: float = _p(0.25, "m", "a pose further than v_max dt + this from the last jumps")  # [m]
    pose_jump_resume: int = _p(5, "", "plausible poses in a row ending a POSE_JUMP hold", minimum=1)  # [-]
    pose_bound: float = _p(1.0e5, "m", "a pose with |x| or |y| above this is implausible (POSE_JUMP)")  # [m]
    reservation_margin: float = _p(0.10, "m", "lag behind the reference that holds the goal BEHIND")  # [m]
    ref_past_max: float = _p(5.0, "s", "a reference starting longer ago than this is rejected")  # [s]
    ref_future_max: float = _p(60.0, "s", "a reference starting later than this is rejected")  # [s]
    departure_time: float = _p(60.0, "s", "an idle robot silent this long gives its slot back")  # [s]
    max_robots: int = _p(DEFAULT_MAX_ROBOTS, "", "robots given a slot; poses past it dropped, counted",
                         minimum=1)  # [-]
    rt_priority: int = _p(0, "", "SCHED_FIFO priority 1-99 of the control loop thread (0: normal scheduling)",
                          minimum=0)  # [-]
    robots: tuple[str, ...] = ("*",)  # fnmatch patterns of the robots this tracker drives

    def __post_init__(self) -> None:
        from control import catalogue, laws  # lazy: numpy and scipy (the CLI parser stays light)

        validate_robot_id(self.tracker_id, "tracker")
        for f in numeric_fields():
            v = getattr(self, f.name)
            lo = f.metadata["minimum"]
            kind = int if f.type == "int" else int | float
            ok = (not isinstance(v, bool) and isinstance(v, kind) and math.isfinite(v)
                  and (v > 0 if lo is None else v >= lo))
            if not ok:
                what = "an integer" if kind is int else "a finite number"
                bound = "> 0" if lo is None else f">= {lo:g}"
                raise ValueError(f"{f.name} must be {what} {bound}, got {v!r}")
        if self.rt_priority > MAX_RT_PRIORITY:
            raise ValueError(f"rt_priority must be at most {MAX_RT_PRIORITY}, got {self.rt_priority!r}")
        for spec, kind in ((self.tracking_law, laws.LawKind.TRACKING), (self.point_law, laws.LawKind.POINT)):
            law = catalogue.make_law(spec)  # at the law's own default d (the catalogue's)
            if law.kind != kind:
                raise ValueError(f"law {spec.get('name')!r} is not a {kind.name.lower()} law")


def numeric_fields() -> tuple[Any, ...]:
    """The numeric fields of :class:`TrackerParams` (those with a unit and help line), in order."""
    return tuple(f for f in fields(TrackerParams) if "unit" in f.metadata and f.type != "bool")
