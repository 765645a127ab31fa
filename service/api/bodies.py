"""The one decoder of JSON request bodies: a key given twice in an object is refused.

``json.loads`` keeps the last of duplicated keys, so ``{"mode": "park", "mode": "path"}`` would be a
path goal while a reader (or a proxy, or a log) sees a park.  Every route of the API is a
:class:`JsonBodyRoute`: its body is decoded once, by :func:`decode_json`, before FastAPI validates it,
and a duplicated key is a 422 ``VALIDATION_ERROR`` whose field is the dotted path of the key
(``limits.v_max``, ``waypoints.0.x``).  A body that is not JSON at all is left to FastAPI's own
``json_invalid`` answer.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi.routing import APIRoute
from starlette.requests import ClientDisconnect, Request
from starlette.responses import Response

from service.errors import InvalidRequest

__all__ = ["JsonBodyRoute", "decode_json"]


class _Duplicated(dict):
    """A decoded JSON object that had ``key`` more than once (the last value kept, as json does)."""

    __slots__ = ("key",)


def _object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) == len(pairs):
        return obj
    seen: set[str] = set()
    key = next(k for k, _ in pairs if k in seen or seen.add(k))  # the first key given a second time
    dup = _Duplicated(obj)
    dup.key = key
    return dup


def _first_duplicate(doc: Any) -> str | None:
    """The dotted path of the first duplicated key in document order, or None (iterative: no recursion
    limit of its own)."""
    stack: list[tuple[str, Any]] = [("", doc)]
    while stack:
        path, node = stack.pop()
        if isinstance(node, _Duplicated):
            return f"{path}.{node.key}" if path else node.key
        if isinstance(node, dict):
            children = [(f"{path}.{k}" if path else str(k), v) for k, v in node.items()]
        elif isinstance(node, list):
            children = [(f"{path}.{i}" if path else str(i), v) for i, v in enumerate(node)]
        else:
            continue
        stack.extend(reversed(children))
    return None


def decode_json(body: bytes | str) -> Any:
    """``body`` decoded as JSON, as ``json.loads`` would, but refusing duplicated keys.

    Raises
    ------
    service.errors.InvalidRequest
        An object names a key twice (the field is its dotted path).
    json.JSONDecodeError
        ``body`` is not JSON.
    """
    seen_duplicate = False

    def hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        nonlocal seen_duplicate
        obj = _object(pairs)
        seen_duplicate |= isinstance(obj, _Duplicated)
        return obj

    doc = json.loads(body, object_pairs_hook=hook)
    if seen_duplicate:
        path = _first_duplicate(doc)
        if path is not None:
            raise InvalidRequest(f"duplicate key {path!r} in the JSON body: a key may appear only once "
                                 "in an object", field=path)
    return doc


class _JsonBodyRequest(Request):
    """A request whose :meth:`json` is :func:`decode_json` of the body, decoded at most once."""

    _decoded: Any
    _decode_error: Exception | None = None

    async def decode(self) -> None:
        """Decode the body now: a duplicated key raises here, outside FastAPI's body handling (which
        would make any error of ours a 400); a body that is not JSON (or too deep to decode) is kept
        for :meth:`json`, which raises it where FastAPI answers it as it always did."""
        try:
            body = await self.body()
        except ClientDisconnect:
            return  # the client went (or the guard cut the body off): FastAPI's handling answers it
        if not body:
            return
        try:
            self._decoded = decode_json(body)
        except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError among them
            self._decode_error = exc

    async def json(self) -> Any:
        if self._decode_error is not None:
            raise self._decode_error
        if not hasattr(self, "_decoded"):
            self._decoded = decode_json(await self.body())
        return self._decoded


class JsonBodyRoute(APIRoute):
    """An API route whose JSON body goes through :func:`decode_json` (set as each router's
    ``route_class``)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        if self.body_field is None:
            return handler

        async def run(request: Request) -> Response:
            strict = _JsonBodyRequest(request.scope, request.receive)
            await strict.decode()
            return await handler(strict)

        return run
