"""``Refcart`` and ``AsyncRefcart``: typed clients of the refcart REST API.

Both share every route through :class:`_Routes`: a route method builds a :class:`_Request`
and hands it to ``_call``, which the sync client runs at once and the async client turns
into a coroutine.  So ``Refcart(...).get_goal(id)`` returns a :class:`Goal` and
``await AsyncRefcart(...).get_goal(id)`` does too.
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
import os
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import quote

import httpx

from clients.sdk.errors import ConnectionFailed, InvalidRequest, error_from_response
from clients.sdk.models import (
    Goal,
    GoalMode,
    GoalPage,
    LiveEvent,
    MapInfo,
    Reversing,
    Robot,
    Timing,
    TrajectorySamples,
)
from clients.sdk.options import plan_options
from clients.sdk.stream import SSE_RECONNECT_DELAY, TelemetryDecoder, stream_kwargs
from clients.sdk.wait import WaitClock

DEFAULT_URL = "http://127.0.0.1:8000"
DEFAULT_TIMEOUT = 30.0  # [s] per request (a POST goal may wait for the planner)
WAIT_POLL_PERIOD = 0.25  # [s] between two GET /v1/goals/{id} while waiting

Pose = Sequence[float]


@dataclass(frozen=True)
class _Request:
    method: str
    path: str
    parse: Callable[[Any], Any]
    params: dict[str, Any] | None = None
    body: Any = None


def _q(segment: str) -> str:
    return quote(str(segment), safe="")


def _check_pose(pose: Pose, name: str = "pose", size: int = 3) -> list[float]:
    """Refuse an obviously broken pose before sending it (the service validates everything again)."""
    try:
        values = [float(v) for v in pose]
    except (TypeError, ValueError) as exc:
        raise InvalidRequest(f"{name} must be {size} numbers", field=name) from exc
    if len(values) != size:
        raise InvalidRequest(f"{name} must have {size} values, got {len(values)}", field=name)
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise InvalidRequest(f"{name}[{i}] must be finite, got {v}", field=f"{name}.{i}")
    return values


def _check_vias(via: Sequence[Any]) -> list[Any]:
    """Refuse an obviously broken via list before sending it (the service validates everything again)."""
    if isinstance(via, str | dict) or not isinstance(via, Sequence):
        raise InvalidRequest("via must be a list of poses", field="via")
    out: list[Any] = []
    for k, v in enumerate(via):
        if isinstance(v, dict):
            pose = v.get("pose")
            size = len(pose) if isinstance(pose, Sequence) and len(pose) in (2, 3) else 3
            out.append({**v, "pose": _check_pose(pose if pose is not None else (), f"via.{k}.pose", size)})
            continue
        size = len(v) if isinstance(v, Sequence) and len(v) in (2, 3) else 3
        out.append(_check_pose(v, f"via.{k}", size))
    return out


def _check_caps(caps: Sequence[float | None]) -> list[float | None]:
    """Refuse an obviously broken list of leg speed caps before sending it (the service checks the
    ranges and the count)."""
    if isinstance(caps, str | dict) or not isinstance(caps, Sequence):
        raise InvalidRequest("leg_v_max must be a list of speeds [m/s] or None", field="leg_v_max")
    out: list[float | None] = []
    for k, v in enumerate(caps):
        if v is None:
            out.append(None)
            continue
        try:
            value = float(v)
        except (TypeError, ValueError) as exc:
            raise InvalidRequest(f"leg_v_max[{k}] must be a number or None", field=f"leg_v_max.{k}") from exc
        if not math.isfinite(value) or value <= 0.0:
            raise InvalidRequest(f"leg_v_max[{k}] must be finite and > 0, got {v}", field=f"leg_v_max.{k}")
        out.append(value)
    return out


def _decode(resp: httpx.Response) -> Any:
    if not resp.content:
        return None
    ctype = resp.headers.get("content-type", "")
    if "json" in ctype:
        try:
            return resp.json()
        except ValueError:
            return resp.text
    return resp.text


def _result(req: _Request, resp: httpx.Response) -> Any:
    body = _decode(resp)
    if resp.status_code >= 400:
        raise error_from_response(resp.status_code, body)
    return req.parse(body)


def _robots(body: Any) -> list[Robot]:
    items = body.get("items", body.get("robots", [])) if isinstance(body, dict) else body
    return [Robot.from_json(r) for r in items or []]


def _identity(body: Any) -> Any:
    return body


def _text(body: Any) -> str:
    return body if isinstance(body, str) else json.dumps(body)


class _Routes:
    """Every route of ``/v1``; ``_call`` decides whether a result or a coroutine comes back."""

    def _call(self, req: _Request) -> Any:  # pragma: no cover - overridden
        raise NotImplementedError

    # -- goals --------------------------------------------------------------------------------
    def send_goal(
        self,
        robot: str,
        pose: Pose,
        mode: GoalMode | str = GoalMode.PATH,
        *,
        tolerance: Sequence[float] | None = None,
        limits: dict[str, float] | None = None,
        law: dict[str, Any] | None = None,
        timing: Timing | str | None = None,
        reversing: Reversing | str | None = None,
        reverse_penalty: float | None = None,
        cusp_penalty: float | None = None,
        via: Sequence[Any] | None = None,
        leg_v_max: Sequence[float | None] | None = None,
        **extra: Any,
    ) -> Goal:
        """Send a goal to ``robot`` (``POST /v1/robots/{robot}/goals``); preempts its current goal.

        Parameters
        ----------
        robot : str
            Robot id, e.g. ``"cart1"``.
        pose : sequence of 3 floats
            Goal pose (x [m], y [m], theta [rad]).
        mode : {"path", "park", "point"}
            Planned path, parking motion, or point stabilisation.
        tolerance : (float, float), optional
            (position [m], heading [rad]) at which the goal succeeds.
        limits, law : dict, optional
            Kinematic limits and control law overrides (see the service's OpenAPI document).
        timing, reversing, reverse_penalty, cusp_penalty : optional
            Path goals' planning options, defaults and ranges in :mod:`clients.sdk.options` (reversing
            ``"quickest"`` by default; ``"forbidden"`` with no forward path: PlanningFailed
            NO_PATH_FOUND); the service's 422 names a value out of range.
        via : sequence, optional
            Path goals: poses passed in order on the way, without a stop (at most 16): each
            ``(x, y, theta)``, ``(x, y)`` (position only) or ``{"pose": ..., "tolerance": [m, rad]}``.
            :attr:`Goal.via` says where the reference passes each, ``progress.via_passed`` how many
            it has passed.
        leg_v_max : sequence of float or None, optional
            Path goals: a speed cap [m/s] per leg, one more than the vias (leg k ends at via k, the last
            at the goal; None: no cap but ``limits["v_max"]``).

        Returns
        -------
        Goal
            The accepted goal, with its id, state and a summary of the planned trajectory
            (:attr:`Goal.planning`: the options it was planned with).

        Raises
        ------
        InvalidRequest
            Broken values before anything is sent; the service's 422 naming the field otherwise.
        """
        try:
            mode = GoalMode(mode)
        except ValueError:
            modes = ", ".join(m.value for m in GoalMode)
            raise InvalidRequest(f"mode must be one of {modes}, got {mode!r}", field="mode") from None
        body: dict[str, Any] = {"pose": _check_pose(pose), "mode": mode.value}
        if tolerance is not None:
            body["tolerance"] = _check_pose(tolerance, "tolerance", 2)
        if limits is not None:
            body["limits"] = dict(limits)
        if law is not None:
            body["law"] = dict(law)
        body.update(plan_options(timing, reversing, reverse_penalty, cusp_penalty))
        if via is not None:
            body["via"] = _check_vias(via)
        if leg_v_max is not None:
            body["leg_v_max"] = _check_caps(leg_v_max)
        body.update(extra)
        return self._call(_Request("POST", f"/v1/robots/{_q(robot)}/goals", Goal.from_json, body=body))

    def park(self, robot: str, pose: Pose, **kwargs: Any) -> Goal:
        """Park ``robot`` at ``pose`` with the periodic parking reference (mode ``"park"``)."""
        return self.send_goal(robot, pose, GoalMode.PARK, **kwargs)

    def path(self, robot: str, pose: Pose, **kwargs: Any) -> Goal:
        """Drive ``robot`` to ``pose`` along a planned path (mode ``"path"``); ``timing``, ``reversing``,
        ``reverse_penalty`` and ``cusp_penalty`` as in :meth:`send_goal`."""
        return self.send_goal(robot, pose, GoalMode.PATH, **kwargs)

    def point(self, robot: str, xy: Pose, **kwargs: Any) -> Goal:
        """Stabilise ``robot``'s point N at ``xy`` (mode ``"point"``; a third value is the heading kept in
        the record and otherwise ignored)."""
        values = list(xy)
        if len(values) == 2:
            values.append(0.0)
        return self.send_goal(robot, values, GoalMode.POINT, **kwargs)

    def get_goal(self, goal_id: str) -> Goal:
        """``GET /v1/goals/{id}``: state, reason, timestamps, progress."""
        return self._call(_Request("GET", f"/v1/goals/{_q(goal_id)}", Goal.from_json))

    def list_goals(
        self,
        robot: str | None = None,
        state: str | None = None,
        *,
        limit: int | None = None,
        offset: int | None = None,
    ) -> GoalPage:
        """``GET /v1/goals``: one page of goals, newest first, filtered by robot and/or state."""
        params = {k: v for k, v in
                  {"robot": robot, "state": None if state is None else str(state),
                   "limit": limit, "offset": offset}.items() if v is not None}
        return self._call(_Request("GET", "/v1/goals", GoalPage.from_json, params=params))

    def cancel(self, goal_id: str) -> Goal:
        """``DELETE /v1/goals/{id}``: cancel the goal; the cart stops smoothly.

        The goal comes back ``canceled``.  When its tracker has not confirmed the stop yet (the service
        answered 202), :attr:`Goal.cancel_pending` is True: the cart may still be driving, and the service
        sends the cancel again until the tracker confirms it (poll :meth:`get_goal` until
        :attr:`Goal.stopped`)."""
        return self._call(_Request("DELETE", f"/v1/goals/{_q(goal_id)}", Goal.from_json))

    def trajectory(self, goal_id: str, *, dt: float | None = None) -> TrajectorySamples:
        """``GET /v1/goals/{id}/trajectory``: samples of the goal's reference (period ``dt`` [s])."""
        params = {"dt": dt} if dt is not None else None
        return self._call(_Request("GET", f"/v1/goals/{_q(goal_id)}/trajectory",
                                   TrajectorySamples.from_json, params=params))

    # -- robots, map, health ------------------------------------------------------------------
    def robots(self) -> list[Robot]:
        """``GET /v1/robots``: every robot seen through Zenoh liveliness, online or offline."""
        return self._call(_Request("GET", "/v1/robots", _robots))

    def robot(self, robot: str) -> Robot:
        """``GET /v1/robots/{robot}``."""
        return self._call(_Request("GET", f"/v1/robots/{_q(robot)}", Robot.from_json))

    def pause(self, robot: str) -> Robot:
        """``PUT /v1/robots/{robot}/paused`` ``true``: hold the robot where it stands (its path goal waits,
        reason ``PAUSED``; a goal sent meanwhile waits too) until :meth:`resume`.  Raises
        :class:`~clients.sdk.errors.RefcartError` ``NOT_PAUSABLE`` (nothing changed) for a park or point goal
        being driven.  Returns the robot as it is then."""
        self._call(_Request("PUT", f"/v1/robots/{_q(robot)}/paused", dict, body={"paused": True}))
        return self.robot(robot)

    def resume(self, robot: str) -> Robot:
        """``PUT /v1/robots/{robot}/paused`` ``false``: its goal is rescheduled from where the cart stands."""
        self._call(_Request("PUT", f"/v1/robots/{_q(robot)}/paused", dict, body={"paused": False}))
        return self.robot(robot)

    def get_map(self) -> MapInfo:
        """``GET /v1/map``: the planning map."""
        return self._call(_Request("GET", "/v1/map", MapInfo.from_json))

    def put_map(self, map_doc: dict[str, Any]) -> MapInfo:
        """``PUT /v1/map`` with a planner JSON map (``{"bounds": [...], "obstacles": [...]}``)."""
        body = {"format": "json", "map": dict(map_doc)}
        return self._call(_Request("PUT", "/v1/map", MapInfo.from_json, body=body))

    def put_ros_map(self, yaml_text: str, image: bytes) -> MapInfo:
        """``PUT /v1/map`` with a ROS map_server YAML and the bytes of the image it names."""
        body = {"format": "ros", "yaml": yaml_text, "image": base64.b64encode(image).decode("ascii")}
        return self._call(_Request("PUT", "/v1/map", MapInfo.from_json, body=body))

    def health(self) -> Any:
        """``GET /healthz``."""
        return self._call(_Request("GET", "/healthz", _identity))

    def metrics(self) -> str:
        """``GET /metrics``: the Prometheus text exposition (goals by state, plan latency, tracker ticks)."""
        return self._call(_Request("GET", "/metrics", _text))

    def ready(self) -> Any:
        """``GET /readyz``: raises :class:`ServiceUnavailable` while not ready."""
        return self._call(_Request("GET", "/readyz", _identity))


