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

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the router until SIGTERM/SIGINT; return the exit code."""
    from session.zconf import ZConfError, add_zenoh_args, build_config

    parser = argparse.ArgumentParser(prog="python -m session.router",
                                     description="Zenoh router for refcart processes.")
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    import zenoh

    try:
        conf = build_config(connect=args.connect, listen=args.listen, config_file=args.zenoh_config,
                            mode="router", user=args.zenoh_user, password_file=args.zenoh_password_file)
        session = zenoh.open(conf)
    except ZConfError as exc:
        print(f"router: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError: one line, no traceback
        print(f"router: error: cannot open the zenoh router: {str(exc).split(' at /')[0]}", file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print(f"ready {session.info.zid()}", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
