"""The refcart REST service as the VDA 5050 adapter uses it: robots, goals, cancels (httpx, bearer token).

The adapter lives in the ``robots`` layer, beside ``clients`` (layers contract), so it speaks HTTP itself
instead of importing the SDK.  Every call returns ``(status, body)``; a transport failure is status 0
with the error's text as ``{"detail": ...}``, never an exception, so that a service restart cannot kill
the adapter.
"""

from __future__ import annotations

from typing import Any

import httpx

__all__ = ["Rest"]

TIMEOUT = 30.0  # [s] one request (a goal POST plans first: seconds on a loaded machine)


class Rest:
    """HTTP client of the refcart service at ``url`` with ``token``."""

    def __init__(self, url: str, token: str | None, timeout: float = TIMEOUT) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=url.rstrip("/"), headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def _call(self, method: str, path: str, **kw: Any) -> tuple[int, dict[str, Any]]:
        try:
            r = self._http.request(method, path, **kw)
        except httpx.HTTPError as exc:
            return 0, {"code": "UNREACHABLE", "detail": f"{type(exc).__name__}: {exc}"[:300]}
        try:
            body = r.json()
        except ValueError:
            body = {"detail": r.text[:300]}
        return r.status_code, body if isinstance(body, dict) else {"detail": str(body)[:300]}

    def robots(self) -> tuple[int, dict[str, Any]]:
        """``GET /v1/robots``: every robot's pose, liveliness and current goal."""
        return self._call("GET", "/v1/robots")

    def post_goal(self, robot: str, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        """``POST /v1/robots/{robot}/goals`` (202: accepted or waiting)."""
        return self._call("POST", f"/v1/robots/{robot}/goals", json=body)

    def goal(self, goal_id: str) -> tuple[int, dict[str, Any]]:
        """``GET /v1/goals/{id}``."""
        return self._call("GET", f"/v1/goals/{goal_id}")

    def cancel(self, goal_id: str) -> tuple[int, dict[str, Any]]:
        """``DELETE /v1/goals/{id}`` (200 stopped, 202 stop pending, 409 no longer active)."""
        return self._call("DELETE", f"/v1/goals/{goal_id}")

    def set_paused(self, robot: str, paused: bool) -> tuple[int, dict[str, Any]]:
        """``PUT /v1/robots/{robot}/paused`` (200: applied; 409 NOT_PAUSABLE: nothing changed)."""
        return self._call("PUT", f"/v1/robots/{robot}/paused", json={"paused": paused})
