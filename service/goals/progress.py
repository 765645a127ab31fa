"""The progress a goal's record shows: its owner's latest report, with the vias passed so far.

The tracker reports a path goal's ``distance_left`` [m] along its reference; the planner recorded the arc
length [m] at which the reference passes each via (``summary.via``, :func:`planner.via.passes`).  A via
is passed once the distance travelled along the reference, ``length - distance_left``, reaches its arc
length (within :data:`PASSED_SLACK`): the cart itself is then within its tracking error of it.
"""

from __future__ import annotations

from typing import Any

#: [m] slack of the comparison of arc lengths (the passes' lengths are summed over 0.01 s samples).
PASSED_SLACK = 0.02


def with_via_passed(progress: dict[str, Any], summary: dict[str, Any] | None) -> dict[str, Any]:
    """``progress`` (the owner's report) with ``via_passed`` [-] added for a goal through vias."""
    vias = (summary or {}).get("via")
    length, left = (summary or {}).get("length"), progress.get("distance_left")
    if not vias or length is None or left is None:
        return progress
    travelled = float(length) - float(left)
    return {**progress, "via_passed": sum(1 for v in vias if float(v["s"]) <= travelled + PASSED_SLACK)}
