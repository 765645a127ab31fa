"""Builders of VDA 5050 orders and instant actions for the tests (imported as ``vda`` by the test modules
of this folder, which pytest puts on the path)."""

from __future__ import annotations

import itertools
import math
from typing import Any

MAP_ID = "refcart"
_header = itertools.count()


def header(serial: str, version: str = "2.0.0") -> dict[str, Any]:
    return {
        "headerId": next(_header),
        "timestamp": "2026-01-01T00:00:00.00Z",
        "version": version,
        "manufacturer": "refcart",
        "serialNumber": serial,
    }


def node(
    seq: int,
    x: float,
    y: float,
    released: bool = True,
    theta: float | None = None,
    dev: float | None = None,
    map_id: str = MAP_ID,
    name: str | None = None,
) -> dict[str, Any]:
    pos: dict[str, Any] = {"x": x, "y": y, "mapId": map_id}
    if theta is not None:
        pos["theta"] = theta
    if dev is not None:
        pos["allowedDeviationXY"] = dev
    return {
        "nodeId": name or f"n{seq}",
        "sequenceId": seq,
        "released": released,
        "actions": [],
        "nodePosition": pos,
    }


def order(
    serial: str,
    oid: str,
    uid: int,
    points: list[tuple[float, float]],
    released: int | None = None,
    s0: int = 0,
    max_speed: float | None = None,
    version: str = "2.0.0",
    theta_last: float | None = None,
    dev_first: float | None = None,
) -> dict[str, Any]:
    """An order through ``points`` (node sequenceIds from ``s0``, every second number), the first
    ``released`` of them released (all by default)."""
    released = len(points) if released is None else released
    nodes = [
        node(
            s0 + 2 * i,
            x,
            y,
            i < released,
            theta=theta_last if i == released - 1 else None,
            dev=dev_first if i == 0 else None,
        )
        for i, (x, y) in enumerate(points)
    ]
    edges = []
    for i in range(len(points) - 1):
        e = {
            "edgeId": f"e{s0 + 2 * i + 1}",
            "sequenceId": s0 + 2 * i + 1,
            "released": i + 1 < released,
            "startNodeId": nodes[i]["nodeId"],
            "endNodeId": nodes[i + 1]["nodeId"],
            "actions": [],
        }
        if max_speed is not None:
            e["maxSpeed"] = max_speed
        edges.append(e)
    return {**header(serial, version), "orderId": oid, "orderUpdateId": uid, "nodes": nodes, "edges": edges}


def instant(serial: str, *actions: tuple[str, str], version: str = "2.0.0") -> dict[str, Any]:
    """instantActions of ``(actionId, actionType)`` pairs."""
    return {
        **header(serial, version),
        "actions": [{"actionId": aid, "actionType": kind, "blockingType": "NONE"} for aid, kind in actions],
    }


def heading(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.atan2(b[1] - a[1], b[0] - a[0])
