"""Builders of the messages a VDA 5050 vehicle sends: the header, ``connection``, ``state``,
``visualization`` and ``factsheet``, and the pieces of a state (action states, information).

Every builder returns a plain dict that :func:`wire.vda5050.schemas.validate` accepts for both 2.0.0 and
2.1.0 (the tests check each one).  :class:`Headers` stamps them: ``headerId`` counts per topic from 0,
``timestamp`` is UTC ISO 8601 with milliseconds and ``Z``.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

__all__ = [
    "ActionStatus",
    "ConnectionState",
    "Headers",
    "VehicleSpec",
    "action_state",
    "connection",
    "factsheet",
    "information",
    "iso_now",
    "state",
    "visualization",
]


class ConnectionState(StrEnum):
    ONLINE = "ONLINE"
    OFFLINE = "OFFLINE"
    CONNECTIONBROKEN = "CONNECTIONBROKEN"


class ActionStatus(StrEnum):
    WAITING = "WAITING"
    INITIALIZING = "INITIALIZING"
    RUNNING = "RUNNING"
    PAUSED = "PAUSED"
    FINISHED = "FINISHED"
    FAILED = "FAILED"


def iso_now(t: float | None = None) -> str:
    """UTC time ``t`` [s UNIX] (now by default) as ``YYYY-MM-DDTHH:MM:SS.mmmZ``."""
    when = dt.datetime.now(dt.UTC) if t is None else dt.datetime.fromtimestamp(t, dt.UTC)
    return when.strftime("%Y-%m-%dT%H:%M:%S.") + f"{when.microsecond // 1000:03d}Z"


class Headers:
    """The header fields of one vehicle: version, manufacturer, serial and a headerId counter per topic."""

    def __init__(self, version: str, manufacturer: str, serial: str) -> None:
        self.version, self.manufacturer, self.serial = version, manufacturer, serial
        self._ids: dict[str, int] = {}

    def stamp(self, topic: str, body: dict[str, Any], t: float | None = None) -> dict[str, Any]:
        """``body`` with the header of its next message on ``topic`` first."""
        hid = self._ids.get(topic, 0)
        self._ids[topic] = hid + 1
        return {
            "headerId": hid,
            "timestamp": iso_now(t),
            "version": self.version,
            "manufacturer": self.manufacturer,
            "serialNumber": self.serial,
            **body,
        }


def connection(state: ConnectionState) -> dict[str, Any]:
    """The body of a ``connection`` message."""
    return {"connectionState": ConnectionState(state).value}


def action_state(
    action_id: str,
    status: ActionStatus,
    action_type: str | None = None,
    description: str | None = None,
    result: str | None = None,
) -> dict[str, Any]:
    """One entry of a state's ``actionStates``."""
    out: dict[str, Any] = {"actionId": action_id, "actionStatus": ActionStatus(status).value}
    if action_type is not None:
        out["actionType"] = action_type
    if description:
        out["actionDescription"] = description[:500]
    if result is not None:
        out["resultDescription"] = result[:500]
    return out


def information(
    info_type: str, description: str, level: str = "INFO", references: tuple[tuple[str, str], ...] = ()
) -> dict[str, Any]:
    """One entry of a state's ``information`` (level ``INFO`` or ``DEBUG``)."""
    out: dict[str, Any] = {"infoType": info_type, "infoLevel": level, "infoDescription": description[:500]}
    if references:
        out["infoReferences"] = [{"referenceKey": k, "referenceValue": v} for k, v in references]
    return out


