"""zenohd's command line over the refcart router: the router image where ``eclipse/zenoh`` cannot be pulled.

``python -m session.zenohd -c FILE --listen EP --no-multicast-scouting --rest-http-port HOST:PORT`` accepts
the flags ``docker-compose.yml`` gives ``zenohd`` and runs :mod:`session.router` (the eclipse-zenoh package
of constraints.txt, the same release as the ``eclipse/zenoh`` image) with that configuration.  zenohd's REST
plugin is not in the Python package: ``--rest-http-port`` serves only what the compose health check asks,
``GET /@/<zid or *>/router`` (200 with the router's zid as JSON once its session is open, 404 for any other
path), so the file's ``wget`` health check is unchanged.  ``make compose-up`` builds this image
(``docker/zenohd.Dockerfile``, on the refcart image) when the registry cannot be reached; see
``docs/deploy-compose.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from session.router import serve

__all__ = ["main", "parse_args"]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The zenohd flags of the compose file (others are refused, as zenohd does)."""
    p = argparse.ArgumentParser(prog="zenohd (refcart)", description=__doc__.split("\n\n")[0])
    p.add_argument("-c", "--config", default=None, metavar="FILE", help="JSON5 configuration file")
    p.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--no-multicast-scouting", action="store_true",
                   help="accepted: multicast scouting is always off unless the config file enables it")
    p.add_argument("--rest-http-port", default=None, metavar="[HOST:]PORT",
                   help="serve GET /@/*/router for health checks (default: none)")
    return p.parse_args(argv)


def _rest_address(spec: str) -> tuple[str, int]:
    host, sep, port = spec.rpartition(":")
    if not sep:
        host, port = "0.0.0.0", spec
    return host or "0.0.0.0", int(port)


def _serve_rest(spec: str, zid: str) -> ThreadingHTTPServer:
    body = json.dumps([{"key": f"@/{zid}/router", "value": {"zid": zid}}]).encode()

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            parts = self.path.split("?")[0].strip("/").split("/")
            ok = len(parts) == 3 and parts[0] == "@" and parts[1] in ("*", "**", zid) and parts[2] == "router"
            self.send_response(200 if ok else 404)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body) if ok else 0))
            self.end_headers()
            if ok:
                self.wfile.write(body)

        def log_message(self, *_args) -> None:  # the health check polls every few seconds: no log line
            pass

    server = ThreadingHTTPServer(_rest_address(spec), Handler)
    threading.Thread(target=server.serve_forever, name="rest", daemon=True).start()
    return server


def main(argv: list[str] | None = None) -> int:
    """Run the router until SIGTERM/SIGINT; return the exit code."""
    args = parse_args(argv)
    spec = args.rest_http_port
    companion = (lambda zid: _serve_rest(spec, zid).shutdown) if spec else None
    return serve("zenohd", {"connect": args.connect, "listen": args.listen, "config_file": args.config},
                 companion)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
