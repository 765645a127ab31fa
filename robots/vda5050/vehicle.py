"""One refcart robot as a VDA 5050 vehicle: orders, instant actions and its state, with no MQTT in it.

The adapter (:mod:`robots.vda5050.adapter`) hands it every message of its ``order`` and ``instantActions``
topics (:meth:`Vehicle.on_message`), the robot's REST record (:meth:`Vehicle.on_robot`) and a clock
(:meth:`Vehicle.tick`); it publishes through the ``publish`` callable it was given.

How an order becomes motion (docs/vda5050.md has the table):

- the released nodes after the last one reached become **one path goal** of the REST service, through
  the intermediate nodes as vias (passed on a straight, without a stop) to the decision point (the last
  released node), where the path goal ends at rest: the cart stops at the decision point;
- each edge's ``maxSpeed`` caps the speed on its leg of the path (``leg_v_max``); the decision point's
  ``allowedDeviationXY`` / ``allowedDeviationTheta`` are the goal's tolerance, each via's its own;
- an update stitched onto the decision point sends a new goal through what is left of the base and the
  new base, which preempts the running one: the service plans it from the cart's pose, so the cart slows
  at the stitch instead of stopping at the decision point (see docs/vda5050.md for the measured figure);
- the horizon is reported in ``nodeStates`` / ``edgeStates`` (``released`` false) and never driven.

Every refusal leaves what the vehicle holds untouched and puts the standard's error into ``errors``,
where it stays until an order is accepted (VDA 5050 2.x 6.6.4).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from planner.limits import MIN_V_MAX
from planner.via import DEFAULT_VIA_TOLERANCE, MAX_VIA_TOLERANCE
from process.ratelog import RateLimitedLog
from wire.states import ACTIVE_STATES
from wire.vda5050 import messages as msgs
from wire.vda5050.orders import ErrorType, Held, OrderRefused, VdaError, base_of, check_order, classify
from wire.vda5050.schemas import validate
from wire.vda5050.topics import MANUFACTURER

__all__ = ["MAX_PAYLOAD", "Publish", "Vehicle", "VehicleConfig"]

log = logging.getLogger("refcart.vda5050")

#: [B] a larger MQTT payload is refused unread (validationError)
MAX_PAYLOAD = 256 * 1024
#: [-] nodes an order may hold (base and horizon); a base holds at most 16 vias and its decision point
MAX_NODES = 64
MAX_BASE_NODES = 17
#: [-] entries kept in a state's errors, information and actionStates (oldest dropped)
MAX_ERRORS = 16
MAX_ACTION_STATES = 64
#: [m/s] below this the cart is standing (``driving`` false, a cancel FINISHED)
STANDING_SPEED = 0.02
#: [s] a pose older than this is not an initialized position
POSE_FRESH = 2.0
#: [m] a node this close to the cart, or behind it, when an update is sent counts as reached
PASSED_RADIUS = 0.3
#: [m] distance left to the decision point under which ``newBaseRequest`` is set (a horizon waiting)
NEW_BASE_DISTANCE = 1.5
#: the REST goal states of a goal not ended: the trackers' active ones and the service's ``waiting``
GOAL_ACTIVE = frozenset({s.value for s in ACTIVE_STATES} | {"waiting"})
SUPPORTED_INSTANT = ("cancelOrder", "startPause", "stopPause", "stateRequest", "factsheetRequest")

#: ``publish(topic_leaf, message, retain)``
Publish = Callable[[str, dict[str, Any], bool], None]


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle: the refcart robot id, its VDA 5050 identity, the map id it reports and accepts."""

    robot: str
    serial: str
    manufacturer: str = MANUFACTURER
    version: str = "2.0.0"
    map_id: str = "refcart"
    start_range: float = 0.25  # [m] a new order's first node within this (or its allowedDeviationXY)
    spec: msgs.VehicleSpec | None = None


@dataclass
class _Goal:
    """The refcart goal driving part of the base: its id and the nodes it passes (vias, then its end)."""

    goal_id: str
    nodes: list[dict[str, Any]]
    state: str = "accepted"
    reason: str | None = None
    passed: int = 0  # [-] of ``nodes`` reached
    distance_left: float | None = None  # [m]
    received: float = 0.0  # [s UNIX] when the order or update that made it arrived