def state(
    *,
    order_id: str,
    order_update_id: int,
    last_node_id: str,
    last_node_sequence_id: int,
    node_states: list[dict[str, Any]],
    edge_states: list[dict[str, Any]],
    driving: bool,
    paused: bool,
    new_base_request: bool,
    distance_since_last_node: float | None,
    position: tuple[float, float, float] | None,
    map_id: str,
    position_initialized: bool,
    velocity: tuple[float, float] | None,
    battery_charge: float,
    charging: bool,
    action_states: list[dict[str, Any]],
    errors: list[dict[str, Any]],
    info: list[dict[str, Any]],
    operating_mode: str = "AUTOMATIC",
    e_stop: str = "NONE",
    field_violation: bool = False,
    zone_set_id: str | None = None,
) -> dict[str, Any]:
    """The body of a ``state`` message.

    ``position`` is (x [m], y [m], theta [rad]) in the map ``map_id``; ``velocity`` (v [m/s] along the
    cart's heading, omega [rad/s]) goes into ``velocity`` as vx, vy = 0 and omega in the vehicle frame.
    ``battery_charge`` [%].
    """
    out: dict[str, Any] = {
        "orderId": order_id,
        "orderUpdateId": int(order_update_id),
        "lastNodeId": last_node_id,
        "lastNodeSequenceId": int(last_node_sequence_id),
        "nodeStates": node_states,
        "edgeStates": edge_states,
        "driving": bool(driving),
        "paused": bool(paused),
        "newBaseRequest": bool(new_base_request),
        "actionStates": action_states,
        "batteryState": {"batteryCharge": float(battery_charge), "charging": bool(charging)},
        "operatingMode": operating_mode,
        "errors": errors,
        "information": info,
        "safetyState": {"eStop": e_stop, "fieldViolation": bool(field_violation)},
        "loads": [],
    }
    if zone_set_id is not None:
        out["zoneSetId"] = zone_set_id
    if distance_since_last_node is not None:
        out["distanceSinceLastNode"] = float(distance_since_last_node)
    if position is not None:
        x, y, th = position
        out["agvPosition"] = {
            "x": float(x),
            "y": float(y),
            "theta": float(th),
            "mapId": map_id,
            "positionInitialized": bool(position_initialized),
        }
    if velocity is not None:
        out["velocity"] = {"vx": float(velocity[0]), "vy": 0.0, "omega": float(velocity[1])}
    return out


def visualization(
    position: tuple[float, float, float] | None,
    map_id: str,
    position_initialized: bool,
    velocity: tuple[float, float] | None,
) -> dict[str, Any]:
    """The body of a ``visualization`` message: the position and velocity of a state, nothing else."""
    out: dict[str, Any] = {}
    if position is not None:
        out["agvPosition"] = {
            "x": float(position[0]),
            "y": float(position[1]),
            "theta": float(position[2]),
            "mapId": map_id,
            "positionInitialized": bool(position_initialized),
        }
    if velocity is not None:
        out["velocity"] = {"vx": float(velocity[0]), "vy": 0.0, "omega": float(velocity[1])}
    return out


@dataclass(frozen=True)
class VehicleSpec:
    """What a factsheet says of a differential-drive cart.

    The footprint is a rectangle ``length`` x ``width`` centred ``center_offset`` [m] ahead of the
    mid-axle point, or a circle when ``radius`` is given.
    """

    series: str  # seriesName
    speed_max: float  # [m/s]
    acceleration_max: float  # [m/s^2]
    deceleration_max: float  # [m/s^2]
    wheel_radius: float  # [m]
    half_axle: float  # [m] half the distance between the wheels
    radius: float | None = None  # [m] circular footprint
    length: float | None = None  # [m] rectangular footprint
    width: float | None = None  # [m]
    center_offset: float = 0.0  # [m] the rectangle's centre ahead of the mid-axle point
    height: float = 0.5  # [m] not modelled by refcart: a nominal figure, said so in the description
    instant_actions: tuple[str, ...] = ("cancelOrder", "startPause", "stopPause", "stateRequest",
                                        "factsheetRequest")
    max_nodes: int = 17  # [-] nodes a base may hold (refcart: 16 vias and the goal)


def _outline(spec: VehicleSpec) -> list[dict[str, float]]:
    if spec.radius is not None:
        return [
            {"x": spec.radius * math.cos(a), "y": spec.radius * math.sin(a)}
            for a in (2 * math.pi * i / 16 for i in range(16))
        ]
    hl, hw, c = 0.5 * (spec.length or 0.0), 0.5 * (spec.width or 0.0), spec.center_offset
    return [{"x": c + hl, "y": hw}, {"x": c - hl, "y": hw}, {"x": c - hl, "y": -hw}, {"x": c + hl, "y": -hw}]


