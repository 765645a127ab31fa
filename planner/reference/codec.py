"""The one codec of the reference cart: every kind of reference to JSON and back, exactly.

A reference's JSON (``docs/protocol.md``, the ``trajectory`` of a wire ``Reference``) is written by its
own ``to_json`` and read here, by the document's ``kind`` and ``timing``:

- ``"kind": "trajectory"`` without a ``timing`` or with ``"rs_exact"``:
  :class:`planner.reference.trajectory.ReferenceTrajectory` (Reeds-Shepp segments, jerk profiles);
- ``"timing": "cc"``: :class:`planner.reference.cc.CCTrajectory` (curvature-continuous pieces);
- ``"timing": "held"``: :class:`planner.reference.held.HeldReference` over its ``base`` (read here too);
- ``"kind": "park"``: :class:`planner.reference.parking.ParkingReference`.

The tracker, the service, the traffic schedule and the offline tools all read references through
:func:`from_json`; an unknown kind or timing is an :class:`planner.errors.InvalidInput` naming the field.
"""

from __future__ import annotations

from typing import Any

from planner.errors import InvalidInput
from planner.reference.cc import TIMING_CC, CCTrajectory
from planner.reference.held import TIMING_HELD, HeldReference, held_from_json
from planner.reference.parking import ParkingReference
from planner.reference.sampling import DEFAULT_DT
from planner.reference.trajectory import TIMING_RS_EXACT, ReferenceTrajectory

__all__ = ["TIMING_HELD", "Reference", "from_json", "to_json"]

Reference = ReferenceTrajectory | CCTrajectory | HeldReference | ParkingReference


def from_json(d: Any) -> Reference:
    """Rebuild any reference from its JSON document, exactly (no re-planning).

    Parameters
    ----------
    d : dict
        A reference document: ``"kind"`` ``"trajectory"`` (default) or ``"park"``, and for a trajectory
        its ``"timing"``.

    Raises
    ------
    InvalidInput
        ``d`` is not an object, or names an unknown kind or timing (``field`` says which), or a field
        of its kind is missing or malformed.
    """
    if not isinstance(d, dict):
        raise InvalidInput("reference JSON must be an object", field="kind")
    kind = d.get("kind", "trajectory")
    if kind == "park":
        return ParkingReference.from_json(d)
    if kind != "trajectory":
        raise InvalidInput(f"unknown reference kind {kind!r} (expected 'trajectory' or 'park')", field="kind")
    timing = d.get("timing", TIMING_RS_EXACT)
    if timing == TIMING_HELD:
        return held_from_json(d, from_json)
    if timing == TIMING_CC:
        return CCTrajectory.from_json(d)
    if timing == TIMING_RS_EXACT:
        return ReferenceTrajectory.from_json(d)
    raise InvalidInput(f"unknown trajectory timing {timing!r} (expected 'rs_exact', 'cc' or 'held')",
                       field="timing")


def to_json(ref: Reference, dt: float = DEFAULT_DT) -> dict[str, Any]:
    """The JSON document of ``ref`` (its own ``to_json``), with samples every ``dt`` [s]."""
    return ref.to_json(dt=dt)
