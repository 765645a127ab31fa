"""``refcart serve``: the REST service under uvicorn, with the web dashboard mounted at ``/``."""

from __future__ import annotations

import argparse
import logging
import signal

from session import zconf


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``serve`` sub-command."""
    p = subparsers.add_parser(
        "serve",
        help="run the REST service (uvicorn)",
        description="Run the REST service. Settings come from REFCART_* variables "
        "(see service/settings.py); flags override them.",
    )
    p.add_argument("--host", default=None, help="bind address (default REFCART_HOST or 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="HTTP port (default REFCART_PORT or 8000)")
    p.add_argument("--db", dest="db_path", default=None, help="SQLite goal log (default REFCART_DB_PATH)")
    p.add_argument("--map", dest="map_path", default=None, help="initial planning map (JSON or ROS YAML)")
    p.add_argument(
        "--open-reads", action="store_true", default=None, help="serve read routes without a token"
    )
    p.add_argument("--plan-workers", type=int, default=None, help="planning processes (default 2)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    zconf.add_zenoh_args(p)
    p.set_defaults(func=_serve)


def settings_from_args(args: argparse.Namespace):  # noqa: ANN201 - Settings (imported lazily)
    """Settings from the environment, overridden by the flags that were given."""
    from service.settings import Settings

    over = {
        k: getattr(args, k)
        for k in ("host", "port", "db_path", "map_path", "open_reads", "plan_workers")
        if getattr(args, k, None) is not None
    }
    if args.connect:
        over["connect"] = args.connect
    if args.listen:
        over["listen"] = args.listen
    if args.zenoh_config:
        over["zenoh_config"] = args.zenoh_config
    if args.mode:
        over["zenoh_mode"] = args.mode
    over["prefix"] = args.prefix
    return Settings(**over)


def uvicorn_config(app, settings, log_level: str = "info"):  # noqa: ANN001, ANN201 - lazily imported types
    """The uvicorn configuration of the service: ``app`` on ``settings.host``:``settings.port``.

    uvicorn believes ``X-Forwarded-For`` from loopback by default, which would let any local process
    pick the client address the guard's throttle keys on; here forwarded headers are read only from
    ``settings.trusted_proxies`` (none by default: the socket peer is the client).
    """
    import uvicorn

    trusted = list(settings.trusted_proxies)
    return uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        ws="websockets-sansio",
        lifespan="on",
        access_log=log_level == "debug",
        proxy_headers=bool(trusted),
        forwarded_allow_ips=trusted or None,
    )


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from clients import dashboard
    from service.api.app import create_app

    settings = settings_from_args(args)
    app = create_app(settings)
    dashboard.mount(app)  # after the API routes, so /v1 keeps precedence
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not settings.token:
        logging.getLogger("refcart.service").warning("REFCART_TOKEN is not set: mutating routes answer 401")
    config = uvicorn_config(app, settings, args.log_level)
    server = uvicorn.Server(config)
    # uvicorn shuts down gracefully on SIGINT/SIGTERM, then re-raises the signal under the handlers found
    # at start: make those a no-op so a requested stop exits 0 after the lifespan shutdown completed.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: None)
    server.run()
    return 0 if server.started else 1