@dataclass
class _Pending:
    """A cancelOrder running until the cart stands."""

    action_id: str
    goal_id: str | None
    since: float


@dataclass
class _Robot:
    online: bool = False
    pose: tuple[float, float, float] | None = None  # [m, m, rad]
    velocity: tuple[float, float] | None = None  # [m/s, rad/s]
    pose_t: float | None = None  # [s UNIX]
    goal_id: str | None = None
    paused: bool = False  # held by the service's pause (PUT /v1/robots/{id}/paused)


@dataclass
class _Order:
    """What the vehicle holds: the order's ids, its nodes and edges not yet passed, the last node reached."""

    order_id: str = ""
    update_id: int = 0
    nodes: list[dict[str, Any]] = field(default_factory=list)  # not yet reached, base then horizon
    edges: list[dict[str, Any]] = field(default_factory=list)  # not yet traversed
    last: tuple[str, int] = ("", 0)


def _xy(node: dict[str, Any]) -> tuple[float, float]:
    p = node["nodePosition"]
    return float(p["x"]), float(p["y"])


class Vehicle:
    """The VDA 5050 side of one refcart robot (see the module docstring)."""

    def __init__(
        self, cfg: VehicleConfig, rest: Any, publish: Publish, clock: Callable[[], float] = time.time
    ):
        self.cfg = cfg
        self.rest = rest
        self.publish = publish
        self.clock = clock
        self.headers = msgs.Headers(cfg.version, cfg.manufacturer, cfg.serial)
        self.order = _Order()
        self.goal: _Goal | None = None
        self.cancel: _Pending | None = None
        self.robot = _Robot()
        self.errors: list[VdaError] = []
        self.notes: dict[str, dict[str, Any]] = {}  # infoType -> information entry
        self.actions: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self.distance_since_node = 0.0  # [m]
        self.dirty = True  # an event: publish a state now
        self.refused = 0  # [-] messages refused (for the log and tests)
        self._ratelog = RateLimitedLog(log)  # a flood of refusals logs a line per reason and period

    # ---- what it holds ----------------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """Still driving, canceling or holding nodes (a horizon waiting for its release)."""
        return bool(self.order.nodes) or self.goal is not None or self.cancel is not None

    def _held(self) -> Held:
        base = [n for n in self.order.nodes if n["released"]]
        decision = (base[-1]["nodeId"], base[-1]["sequenceId"]) if base else self.order.last
        return Held(self.order.order_id, self.order.update_id, self.active, decision, self.order.last)

    def _error(self, err: VdaError) -> None:
        self.errors = [*self.errors, err][-MAX_ERRORS:]
        self.refused += 1
        self.dirty = True
        self._ratelog.warning(err.type, "%s: %s: %s", self.cfg.serial, err.type, err.description)

    def _note(self, info_type: str, text: str | None) -> None:
        if text is None:
            self.dirty |= self.notes.pop(info_type, None) is not None
        elif self.notes.get(info_type, {}).get("infoDescription") != text[:500]:
            self.notes[info_type] = msgs.information(info_type, text)
            self.dirty = True

    def _action(
        self, action_id: str, status: msgs.ActionStatus, action_type: str, result: str | None = None
    ) -> None:
        self.actions[action_id] = msgs.action_state(action_id, status, action_type, result=result)
        self.actions.move_to_end(action_id)
        while len(self.actions) > MAX_ACTION_STATES:
            self.actions.popitem(last=False)
        self.dirty = True

    # ---- messages in ------------------------------------------------------------------------------------
    def on_message(self, leaf: str, payload: bytes, size: int | None = None) -> None:
        """Handle one MQTT message of the vehicle's ``order`` or ``instantActions`` topic; never raises for
        any payload (a refusal becomes an error in the state).  ``size`` [B]: the payload's size when the
        adapter did not keep a payload over :data:`MAX_PAYLOAD`."""
        ref = (("topic", leaf),)
        size = len(payload) if size is None else size
        if size > MAX_PAYLOAD:
            self._error(
                VdaError(
                    ErrorType.VALIDATION,
                    f"{leaf} payload of {size} B exceeds {MAX_PAYLOAD} B: not read",
                    references=ref,
                )
            )
            return
        try:
            message = json.loads(payload)
        except (ValueError, RecursionError) as exc:
            self._error(VdaError(ErrorType.VALIDATION, f"{leaf} is not JSON: {exc}"[:300], references=ref))
            return
        if not isinstance(message, dict):
            self._error(VdaError(ErrorType.VALIDATION, f"{leaf} must be a JSON object", references=ref))
            return
        version = message.get("version")
        if version != self.cfg.version:
            self._error(
                VdaError(
                    ErrorType.VALIDATION,
                    f"{leaf} of version {str(version)[:40]!r}: this vehicle speaks {self.cfg.version}",
                    references=(*ref, ("version", str(version)[:40])),
                )
            )
            return
        issues = validate(leaf, message, self.cfg.version)
        if issues:
            first = issues[0]
            self._error(
                VdaError(
                    ErrorType.VALIDATION,
                    f"{leaf} breaks the {self.cfg.version} schema at "
                    f"{first.path or '(top)'}: {first.message}",
                    references=(*ref, ("field", first.path or "(top)")),
                )
            )
            return
        if message["serialNumber"] != self.cfg.serial or message["manufacturer"] != self.cfg.manufacturer:
            self._error(
                VdaError(
                    ErrorType.VALIDATION,
                    f"{leaf} is addressed to {message['manufacturer']}/{message['serialNumber']}",
                    references=ref,
                )
            )
            return
        if leaf == "order":
            self._on_order(message)
        else:
            for action in message["actions"][:64] if leaf == "instantActions" else []:
                self._on_instant(action)

    def _on_order(self, order: dict[str, Any]) -> None:
        received = self.clock()
        try:
            check_order(order)
            kind = classify(order, self._held())
            if kind == "duplicate":  # 6.6.4.3: the same orderId and orderUpdateId again is ignored
                self._note(
                    "duplicateOrderIgnored",
                    f"order {order['orderId']} update {order['orderUpdateId']} received again: ignored",
                )
                return
            self._check_usable(order)
            if kind == "new":
                self._start(order, received)
            else:
                self._update(order, received)
        except OrderRefused as refused:
            self._error(refused.error)
            return
        self.errors = []  # an accepted order ends the refusals' warnings (6.6.4)
        self.notes.pop("duplicateOrderIgnored", None)
        self.dirty = True

    def _check_usable(self, order: dict[str, Any]) -> None:
        """orderError for what refcart cannot use: a node without a position, another map, a trajectory,
        node or edge actions (none is supported), more nodes than a base may hold."""
        refs = (("orderId", order["orderId"]), ("orderUpdateId", str(order["orderUpdateId"])))

        def refuse(kind: ErrorType, text: str, *more: tuple[str, str]) -> OrderRefused:
            return OrderRefused(VdaError(kind, text, references=refs + more))

        if len(order["nodes"]) > MAX_NODES:
            raise refuse(ErrorType.ORDER, f"{len(order['nodes'])} nodes: at most {MAX_NODES}")
        for n in order["nodes"]:
            pos = n.get("nodePosition")
            if pos is None:
                raise refuse(
                    ErrorType.ORDER, f"node {n['nodeId']} has no nodePosition", ("nodeId", n["nodeId"])
                )
            if pos["mapId"] != self.cfg.map_id:
                raise refuse(
                    ErrorType.ORDER,
                    f"node {n['nodeId']} is on map {pos['mapId']!r}: this vehicle "
                    f"drives map {self.cfg.map_id!r}",
                    ("nodeId", n["nodeId"]),
                    ("mapId", pos["mapId"]),
                )
            if not all(math.isfinite(float(pos[k])) for k in ("x", "y")):
                raise refuse(
                    ErrorType.VALIDATION,
                    f"node {n['nodeId']}: x and y must be finite",
                    ("nodeId", n["nodeId"]),
                )
            for a in n.get("actions", []):
                raise refuse(
                    ErrorType.ORDER,
                    f"node action {a['actionType']!r} is not supported",
                    ("nodeId", n["nodeId"]),
                    ("actionId", a["actionId"]),
                )
        for e in order["edges"]:
            if e.get("trajectory") is not None:
                raise refuse(
                    ErrorType.ORDER,
                    f"edge {e['edgeId']}: trajectories are not followed (refcart "
                    "plans its own path through the nodes)",
                    ("edgeId", e["edgeId"]),
                )
            for a in e.get("actions", []):
                raise refuse(
                    ErrorType.ORDER,
                    f"edge action {a['actionType']!r} is not supported",
                    ("edgeId", e["edgeId"]),
                    ("actionId", a["actionId"]),
                )

    def _start(self, order: dict[str, Any], received: float) -> None:
        first = order["nodes"][0]
        refs = (("orderId", order["orderId"]), ("nodeId", first["nodeId"]))
        pose = self.robot.pose
        if pose is None or not self._pose_fresh():
            raise OrderRefused(
                VdaError(ErrorType.NO_ROUTE, "the cart has no fresh position", references=refs)
            )
        dev = float(first["nodePosition"].get("allowedDeviationXY") or 0.0)
        reach = max(dev, self.cfg.start_range)
        x, y = _xy(first)
        far = math.hypot(x - pose[0], y - pose[1])
        if far > reach:
            raise OrderRefused(
                VdaError(
                    ErrorType.NO_ROUTE,
                    f"first node {first['nodeId']} is {far:.2f} m from the cart: at most {reach:.2f} m",
                    references=refs,
                )
            )
        base, _ = base_of(order)
        if len(base) - 1 > MAX_BASE_NODES:
            raise OrderRefused(
                VdaError(
                    ErrorType.ORDER,
                    f"a base of {len(base)} nodes: at most {MAX_BASE_NODES + 1}",
                    references=refs,
                )
            )
        goal = (
            self._drive(base[1:], order["edges"][: len(base) - 1], received, refs) if len(base) > 1 else None
        )
        self.order = _Order(
            order["orderId"],
            order["orderUpdateId"],
            list(order["nodes"][1:]),
            list(order["edges"]),
            (first["nodeId"], first["sequenceId"]),
        )
        self.goal, self.cancel = goal, None
        self.actions.clear()
        self.distance_since_node = 0.0
        log.info(
            "%s: order %s accepted (%d base nodes, %d horizon)",
            self.cfg.serial,
            order["orderId"],
            len(base),
            len(order["nodes"]) - len(base),
        )

    def _update(self, order: dict[str, Any], received: float) -> None:
        refs = (("orderId", order["orderId"]), ("orderUpdateId", str(order["orderUpdateId"])))
        self._poll_goal()  # the nodes reached so far, as fresh as can be
        new_nodes, new_edges = order["nodes"][1:], order["edges"]
        kept_nodes = [n for n in self.order.nodes if n["released"]]  # base not yet reached
        kept_edges = [e for e in self.order.edges if e["released"]]
        nodes, edges = kept_nodes + new_nodes, kept_edges + new_edges
        skip = self._reached_ahead(kept_nodes)  # nodes the cart has passed since the last poll
        drive = [n for n in nodes[skip:] if n["released"]]
        if len(drive) > MAX_BASE_NODES:
            raise OrderRefused(
                VdaError(
                    ErrorType.ORDER,
                    f"a base of {len(drive)} nodes ahead: at most {MAX_BASE_NODES}",
                    references=refs,
                )
            )
        goal = self.goal
        if drive and (self.goal is None or len(drive) > len(self.goal.nodes) - self.goal.passed):
            goal = self._drive(drive, edges[skip : skip + len(drive)], received, refs)
        last = self.order.last
        if skip:
            last = (nodes[skip - 1]["nodeId"], nodes[skip - 1]["sequenceId"])
            nodes, edges = nodes[skip:], edges[skip:]
        self.order = _Order(order["orderId"], order["orderUpdateId"], nodes, edges, last)
        self.goal = goal
        log.info(
            "%s: order %s update %d accepted (%d nodes left)",
            self.cfg.serial,
            order["orderId"],
            order["orderUpdateId"],
            len(nodes),
        )

    def _reached_ahead(self, base: list[dict[str, Any]]) -> int:
        """How many leading nodes of ``base`` the cart has reached though the goal's progress does not say so
        yet: within :data:`PASSED_RADIUS`, or behind the cart while it drives toward the next."""
        if self.goal is None or self.robot.pose is None:
            return 0
        x, y, th = self.robot.pose
        n = 0
        for node in base[:-1]:  # the decision point is reached only by the goal ending there
            nx, ny = _xy(node)
            ahead = (nx - x) * math.cos(th) + (ny - y) * math.sin(th)
            if math.hypot(nx - x, ny - y) < PASSED_RADIUS or ahead < 0.0:
                n += 1
            else:
                break
        return n

    def _drive(
        self,
        nodes: list[dict[str, Any]],
        edges: list[dict[str, Any]],
        received: float,
        refs: tuple[tuple[str, str], ...],
    ) -> _Goal:
        """POST the path goal through ``nodes`` (vias, then the decision point); raises OrderRefused
        (noRouteError, the service's reason) when the service refuses it."""
        body = self._goal_body(nodes, edges)
        status, answer = self.rest.post_goal(self.cfg.robot, body)
        if status != 202:
            raise OrderRefused(
                VdaError(
                    ErrorType.NO_ROUTE,
                    f"refcart refused the goal ({status} "
                    f"{answer.get('code', '')}): {answer.get('detail', '')}"[:400],
                    references=refs,
                )
            )
        log.info(
            "%s: goal %s through %d nodes, %.0f ms after the order",
            self.cfg.serial,
            answer["id"],
            len(nodes),
            1e3 * (self.clock() - received),
        )
        return _Goal(
            answer["id"],
            list(nodes),
            answer.get("state", "accepted"),
            answer.get("reason"),
            received=received,
        )

    def _goal_body(self, nodes: list[dict[str, Any]], edges: list[dict[str, Any]]) -> dict[str, Any]:
        """The REST path goal through ``nodes``: vias with their deviations, the last node's pose and
        tolerance, each edge's maxSpeed as the cap of its leg (``leg_v_max``: edge k arrives at node k)."""
        vias = []
        for n in nodes[:-1]:
            p = n["nodePosition"]
            d = float(p.get("allowedDeviationXY") or DEFAULT_VIA_TOLERANCE[0])
            tol = [min(max(d, 0.01), MAX_VIA_TOLERANCE)]
            pose = [float(p["x"]), float(p["y"])]
            if p.get("theta") is not None:
                pose.append(float(p["theta"]))
                th = float(p.get("allowedDeviationTheta") or DEFAULT_VIA_TOLERANCE[1])
                tol.append(min(max(th, 1e-3), math.pi))
            vias.append({"pose": pose, "tolerance": tol})
        end = nodes[-1]["nodePosition"]
        x, y = float(end["x"]), float(end["y"])
        if end.get("theta") is not None:
            theta, free_heading = float(end["theta"]), False
        else:  # the heading of the way in: the cart may stand at any heading there
            px, py = _xy(nodes[-2]) if len(nodes) > 1 else (self.robot.pose or (x, y, 0.0))[:2]
            theta, free_heading = (
                (
                    math.atan2(y - py, x - px)
                    if math.hypot(x - px, y - py) > 1e-6
                    else (self.robot.pose or (0, 0, 0.0))[2]
                ),
                True,
            )
        body: dict[str, Any] = {"mode": "path", "pose": [x, y, theta]}
        if vias:
            body["via"] = vias
        dxy = end.get("allowedDeviationXY")
        dth = end.get("allowedDeviationTheta")
        if dxy or dth or free_heading:
            body["tolerance"] = [
                min(max(float(dxy or 0.01), 0.005), 10.0),
                math.pi if free_heading else min(max(float(dth or 0.0174533), 1e-3), math.pi),
            ]
        caps = [None if e.get("maxSpeed") is None else max(float(e["maxSpeed"]), MIN_V_MAX) for e in edges]
        if len(caps) == len(nodes) and any(c is not None for c in caps):
            body["leg_v_max"] = caps  # edge k arrives at nodes[k]: it is the path's leg k
        elif any(c is not None for c in caps):  # (not expected) no leg per edge: the least caps them all
            body["limits"] = {"v_max": min(c for c in caps if c is not None)}
        return body

    def _on_instant(self, action: dict[str, Any]) -> None:
        aid, kind = action["actionId"], action["actionType"]
        if kind == "stateRequest":
            self._action(aid, msgs.ActionStatus.FINISHED, kind)
        elif kind == "factsheetRequest":
            self.publish_factsheet()
            self._action(aid, msgs.ActionStatus.FINISHED, kind)
        elif kind == "cancelOrder":
            self._cancel_order(aid)
        elif kind in ("startPause", "stopPause"):
            self._pause(aid, kind)
        else:
            self._action(aid, msgs.ActionStatus.FAILED, kind, result="not supported")
            self._error(
                VdaError(
                    "unsupportedActionError",
                    f"instant action {kind!r} is not supported "
                    f"(the factsheet lists {', '.join(SUPPORTED_INSTANT)})",
                    references=(("topic", "instantActions"), ("actionId", aid), ("actionType", kind)),
                )
            )

    def _pause(self, aid: str, kind: str) -> None:
        """``startPause`` / ``stopPause``: the service's pause of the robot (its goal held where the cart
        stands, re-timed in place; resumed from there), FINISHED once the service has applied it."""
        status, answer = self.rest.set_paused(self.cfg.robot, kind == "startPause")
        if status != 200:
            self._action(aid, msgs.ActionStatus.FAILED, kind, result=str(answer.get("code", status)))
            self._error(
                VdaError(
                    "pauseError" if kind == "startPause" else "resumeError",
                    f"{kind}: the service answered {status} {answer.get('detail', '')}"[:300],
                    references=(("topic", "instantActions"), ("actionId", aid), ("actionType", kind)),
                )
            )
            return
        self.robot.paused = bool(answer.get("paused"))
        self._action(aid, msgs.ActionStatus.FINISHED, kind)

    def _cancel_order(self, aid: str) -> None:
        if not self.active or self.cancel is not None:  # no order, or the order is being canceled already
            self._action(aid, msgs.ActionStatus.FAILED, "cancelOrder", result="no order to cancel")
            self._error(
                VdaError(
                    ErrorType.NO_ORDER_TO_CANCEL,
                    "cancelOrder without an order",
                    references=(("topic", "instantActions"), ("actionId", aid)),
                )
            )
            return
        goal_id = self.goal.goal_id if self.goal is not None else None
        if goal_id is not None:
            status, answer = self.rest.cancel(goal_id)
            if status not in (200, 202, 409):
                log.warning("%s: cancel of %s answered %s %s", self.cfg.serial, goal_id, status, answer)
        self.goal = None  # the nodes stay in the state until the cart stands (then FINISHED, in one state)
        self.cancel = _Pending(aid, goal_id, self.clock())
        self._action(aid, msgs.ActionStatus.RUNNING, "cancelOrder")

    # ---- the robot --------------------------------------------------------------------------------------
    def on_robot(self, item: dict[str, Any] | None) -> None:
        """The robot's REST record (``GET /v1/robots`` item), or None when the service does not know it."""
        r = self.robot
        was = (r.online, r.pose is not None)
        if item is None:
            r.online = False
        else:
            r.online = bool(item.get("online"))
            p = item.get("pose")
            if p:
                pose = (float(p["x"]), float(p["y"]), float(p["theta"]))
                if r.pose is not None and self.goal is not None:
                    self.distance_since_node += math.hypot(pose[0] - r.pose[0], pose[1] - r.pose[1])
                r.pose, r.velocity, r.pose_t = pose, (float(p["v"]), float(p["omega"])), float(p["t"])
            r.goal_id = item.get("current_goal")
            r.paused = bool(item.get("paused"))
        if (r.online, r.pose is not None) != was:
            self.dirty = True

    def _pose_fresh(self) -> bool:
        r = self.robot
        return r.online and r.pose_t is not None and self.clock() - r.pose_t < POSE_FRESH

    @property
    def driving(self) -> bool:
        v = self.robot.velocity
        return v is not None and (abs(v[0]) > STANDING_SPEED or abs(v[1]) > 5 * STANDING_SPEED)

    def _poll_goal(self) -> None:
        """Follow the running goal: nodes reached (its vias passed, its end when it succeeded), its end."""
        g = self.goal
        if g is None:
            return
        status, body = self.rest.goal(g.goal_id)
        if status != 200:
            return
        state, reason = body.get("state"), body.get("reason")
        progress = body.get("progress") or {}
        passed = int(progress.get("via_passed") or 0)
        g.distance_left = progress.get("distance_left")
        if state == "succeeded":
            passed = len(g.nodes)
        if passed > g.passed:
            self._reach(g.nodes[g.passed : passed])
            g.passed = passed
        if state != g.state:
            g.state, g.reason = state, reason
            self.dirty = True
        if state == "waiting":
            self._note(
                "refcartGoalWaiting",
                f"goal {g.goal_id} waits ({reason or 'TRAFFIC'}): "
                f"{body.get('detail') or 'the traffic schedule holds it'}",
            )
        else:
            self._note("refcartGoalWaiting", None)
        if state not in GOAL_ACTIVE:
            self.goal = None
            if state != "succeeded":
                self._error(
                    VdaError(
                        "refcartGoalEnded",
                        f"goal {g.goal_id} ended {state} ({reason}): the order "
                        "stands at its last node; cancel it or send an update",
                        references=(("orderId", self.order.order_id), ("goalId", g.goal_id)),
                    )
                )

    def _reach(self, nodes: list[dict[str, Any]]) -> None:
        """``nodes`` (in order) are reached: they and the edges before them leave the state."""
        for n in nodes:
            seq = n["sequenceId"]
            self.order.nodes = [m for m in self.order.nodes if m["sequenceId"] > seq]
            self.order.edges = [e for e in self.order.edges if e["sequenceId"] > seq]
            self.order.last = (n["nodeId"], seq)
        self.distance_since_node = 0.0
        self.dirty = True

    def tick(self) -> None:
        """Follow the goal and the pending cancel (call it a few times a second while :attr:`active`)."""
        self._poll_goal()
        c = self.cancel
        if c is not None:
            standing = not self.driving
            stopped = c.goal_id is None or self.robot.goal_id != c.goal_id
            if standing and stopped:
                self._action(c.action_id, msgs.ActionStatus.FINISHED, "cancelOrder")
                self.order.nodes, self.order.edges = [], []
                self.cancel = None
        self._note(
            "refcartPoseStale",
            None
            if self._pose_fresh() or self.robot.pose is None
            else "the cart's pose is stale: positionInitialized false",
        )

    # ---- messages out -----------------------------------------------------------------------------------
    def state_body(self) -> dict[str, Any]:
        """The body of the vehicle's ``state`` now."""
        nodes = [
            {
                "nodeId": n["nodeId"],
                "sequenceId": n["sequenceId"],
                "released": n["released"],
                "nodePosition": {
                    k: n["nodePosition"][k]
                    for k in ("x", "y", "theta", "mapId")
                    if n["nodePosition"].get(k) is not None
                },
            }
            for n in self.order.nodes
        ]
        edges = [
            {"edgeId": e["edgeId"], "sequenceId": e["sequenceId"], "released": e["released"]}
            for e in self.order.edges
        ]
        horizon = any(not n["released"] for n in self.order.nodes)
        g = self.goal
        near = g is None or (g.distance_left is not None and g.distance_left < NEW_BASE_DISTANCE)
        info = [
            msgs.information(
                "batteryUnknown", "the cart reports no battery: batteryCharge 0 is no measurement"
            )
        ] + list(self.notes.values())
        r = self.robot
        return msgs.state(
            order_id=self.order.order_id,
            order_update_id=self.order.update_id,
            last_node_id=self.order.last[0],
            last_node_sequence_id=self.order.last[1],
            node_states=nodes,
            edge_states=edges,
            driving=self.driving,
            paused=r.paused,
            new_base_request=horizon and near,
            distance_since_last_node=self.distance_since_node,
            position=r.pose,
            map_id=self.cfg.map_id,
            position_initialized=self._pose_fresh(),
            velocity=r.velocity,
            battery_charge=0.0,
            charging=False,
            action_states=list(self.actions.values()),
            errors=[e.to_json() for e in self.errors],
            info=info[:MAX_ERRORS],
        )

    def publish_state(self) -> dict[str, Any]:
        """Publish a state now (and clear the event flag); returns the message."""
        message = self.headers.stamp("state", self.state_body())
        self.publish("state", message, False)
        self.dirty = False
        return message

    def publish_factsheet(self) -> None:
        if self.cfg.spec is not None:
            self.publish(
                "factsheet",
                self.headers.stamp("factsheet", msgs.factsheet(self.cfg.spec, self.cfg.version)),
                True,
            )

    def publish_visualization(self) -> None:
        r = self.robot
        self.publish(
            "visualization",
            self.headers.stamp(
                "visualization", msgs.visualization(r.pose, self.cfg.map_id, self._pose_fresh(), r.velocity)
            ),
            False,
        )
