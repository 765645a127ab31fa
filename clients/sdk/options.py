"""The planning options of a path goal, checked before they are sent.

``timing``: ``"cc"`` (the service's default) times a curvature-continuous reference that rests only at
cusps and the goal; ``"rs_exact"`` the paper's exact Reeds-Shepp path, at rest at every change of
curvature.  ``reversing``: ``"quickest"`` (the service's default: the best forward plan and the best
penalised one are timed, and the least time cost wins, in seconds: the duration, plus
``(reverse_penalty - 1) / v_max`` per reverse metre, plus ``cusp_penalty / v_max`` per cusp),
``"forward_first"`` (forward only wherever a forward path is found, else penalised), ``"allowed"``
(reverse metres cost as forward ones), ``"penalised"``
(reverse metres and cusps priced by the penalties) or ``"forbidden"`` (forward only: a goal with no forward
path fails with :class:`~clients.sdk.errors.PlanningFailed`, reason ``NO_PATH_FOUND``, whose detail says
that reversing is forbidden).
``reverse_penalty`` [-] in [1, 1000] (default 2.0) prices a reverse metre and ``cusp_penalty`` [m] in
[0, 1000] (default 1.0) a change of direction, with reversing penalised, forward_first or quickest only.

Here only what is plainly broken is refused (an unknown name, a penalty that is not a finite number); the
ranges and the combinations are the service's to check (a 422 naming the field).
"""

from __future__ import annotations

import math
from typing import Any

from clients.sdk.errors import InvalidRequest
from clients.sdk.models import Reversing, Timing


def _choice(value: Any, enum: type[Timing] | type[Reversing], name: str) -> str:
    try:
        return enum(value).value
    except ValueError:
        names = ", ".join(m.value for m in enum)
        raise InvalidRequest(f"{name} must be one of {names}, got {value!r}", field=name) from None


def _penalty(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidRequest(f"{name} must be a finite number, got {value!r}", field=name)
    return float(value)


def plan_options(
    timing: Timing | str | None = None,
    reversing: Reversing | str | None = None,
    reverse_penalty: float | None = None,
    cusp_penalty: float | None = None,
) -> dict[str, Any]:
    """The goal-body fields of the options given (None: left out, the service's default).

    Raises
    ------
    InvalidRequest
        An unknown ``timing`` or ``reversing``, or a penalty that is not a finite number (``field``
        names it).
    """
    body: dict[str, Any] = {}
    if timing is not None:
        body["timing"] = _choice(timing, Timing, "timing")
    if reversing is not None:
        body["reversing"] = _choice(reversing, Reversing, "reversing")
    if reverse_penalty is not None:
        body["reverse_penalty"] = _penalty(reverse_penalty, "reverse_penalty")
    if cusp_penalty is not None:
        body["cusp_penalty"] = _penalty(cusp_penalty, "cusp_penalty")
    return body
