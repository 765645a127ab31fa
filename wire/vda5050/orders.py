"""What the VDA 5050 schemas cannot check in an order, and how an order meets the one a vehicle holds.

:func:`check_order` checks one (schema-valid) order alone: sequenceId continuity (nodes even, edges odd,
one step apart, in order), ``len(edges) == len(nodes) - 1``, each edge joining its neighbours, and the
release order (the released nodes and edges are a prefix, the base ends on a node).  :func:`classify`
applies the acceptance rules of VDA 5050 2.x section 6.6 (Figure 8) against the vehicle's current order:
a new order, an update that stitches onto the decision point (or onto the last node reached), a duplicate
(ignored, as the standard says) or a refusal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

__all__ = [
    "ErrorLevel",
    "ErrorType",
    "Held",
    "OrderRefused",
    "VdaError",
    "base_of",
    "check_order",
    "classify",
]


class ErrorType(StrEnum):
    """The error types of VDA 5050 2.x a vehicle reports about orders and instant actions."""

    VALIDATION = "validationError"  # malformed: JSON, schema, version, the checks of :func:`check_order`
    ORDER = "orderError"  # a field or action the vehicle cannot use (a trajectory, another map)
    ORDER_UPDATE = "orderUpdateError"  # a stale update, a new order while one runs, no stitching node
    NO_ROUTE = "noRouteError"  # the first node is out of reach, or the goal cannot be planned
    NO_ORDER_TO_CANCEL = "noOrderToCancel"  # cancelOrder without an order (2.x section 6.6.3.2)


class ErrorLevel(StrEnum):
    WARNING = "WARNING"
    FATAL = "FATAL"


@dataclass(frozen=True)
class VdaError:
    """An entry of a state's ``errors``: type, level, a description and ``(key, value)`` references."""

    type: str
    description: str
    level: ErrorLevel = ErrorLevel.WARNING
    references: tuple[tuple[str, str], ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The state's form of the error."""
        out: dict[str, Any] = {
            "errorType": self.type,
            "errorLevel": self.level.value,
            "errorDescription": self.description[:500],
        }
        if self.references:
            out["errorReferences"] = [
                {"referenceKey": k, "referenceValue": str(v)[:200]} for k, v in self.references
            ]
        return out


class OrderRefused(Exception):
    """An order or update not taken: nothing of it is applied; ``error`` goes into the state."""

    def __init__(self, error: VdaError) -> None:
        super().__init__(error.description)
        self.error = error


def _refuse(kind: ErrorType, text: str, order: dict[str, Any], *refs: tuple[str, str]) -> OrderRefused:
    base = (("orderId", str(order.get("orderId"))), ("orderUpdateId", str(order.get("orderUpdateId"))))
    return OrderRefused(VdaError(kind.value, text, references=base + refs))


def check_order(order: dict[str, Any]) -> None:
    """Refuse (raise :class:`OrderRefused`, validationError) an order whose structure the schema allows but
    VDA 5050 does not: returns None when it is sound.

    Checked: at least one node; ``len(edges) == len(nodes) - 1``; node ``i`` has sequenceId ``s0 + 2 i``
    and edge ``i`` has ``s0 + 2 i + 1`` with ``s0`` even (the standard numbers nodes even, edges odd, and
    never renumbers); edge ``i`` runs from node ``i`` to node ``i + 1``; the first node is released;
    released nodes and edges are prefixes, and edge ``i`` is released exactly when node ``i + 1`` is (the
    base ends on a node, the decision point).
    """
    nodes, edges = order["nodes"], order["edges"]
    if not nodes:
        raise _refuse(ErrorType.VALIDATION, "an order needs at least one node", order, ("nodes", "[]"))
    if len(edges) != len(nodes) - 1:
        raise _refuse(
            ErrorType.VALIDATION,
            f"{len(nodes)} nodes need {len(nodes) - 1} edges, got {len(edges)}",
            order,
            ("edges", str(len(edges))),
        )
    s0 = nodes[0]["sequenceId"]
    if s0 % 2:
        raise _refuse(
            ErrorType.VALIDATION,
            f"node sequenceIds are even; the first is {s0}",
            order,
            ("nodeId", nodes[0]["nodeId"]),
        )
    for i, n in enumerate(nodes):
        if n["sequenceId"] != s0 + 2 * i:
            raise _refuse(
                ErrorType.VALIDATION,
                f"node {i} has sequenceId {n['sequenceId']}, expected {s0 + 2 * i} (no gap, in order)",
                order,
                ("nodeId", n["nodeId"]),
            )
    for i, e in enumerate(edges):
        if e["sequenceId"] != s0 + 2 * i + 1:
            raise _refuse(
                ErrorType.VALIDATION,
                f"edge {i} has sequenceId {e['sequenceId']}, expected {s0 + 2 * i + 1}",
                order,
                ("edgeId", e["edgeId"]),
            )
        if e["startNodeId"] != nodes[i]["nodeId"] or e["endNodeId"] != nodes[i + 1]["nodeId"]:
            raise _refuse(
                ErrorType.VALIDATION,
                f"edge {e['edgeId']} must join {nodes[i]['nodeId']} to {nodes[i + 1]['nodeId']}",
                order,
                ("edgeId", e["edgeId"]),
            )
    if not nodes[0]["released"]:
        raise _refuse(
            ErrorType.VALIDATION, "the first node must be released", order, ("nodeId", nodes[0]["nodeId"])
        )
    released = [bool(n["released"]) for n in nodes]
    k = released.index(False) if False in released else len(nodes)  # base nodes
    if any(released[k:]):
        raise _refuse(
            ErrorType.VALIDATION,
            "released nodes must come before the horizon",
            order,
            ("nodeId", nodes[released.index(True, k)]["nodeId"]),
        )
    for i, e in enumerate(edges):
        if bool(e["released"]) != (i + 1 < k):
            raise _refuse(
                ErrorType.VALIDATION,
                f"edge {e['edgeId']} is {'' if e['released'] else 'not '}"
                "released but the node it leads to is "
                f"{'' if released[i + 1] else 'not '}released",
                order,
                ("edgeId", e["edgeId"]),
            )


def base_of(order: dict[str, Any]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The released nodes and edges of a checked order (its base; the last node is the decision point)."""
    nodes = [n for n in order["nodes"] if n["released"]]
    return nodes, order["edges"][: len(nodes) - 1]


@dataclass
class Held:
    """What a vehicle holds of its current order, as :func:`classify` needs it.

    ``active``: it is still driving its base, running actions or holding a horizon (VDA 5050 Figure 8,
    step 3).  ``decision``: (nodeId, sequenceId) of the last base node.  ``last``: the last node reached.
    """

    order_id: str = ""
    update_id: int = 0
    active: bool = False
    decision: tuple[str, int] | None = None
    last: tuple[str, int] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def classify(order: dict[str, Any], held: Held) -> str:
    """``"new"``, ``"update"`` or ``"duplicate"`` for a checked order against what the vehicle holds; raises
    :class:`OrderRefused` (orderUpdateError) otherwise.

    A different orderId while the vehicle is active is refused: the master cancels first (6.6.3).  An
    update must start on the decision point while active, or on the last node reached once done (6.6.2,
    steps 7 and 8).  The range check of a new order's first node needs the pose: the caller does it.
    """
    first = (order["nodes"][0]["nodeId"], order["nodes"][0]["sequenceId"])
    if order["orderId"] != held.order_id:
        if held.active:
            raise _refuse(
                ErrorType.ORDER_UPDATE, f"order {held.order_id} is still active: cancel it first", order
            )
        return "new"
    uid = order["orderUpdateId"]
    if uid < held.update_id:
        raise _refuse(
            ErrorType.ORDER_UPDATE, f"orderUpdateId {uid} is older than the current {held.update_id}", order
        )
    if uid == held.update_id:
        return "duplicate"
    stitch = held.decision if held.active else held.last
    if stitch is None or first != stitch:
        raise _refuse(
            ErrorType.ORDER_UPDATE,
            f"an update must start on node {stitch[0] if stitch else '-'} "
            f"(sequenceId {stitch[1] if stitch else '-'}), got {first[0]} ({first[1]})",
            order,
            ("nodeId", first[0]),
        )
    return "update"
