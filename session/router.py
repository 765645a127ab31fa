"""A Zenoh router as a refcart process: ``python -m session.router [--listen EP] [--zenoh-config FILE]``.

The same role as ``zenohd`` (which may be used instead): it forwards between the clients of a host
and, with ``--connect``, to the routers of other hosts.  The configuration comes from the one
builder of every refcart process (:func:`session.zconf.build_config`), so TLS, user-password
authentication and access control are set in the ``--zenoh-config`` file (see ``docs/deploy.md``,
``docs/security.md`` and ``examples/zenoh/``; ``python -m session.zsecrets compose`` generates one with
the per-role rules of :mod:`session.acl`).  ``--zenoh-user`` / ``$REFCART_ZENOH_USER`` and its password
are the credentials this router presents when it connects to another one.  It prints ``ready <zid>``
on stdout once the session is open and runs until SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["main", "serve"]


def serve(prog: str, conf: dict[str, Any],
          companion: Callable[[str], Callable[[], None]] | None = None) -> int:
    """Open a Zenoh router session (:func:`session.zconf.build_config` of ``conf``, mode router), print
    ``ready <zid>`` and run until SIGTERM or SIGINT, then close it; return the exit code.

    Parameters
    ----------
    prog : str
        The name an error line starts with (a configuration or session error is one line, exit code 1).
    conf : dict
        Keyword arguments of :func:`session.zconf.build_config` (``connect``, ``listen``,
        ``config_file``, ``user``, ``password_file``).
    companion : callable, optional
        Called with the router's zid once the session is open (before ``ready``); returns the stop of
        what it started beside the router, called before the session closes.
    """
    import zenoh

    from session.zconf import ZConfError, build_config

    try:
        session = zenoh.open(build_config(mode="router", **conf))
    except ZConfError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError: one line, no traceback
        print(f"{prog}: error: cannot open the zenoh router: {str(exc).split(' at /')[0]}", file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    zid = str(session.info.zid())
    stop_companion = None
    try:
        if companion is not None:
            stop_companion = companion(zid)
        print(f"ready {zid}", flush=True)
        stop.wait()
    finally:
        if stop_companion is not None:
            stop_companion()
        session.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the router until SIGTERM/SIGINT; return the exit code."""
    from session.zconf import add_zenoh_args

    parser = argparse.ArgumentParser(prog="python -m session.router",
                                     description="Zenoh router for refcart processes.")
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    return serve("router", {"connect": args.connect, "listen": args.listen, "config_file": args.zenoh_config,
                            "user": args.zenoh_user, "password_file": args.zenoh_password_file})


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
