"""The FastAPI application factory."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator

from fastapi import FastAPI

from service.api.dependencies import get_runtime
from service.api.docs import install_docs
from service.api.errors import install_error_handlers
from service.api.guard import HttpGuard
from service.api.routes import goals, health, maps, robots, telemetry, traffic
from service.runtime import Runtime
from service.settings import Settings

API_VERSION = "1.0.0"

DESCRIPTION = """\
Goals in, trajectories out, progress streamed.

Mutating routes need `Authorization: Bearer <REFCART_TOKEN>`; read routes too unless the service runs
with `REFCART_OPEN_READS=true`; the live streams (SSE and WebSocket) also take a one-time `?ticket=`
from `POST /v1/telemetry/ticket`. Every error body is
`{"code": <reason code>, "detail": <text>, "errors": [{"field", "message", "type"}]?}`.
Units: metres, radians, seconds, UNIX time stamps.

Live events are also served on the WebSocket `/v1/telemetry?robot=<id>&events=telemetry,status,pose` (not
listed below): text frames `{"event", "robot", "data"}`. See docs/service.md.
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; the runtime (goal log, Zenoh, planning pool) starts in the lifespan.

    The lifespan starts and stops the runtime that :func:`~service.api.dependencies.get_runtime`
    resolves to: ``Runtime(settings)``, or what ``app.dependency_overrides[get_runtime]()`` returns
    when a test (or an embedding program) overrides it, e.g. a runtime with an in-process planner and
    transport (``InlinePlanner``, ``LocalTransport``).
    """
    settings = settings or Settings()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        override = app.dependency_overrides.get(get_runtime)
        rt = override() if override is not None else Runtime(settings)
        app.state.runtime = rt
        try:
            await rt.start()
            yield
        finally:
            await rt.stop()

    app = FastAPI(title="refcart", version=API_VERSION, description=DESCRIPTION, lifespan=lifespan,
                  docs_url=None, redoc_url=None)
    install_error_handlers(app)
    for r in (goals, robots, maps, telemetry, traffic, health):
        app.include_router(r.router)
    install_docs(app)

    def token() -> str | None:  # the running runtime's settings (a test's override included)
        rt = getattr(app.state, "runtime", None)
        return (rt.settings if rt is not None else settings).token

    app.add_middleware(HttpGuard, token=token, max_body=settings.max_body_bytes,
                       throttle_failures=settings.auth_fail_limit, throttle_window=settings.auth_fail_window)
    return app
