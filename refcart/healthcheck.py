"""Container health checks (used by docker-compose.yml), runnable anywhere:

- ``python -m refcart.healthcheck http URL``: exit 0 when ``GET URL`` answers 200 (e.g. ``/readyz``).
- ``python -m refcart.healthcheck zenoh KEYEXPR --connect ENDPOINT``: exit 0 when at least one Zenoh
  liveliness token matches ``KEYEXPR`` (e.g. ``refcart/alive/tracker/*``).

Exit 1 otherwise, with one line on stderr.  Standard library and zenoh only.
"""

from __future__ import annotations

import argparse
import sys
import urllib.error
import urllib.request


def check_http(url: str, timeout: float) -> str | None:
    """None when healthy, else the reason."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return None if r.status == 200 else f"HTTP {r.status}"
    except urllib.error.HTTPError as exc:
        return f"HTTP {exc.code}"
    except OSError as exc:
        return str(exc)


def check_zenoh(key: str, connect: list[str], timeout: float) -> str | None:
    """None when a liveliness token matches ``key``, else the reason."""
    from session import zconf

    try:
        session = zconf.open_session(zconf.ZenohSetup(connect=connect, mode="client"))
    except zconf.ZConfError as exc:
        return str(exc)
    try:
        replies = list(session.liveliness().get(key, timeout=timeout))
        return None if any(r.ok is not None for r in replies) else f"no liveliness token matches {key}"
    finally:
        session.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m refcart.healthcheck", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="kind", required=True)
    h = sub.add_parser("http", help="GET URL answers 200")
    h.add_argument("url")
    z = sub.add_parser("zenoh", help="a liveliness token matches KEYEXPR")
    z.add_argument("key")
    z.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    for s in (h, z):
        s.add_argument("--timeout", type=float, default=3.0, help="[s] (default 3)")
    args = p.parse_args(argv)
    why = (
        check_http(args.url, args.timeout)
        if args.kind == "http"
        else check_zenoh(args.key, args.connect, args.timeout)
    )
    if why is not None:
        print(f"unhealthy: {why}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