def _env_url(base_url: str | None) -> str:
    return (base_url or os.environ.get("REFCART_URL") or DEFAULT_URL).rstrip("/")


def _headers(token: str | None) -> dict[str, str]:
    token = token if token is not None else os.environ.get("REFCART_TOKEN")
    headers = {"Accept": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    return headers


def _request_kwargs(req: _Request) -> dict[str, Any]:
    kw: dict[str, Any] = {"params": req.params}
    if req.body is not None:
        kw["json"] = req.body
    return kw


def _connection_error(base_url: str, exc: Exception) -> ConnectionFailed:
    return ConnectionFailed(f"cannot reach the refcart service at {base_url} ({type(exc).__name__}: {exc})")


class Refcart(_Routes):
    """Synchronous client.

    Parameters
    ----------
    base_url : str, optional
        Service URL; defaults to ``$REFCART_URL`` or ``http://127.0.0.1:8000``.
    token : str, optional
        Bearer token for mutating routes; defaults to ``$REFCART_TOKEN``.
    timeout : float
        Per-request timeout [s].

    Examples
    --------
    >>> with Refcart("http://127.0.0.1:8000", token) as api:   # doctest: +SKIP
    ...     goal = api.park("cart1", (2.0, 1.0, 0.0))
    ...     api.wait(goal.id, timeout=60).state
    <GoalState.SUCCEEDED: 'succeeded'>
    """

    def __init__(self, base_url: str | None = None, token: str | None = None, *,
                 timeout: float = DEFAULT_TIMEOUT, transport: httpx.BaseTransport | None = None) -> None:
        self.base_url = _env_url(base_url)
        self._http = httpx.Client(base_url=self.base_url, headers=_headers(token), timeout=timeout,
                                  transport=transport)

    def __enter__(self) -> Refcart:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def _call(self, req: _Request) -> Any:
        try:
            resp = self._http.request(req.method, req.path, **_request_kwargs(req))
        except httpx.TransportError as exc:
            raise _connection_error(self.base_url, exc) from exc
        return _result(req, resp)

    def wait(self, goal_id: str, timeout: float | None = None, *, poll: float = WAIT_POLL_PERIOD,
             on_update: Callable[[Goal], None] | None = None) -> Goal:
        """Block until the goal reaches a terminal state and return it.

        Raises :class:`GoalTimeout` (with the last state seen) after ``timeout`` [s].
        ``on_update`` is called with every goal state fetched (for progress displays).
        """
        clock = WaitClock(goal_id, timeout, poll, on_update, time.monotonic)
        while True:
            goal = self.get_goal(goal_id)
            pause = clock.pause_after(goal)
            if pause is None:
                return goal
            time.sleep(pause)

    def iter_goals(self, robot: str | None = None, state: str | None = None, *,
                   page_size: int = 100) -> Iterator[Goal]:
        """Every goal matching the filters, newest first, fetching one page at a time."""
        offset = 0
        while True:
            page = self.list_goals(robot, state, limit=page_size, offset=offset)
            yield from page.items
            if page.next_offset is None or not page.items:
                return
            offset = page.next_offset

    def telemetry(self, robot: str, *, events: Sequence[str] | None = ("telemetry", "status"),
                  reconnect: bool = True) -> Iterator[LiveEvent]:
        """Live telemetry, status (and, if asked, pose) of ``robot`` over Server-Sent Events.

        ``GET /v1/robots/{robot}/telemetry?events=...``; yields :class:`Telemetry`, :class:`Status`
        and :class:`PoseEvent` until the caller stops iterating.  ``events`` selects among
        ``"telemetry"``, ``"status"``, ``"pose"`` (None: all).  A dropped stream is re-opened
        when ``reconnect``.
        """
        path = f"/v1/robots/{_q(robot)}/telemetry"
        while True:
            decoder = TelemetryDecoder(robot)
            try:
                with self._http.stream("GET", path, **stream_kwargs(self._http, events)) as resp:
                    if resp.status_code >= 400:
                        resp.read()
                        raise error_from_response(resp.status_code, _decode(resp))
                    for line in resp.iter_lines():
                        if (event := decoder.feed(line)) is not None:
                            yield event
            except httpx.TransportError as exc:
                if not reconnect:
                    raise _connection_error(self.base_url, exc) from exc
            if not reconnect:
                return
            time.sleep(SSE_RECONNECT_DELAY)


class AsyncRefcart(_Routes):
    """Asynchronous client: the same routes as :class:`Refcart`, each returning an awaitable."""

    def __init__(self, base_url: str | None = None, token: str | None = None, *,
                 timeout: float = DEFAULT_TIMEOUT, transport: httpx.AsyncBaseTransport | None = None) -> None:
        self.base_url = _env_url(base_url)
        self._http = httpx.AsyncClient(base_url=self.base_url, headers=_headers(token), timeout=timeout,
                                       transport=transport)

    async def __aenter__(self) -> AsyncRefcart:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Close the connection pool."""
        await self._http.aclose()

    async def _call(self, req: _Request) -> Any:  # type: ignore[override]
        try:
            resp = await self._http.request(req.method, req.path, **_request_kwargs(req))
        except httpx.TransportError as exc:
            raise _connection_error(self.base_url, exc) from exc
        return _result(req, resp)

    async def wait(self, goal_id: str, timeout: float | None = None, *, poll: float = WAIT_POLL_PERIOD,
                   on_update: Callable[[Goal], None] | None = None) -> Goal:
        """Await the goal's terminal state; :class:`GoalTimeout` after ``timeout`` [s]."""
        clock = WaitClock(goal_id, timeout, poll, on_update, asyncio.get_running_loop().time)
        while True:
            goal = await self.get_goal(goal_id)
            pause = clock.pause_after(goal)
            if pause is None:
                return goal
            await asyncio.sleep(pause)

    async def iter_goals(self, robot: str | None = None, state: str | None = None, *,
                         page_size: int = 100) -> AsyncIterator[Goal]:
        """Every goal matching the filters, newest first, fetching one page at a time."""
        offset = 0
        while True:
            page = await self.list_goals(robot, state, limit=page_size, offset=offset)
            for goal in page.items:
                yield goal
            if page.next_offset is None or not page.items:
                return
            offset = page.next_offset

    async def telemetry(self, robot: str, *, events: Sequence[str] | None = ("telemetry", "status"),
                        reconnect: bool = True) -> AsyncIterator[LiveEvent]:
        """Live telemetry, status and pose events of ``robot`` over Server-Sent Events (async iterator)."""
        path = f"/v1/robots/{_q(robot)}/telemetry"
        while True:
            decoder = TelemetryDecoder(robot)
            try:
                async with self._http.stream("GET", path, **stream_kwargs(self._http, events)) as resp:
                    if resp.status_code >= 400:
                        await resp.aread()
                        raise error_from_response(resp.status_code, _decode(resp))
                    async for line in resp.aiter_lines():
                        if (event := decoder.feed(line)) is not None:
                            yield event
            except httpx.TransportError as exc:
                if not reconnect:
                    raise _connection_error(self.base_url, exc) from exc
            if not reconnect:
                return
            await asyncio.sleep(SSE_RECONNECT_DELAY)


__all__ = ["AsyncRefcart", "Refcart", "DEFAULT_URL"]