def factsheet(spec: VehicleSpec, version: str) -> dict[str, Any]:
    """The body of a ``factsheet`` message for protocol ``version`` (2.0.0 or 2.1.0)."""
    if spec.radius is not None:
        length = width = 2.0 * spec.radius
    else:
        length, width = float(spec.length or 0.0), float(spec.width or 0.0)
    scopes = ["INSTANT"]
    actions = [
        {"actionType": a, "actionScopes": scopes, "actionDescription": _ACTION_TEXT.get(a, a)}
        for a in spec.instant_actions
    ]
    wheel = {
        "isActiveDriven": True,
        "isActiveSteered": False,
        "diameter": 2.0 * spec.wheel_radius,
        "width": 0.04,
        "constraints": "differential drive: the two driven wheels are on one axle",
    }
    wheels = [
        {"type": "DRIVE", **wheel, "position": {"x": 0.0, "y": side * spec.half_axle, "theta": 0.0}}
        for side in (1.0, -1.0)
    ]
    out: dict[str, Any] = {
        "typeSpecification": {
            "seriesName": spec.series,
            "seriesDescription": "refcart simulated or ROS 2 differential-drive "
            "cart driven by refcart's tracking law",
            "agvKinematic": "DIFF",
            "agvClass": "CARRIER",
            "maxLoadMass": 0.0,
            "localizationTypes": ["NATURAL"],
            "navigationTypes": ["AUTONOMOUS"],
        },
        "physicalParameters": {
            "speedMin": 0.0,
            "speedMax": spec.speed_max,
            "accelerationMax": spec.acceleration_max,
            "decelerationMax": spec.deceleration_max,
            "heightMin": spec.height,
            "heightMax": spec.height,
            "width": width,
            "length": length,
        },
        "protocolLimits": {
            "maxStringLens": {
                "msgLen": 1_000_000,
                "topicSerialLen": 128,
                "topicElemLen": 128,
                "idLen": 256,
                "idNumericalOnly": False,
                "enumLen": 64,
                "loadIdLen": 64,
            },
            "maxArrayLens": {
                "order.nodes": 10_000,
                "order.edges": 10_000,
                "node.actions": 0,
                "edge.actions": 0,
                "actions.actionsParameters": 0,
                "instantActions": 64,
                "trajectory.knotVector": 0,
                "trajectory.controlPoints": 0,
                "state.nodeStates": 10_000,
                "state.edgeStates": 10_000,
                "state.loads": 0,
                "state.actionStates": 128,
                "state.errors": 16,
                "state.information": 16,
                "error.errorReferences": 8,
                "information.infoReferences": 8,
            },
            "timing": {
                "minOrderInterval": 0.1,
                "minStateInterval": 0.1,
                "defaultStateInterval": 30.0,
                "visualizationInterval": 1.0,
            },
        },
        "protocolFeatures": {
            "optionalParameters": [
                {
                    "parameter": "order.edges.trajectory",
                    "support": "SUPPORTED",
                    "description": "refused with orderError: refcart plans its own path through the nodes",
                },
                {
                    "parameter": "order.nodes.nodePosition.allowedDeviationXY",
                    "support": "SUPPORTED",
                    "description": "the last base node's sets the goal tolerance, the others a via's",
                },
                {"parameter": "order.nodes.nodePosition.allowedDeviationTheta", "support": "SUPPORTED"},
                {
                    "parameter": "order.edges.maxSpeed",
                    "support": "SUPPORTED",
                    "description": "the least maxSpeed of the base caps the whole base",
                },
            ],
            "agvActions": actions,
        },
        "agvGeometry": {
            "wheelDefinitions": wheels,
            "envelopes2d": [
                {
                    "set": "default",
                    "polygonPoints": _outline(spec),
                    "description": "the footprint the traffic schedule reserves",
                }
            ],
        },
        "loadSpecification": {"loadPositions": [], "loadSets": []},
    }
    del version  # the same body is valid for 2.0.0 and 2.1.0 (2.1.0's vehicleConfig is optional)
    return out


_ACTION_TEXT = {
    "cancelOrder": "stop the order: the refcart goal is canceled and the cart stops smoothly",
    "stateRequest": "publish a state now",
    "factsheetRequest": "publish the factsheet now",
    "startPause": "hold the cart in place",
    "stopPause": "resume after a pause",
}
